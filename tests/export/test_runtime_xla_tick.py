"""The compiled tick backend (`export.xla_tick`): on the same recorded readings its currents,
actions and diagnostics equal the NumPy backend's, with and without a policy, and it repeats
them bit for bit.

Both backends run the same source in float64; they differ only in the order of floating-point
operations (XLA fuses, reassociates reductions and uses its own sin/cos/exp), a few ulp per tick.
The controller's filters are stable, so on the same readings (open loop: the replay, not a
closed loop that could amplify the difference) that stays near 1e-13 A against currents of ~2 A;
the tolerance 1e-9 A (`TickParity.TOLERANCE_A`, tests/conftest.py; as
tests/runtime/test_runtime_determinism.py uses for NumPy against jitted JAX) is ten thousand times
that and ten million times below the 1 mA a motor driver resolves.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from hexapod_mjx.runtime.controller import RuntimeController
from hexapod_mjx.runtime.tick_log import read_log


@pytest.fixture(scope="module")
def parity_runs(tmp_path_factory, tick_parity) -> dict[bool, tuple]:
    """`TickParity.both` for the xla backend, once for the module."""
    return tick_parity.both(tmp_path_factory, "xla")


def test_xla_backend_equals_numpy_on_the_same_readings(tick_runs, tick_parity):
    tick_parity.assert_walk_equals_numpy(tick_runs)


def test_xla_backend_repeats_its_currents_bit_for_bit(tick_runs, tmp_path, tick_parity):
    tick_parity.assert_repeats(tick_runs, tmp_path / "again.log", "xla")  # reuses the executable


def test_hexapod_run_with_the_xla_backend_in_a_fresh_process_repeats_them(parity_runs, tmp_path, hexapod):
    """``hexapod run --tick-backend xla``: a process where JAX computes in float32 by default (the
    backend enables x64 only for itself) replays the same log to the same bits."""
    bundle, numpy_log, _, replayed = parity_runs[True]
    out = tmp_path / "cli.log"
    argv = ["run", "--bundle", str(bundle.path), "--hardware", "replay", "--replay", str(numpy_log)]
    done = hexapod(*argv, "--quiet", "--free-run", "--tick-backend", "xla", "--log", str(out))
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


def test_the_float64_backend_leaves_float32_jax_in_the_same_process_alone(parity_runs):
    """x64 is enabled for the backend's own tracing and calls only: float32 JAX code traced before
    and after it in the same process stays float32 (and JAX's internal caches do not mix)."""
    done = subprocess.run(
        [sys.executable, "-c", FLOAT32_NEIGHBOUR, str(parity_runs[True][0].path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr


def test_unknown_tick_backend_is_refused_naming_the_field(parity_runs):
    with pytest.raises(ValueError, match=r"tick_backend = 'jax'; allowed: 'numpy', 'xla'"):
        RuntimeController(parity_runs[False][0], tick_backend="jax")
