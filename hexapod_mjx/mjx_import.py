"""`mujoco.mjx` imported without the notices its optional Warp backend prints.

``mujoco.mjx`` tries ``import warp`` (MuJoCo Warp, an optional GPU backend this project does not
use) and prints "Failed to import warp: No module named 'warp'" and the same for ``mujoco_warp``
to stdout when it is absent. `mjx` runs that import with stdout captured and writes back every
line except exactly those two notices, so nothing else the import prints is lost. Every module
of the package that uses MJX takes it from here; the first import of ``mujoco.mjx`` in a process
is the one that prints, so this must come before any dependency that imports it (Brax does).
"""

from __future__ import annotations

import contextlib
import io
import re
import sys

_WARP_NOTICE = re.compile(r"^Failed to import (mujoco_)?warp: No module named '(warp|mujoco_warp)[\w.]*'$")


def _import_quietly():
    captured = io.StringIO()
    with contextlib.redirect_stdout(captured):
        from mujoco import mjx as module
    kept = [line for line in captured.getvalue().splitlines() if not _WARP_NOTICE.match(line)]
    if kept:
        sys.stdout.write("\n".join(kept) + "\n")
    return module


mjx = _import_quietly()
