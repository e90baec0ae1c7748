"""The functional env and its pieces: zero residual = base controller, randomization reaches the
physics, pushes, commands, action handling, termination vs truncation, reward terms by hand."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexapod_mjx.controllers import gait, walking
from hexapod_mjx.controllers.stand import HoldGains, hold_current, home_hold_reference
from hexapod_mjx.envs import randomize, task
from hexapod_mjx.envs.batched import BatchedEnv
from hexapod_mjx.envs.hexapod_env import HexapodEnv
from hexapod_mjx.eval.walk import closed_loop_scan
from hexapod_mjx.params import HexapodParams
from hexapod_mjx.sim import HexapodSim
from hexapod_mjx.training.residual_config import TrainConfig

STRAIGHT = task.TaskParams(
    vx_range=(0.1, 0.1), vy_range=(0.0, 0.0), yaw_rate_range=(0.0, 0.0), command_seconds=100.0
)


@pytest.fixture(scope="module")
def env() -> HexapodEnv:
    return HexapodEnv(STRAIGHT)


@pytest.fixture(scope="module")
def zero_action_rollout(env):
    """Two randomized robots, 0.6 s: zero residual action, the base controller alone
    (`step_base`), and the walking rollout of eval.walk from the same states."""
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 2))  # eager: ~80 s
    zero = jnp.zeros((2, env.action_size))

    def rollout(step):
        @jax.jit
        def run(states):
            def body(s, _):
                s = step(s)
                return s, s.pipeline_state.data.qpos

            return jax.lax.scan(body, states, None, length=150)

        final, qpos = run(states)
        return final, np.asarray(qpos)

    final, qpos = rollout(lambda s: jax.vmap(env.step)(s, zero))
    _, qpos_base = rollout(jax.vmap(env.step_base))
    command = states.info["command"][0]
    one = gait.gait_command(env.ctrl.gait, command[0], command[1], command[2], xp=jnp)
    commands = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (150, 2, *x.shape)), one)
    cstate = jax.vmap(lambda _: walking.init_walking(env.ctrl, jnp))(jnp.arange(2))
    walk = closed_loop_scan(env.sim, env.ctrl, states.pipeline_state, cstate, commands)
    return qpos, qpos_base, np.asarray(walk.base), final


def test_zero_residual_is_the_base_controller_bit_for_bit(zero_action_rollout):
    qpos, qpos_base, walk, final = zero_action_rollout
    assert np.array_equal(qpos, qpos_base)  # same program but for the residual: bit for bit
    # eval.walk's loop is a different XLA program (other fusion and FMA contraction; under the
    # suite's x64 its controller state is float64, the env's float32), so only round-off
    # separates it: 6e-11 m after one tick, ~1e-5 by 0.4 s; contact events then amplify it
    # (7e-4 in the quaternion at 0.55 s), as in any chaotic contact rollout.
    np.testing.assert_allclose(qpos[:100, :, :7], walk[:100], rtol=0, atol=1e-4)
    np.testing.assert_allclose(qpos[..., :7], walk, rtol=0, atol=5e-3)
    assert not bool(final.done.any())
    assert np.abs(qpos[-1, :, :2] - qpos[0, :, :2]).max() > 0.01  # it walked (0.6 s, from standing)


def test_randomization_is_redrawn_at_every_reset_within_its_ranges(env):
    ranges = env.randomization
    # one jitted batch of resets (eager MJX resets cost minutes): robots 0 and 1 share a key,
    # robot 2 has another, the rest spread over the ranges
    keys = jax.random.split(jax.random.PRNGKey(0), 256)
    keys = (
        keys.at[0]
        .set(jax.random.PRNGKey(7))
        .at[1]
        .set(jax.random.PRNGKey(7))
        .at[2]
        .set(jax.random.PRNGKey(8))
    )
    draws = jax.jit(jax.vmap(lambda k: env.reset(k).pipeline_state.variation))(keys)
    nominal = env.sim.nominal_variation()
    spring = np.asarray(draws.tendon_stiffness / nominal.tendon_stiffness)
    friction = np.asarray(draws.pair_friction[:, :, 0])
    delay = np.asarray(draws.delay)
    for values, (lo, hi) in (
        (spring, ranges.spring_scale),
        (friction, ranges.friction),
        (delay, ranges.delay),
    ):
        assert values.min() >= lo - 1e-6 and values.max() <= hi + 1e-6
        assert values.min() < lo + 0.1 * (hi - lo) and values.max() > hi - 0.1 * (hi - lo)  # spread
    assert np.all(friction == friction[:, :1])  # one friction per robot, all feet
    stiffness = np.asarray(draws.tendon_stiffness)
    assert np.array_equal(stiffness[0], stiffness[1])  # the same key draws the same robot
    assert not np.array_equal(stiffness[0], stiffness[2])
    nominal_env = HexapodEnv(dataclasses.replace(STRAIGHT, randomize=False))
    fixed = jax.jit(lambda k: nominal_env.reset(k).pipeline_state.variation)(jax.random.PRNGKey(7))
    assert np.array_equal(fixed.tendon_stiffness, nominal.tendon_stiffness)


def test_a_random_slope_tilts_gravity_and_leaves_the_other_draws_alone():
    """A slope range draws each robot's incline and uphill direction: |g| stays 9.81, the angle
    from the floor's normal is the incline (within the range and spread over it), the uphill
    directions go all the way round, and every other draw is the one of the same key without
    slopes (level robots stay bit for bit what they were)."""
    sim = HexapodSim()
    keys = jax.random.split(jax.random.PRNGKey(4), 256)
    level = jax.vmap(lambda k: randomize.sample_variation(k, sim, randomize.RandomizationParams()))(keys)
    sloped_ranges = randomize.RandomizationParams(slope=(2.0, 10.0))
    sloped = jax.vmap(lambda k: randomize.sample_variation(k, sim, sloped_ranges))(keys)
    assert np.array_equal(
        level.gravity, np.broadcast_to(sim.nominal_variation().gravity, level.gravity.shape)
    )
    g = np.asarray(sloped.gravity, np.float64)
    np.testing.assert_allclose(np.linalg.norm(g, axis=-1), 9.81, rtol=1e-6)
    incline = np.degrees(np.arccos(-g[:, 2] / np.linalg.norm(g, axis=-1)))
    assert incline.min() >= 2.0 - 1e-3 and incline.max() <= 10.0 + 1e-3
    assert incline.min() < 2.5 and incline.max() > 9.5
    downhill = np.arctan2(g[:, 1], g[:, 0])
    assert np.ptp(downhill) > 1.9 * np.pi
    for name in ("pair_friction", "body_mass", "body_ipos", "tendon_stiffness", "delay", "noise_scale"):
        assert np.array_equal(getattr(level, name), getattr(sloped, name)), name
    half = randomize.RandomizationParams(slope=(2.0, 10.0), sloped_fraction=0.5)
    g_half = np.asarray(jax.vmap(lambda k: randomize.sample_variation(k, sim, half))(keys).gravity)
    on_slope = g_half[:, 2] > -9.81 + 1e-4
    assert 0.4 < on_slope.mean() < 0.6  # 256 draws: about half on a slope, the rest level
    assert np.array_equal(g_half[~on_slope], level.gravity[~on_slope])
    assert np.allclose(g_half[on_slope], g[on_slope])  # the same incline and direction when sloped


def test_bad_randomization_ranges_are_rejected():
    with pytest.raises(
        ValueError, match=r"RandomizationParams.friction = \(1.0, 0.5\); allowed: low <= high"
    ):
        randomize.RandomizationParams(friction=(1.0, 0.5))
    with pytest.raises(ValueError, match="RandomizationParams.delay"):
        randomize.RandomizationParams(delay=(0.0, 0.5))
    with pytest.raises(ValueError, match=r"RandomizationParams.slope"):
        randomize.RandomizationParams(slope=(0.0, 40.0))


def test_per_robot_delay_goes_through_the_delay_line():
    """Two robots in one batch with 4 ms and 5 ms delays: a current step reaches the motor after
    2 and 2.5 physics steps (linear interpolation), as the nominal 9 ms line of test_sim."""
    params = HexapodParams().replace(sim=dict(ctrl_dt=0.002, fixed_base=True))
    sim = HexapodSim(params, jnp.float64)
    nominal = sim.nominal_variation()
    variation = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), nominal)
    variation = variation.replace(delay=jnp.asarray([0.004, 0.005]))
    state = sim.reset(jax.random.PRNGKey(0), 2, variation)
    command = jnp.zeros((2, 18)).at[:, 0].set(1.0)
    applied = []
    for _ in range(5):
        state = sim.step(state, command)
        applied.append(np.asarray(state.readings.motor_current[:, 0]))
    np.testing.assert_allclose(np.stack(applied).T, [[0, 0, 1, 1, 1], [0, 0, 0.5, 1, 1]], atol=1e-12)


def test_randomized_mass_and_spring_stiffness_reach_the_physics():
    """Hold the home pose: the static spring deflection is load / k_s, so 1.2 x every mass
    deflects joint 2 by 1.2 x and 1.25 x k_s by 0.8 x the nominal robot's."""
    params = HexapodParams()
    sim = HexapodSim(params)
    nominal = sim.nominal_variation()
    variation = jax.tree_util.tree_map(lambda x: jnp.stack([x, x, x]), nominal)
    variation = variation.replace(
        body_mass=variation.body_mass.at[1].multiply(1.2),
        body_inertia=variation.body_inertia.at[1].multiply(1.2),
        tendon_stiffness=variation.tendon_stiffness.at[2].multiply(1.25),
    )
    ref = home_hold_reference(params, xp=jnp)

    @jax.jit
    def run(state):
        def body(state, _):
            phi, dphi = state.data.qpos[:, sim.rotor_qpos], state.data.qvel[:, sim.rotor_dof]
            return sim.step(state, hold_current(phi, dphi, ref, HoldGains(), params)), None

        return jax.lax.scan(body, state, None, length=500)[0]

    final = run(sim.reset(jax.random.PRNGKey(0), 3, variation))
    deflection2 = np.abs(np.asarray(sim.spring_deflection(final)).reshape(3, 6, 3)[..., 1]).mean(axis=1)
    assert deflection2[1] / deflection2[0] == pytest.approx(1.2, rel=0.03)
    assert deflection2[2] / deflection2[0] == pytest.approx(0.8, rel=0.03)


