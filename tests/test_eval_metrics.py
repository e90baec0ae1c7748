"""The evaluation metrics against hand-computed cases (pure NumPy, no simulator)."""

from __future__ import annotations

import numpy as np
import pytest

from hexapod_mjx import actuator
from hexapod_mjx.envs.task import TaskParams, fallen, rotate_to_body
from hexapod_mjx.eval import metrics as M
from hexapod_mjx.params import ActuatorParams

DT = 0.004
ACT = ActuatorParams(terminal_resistance=1.0)


def test_cost_of_transport_of_a_known_speed_and_power():
    # 10 kg at 0.5 m/s drawing 49.05 W: P / (m g v) = 49.05 / (10 * 9.81 * 0.5) = 1.
    assert actuator.cost_of_transport(np.array([49.05]), 10.0, np.array([0.5]))[0] == pytest.approx(1.0)
    # twice the power at the same speed: twice the cost; standing still: undefined
    cot = actuator.cost_of_transport(np.array([98.1, 5.0]), 10.0, np.array([0.5, 0.0]))
    assert cot[0] == pytest.approx(2.0) and np.isnan(cot[1])


def test_speed_of_a_robot_moving_at_a_known_velocity_and_its_cost():
    t = np.arange(501) * DT  # 2 s
    xy = np.stack([0.2 * t, 0.0 * t], -1)[:, None, :]  # (ticks, 1 robot, 2): 0.2 m/s along x
    speed = M.average_speed(xy, DT)
    assert speed[0] == pytest.approx(0.2)
    # 18 motors, each holding 1 A against 1 ohm while stalled: 18 W of copper loss only
    current = np.ones((501, 1, 18))
    power = actuator.power_drawn(current, np.zeros_like(current), ACT).mean(axis=0)
    assert power[0] == pytest.approx(18.0)
    # 9.81 kg: CoT = 18 / (9.81 * 9.81 * 0.2)
    assert actuator.cost_of_transport(power, 9.81, speed)[0] == pytest.approx(18.0 / (9.81 * 9.81 * 0.2))


def test_electrical_power_counts_copper_loss_and_back_emf_without_regeneration():
    k_n = ACT.torque_constant * ACT.gear_ratio  # V s/rad at the joint side
    # 2 A at 1 rad/s joint side: R I^2 = 4 W plus k_t n phi' I
    assert actuator.power_drawn(np.array([2.0]), np.array([1.0]), ACT) == pytest.approx(4.0 + 2.0 * k_n)
    # braking at 0.5 rad/s: 4 - 2 k_n 0.5 still drawn; at 2 rad/s the motor returns power: 0
    assert 4.0 - k_n > 0 and 4.0 - 4.0 * k_n < 0
    assert actuator.power_drawn(np.array([2.0]), np.array([-0.5]), ACT) == pytest.approx(4.0 - k_n)
    assert actuator.power_drawn(np.array([2.0]), np.array([-2.0]), ACT) == pytest.approx(0.0)
    both = actuator.power_drawn(np.array([2.0, 2.0]), np.array([1.0, -2.0]), ACT)
    assert both == pytest.approx(4.0 + 2.0 * k_n)


def test_mechanical_power_counts_negative_work_too():
    assert M.mechanical_power(np.array([2.0, -3.0]), np.array([1.0, 1.0])) == pytest.approx(5.0)


def test_known_tilt_gives_known_rms_and_maximum():
    t = np.arange(1000) * DT  # 4 s: two whole periods of a 0.5 Hz sine
    roll = 0.04 * np.sin(2 * np.pi * 0.5 * t)
    pitch = np.full_like(t, -0.03)
    stats = M.tilt_statistics(np.stack([roll, pitch], -1)[:, None, :])
    assert stats["roll_rms"][0] == pytest.approx(0.04 / np.sqrt(2), rel=1e-6)
    assert stats["roll_max_abs"][0] == pytest.approx(0.04, rel=1e-4)
    assert stats["pitch_rms"][0] == pytest.approx(0.03) and stats["pitch_max_abs"][0] == pytest.approx(0.03)


