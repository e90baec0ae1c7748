"""Gait generator (thesis ch. 5, eq. 5.1-5.7, generalized): stroke, timing, smoothness, on-the-fly
changes, NumPy/JAX agreement and reachability. Fast: no MJX."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexapod_mjx import frames, kinematics
from hexapod_mjx.controllers import gait as G
from hexapod_mjx.params import HexapodParams

ROBOT = HexapodParams()
GAIT = G.GaitParams(cycle_time=1.5)  # the wave's shortest cycle (min_swing_time 0.25 s)
NOMINAL = G.nominal_foot_positions(ROBOT)
Z_STANCE = ROBOT.leg.foot_radius - ROBOT.pose.standing_height


def steady(pattern: str, vx=0.0, vy=0.0, yaw_rate=0.0, phase=0.0, gait=GAIT, xp=np):
    """Command and a state already settled on it (filters at rest), at the given global phase."""
    cmd = G.gait_command(gait, vx, vy, yaw_rate, pattern=pattern, xp=xp)
    state = G.GaitState(xp.asarray(phase), cmd.phases, cmd.duty_factor, cmd.velocity)
    return cmd, state


def cycle(pattern: str, n=600, gait=GAIT, **velocity):
    """Foot targets at n evenly spaced phases of one cycle, the command held."""
    _, state = steady(pattern, gait=gait, **velocity)
    out = [G.foot_targets(state._replace(phase=np.asarray(i / n)), gait, ROBOT) for i in range(n)]
    return G.FootTargets(*[np.stack(f) for f in zip(*out, strict=True)])


def central_difference(pattern, phases, h=1e-6, gait=GAIT, **velocity):
    """Foot targets and d/dt of position and velocity by central differences in time."""
    _, state = steady(pattern, gait=gait, **velocity)
    at = [G.foot_targets(state._replace(phase=np.asarray(p)), gait, ROBOT) for p in phases]
    plus = [G.foot_targets(state._replace(phase=np.asarray(p + h)), gait, ROBOT) for p in phases]
    minus = [G.foot_targets(state._replace(phase=np.asarray(p - h)), gait, ROBOT) for p in phases]
    dt = 2 * h * gait.cycle_time
    fd_vel = np.stack([(a.position - b.position) / dt for a, b in zip(plus, minus, strict=True)])
    fd_acc = np.stack([(a.velocity - b.velocity) / dt for a, b in zip(plus, minus, strict=True)])
    return G.FootTargets(*[np.stack(f) for f in zip(*at, strict=True)]), fd_vel, fd_acc


@pytest.mark.parametrize("pattern", G.GAITS)
def test_straight_walk_stance_moves_at_minus_v_and_duty_factor_holds(pattern):
    v = np.array([0.1, 0.0, 0.0])
    phases = np.linspace(0.0, 1.0, 400, endpoint=False)
    ft, fd_vel, _ = central_difference(pattern, phases, vx=v[0])
    stance = ~ft.swing
    assert np.allclose(fd_vel[stance], -v, atol=1e-7)
    assert np.allclose(ft.velocity[stance], -v, atol=1e-12)
    # stance feet on the floor plane of the home pose; stroke R = |v| beta t_c along x (5.3-5.6)
    beta = G.gait_preset(pattern)[1]
    assert np.allclose(ft.position[..., 2][stance], Z_STANCE)
    for k in range(6):
        x = ft.position[:, k, 0][stance[:, k]]
        assert x.max() - x.min() == pytest.approx(0.1 * beta * GAIT.cycle_time, rel=0.02)
    # swing feet are above the stance height, reach zeta_h and come back
    mid_swing = ft.swing & (ft.position[..., 2] > Z_STANCE + 1e-9)
    assert mid_swing.sum() > 0.9 * ft.swing.sum()
    assert ft.position[..., 2].max() == pytest.approx(Z_STANCE + GAIT.step_height, abs=1e-4)
    assert np.allclose(ft.position[0], cycle(pattern, n=1, vx=0.1).position[0])  # periodic
    # each leg is in stance for the fraction beta of the cycle, and so is its mean weight
    assert np.allclose(stance.mean(axis=0), beta, atol=1.5 / len(phases))
    assert np.allclose(ft.stance_weight.mean(axis=0), beta, atol=1.5 / len(phases))


def test_too_short_a_swing_is_rejected_naming_cycle_time():
    with pytest.raises(ValueError, match=r"GaitParams.cycle_time = 1.0 s; allowed: cycle_time >= 1.500 s"):
        G.GaitParams(pattern="wave", duty_factor=5 / 6)
    with pytest.raises(ValueError, match="gait_command pattern 'wave'.*cycle_time >= 1.500 s"):
        G.gait_command(G.GaitParams(), 0.1, pattern="wave")
    assert G.shortest_cycle_time(G.GaitParams(), "wave") == pytest.approx(1.5)
    G.gait_command(G.GaitParams(cycle_time=1.5), 0.1, pattern="wave")  # allowed


def test_tripod_alternates_and_wave_lifts_one_leg():
    tri = cycle("tripod", vx=0.1)
    a, b = tri.swing[:, [0, 2, 4]], tri.swing[:, [1, 3, 5]]
    assert np.all(a == a[:, :1]) and np.all(b == b[:, :1]) and np.all(a[:, 0] != b[:, 0])
    assert tri.swing.sum(axis=1).max() == 3 and (~tri.swing).sum(axis=1).min() == 3
    assert np.allclose(tri.stance_weight.sum(axis=1), 3.0)  # smooth hand-over keeps the total
    assert np.all((tri.stance_weight >= 0) & (tri.stance_weight <= 1))
    assert cycle("wave", vx=0.1).swing.sum(axis=1).max() == 1
    ripple = cycle("ripple", vx=0.1).swing.sum(axis=1)
    assert ripple.max() == 2 and ripple.min() >= 1


@pytest.mark.parametrize("pattern", G.GAITS)
def test_derivatives_are_analytic_and_continuous(pattern):
    velocity = dict(vx=0.08, vy=-0.05, yaw_rate=0.4)
    phases = np.linspace(0.0, 1.0, 997, endpoint=False)
    ft, fd_vel, fd_acc = central_difference(pattern, phases, **velocity)
    # away from the phase ends (the clip of u): inside stance and swing
    beta = G.gait_preset(pattern)[1]
    psi = ft.leg_phase
    inside = (np.abs(psi - beta) > 1e-4) & (psi > 1e-4) & (psi < 1 - 1e-4)
    assert np.allclose(fd_vel[inside], ft.velocity[inside], atol=1e-6)
    assert np.allclose(fd_acc[inside], ft.acceleration[inside], atol=1e-4)
    # at lift-off and touch-down swing and stance agree in position, velocity and acceleration
    _, state = steady(pattern, **velocity)
    for event in (beta, 1.0):
        before = G.foot_targets(state._replace(offsets=state.offsets * 0 + (1e-11 - event)), GAIT, ROBOT)
        after = G.foot_targets(state._replace(offsets=state.offsets * 0 - (1e-11 + event)), GAIT, ROBOT)
        assert np.all(before.swing != after.swing)
        for name in ("position", "velocity", "acceleration"):
            assert np.allclose(getattr(before, name), getattr(after, name), atol=1e-6), name
        # zero velocity relative to the ground: foot velocity = -(v + omega x p)
        v, w = np.array([0.08, -0.05, 0.0]), np.array([0.0, 0.0, 0.4])
        assert np.allclose(after.velocity, -(v + np.cross(w, after.position)), atol=1e-6)


def test_velocity_steps_are_small_with_small_dt():
    """The thesis trajectory's touch-down velocity jump is gone: |dv| <= max|a| dt."""
    for pattern in G.GAITS:
        cmd, state = steady(pattern, vx=0.15, yaw_rate=0.2)
        dt, vel, acc = 2e-4, [], []
        for _ in range(int(GAIT.cycle_time / dt)):
            ft = G.foot_targets(state, GAIT, ROBOT)
            vel.append(ft.velocity)
            acc.append(ft.acceleration)
            state = G.gait_step(state, cmd, GAIT, ROBOT, dt)
        jumps = np.linalg.norm(np.diff(np.stack(vel), axis=0), axis=-1)
        assert jumps.max() <= 1.05 * np.abs(np.stack(acc)).max() * np.sqrt(3) * dt
        assert jumps.max() < 0.1 * 0.15  # the thesis's touch-down step is > 0.15 m/s