def test_pushes_commands_and_action_flags(env):
    pushy = HexapodEnv(
        dataclasses.replace(
            task.TaskParams(),  # the default command ranges
            push_force=40.0,
            push_interval=(0.1, 0.1),
            push_seconds=0.02,
            command_seconds=0.05,
        )
    )
    step, reset = jax.jit(pushy.step), jax.jit(pushy.reset)  # an eager MJX reset costs a minute
    s = reset(jax.random.PRNGKey(1))
    forces, commands = [], []
    for _ in range(60):
        s = step(s, jnp.zeros(pushy.action_size))
        forces.append(np.asarray(s.pipeline_state.data.xfrc_applied[pushy.sim.torso_id]))
        commands.append(np.asarray(s.info["command"]))
    pushing = np.linalg.norm(np.stack(forces)[:, :3], axis=1) > 0
    assert 9 <= pushing.sum() <= 11  # 0.02 s (5 ticks of 4 ms) at 0.1 s and 0.2 s
    assert np.all(np.stack(forces)[:, 2:] == 0)  # horizontal, no torque
    # resampled every 0.05 s (13 ticks) within the ranges: the first command and 4 more
    assert len({tuple(c) for c in commands}) == 5
    t = pushy.task
    lo = [t.vx_range[0], t.vy_range[0], t.yaw_rate_range[0]]
    hi = [t.vx_range[1], t.vy_range[1], t.yaw_rate_range[1]]
    assert np.all((np.stack(commands) >= lo) & (np.stack(commands) <= hi))
    # action handling: NaN -> 0 and flagged, out of range -> clipped and flagged
    s0 = reset(jax.random.PRNGKey(2))
    ref = step(s0, jnp.zeros(pushy.action_size))
    bad = step(s0, jnp.zeros(pushy.action_size).at[3].set(jnp.nan))
    assert np.array_equal(ref.pipeline_state.data.qpos, bad.pipeline_state.data.qpos)
    assert float(bad.metrics["action_nonfinite"]) == 1.0 and float(ref.metrics["action_nonfinite"]) == 0.0
    big = step(s0, jnp.zeros(pushy.action_size).at[20].set(3.0))
    one = step(s0, jnp.zeros(pushy.action_size).at[20].set(1.0))
    assert np.array_equal(big.pipeline_state.data.qpos, one.pipeline_state.data.qpos)
    assert float(big.metrics["action_clipped"]) == 1.0 and float(one.metrics["action_clipped"]) == 0.0
    with pytest.raises(ValueError, match=r"action shape \(5,\); expected \(36,\)"):
        pushy.step(s0, jnp.zeros(5))