def test_froude_number_and_body_lengths():
    assert M.froude_number(np.array(0.99), 0.25) == pytest.approx(0.99**2 / (9.81 * 0.25))
    assert M.froude_number(np.array(1.0), 0.5, g=10.0) == pytest.approx(0.2)
    assert M.body_lengths_per_second(np.array(0.55), 0.55) == pytest.approx(1.0)


def test_velocity_in_the_heading_frame_and_its_tracking_error():
    t = np.arange(251) * DT
    # walking along world +y while facing +y (yaw pi/2): forward in the body frame
    xy = np.stack([0 * t, 0.1 * t], -1)[:, None, :]
    v = M.body_velocity(xy, np.full((251, 1), np.pi / 2), DT)
    assert np.allclose(v[..., 0], 0.1) and np.allclose(v[..., 1], 0.0, atol=1e-12)
    # the one heading rotation: the env's rotate_to_body in NumPy gives the same
    assert np.allclose(rotate_to_body(np.array([0.0, 0.1]), np.pi / 2, xp=np), [0.1, 0.0])
    # 0.1 m/s measured against 0.12 commanded: RMS error 0.02; vector error 3-4-5
    assert M.tracking_rms(v[..., 0], 0.12)[0] == pytest.approx(0.02)
    assert M.tracking_rms(np.full((10, 1, 2), [0.3, 0.4]), np.zeros(2))[0] == pytest.approx(0.5)


def test_moving_average_and_its_window_check():
    assert np.allclose(M.moving_average(np.array([1.0, 2.0, 3.0, 4.0]), 2), [1.5, 2.5, 3.5])
    with pytest.raises(ValueError, match="window = 5"):
        M.moving_average(np.zeros(4), 5)


def _hexagon(radius: float) -> np.ndarray:
    angles = np.arange(6) * np.pi / 3
    return radius * np.stack([np.cos(angles), np.sin(angles)], -1)


def test_static_stability_margin_of_known_support_polygons():
    square = np.array([[0.1, 0.1], [-0.1, 0.1], [-0.1, -0.1], [0.1, -0.1]])
    on = np.ones(4, bool)
    assert M.static_stability_margin(np.zeros(2), square, on) == pytest.approx(0.1)
    assert M.static_stability_margin(np.array([0.05, 0.0]), square, on) == pytest.approx(0.05)
    assert M.static_stability_margin(np.array([0.15, 0.0]), square, on) == pytest.approx(-0.05)
    # foot order does not matter
    assert M.static_stability_margin(np.array([0.05, 0.0]), square[[2, 0, 3, 1]], on) == pytest.approx(0.05)
    feet = _hexagon(0.3)
    # all six feet: the inradius R cos 30 deg; a tripod (alternate feet): an equilateral triangle
    # with circumradius R, inradius R / 2; a foot in the air does not support
    all_six = M.static_stability_margin(np.zeros(2), feet, np.ones(6, bool))
    assert all_six == pytest.approx(0.3 * np.sqrt(3) / 2)
    tripod = np.array([1, 0, 1, 0, 1, 0], bool)
    assert M.static_stability_margin(np.zeros(2), feet, tripod) == pytest.approx(0.15)
    # two feet: a segment, minus the distance to its line; one foot: undefined
    two = np.array([1, 0, 0, 1, 0, 0], bool)  # feet 0 and 3 through the origin along x
    assert M.static_stability_margin(np.array([0.0, 0.02]), feet, two) == pytest.approx(-0.02)
    assert np.isnan(M.static_stability_margin(np.zeros(2), feet, np.eye(6, dtype=bool)[0]))
    # batched over leading axes
    many = np.broadcast_to(feet, (3, 6, 2))
    batch = M.static_stability_margin(np.zeros((3, 2)), many, np.stack([tripod] * 3))
    assert batch.shape == (3,) and np.allclose(batch, 0.15)


