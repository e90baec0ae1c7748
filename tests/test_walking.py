"""The thesis controller walks the simulated hexapod (MJX, float32, randomized initial states)."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import matplotlib.image
import numpy as np
import pytest

from hexapod_mjx import cli
from hexapod_mjx import constants as C
from hexapod_mjx.commands.walk import walk_controller, walk_gait
from hexapod_mjx.controllers import gait, walking
from hexapod_mjx.eval.walk import Segment, walk_rollout, walk_rollouts

CTRL = walking.WalkingController()


@pytest.fixture(scope="module")
def tripod_walk(tmp_path_factory):
    """The README's main job, `hexapod walk` on its defaults: 64 robots, 20 s, the tuned tripod
    gait (checkpoints/tuned_gait.json) at its own speed command."""
    out = tmp_path_factory.mktemp("walk")
    assert cli.main(["walk", "--json", str(out / "walk.json"), "--plot", str(out / "walk.png")]) == 0
    return json.loads((out / "walk.json").read_text()), out / "walk.png"


def test_default_tripod_walk(tripod_walk):
    """The tuned default meets the faster default's goals (issue 26, part 3) on starts tuning never
    saw: every robot at >= 0.30 m/s (1 body length/s), electrical cost of transport <= 1.0 (so
    also >= 25 % under the thesis defaults' 1.60, issue 5), roll and pitch inside the thesis's
    0.05 rad band, the current limit binding on <= 2 % of the ticks, no falls (measured: 0.419
    m/s, slowest 0.412, CoT 0.70, roll/pitch max 0.009/0.014, the limit never binding)."""
    metrics, _ = tripod_walk
    print({k: v for k, v in metrics.items() if k != "segments"})
    assert metrics["batch"] == 64 and metrics["seconds"] == 20.0 and metrics["dtype"] == "float32"
    assert metrics["params"] == "tuned" and metrics["falls"] == 0
    assert metrics["speed_min_mps"] >= 0.30
    assert metrics["cost_of_transport"] <= 1.0
    assert metrics["saturated_fraction"] <= 0.02
    assert metrics["roll_max_abs"] <= 0.05  # thesis ch. 8: within 0.05 rad while walking
    assert metrics["pitch_max_abs"] <= 0.05
    assert metrics["roll_rms"] <= 0.01 and metrics["pitch_rms"] <= 0.01
    tuned = walk_controller(cli.build_parser().parse_args(["walk"])).controller
    assert abs(metrics["height_mean"] - tuned.robot.pose.standing_height) < 0.01


def test_walk_plot_is_written(tripod_walk):
    image = matplotlib.image.imread(tripod_walk[1])
    assert image.shape[:2] == (900, 800)  # 8 x 9 in at 100 dpi
    assert image[..., :3].std() > 0.05  # not blank


def test_walk_command_picks_a_cycle_time_each_gait_can_walk():
    parser = cli.build_parser()
    for pattern, cycle in (("tripod", 1.0), ("ripple", 1.0), ("wave", 1.5)):
        g = walk_gait(parser.parse_args(["walk", "--gait", pattern]))
        assert g.pattern == pattern and g.cycle_time == pytest.approx(cycle)
    with pytest.raises(ValueError, match="cycle_time >= 1.500 s"):
        walk_gait(parser.parse_args(["walk", "--gait", "wave", "--cycle-time", "1.0"]))


SPEED = 0.1
# The six leg directions (thesis 5.1: leg k at (k - 1) pi / 3) and one heading in between.
HEADINGS = (*C.LEG_ANGLES, 0.3)
SCHEDULES = {
    **{f"heading_{h:.2f}": [Segment(0.0, vx=SPEED * np.cos(h), vy=SPEED * np.sin(h))] for h in HEADINGS},
    "turn_in_place": [Segment(0.0, yaw_rate=0.3)],
    "heading_and_speed_change": [Segment(0.0, vx=0.12), Segment(4.0, vx=-0.05, vy=0.08)],
}


@pytest.fixture(scope="module")
def many_walks():
    """Every schedule above, 2 robots each, 10 s, in one batch (one compile)."""
    metrics, _ = walk_rollouts(CTRL, list(SCHEDULES.values()), seconds=10.0, batch=2, seed=1)
    return dict(zip(SCHEDULES, metrics, strict=True))


@pytest.mark.parametrize("heading", HEADINGS)
def test_walks_in_every_leg_direction_and_in_between(many_walks, heading):
    m = many_walks[f"heading_{heading:.2f}"]
    vx, vy = m["velocity_body_mps"]
    error = (np.arctan2(vy, vx) - heading + np.pi) % (2 * np.pi) - np.pi
    assert m["falls"] == 0 and abs(error) < 0.15, (heading, m["velocity_body_mps"])
    assert 0.8 * SPEED < np.hypot(vx, vy) < 1.2 * SPEED
    assert m["roll_max_abs"] <= 0.05 and m["pitch_max_abs"] <= 0.05


def test_turns_in_place(many_walks):
    m = many_walks["turn_in_place"]
    assert m["falls"] == 0 and m["yaw_rate_radps"] >= 0.2 and m["speed_mps"] < 0.02
    assert m["roll_max_abs"] <= 0.05 and m["pitch_max_abs"] <= 0.05


def test_changes_heading_and_speed_mid_walk(many_walks):
    m = many_walks["heading_and_speed_change"]
    vx, vy = m["velocity_body_mps"]  # mean over 1-10 s: 3 s at (0.12, 0), 6 s at (-0.05, 0.08)
    assert m["falls"] == 0 and vy > 0.03 and vx < 0.03
    assert m["roll_max_abs"] <= 0.05 and m["pitch_max_abs"] <= 0.05


def test_friction_cone_distribution_walks():
    """The friction-cone-aware force distribution in the loop (mu 0.5 assumed, 0.8 simulated)."""
    ctrl = dataclasses.replace(CTRL, walking=walking.WalkingParams(force_distribution="friction"))
    m, _ = walk_rollout(ctrl, [Segment(0.0, vx=0.12)], seconds=6.0, batch=4, seed=2)
    assert m["falls"] == 0 and m["speed_mps"] >= 0.10
    assert m["roll_max_abs"] <= 0.05 and m["pitch_max_abs"] <= 0.05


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