def test_the_gate_scales_the_applied_action_by_what_the_policy_saw():
    """A gated residual task, pushed hard and often, with a constant action: each step applies
    (and records as the last action) the action times the gate of the sensed gyro and roll/pitch
    in the observation the action was chosen on, the gate's definition written out here; where
    the gate is shut the step is a zero action's (`step_base`'s bit for bit: the test above)."""
    bands = ((0.004, 0.02), (0.1, 0.6))
    gated = HexapodEnv(
        dataclasses.replace(
            STRAIGHT, push_force=120.0, push_interval=(0.1, 0.1), gate_tilt=bands[0], gate_rate=bands[1]
        )
    )
    step = jax.jit(gated.step)
    s = jax.jit(gated.reset)(jax.random.PRNGKey(4))
    action = jnp.full(gated.action_size, 0.6)
    gates, shut_checked = [], False
    for _ in range(80):
        sensed = np.asarray(s.obs["state"], np.float64)
        tilt, rate = np.abs(sensed[3:5]).max(), np.abs(sensed[0:2]).max()
        ramps = [
            (tilt - bands[0][0]) / (bands[0][1] - bands[0][0]),
            (rate - bands[1][0]) / (bands[1][1] - bands[1][0]),
        ]
        expected = float(np.clip(max(ramps), 0.0, 1.0))
        new = step(s, action)
        assert abs(float(new.metrics["residual_gate"]) - expected) < 1e-5
        np.testing.assert_allclose(np.asarray(new.info["last_action"]), 0.6 * expected, atol=1e-6)
        if expected == 0.0 and not shut_checked:
            base = step(s, jnp.zeros(gated.action_size))
            assert np.array_equal(new.pipeline_state.data.qpos, base.pipeline_state.data.qpos)
            shut_checked = True
        gates.append(expected)
        s = new
    gates = np.array(gates)
    assert shut_checked and (gates == 1.0).any() and ((gates > 0) & (gates < 1)).any()
    with pytest.raises(ValueError, match="a gate on the residual task only"):
        task.TaskParams(task="plain", gate_tilt=(0.01, 0.02))
    with pytest.raises(
        ValueError, match=r"TaskParams.gate_rate = \(2.0, 1.0\); allowed: \(on, full\) with 0 <= on <= full"
    ):
        task.TaskParams(gate_rate=(2.0, 1.0))