def test_foot_slip_counts_only_feet_on_the_ground():
    ticks = 11
    feet = np.zeros((ticks, 1, 2, 2))
    feet[:, 0, 0, 0] = 0.01 * np.arange(ticks)  # foot 0 slides 1 cm per tick: 2.5 m/s
    feet[:, 0, 1, 1] = 0.1 * np.arange(ticks)  # foot 1 swings fast, in the air
    contact = np.zeros((ticks, 1, 2), bool)
    contact[:, 0, 0] = True
    assert M.foot_slip_speed(feet, contact, DT)[0] == pytest.approx(2.5)
    assert np.isnan(M.foot_slip_speed(feet, np.zeros_like(contact), DT)[0])


def test_swing_tracking_error_averages_the_swing_legs_per_joint():
    ticks, legs = 4, 6
    error = np.zeros((ticks, 1, legs, 3))
    error[..., 0, :] = [0.01, -0.02, 0.03]  # leg 0, always in swing
    error[..., 1, :] = 1.0  # leg 1 in stance: ignored
    weight = np.ones((ticks, 1, legs))
    weight[..., 0] = 0.2
    out = M.swing_tracking_error(error.reshape(ticks, 1, 18), weight)
    assert np.allclose(out[0], [0.01, 0.02, 0.03])


def test_summary_peak_fraction_and_the_one_fall_criterion():
    s = M.summarize(np.array([1.0, 2.0, 3.0, np.nan]))
    assert s["mean"] == pytest.approx(2.0) and s["std"] == pytest.approx(np.sqrt(2 / 3)) and s["n"] == 3
    assert M.summarize(np.array([np.nan]))["n"] == 0
    current = np.zeros((5, 2, 18))
    current[2, 1, 7] = -4.0
    assert np.allclose(M.peak_fraction(current, 5.0), [0.0, 0.8])
    task = TaskParams()  # 0.6 of the standing height, 0.5 rad
    height = np.array([0.29, 0.29, 0.1])
    tilt = np.array([[0.0, 0.1], [0.0, -0.6], [0.0, 0.0]])
    assert fallen(height, tilt, 0.295, task, xp=np).tolist() == [False, True, True]


def test_wilson_interval_of_known_cases():
    # published 95 % Wilson score intervals (Newcombe 1998, table I: 0/10 and 5/10 ...)
    assert M.wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert M.wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert M.wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert all(np.isnan(M.wilson_interval(0, 0)))
    # 400 robots separate a survival of 0.5 from one of 0.6 (the battery's hard tier), 200 do not
    assert M.wilson_interval(200, 400)[1] < M.wilson_interval(240, 400)[0]
    assert M.wilson_interval(100, 200)[1] > M.wilson_interval(120, 200)[0]
    s = M.summarize_survival(np.array([1.0, 1.0, 0.0, 1.0]))
    assert s["n"] == 4 and s["mean"] == 0.75 and (s["ci_low"], s["ci_high"]) == M.wilson_interval(3, 4)


def test_projection_along_tilted_gravity_onto_the_floor():
    a = np.radians(10.0)
    g = -9.81 * np.array([np.sin(a), 0.0, np.cos(a)])  # a slope rising along +x, floor frame
    points = np.array([[0.1, 0.2, 0.3], [0.0, 0.0, 0.0]])
    projected = M.project_along(points, g)
    # a point h above the floor lands h tan(a) downhill (-x); on the floor it stays
    assert np.allclose(projected, [[0.1 - 0.3 * np.tan(a), 0.2], [0.0, 0.0]])
    assert np.array_equal(M.project_along(points, np.array([0.0, 0.0, -9.81])), points[:, :2])


