"""Where a result came from: package versions, the source commit, the machine.

The one definition every record uses: the tuning run's ``meta.json``, the bundle's manifest, the
evaluation report's ``run.json`` and the benchmarks' JSON. Standard library only, so the runtime
can use it too.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import os
import platform
import subprocess
from collections.abc import Sequence
from pathlib import Path
from typing import Any

# The packages whose versions decide a result of the JAX side (simulation, tuning, evaluation).
PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "hexapod-mjx")
NOT_INSTALLED = "not installed"


def installed_versions(packages: Sequence[str] = PACKAGES) -> dict[str, str]:
    """Each package's installed version, or ``"not installed"``."""
    out = {}
    for name in packages:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = NOT_INSTALLED
    return out


def source_commit() -> dict[str, Any]:
    """The git commit of the package source and whether its tracked files differ from it:
    ``{"commit": sha, "dirty": bool}``, or ``{"commit": "unknown", "dirty": None}`` outside git
    (an installed wheel). Untracked files (reports, benchmark output) do not make it dirty."""
    here = Path(__file__).resolve().parent

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", *args], cwd=here, capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()

    try:
        commit = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return {"commit": "unknown", "dirty": None}
    return {"commit": commit, "dirty": dirty}


def commit_label() -> str:
    """`source_commit` as one string: the sha, ``+dirty`` when tracked files differ, or "unknown"."""
    found = source_commit()
    return found["commit"] + ("+dirty" if found["dirty"] else "")


def cpu_model() -> str:
    """The CPU's model name (Linux: /proc/cpuinfo; elsewhere `platform.processor`)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine(packages: Sequence[str] = PACKAGES) -> dict[str, Any]:
    """Date (UTC), CPU count and model, platform, Python and package versions of this run."""
    return {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "cpu_count": os.cpu_count(),
        "cpu_model": cpu_model(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "versions": installed_versions(packages),
    }
