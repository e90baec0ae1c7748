"""The one cost of transport (`actuator.cost_of_transport`) against hand-computed cases, and each
of its callers (the metrics, the tuning objective) equal to it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexapod_mjx import actuator
from hexapod_mjx.constants import GRAVITY, STANDING_SPEED
from hexapod_mjx.params import ActuatorParams
from hexapod_mjx.training import objective


def test_cost_of_transport_of_a_known_power_mass_and_speed():
    # 10 kg at 0.5 m/s drawing 49.05 W: 49.05 / (10 * 9.81 * 0.5) = 1
    assert GRAVITY == 9.81
    assert float(actuator.cost_of_transport(np.array(49.05), 10.0, np.array(0.5))) == pytest.approx(1.0)
    # standing (below 1 mm/s) is undefined; at 1 mm/s it is defined
    cot = actuator.cost_of_transport(np.array([98.1, 5.0, 0.981]), 10.0, np.array([0.5, 0.0, STANDING_SPEED]))
    assert cot[0] == pytest.approx(2.0) and np.isnan(cot[1]) and cot[2] == pytest.approx(10.0)
    # with a floor (the tuning objective): a standing robot costs P / (m g floor), finitely
    floored = actuator.cost_of_transport(np.array([9.81, 9.81]), 1.0, np.array([0.0, 0.5]), speed_floor=0.02)
    np.testing.assert_allclose(floored, [50.0, 2.0])


def test_cost_of_transport_is_the_same_under_jax_and_differentiable_with_a_floor():
    power, speed = np.array([49.05, 3.0, 1.0]), np.array([0.5, 0.0, 0.2])
    np.testing.assert_allclose(
        actuator.cost_of_transport(jnp.asarray(power), 10.0, jnp.asarray(speed), jnp),
        actuator.cost_of_transport(power, 10.0, speed),
        rtol=1e-12,
    )
    # d/dv P / (m g v) = -P / (m g v^2) above the floor, 0 below it
    grad = jax.grad(lambda v: actuator.cost_of_transport(2.0, 1.0, v, jnp, speed_floor=0.02))
    assert float(grad(0.5)) == pytest.approx(-2.0 / (GRAVITY * 0.25)) and float(grad(0.0)) == 0.0


def test_the_objective_uses_the_one_cost_of_transport():
    # the objective: 100 J over 250 ticks of 4 ms (1 s), 0.5 m covered in a straight line (0.3 m,
    # 0.4 m; 0.4 m of it forward in the robot's yawing frame): 100 / (10 g 0.5), the distance
    # covered, not the forward one; a robot that crept 1 mm is charged as if it had walked
    # min_speed (0.02 m/s) for the second
    config = objective.RolloutConfig()
    totals = objective.Totals(
        distance=jnp.array([0.4, 0.001]),
        lateral=jnp.array([0.3, 0.0]),
        displacement=jnp.array([[0.3, 0.4], [0.001, 0.0]]),
        energy=jnp.array([100.0, 100.0]),
        tilt_sq=jnp.zeros((2, 2)),
        tilt_max=jnp.zeros(2),
        saturated=jnp.array([25.0, 0.0]),
        fallen=jnp.zeros(2, bool),
        ticks=jnp.array([250.0, 250.0]),
    )
    terms = objective.components(totals, jnp.array([0.5, 0.5]), 10.0, config, 0.004)
    expected = [100.0 / (10.0 * GRAVITY * 0.5), 100.0 / (10.0 * GRAVITY * config.min_speed)]
    np.testing.assert_allclose(terms["cost_of_transport"], expected, rtol=1e-9)
    progress = actuator.speed_of_progress(totals.displacement, 1.0, jnp)
    np.testing.assert_allclose(
        terms["cost_of_transport"],
        actuator.cost_of_transport(totals.energy / 1.0, 10.0, progress, jnp, config.min_speed),
        rtol=1e-9,
    )
    np.testing.assert_allclose(terms["speed"], [0.4, 0.001], rtol=1e-12)  # the speed term: forward
    np.testing.assert_allclose(terms["saturated_fraction"], [0.1, 0.0], rtol=1e-12)  # 25 of 250 ticks


def test_the_speed_of_progress_is_the_straight_line_distance_over_the_time():
    from hexapod_mjx.eval import metrics

    xy = np.array([[[0.0, 0.0]], [[1.0, 2.0]], [[0.6, 0.8]]])  # (ticks, robots, 2): out and back
    assert metrics.average_speed(xy, 0.5)[0] == pytest.approx(1.0)  # 1 m in 2 ticks of 0.5 s
    assert float(actuator.speed_of_progress(np.array([3.0, 4.0]), 2.0)) == pytest.approx(2.5)


def test_power_drawn_is_the_sum_of_the_positive_motor_powers():
    act = ActuatorParams(terminal_resistance=1.0)
    k_n = act.torque_constant * act.gear_ratio
    current, velocity = np.array([2.0, 2.0, 1.0]), np.array([1.0, -2.0, 0.0])
    # 4 + 2 k_n drawn; braking at 2 rad/s returns power (counted 0); 1 A stalled: 1 W copper loss
    assert float(actuator.power_drawn(current, velocity, act)) == pytest.approx(4.0 + 2.0 * k_n + 1.0)
