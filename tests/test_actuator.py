"""The motor model: current limit, speed-torque line from the 4300 rpm no-load speed, eq. 7.7."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from hexapod_mjx import actuator
from hexapod_mjx.params import ActuatorParams

ACT = ActuatorParams()


def test_no_load_speed_is_7_5_rad_per_s_at_the_joint():
    # 4300 rpm / 60 = 1.19 rev/s = 7.5 rad/s at the joint (ch. 3)
    joint_no_load = ACT.no_load_speed / ACT.gear_ratio
    assert joint_no_load == pytest.approx(7.5, abs=0.01)
    out = actuator.motor_torque(np.array([5.0]), np.array([joint_no_load]), ACT)
    assert abs(out.torque[0]) < 1e-9 and out.saturated[0]


def test_speed_torque_line_is_linear_and_limited():
    speeds = np.linspace(-10, 10, 201)
    out = actuator.motor_torque(np.full_like(speeds, 100.0), speeds, ACT)
    # never more than the +-5 A limit, and flagged
    assert np.all(out.current <= ACT.current_limit + 1e-12) and np.all(out.saturated)
    # along the back-EMF line the torque falls linearly with speed: (V - k_e n w) / R
    on_line = out.current < ACT.current_limit - 1e-9
    expected = (ACT.supply_voltage - ACT.torque_constant * ACT.gear_ratio * speeds) / ACT.terminal_resistance
    assert np.allclose(out.current[on_line], expected[on_line])
    assert on_line.sum() > 10 and (~on_line).sum() > 10


def test_torque_constant_and_eq_7_7_round_trip():
    assert ACT.torque_constant == pytest.approx(24.0 / (4300 * 2 * np.pi / 60))
    tau = np.array([-3.0, 0.0, 2.5])
    current = actuator.current_for_torque(tau, ACT)
    out = actuator.motor_torque(current, np.zeros(3), ACT)
    assert np.allclose(out.torque, tau) and not out.saturated.any()


def test_numpy_and_jax_share_one_implementation():
    current, speed = np.array([-7.0, -1.0, 0.5, 6.0]), np.array([3.0, -6.0, 0.0, 1.0])
    ref = actuator.motor_torque(current, speed, ACT)
    out = actuator.motor_torque(jnp.asarray(current), jnp.asarray(speed), ACT, xp=jnp)
    assert np.allclose(ref.torque, out.torque) and np.array_equal(ref.saturated, out.saturated)