def test_a_fall_terminates():
    """A 400 N shove topples the robot: `terminated`, not truncated (truncation: see the steps test)."""
    shove = HexapodEnv(
        dataclasses.replace(STRAIGHT, push_force=400.0, push_interval=(0.05, 0.05), push_seconds=0.3)
    )
    batch = BatchedEnv(shove, 2, episode_seconds=1.0)
    state, _ = batch.reset(0)
    terminated, truncated = [], []
    for _ in range(200):
        state, result = batch.step(state, jnp.zeros((2, shove.action_size)))
        terminated.append(np.asarray(result.terminated))
        truncated.append(np.asarray(result.truncated))
    assert np.any(terminated) and not np.any(truncated)


def test_reward_terms_by_hand():
    t = task.TaskParams()
    zeros18 = jnp.zeros(18)
    common = dict(
        yaw_rate=jnp.asarray(0.1),
        command=jnp.asarray([0.1, 0.0, 0.1]),
        roll_pitch=jnp.asarray([0.03, -0.04]),
        height=jnp.asarray(0.285),
        standing_height=0.295,
        electrical_power=jnp.asarray(24.0),
        action=jnp.full(36, 0.5),
        last_action=jnp.zeros(36),
        foot_velocity=jnp.zeros((6, 2)).at[1].set([0.3, 0.4]),
        foot_contact=jnp.asarray([1.0, 1.0, 0.0, 0.0, 0.0, 0.0]),
        joint_angle=zeros18.at[4].set(10.0),
        joint_range=jnp.tile(jnp.asarray([[-1.0, 1.0]]), (18, 1)),
        spring_deflection=zeros18.at[5].set(-0.25),
        fallen=jnp.asarray(False),
    )
    terms = task.reward_terms(t, velocity_body=jnp.asarray([0.1, 0.0]), **common)
    assert float(terms["tracking_velocity"]) == pytest.approx(1.0)
    assert float(terms["tracking_yaw_rate"]) == pytest.approx(1.0)
    assert float(terms["orientation"]) == pytest.approx(0.0025)
    assert float(terms["height"]) == pytest.approx(1e-4)
    assert float(terms["electrical_power"]) == pytest.approx(24.0)
    assert float(terms["action_rate"]) == pytest.approx(9.0)  # 36 x 0.5^2
    assert float(terms["action_magnitude"]) == pytest.approx(9.0)
    assert float(terms["foot_slip"]) == pytest.approx(0.25)  # 0.5 m/s on a foot in contact
    assert float(terms["joint_limits"]) == pytest.approx(10.0 - 0.9)
    assert float(terms["spring_limits"]) == pytest.approx(0.05)
    off = task.reward_terms(t, velocity_body=jnp.asarray([0.15, 0.0]), **common)
    assert float(off["tracking_velocity"]) == pytest.approx(np.exp(-1.0))  # error = sigma
    total, scaled = task.scaled_reward(terms, t.rewards)
    assert float(total) == pytest.approx(sum(float(v) for v in scaled.values()))
    assert float(scaled["electrical_power"]) == pytest.approx(-0.24)  # -0.01 per W
    assert float(scaled["action_magnitude"]) == 0.0  # off in the env's defaults
    trained = task.scaled_reward(terms, TrainConfig().rewards)[1]
    assert float(trained["action_magnitude"]) == pytest.approx(-0.18)  # -0.02 x 9
    assert float(trained["electrical_power"]) == pytest.approx(-0.72)  # -0.03 per W


