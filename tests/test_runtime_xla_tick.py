"""The compiled tick backend (`export.xla_tick`): on the same recorded readings its currents,
actions and diagnostics equal the NumPy backend's, with and without a policy, and it repeats
them bit for bit.

Both backends run the same source in float64; they differ only in the order of floating-point
operations (XLA fuses, reassociates reductions and uses its own sin/cos/exp), a few ulp per tick.
The controller's filters are stable, so on the same readings (open loop: the replay, not a
closed loop that could amplify the difference) that stays near 1e-13 A against currents of ~2 A;
the tolerance 1e-9 A (as `test_runtime_determinism` uses for NumPy against jitted JAX) is ten
thousand times that and ten million times below the 1 mA a motor driver resolves.
"""

from __future__ import annotations

import pathlib
import subprocess
import sys

import numpy as np
import pytest

from hexapod_mjx.controllers import config
from hexapod_mjx.export.bundle import export_bundle
from hexapod_mjx.runtime import bundle as B
from hexapod_mjx.runtime.bringup import Stage
from hexapod_mjx.runtime.controller import RuntimeController
from hexapod_mjx.runtime.loop import run_loop
from hexapod_mjx.runtime.mujoco_backend import MujocoHardware
from hexapod_mjx.runtime.replay_backend import ReplayHardware
from hexapod_mjx.runtime.tick_log import TickLog, read_log

TICKS = 700  # bring-up 1.52 s (380 ticks at 250 Hz), then 320 walking ticks (1.28 s)
TOLERANCE_A = 1e-9
COMPARED = ("controller_current", "command", "action", "height", "contact", "stance_weight", "gait_phase")


def _run(
    bundle: B.Bundle, hardware, log_path: pathlib.Path, tick_backend: str, fused_update: bool = True
) -> np.ndarray:
    """Runs a controller of `tick_backend` on `hardware`, logging every tick; the records."""
    controller = RuntimeController(bundle, tick_backend=tick_backend)
    hardware.open()
    log = TickLog(log_path, {})
    result = run_loop(hardware, controller, TICKS, paced=False, log=log, fused_update=fused_update)
    log.close()
    assert result.faults == 0
    return read_log(log_path)[1]


def _bundle(root: pathlib.Path, with_policy: bool, native_tick: bool = False) -> B.Bundle:
    """The thesis controller's bundle, with a random 118-64-64-36 policy if asked (and tick.c for
    the native backend if asked; `test_runtime_native_tick` shares these helpers)."""
    from hexapod_mjx.benchmarks.runtime import random_policy_onnx

    policy = dict(
        policy_onnx=random_policy_onnx(root / "policy.onnx", hidden=(64, 64)),
        policy_scales=B.PolicyScales(0.02, 0.3, gain=0.7),
    )
    cf = config.thesis_controller()
    path = export_bundle(root / "bundle", cf, native_tick=native_tick, **(policy if with_policy else {}))
    return B.load_bundle(path)


def _record_and_replay(root: pathlib.Path, with_policy: bool) -> tuple:
    """A bundle, its NumPy run on mujoco (log path and records) and the xla replay of that log."""
    bundle = _bundle(root, with_policy)
    numpy_log = root / "numpy.log"
    recorded = _run(bundle, MujocoHardware(bundle.controller.controller.robot, seed=3), numpy_log, "numpy")
    replayed = _run(bundle, ReplayHardware(numpy_log), root / "xla.log", "xla")
    return bundle, numpy_log, recorded, replayed


@pytest.fixture(scope="module")
def both(tmp_path_factory) -> dict[bool, tuple]:
    """`_record_and_replay` without and with a policy (each compiled once for the module)."""
    return {p: _record_and_replay(tmp_path_factory.mktemp(f"xla_{p}"), p) for p in (False, True)}


@pytest.fixture(params=[False, True], ids=["controller", "with_policy"])
def runs(request, both) -> tuple:
    return both[request.param]


