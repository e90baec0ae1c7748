"""The runtime imports NumPy (and C MuJoCo for its mujoco backend) only: no JAX, flax or torch."""

from __future__ import annotations

import subprocess
import sys

SCRIPT = """
import sys, tempfile, pathlib
from hexapod_mjx import cli
from hexapod_mjx.controllers import config
from hexapod_mjx.runtime import bundle, commands, controller, hw_sim, loop, policy, replay_backend
from hexapod_mjx.runtime import safety, tick_log, udp_backend, udp_protocol
from hexapod_mjx.runtime.mujoco_backend import MujocoHardware
path = bundle.export_bundle(pathlib.Path(tempfile.mkdtemp()) / "b", config.thesis_controller())
ctl = controller.RuntimeController(bundle.load_bundle(path))
hw = MujocoHardware(ctl.robot)
hw.open()
result = loop.run_loop(hw, ctl, 450, paced=False)
assert result.faults == 0 and result.stages[-1] == 3, result
heavy = sorted(m for m in ("jax", "jaxlib", "flax", "torch", "onnxruntime") if m in sys.modules)
print("heavy:", heavy)
"""


def test_runtime_runs_without_jax_or_torch():
    done = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().endswith("heavy: []"), done.stdout