def test_turning_feet_move_on_circles_about_the_body_centre():
    phases = np.linspace(0.0, 1.0, 300, endpoint=False)
    ft, fd_vel, _ = central_difference("tripod", phases, yaw_rate=0.3)
    stance = ~ft.swing
    radius = np.linalg.norm(ft.position[..., :2], axis=-1)
    assert np.allclose(radius[stance], np.linalg.norm(NOMINAL[0, :2]), atol=1e-12)
    expected = -np.cross([0.0, 0.0, 0.3], ft.position)
    assert np.allclose(fd_vel[stance], expected[stance], atol=1e-7)
    assert np.allclose(ft.velocity[stance], expected[stance], atol=1e-12)
    # mid-stance at the nominal foot, the stroke (arc) subtends omega beta t_c
    angle = np.arctan2(ft.position[..., 1], ft.position[..., 0])
    span = [np.ptp(np.unwrap(angle[stance[:, k], k])) for k in range(6)]
    assert np.allclose(span, 0.3 * 0.5 * GAIT.cycle_time, rtol=0.02)


def walk(dt: float, seconds: float, schedule):
    """Steps the gait from rest with the command schedule(t); returns the positions and states."""
    state, positions, states = G.initial_state(GAIT), [], []
    for i in range(int(round(seconds / dt))):
        state = G.gait_step(state, schedule(i * dt), GAIT, ROBOT, dt)
        positions.append(G.foot_targets(state, GAIT, ROBOT).position)
        states.append(state)
    return np.stack(positions), states