def assert_walk_equals_numpy(bundle: B.Bundle, recorded: np.ndarray, replayed: np.ndarray) -> None:
    """A compiled backend's replay of the NumPy run's readings (`_record_and_replay`) walked the
    same 320 ticks with the same currents, actions and diagnostics (to `TOLERANCE_A`), and the
    bring-up stages, which stay NumPy with every backend, are bit-identical."""
    walking = recorded["stage"] == Stage.WALK
    assert walking.sum() == TICKS - 380 and np.array_equal(replayed["stage"], recorded["stage"])
    assert np.abs(recorded["controller_current"][walking]).max() > 0.5  # a walk, not zeros
    if bundle.policy is not None:  # the policy acted, faded in
        assert np.abs(recorded["action"][walking]).max() > 0.01
    for field in COMPARED:
        difference = np.abs(replayed[field] - recorded[field]).max()
        assert difference < TOLERANCE_A, (field, difference)
    assert np.array_equal(replayed["action_clipped"], recorded["action_clipped"])
    assert np.array_equal(replayed["command"][~walking], recorded["command"][~walking])


def test_xla_backend_equals_numpy_on_the_same_readings(runs):
    bundle, _, recorded, replayed = runs
    assert_walk_equals_numpy(bundle, recorded, replayed)


def test_xla_backend_repeats_its_currents_bit_for_bit(runs, tmp_path):
    bundle, numpy_log, _, replayed = runs
    again = _run(bundle, ReplayHardware(numpy_log), tmp_path / "again.log", "xla")  # reuses the executable
    assert np.array_equal(again["command"], replayed["command"])
    assert np.array_equal(again["controller_current"], replayed["controller_current"])


def test_hexapod_run_with_the_xla_backend_in_a_fresh_process_repeats_them(both, tmp_path):
    """``hexapod run --tick-backend xla``: a process where JAX computes in float32 by default (the
    backend enables x64 only for itself) replays the same log to the same bits."""
    bundle, numpy_log, _, replayed = both[True]
    out = tmp_path / "cli.log"
    cmd = [sys.executable, "-m", "hexapod_mjx.cli", "run", "--bundle", str(bundle.path), "--quiet"]
    cmd += ["--hardware", "replay", "--replay", str(numpy_log), "--free-run", "--tick-backend", "xla"]
    done = subprocess.run([*cmd, "--log", str(out)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    _, again = read_log(out)
    assert np.array_equal(again["command"], replayed["command"])


FLOAT32_NEIGHBOUR = """
import sys
import jax, jax.numpy as jnp
from hexapod_mjx.controllers import gait, walking
from hexapod_mjx.runtime import bundle
from hexapod_mjx.runtime.controller import RuntimeController

b = bundle.load_bundle(sys.argv[1])
ctrl = b.controller.controller

def float32_currents(robots):  # a batched float32 controller, as the environments run it
    home = jnp.tile(jnp.asarray(ctrl.robot.home_dynamic_angles(), jnp.float32), (robots, 6))
    meas = walking.Measurements(home, home, jnp.zeros((robots, 3)), jnp.zeros((robots, 2)))
    state = jax.vmap(lambda _: walking.init_walking(ctrl, jnp))(jnp.arange(robots))
    command = gait.gait_command(ctrl.gait, 0.1, xp=jnp)
    step = jax.vmap(lambda s, m: walking.walking_step(s, m, command, ctrl, jnp)[1])
    return jax.jit(step)(state, meas)

before = float32_currents(2)
RuntimeController(b, tick_backend="xla")  # traces and compiles in float64
after = float32_currents(3)  # traced again, after it
assert not jax.config.jax_enable_x64 and before.dtype == after.dtype == jnp.float32, (before, after)
assert jnp.arange(3).dtype == jnp.int32
print("ok")
"""


def test_the_float64_backend_leaves_float32_jax_in_the_same_process_alone(both):
    """x64 is enabled for the backend's own tracing and calls only: float32 JAX code traced before
    and after it in the same process stays float32 (and JAX's internal caches do not mix)."""
    done = subprocess.run(
        [sys.executable, "-c", FLOAT32_NEIGHBOUR, str(both[True][0].path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr


def test_unknown_tick_backend_is_refused_naming_the_field(both):
    with pytest.raises(ValueError, match=r"tick_backend = 'jax'; allowed: 'numpy', 'xla'"):
        RuntimeController(both[False][0], tick_backend="jax")
