"""The thesis controller walks the simulated hexapod (MJX, float32, randomized initial states)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexapod_mjx.controllers import gait, walking
from hexapod_mjx.eval.walk import Segment, walk_rollout

CTRL = walking.WalkingController()


@pytest.fixture(scope="module")
def tripod_walk():
    return walk_rollout(CTRL, [Segment(0.0, vx=0.12)], seconds=20.0, batch=64, seed=0)


def test_default_tripod_walk(tripod_walk):
    metrics, series = tripod_walk
    assert metrics["batch"] == 64 and metrics["falls"] == 0
    assert metrics["speed_mps"] >= 0.10 and metrics["speed_min_mps"] >= 0.09
    assert metrics["roll_max_abs"] <= 0.05  # thesis ch. 8: within 0.05 rad while walking
    assert metrics["pitch_max_abs"] <= 0.05
    assert metrics["roll_rms"] <= 0.01 and metrics["pitch_rms"] <= 0.01
    assert abs(metrics["height_mean"] - CTRL.robot.pose.standing_height) < 0.01
    assert series.base.dtype == np.float32


@pytest.mark.parametrize(
    "segments, check",
    [
        ([Segment(0.0, yaw_rate=0.3)], lambda m: m["yaw_rate_radps"] >= 0.2),  # turn in place
        ([Segment(0.0, vx=0.12), Segment(4.0, vx=-0.05, vy=0.08)], lambda m: m["speed_mps"] > 0.03),
    ],
    ids=["turn_in_place", "heading_and_speed_change"],
)
def test_turning_and_changes_on_the_fly(segments, check):
    metrics, _ = walk_rollout(CTRL, segments, seconds=10.0, batch=8, seed=1)
    assert metrics["falls"] == 0 and check(metrics)
    assert metrics["roll_max_abs"] <= 0.05 and metrics["pitch_max_abs"] <= 0.05


def test_numpy_and_jax_run_the_same_controller_source():
    """One source of truth: the NumPy runtime path gives the JAX numbers tick for tick."""
    rng = np.random.default_rng(0)
    home = np.tile(CTRL.robot.home_dynamic_angles(), 6)
    kin = home.copy().reshape(6, 3)
    kin[:, 2] -= kin[:, 1]
    command = gait.gait_command(CTRL.gait, 0.1, 0.02, 0.1)
    states = {np: walking.init_walking(CTRL, np), jnp: walking.init_walking(CTRL, jnp)}
    step_jax = jax.jit(lambda s, m, c: walking.walking_step(s, m, c, CTRL, jnp))
    for _ in range(30):
        meas = walking.Measurements(
            joint_angle=kin.reshape(-1) + rng.normal(0, 0.01, 18),
            motor_angle=kin.reshape(-1) + rng.normal(0, 0.01, 18),
            gyro=rng.normal(0, 0.05, 3),
            roll_pitch=rng.normal(0, 0.02, 2),
        )
        states[np], current_np, _ = walking.walking_step(states[np], meas, command, CTRL, np)
        meas_j = walking.Measurements(*(jnp.asarray(x) for x in meas))
        command_j = gait.GaitCommand(*(jnp.asarray(x) for x in command))
        states[jnp], current_jax, _ = step_jax(states[jnp], meas_j, command_j)
        np.testing.assert_allclose(current_np, np.asarray(current_jax), rtol=1e-6, atol=1e-8)
    assert np.abs(current_np).max() > 0.05  # the controller acts