def schedule(t: float):
    """+x tripod, then +y at 2.1 s, then the wave at 4.3 s (mid-step, without stopping)."""
    vx, vy = (0.1, 0.0) if t < 2.1 else (0.0, 0.1)
    return G.gait_command(GAIT, vx, vy, pattern="tripod" if t < 4.3 else "wave")


def test_direction_and_gait_change_on_the_fly_is_continuous():
    pos4, states = walk(0.004, 14.2, schedule)
    jumps4 = np.linalg.norm(np.diff(pos4, axis=0), axis=-1).max()
    assert jumps4 < 5e-3
    pos1, _ = walk(0.001, 14.2, schedule)
    jumps1 = np.linalg.norm(np.diff(pos1, axis=0), axis=-1).max()
    assert jumps1 < 0.3 * jumps4  # scales with dt: no jump anywhere
    # the new commands are reached after a few time constants
    at = {t: states[int(t / 0.004) - 1] for t in (2.1 + 5 * GAIT.command_time_constant, 14.2)}
    assert np.allclose(at[2.1 + 5 * GAIT.command_time_constant].velocity, [0.0, 0.1, 0.0], atol=1e-3)
    wave_phases, wave_beta = G.gait_preset("wave")
    last = at[14.2]
    assert abs(float(last.duty_factor) - wave_beta) < 1e-3
    assert np.allclose((last.offsets - wave_phases + 0.5) % 1.0 - 0.5, 0.0, atol=1e-3)
    final = G.foot_targets(last, GAIT, ROBOT)
    assert final.swing.sum() <= 1


def test_numpy_and_jax_agree_under_jit_and_vmap():
    cmd_np = G.gait_command(GAIT, 0.12, -0.04, 0.25, pattern="ripple")
    cmd_j = G.gait_command(GAIT, 0.12, -0.04, 0.25, pattern="ripple", xp=jnp)

    def run(cmd, xp, n=300):
        state = G.initial_state(GAIT, xp)
        for _ in range(n):
            state = G.gait_step(state, cmd, GAIT, ROBOT, 0.004, xp)
        return state, G.foot_targets_leg_frame(state, GAIT, ROBOT, xp)

    s_np, ft_np = run(cmd_np, np)
    s_j, ft_j = run(cmd_j, jnp)
    for a, b in zip(ft_np, ft_j, strict=True):
        assert np.allclose(a, np.asarray(b), atol=1e-12)

    @jax.jit
    def step(state, cmd):
        state = G.gait_step(state, cmd, GAIT, ROBOT, 0.004, jnp)
        return state, G.foot_targets_leg_frame(state, GAIT, ROBOT, jnp)

    state = G.initial_state(GAIT, jnp)
    for _ in range(300):
        state, ft = step(state, cmd_j)
    assert np.allclose(ft.position, ft_np.position, atol=1e-12)
    # a batch of commands, one state each, under vmap
    speeds = jnp.linspace(-0.2, 0.2, 5)
    batch = G.GaitCommand(
        velocity=jnp.stack([speeds, 0.5 * speeds, -speeds], axis=-1),
        phases=jnp.broadcast_to(cmd_j.phases, (5, 6)),
        duty_factor=jnp.full(5, cmd_j.duty_factor),
    )
    states = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (5,) + x.shape), G.initial_state(GAIT, jnp))
    for _ in range(50):
        states, fts = jax.vmap(step)(states, batch)
    for i in range(5):
        one = jax.tree_util.tree_map(lambda x, i=i: x[i], batch)
        s = G.initial_state(GAIT)
        for _ in range(50):
            s = G.gait_step(s, one, GAIT, ROBOT, 0.004)
        assert np.allclose(fts.position[i], G.foot_targets_leg_frame(s, GAIT, ROBOT).position, atol=1e-12)