def test_steps_terrain_is_blocks_of_random_height():
    from hexapod_mjx.model import build_model

    params = HexapodParams().replace(terrain=dict(kind="steps", roughness=0.04, step_width=0.5, size=2.0))
    m = build_model(params)
    n = m.hfield_nrow[0]
    h = m.hfield_data.reshape(n, n) * m.hfield_size[0, 2]
    xs = np.linspace(-2.0, 2.0, n)
    r = np.hypot(*np.meshgrid(xs, xs))
    far = r > 0.6
    assert np.abs(h[r < 0.49]).max() == 0.0  # level start patch
    assert 0.0 <= h.min() and h.max() <= 0.04 + 1e-9
    # piecewise constant: within a block (0.5 m) neighbours are equal away from block edges
    same = np.isclose(h[:, 1:], h[:, :-1])
    assert same[far[:, 1:]].mean() > 0.85
    assert len(np.unique(np.round(h[far], 6))) >= 20  # many different heights


def test_ground_height_is_the_floor_a_ray_meets():
    """`model.ground_height` under random points of a rough field and of steps equals the height at
    which MuJoCo's own ray cast (`mj_ray`, straight down) meets the floor, within the difference
    between bilinear and triangle interpolation (a small fraction of the roughness), and exactly 0
    on the plane and on the level start patch."""
    import mujoco

    from hexapod_mjx.model import build_model, ground_height

    rng = np.random.default_rng(3)
    xy = rng.uniform(-1.8, 1.8, (400, 2))
    xy = xy[np.hypot(*xy.T) > 0.7][:200]  # off the start patch, where the robot stands
    for kind, roughness in (("heightfield", 0.12), ("steps", 0.08)):
        m = build_model(HexapodParams().replace(terrain=dict(kind=kind, roughness=roughness, size=2.0)))
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        group = np.zeros(6, np.uint8)
        group[m.geom_group[floor]] = 1
        geomid = np.zeros(1, np.int32)
        ray = []
        for x, y in xy:
            depth = mujoco.mj_ray(
                m, d, np.array([x, y, 1.0]), np.array([0.0, 0.0, -1.0]), group, 1, -1, geomid
            )
            assert geomid[0] == floor
            ray.append(1.0 - depth)
        found = ground_height(m, xy)
        assert found.shape == (200,) and found.max() > 0.5 * roughness
        # bilinear against MuJoCo's triangles: they differ inside a cell by up to a quarter of the
        # height step across it (steps: a block edge inside one 3 cm cell)
        tolerance = 0.02 * roughness if kind == "heightfield" else 0.5 * roughness
        np.testing.assert_allclose(found, ray, atol=tolerance)
        assert np.median(np.abs(found - np.asarray(ray))) < 0.01 * roughness
        assert np.all(ground_height(m, np.array([[0.0, 0.0], [0.3, -0.2]])) == 0.0)  # start patch
    assert np.all(ground_height(build_model(HexapodParams()), xy) == 0.0)


