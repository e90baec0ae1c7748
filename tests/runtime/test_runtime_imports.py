"""The runtime imports NumPy (and C MuJoCo for its mujoco backend) only: every module of
`hexapod_mjx.runtime`, each in a fresh interpreter, pulls in neither JAX, flax, torch, brax,
onnxruntime nor the export package; a bundle written by `hexapod_mjx.export` loads and walks in
such an interpreter."""

from __future__ import annotations

import json
import pkgutil
import subprocess
import sys

import pytest

import hexapod_mjx.runtime

# Top-level names that must not be in sys.modules after importing a runtime module.
HEAVY = ("jax", "jaxlib", "flax", "torch", "onnxruntime", "brax")
# The export package (the bundle writer, the JAX-to-C compiler, the xla tick backend).
EXPORT = "hexapod_mjx.export"
RUNTIME_MODULES = sorted(
    m.name for m in pkgutil.walk_packages(hexapod_mjx.runtime.__path__, "hexapod_mjx.runtime.")
)

LOADED = f"""
import sys
heavy = sorted(
    name for name in sys.modules
    if name.split(".")[0] in {HEAVY!r} or name == {EXPORT!r} or name.startswith({EXPORT + "."!r})
)
"""


def loaded_heavy(script: str, *args: str) -> list[str]:
    """Runs `script` in a fresh interpreter; returns the heavy modules it left in sys.modules."""
    code = script + LOADED + "print('heavy:', __import__('json').dumps(heavy))\n"
    done = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    last = done.stdout.strip().splitlines()[-1]
    assert last.startswith("heavy: "), done.stdout
    return json.loads(last.removeprefix("heavy: "))


def test_runtime_modules_are_discovered():
    """The package walk finds the runtime's modules (an empty list would check nothing)."""
    assert {"hexapod_mjx.runtime.loop", "hexapod_mjx.runtime.native_tick"} <= set(RUNTIME_MODULES)
    assert not [m for m in RUNTIME_MODULES if m.startswith(EXPORT)]


@pytest.mark.parametrize("module", RUNTIME_MODULES)
def test_runtime_module_imports_without_jax_or_torch(module):
    assert loaded_heavy(f"import {module}") == []


RUN = """
import sys
from hexapod_mjx.runtime import bundle, controller, loop
from hexapod_mjx.runtime.mujoco_backend import MujocoHardware
ctl = controller.RuntimeController(bundle.load_bundle(sys.argv[1]))
hw = MujocoHardware(ctl.robot)
hw.open()
result = loop.run_loop(hw, ctl, 450, paced=False)
assert result.faults == 0 and result.stages[-1] == 3, result
"""


def test_exported_bundle_runs_without_jax_or_torch(thesis_bundle):
    """Export here (JAX), then load and walk through the bring-up in a fresh interpreter."""
    assert loaded_heavy(RUN, str(thesis_bundle.path)) == []
