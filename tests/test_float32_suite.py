"""Runs tests/float32/ (Brax training on the env) in a separate pytest process with 64-bit JAX
off; see conftest.py for why it cannot share this process."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

FLOAT32_DIR = pathlib.Path(__file__).parent / "float32"


def test_float32_suite_passes():
    env = {**os.environ, "HEXAPOD_FLOAT32_TESTS": "1"}
    cmd = [sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider", str(FLOAT32_DIR)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=1800)
    print(out.stdout[-6000:], out.stderr[-3000:])
    assert out.returncode == 0, out.stdout[-6000:]
    assert " passed" in out.stdout and " failed" not in out.stdout