def test_base_controller_walks_onto_steps():
    """Four randomized robots walk 6 s at 0.1 m/s from the level start patch onto 2 cm blocks
    without falling. The blind thesis controller is slowed by block edges (2026-12-13: 0.27,
    0.42, 0.43 and 0.11 m travelled; the last stalls at an edge), the weakness the residual
    policy is for."""
    from hexapod_mjx.params import TerrainParams

    rough = HexapodEnv(STRAIGHT, terrain=TerrainParams(kind="steps", roughness=0.02, size=3.0))
    batch = BatchedEnv(rough, 4, episode_seconds=6.0)
    state, _ = batch.reset(0)
    fell, truncated = np.zeros(4, bool), []
    for _ in range(1499):
        state, result = batch.step(state, jnp.zeros((4, rough.action_size)))
        fell |= np.asarray(result.terminated)
        truncated.append(np.asarray(result.truncated))
    qpos = np.asarray(state.env.pipeline_state.data.qpos)
    feet = np.asarray(state.env.pipeline_state.data.geom_xpos[:, rough.foot_geoms])
    assert not fell.any() and np.isfinite(np.asarray(state.env.obs["privileged_state"])).all()
    assert np.linalg.norm(qpos[:, :2], axis=1).mean() > 0.2
    radius = np.linalg.norm(feet[..., :2], axis=-1).max(axis=1)
    assert (radius > 0.5).sum() >= 3, radius  # feet beyond the 0.5 m level patch, on the blocks
    # the time limit: step 1500 of 6 s truncates every robot (same_step: reset to a new episode)
    state, result = batch.step(state, jnp.zeros((4, rough.action_size)))
    assert (
        not np.any(truncated)
        and np.asarray(result.truncated).all()
        and not np.asarray(result.terminated).any()
    )
    assert np.asarray(state.steps).tolist() == [0, 0, 0, 0]
    assert np.linalg.norm(np.asarray(state.env.pipeline_state.data.qpos[:, :2]), axis=1).max() < 0.01
