"""The one actuation substep (`actuation.actuation_substep`: delay line and motor model) against
hand-computed cases, the same under NumPy and JAX."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from hexapod_mjx import actuation, sensors
from hexapod_mjx.params import ActuatorParams

ACT = ActuatorParams()
SIM_DT = 0.002


def _run(command: np.ndarray, substeps: int, delay: float, xp=np):
    history = xp.zeros((sensors.delay_history_length(ACT.max_delay, SIM_DT), command.shape[0]))
    outs = []
    for _ in range(substeps):
        history, out = actuation.actuation_substep(
            history, xp.asarray(command), xp.zeros(command.shape[0]), delay, ACT, xp
        )
        outs.append(out)
    return history, outs


def test_a_command_arrives_after_the_delay_interpolated_between_substeps():
    assert actuation.delay_steps(ACT, SIM_DT) == pytest.approx(ACT.delay / SIM_DT)
    assert actuation.delay_steps(ACT, SIM_DT, delay=0.003) == pytest.approx(1.5)
    command = np.array([0.4, -0.2])  # A, well inside the limits at rest
    history, outs = _run(command, 3, 1.5)
    np.testing.assert_array_equal(history[-3:], [command] * 3)
    # 1.5 substeps late: nothing after one substep, half after two, all of it after three
    gain = ACT.gear_efficiency * ACT.gear_ratio * ACT.torque_constant  # eq. 7.7
    for out, fraction in zip(outs, (0.0, 0.5, 1.0), strict=True):
        np.testing.assert_allclose(out.current, fraction * command, atol=1e-15)
        np.testing.assert_allclose(out.torque, gain * fraction * command, atol=1e-15)
        assert not out.saturated.any()


def test_a_command_over_the_current_limit_saturates_once_it_arrives():
    command = np.array([2.0 * ACT.current_limit, 0.1])
    _, outs = _run(command, 2, 1.0)
    assert not outs[0].saturated.any()  # still the zero command of before
    np.testing.assert_allclose(outs[1].current, [ACT.current_limit, 0.1])
    np.testing.assert_array_equal(outs[1].saturated, [True, False])


def test_numpy_and_jax_give_the_same_substeps():
    command = np.array([0.3, -1.0, 5.0])
    _, a = _run(command, 4, 2.25)
    _, b = _run(command, 4, 2.25, jnp)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(np.asarray(y.torque), x.torque, rtol=1e-12)
        np.testing.assert_array_equal(np.asarray(y.saturated), x.saturated)