@pytest.mark.parametrize("yaw_rate", [0.0, 0.3])
def test_grad_wrt_step_height_and_cycle_time_is_finite(yaw_rate):
    cmd, state = steady("tripod", vx=0.1, yaw_rate=yaw_rate, phase=0.3, xp=jnp)

    def loss(height, cycle_time):
        gait = G.GaitParams(step_height=height, cycle_time=cycle_time)
        ft = G.foot_targets(G.gait_step(state, cmd, gait, ROBOT, 0.004, jnp), gait, ROBOT, jnp)
        return jnp.sum(ft.position**2 + ft.velocity**2 + ft.acceleration) + jnp.sum(ft.stance_weight)

    grads = jax.grad(loss, argnums=(0, 1))(0.04, 1.0)
    assert all(np.isfinite(g) for g in grads)
    assert float(grads[0]) != 0.0 and float(grads[1]) != 0.0  # legs 2,4,6 swing at phase 0.3
    h = 1e-6
    for i, at in enumerate([(0.04, 1.0), (0.04, 1.0)]):
        up, down = list(at), list(at)
        up[i], down[i] = at[i] + h, at[i] - h
        fd = (loss(*up) - loss(*down)) / (2 * h)
        assert float(grads[i]) == pytest.approx(float(fd), rel=1e-5)


@pytest.mark.parametrize(
    "field, value",
    [
        ("cycle_time", 0.0),
        ("cycle_time", float("nan")),
        ("duty_factor", 1.0),
        ("duty_factor", 0.0),
        ("step_height", -0.01),
        ("command_time_constant", 0.0),
        ("transition_cycles", 0.1),
        ("load_ramp", 0.0),
        ("pattern", "gallop"),
    ],
)
def test_bad_gait_params_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"GaitParams.{field}"):
        G.GaitParams(**{field: value})


def test_unknown_preset_names_the_allowed_set():
    with pytest.raises(ValueError, match="'tripod', 'wave', 'ripple'"):
        G.gait_preset("gallop")
    phases, beta = G.gait_preset("tripod")
    assert beta == 0.5 and np.array_equal(phases, [0, 0.5, 0, 0.5, 0, 0.5])


def test_standing_still_is_the_home_pose():
    _, state = steady("tripod")
    ft = G.foot_targets_leg_frame(state, GAIT, ROBOT)
    assert np.allclose(ft.position[~ft.swing], ROBOT.home_foot_target())


@pytest.mark.parametrize(
    "velocity",
    [
        dict(vx=0.1),
        dict(vx=0.2),
        dict(vy=0.2),
        dict(vx=0.2 * np.cos(0.5), vy=0.2 * np.sin(0.5)),
        dict(vx=-0.15, vy=0.1),
        dict(yaw_rate=0.5),
        dict(vx=0.15, yaw_rate=0.3),
    ],
)
def test_default_tripod_targets_are_reachable_within_joint_ranges(velocity):
    ft = cycle("tripod", n=200, **velocity)
    legs = frames.body_to_leg(ft.position - frames.leg_root_positions(ROBOT), np)
    _, state = steady("tripod", phase=0.3, **velocity)
    leg_frame = G.foot_targets_leg_frame(state, GAIT, ROBOT)
    assert np.allclose(leg_frame.position, legs[60])
    assert np.allclose(leg_frame.velocity, frames.body_to_leg(ft.velocity[60], np))
    ik = kinematics.inverse_kinematics(legs, ROBOT.leg.geometry)
    theta = kinematics.kinematic_angles(ik.q)
    assert np.all(ik.reachable)
    assert np.all(theta >= ROBOT.joint_lower) and np.all(theta <= ROBOT.joint_upper)
    assert np.allclose(kinematics.foot_position(ik.q, ROBOT.leg.geometry), legs, atol=1e-9)
    # and fast enough for the motors: joint rates J^-1 v below the 7.5 rad/s no-load speed
    leg_velocity = frames.body_to_leg(ft.velocity, np)
    rates = np.linalg.solve(kinematics.foot_jacobian(ik.q, ROBOT.leg.geometry), leg_velocity[..., None])
    assert np.abs(rates).max() < 0.5 * ROBOT.actuator.no_load_speed / ROBOT.actuator.gear_ratio