def test_progress_and_mobility_of_robots_at_known_speeds():
    """Six robots under a 0.12 m/s forward command, pose sampled for 5 s: at the command (progress
    1); diagonally at 0.07 m/s in x and y (0.58: only the distance along the command counts,
    mobile); at 0.05 m/s (0.42: survives but stalls, not mobile); one that falls (neither);
    backwards at the command (-1, a robot sliding down the slope it was sent up); and one heading
    along +y that walks +y (1: the command is in the robot's frame). Turning in place has no
    progress to measure and leaves mobility to survival."""
    from hexapod_mjx.controllers import walking
    from hexapod_mjx.eval import battery

    ctrl = walking.WalkingController()
    dt = ctrl.robot.sim.ctrl_dt
    ticks = int(round(5.0 / dt))
    t = np.arange(ticks) * dt
    standing = ctrl.robot.pose.standing_height
    base = np.zeros((ticks, 6, 7))
    base[..., 2], base[..., 3] = standing, 1.0
    base[:, 0, 0] = 0.12 * t
    base[:, 1, 0] = base[:, 1, 1] = 0.07 * t
    base[:, 2, 0] = 0.05 * t
    base[:, 3, 0] = 0.12 * t
    base[ticks // 2 :, 3, 2] = 0.3 * standing  # on its belly half way
    base[:, 4, 0] = -0.12 * t
    base[:, 5, 3], base[:, 5, 6] = np.cos(np.pi / 4), np.sin(np.pi / 4)  # yaw pi / 2
    base[:, 5, 1] = 0.12 * t
    command = np.tile([0.12, 0.0, 0.0], (ticks, 1))
    skip = int(round(ctrl.gait.cycle_time / dt))
    down, values = battery.pose_metrics(ctrl, base, command, skip)
    assert down.tolist() == [False, False, False, True, False, False]
    np.testing.assert_allclose(
        values["progress_ratio"][[0, 1, 2, 4, 5]], [1.0, 0.07 / 0.12, 0.05 / 0.12, -1.0, 1.0], rtol=1e-9
    )
    assert values["mobility"].tolist() == [1.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    standing_only = battery.only_standing(values, ~down)
    assert standing_only["mobility"].tolist() == [1.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    assert np.isnan(standing_only["progress_ratio"][3])
    mobility = battery.summarize_metrics(standing_only)["mobility"]
    assert mobility["mean"] == 0.5 and mobility["ci_low"] < 0.5 < mobility["ci_high"]
    turning = np.tile([0.0, 0.0, 0.3], (ticks, 1))
    _, values = battery.pose_metrics(ctrl, base, turning, skip)
    assert np.isnan(values["progress_ratio"]).all()
    assert values["mobility"].tolist() == [1.0, 1.0, 1.0, 0.0, 1.0, 1.0]


def test_a_robot_lying_on_a_block_has_fallen():
    """The evaluation's fall criterion (`eval.walk.fell`) takes the torso's height above the floor
    under it: a torso lying level 5 cm above a 15 cm block is fallen although its world z is
    above the criterion's 0.6 x standing height, and the same torso standing at its height above
    the block is not; on the plane, world z as before."""
    from hexapod_mjx.eval.walk import fell
    from hexapod_mjx.model import build_model, ground_height
    from hexapod_mjx.params import HexapodParams

    robot = HexapodParams().replace(terrain=dict(kind="steps", roughness=0.2, size=2.0))
    grid = np.stack(np.meshgrid(np.linspace(-1.8, 1.8, 60), np.linspace(-1.8, 1.8, 60)), -1).reshape(-1, 2)
    m = build_model(robot)
    ground = ground_height(m, grid)
    # the middle of a block of at least 15 cm: the ground is that high 5 cm around the point too
    around = np.stack([ground_height(m, grid + d) for d in ((0.05, 0), (-0.05, 0), (0, 0.05))])
    xy = grid[np.flatnonzero((ground > 0.15) & np.all(np.abs(around - ground) < 1e-9, axis=0))[0]]
    h = float(ground_height(m, xy[None])[0])
    standing = robot.pose.standing_height
    lying, upright = h + 0.05, h + standing
    assert lying > 0.6 * standing  # world z alone would call it standing
    base = np.zeros((3, 2, 7))
    base[:, :, :2] = xy
    base[:, :, 3] = 1.0  # level
    base[:, 0, 2], base[:, 1, 2] = lying, upright
    roll_pitch = np.zeros((3, 2, 2))
    assert fell(robot, base, roll_pitch).tolist() == [True, False]
    assert fell(HexapodParams(), base, roll_pitch).tolist() == [False, False]  # the plane: world z
