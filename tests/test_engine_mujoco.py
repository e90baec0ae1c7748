"""The C MuJoCo engine (`HexapodSim(engine="mujoco")`): the same robot as an independent
one-robot C MuJoCo loop, per-robot physics, the same walk as MJX, NaN guard, no gradients."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hexapod_mjx import actuation, actuator, sensors
from hexapod_mjx import constants as C
from hexapod_mjx.controllers import walking
from hexapod_mjx.controllers.stand import home_hold_reference
from hexapod_mjx.envs import randomize
from hexapod_mjx.eval.walk import Segment, walk_rollouts
from hexapod_mjx.model import build_model, model_indices
from hexapod_mjx.params import HexapodParams
from hexapod_mjx.sim import HexapodSim

PARAMS = HexapodParams()
TICKS = 150  # 0.6 s
# Stated tolerances: the engine steps float64 C MuJoCo as the reference loop below does, but the
# simulator's actuation runs in float32 and the warm start is recovered from the Euler update
# (round-off). Measured 2026-12-24: 3e-7 m torso, 5e-6 rad joints after 0.6 s; bounds ~30x.
POSITION_TOL = 1e-5  # m
ANGLE_TOL = 2e-4  # rad


@pytest.fixture(scope="module")
def sim() -> HexapodSim:
    return HexapodSim(PARAMS, engine="mujoco", threads=2)


def _currents(n: int) -> np.ndarray:
    """Open loop: the static hold current plus 1-3 Hz sinusoids per motor (A)."""
    hold = actuator.current_for_torque(home_hold_reference(PARAMS).feedforward_torque, PARAMS.actuator)
    t = np.arange(n) * PARAMS.sim.ctrl_dt
    freq = 1.0 + 2.0 * np.arange(18) / 17
    return hold[None, :] + 0.4 * np.sin(2 * np.pi * freq * t[:, None] + np.arange(18))


def _reference_loop(currents: np.ndarray, model: mujoco.MjModel) -> np.ndarray:
    """One robot, one MjData, `mj_step`, the simulator's actuation in NumPy: qpos per tick."""
    index = model_indices(model)
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, model.key(C.HOME_KEY).id)
    mujoco.mj_forward(model, d)
    history = np.zeros((sensors.delay_history_length(PARAMS.actuator.max_delay, PARAMS.sim.sim_dt), 18))
    delay = actuation.delay_steps(PARAMS.actuator, PARAMS.sim.sim_dt)
    out = np.zeros((len(currents), model.nq))
    for i, command in enumerate(currents):
        for _ in range(PARAMS.sim.n_substeps):
            history, motor = actuation.actuation_substep(
                history, command, d.qvel[index.rotor_dof], delay, PARAMS.actuator
            )
            d.ctrl[index.actuator_ids] = motor.torque
            mujoco.mj_step(model, d)
        out[i] = d.qpos
    return out


def _engine_loop(sim: HexapodSim, currents: np.ndarray, variation=None) -> np.ndarray:
    batch = currents.shape[1]

    @jax.jit
    def run(state, currents):
        def body(state, current):
            state = sim.step(state, current)
            return state, state.data.qpos

        return jax.lax.scan(body, state, currents)[1]

    state = sim.reset(jax.random.PRNGKey(0), batch, variation)
    return np.asarray(run(state, jnp.asarray(currents, jnp.float32)))


def test_engine_matches_a_one_robot_c_mujoco_loop(sim):
    currents = _currents(TICKS)
    reference = _reference_loop(currents, build_model(PARAMS))
    qpos = _engine_loop(sim, np.repeat(currents[:, None], 3, axis=1))
    assert np.abs(reference[-1, :3] - reference[0, :3]).max() > 2e-3  # the body moves
    for robot in range(3):  # every robot of the batch, stepped in parallel, is the same robot
        assert np.abs(qpos[:, robot, :3] - reference[:, :3]).max() < POSITION_TOL
        assert np.abs(qpos[:, robot, 7:] - reference[:, 7:]).max() < ANGLE_TOL


def test_each_robot_steps_its_own_physics(sim):
    """Domain randomization: robot 1 is heavier, has stiffer springs and less friction and
    stands on a 3 degree slope (gravity tilted); each robot matches the reference loop on a C
    model with its own arrays (and subtree masses)."""
    nominal = sim.nominal_variation()
    tilted = 9.81 * np.array([-np.sin(np.radians(3.0)), 0.0, -np.cos(np.radians(3.0))])
    heavy = nominal.replace(
        body_mass=nominal.body_mass.at[sim.torso_id].multiply(1.3),
        tendon_stiffness=nominal.tendon_stiffness * 1.2,
        pair_friction=nominal.pair_friction.at[:, :2].set(0.5),
        gravity=jnp.asarray(tilted, nominal.gravity.dtype),
    )
    variation = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), nominal, heavy)
    currents = _currents(TICKS)
    qpos = _engine_loop(sim, np.repeat(currents[:, None], 2, axis=1), variation)
    model = build_model(PARAMS)
    model.body_mass[:] = np.asarray(heavy.body_mass, np.float64)
    model.tendon_stiffness[:] = np.asarray(heavy.tendon_stiffness, np.float64)
    model.pair_friction[:] = np.asarray(heavy.pair_friction, np.float64)
    model.opt.gravity[:] = np.asarray(heavy.gravity, np.float64)
    derived = build_model(PARAMS)  # the subtree masses from MuJoCo's own mj_setConst, nothing else:
    derived.body_mass[:] = model.body_mass  # the engine, as MJX, keeps the other constants nominal
    mujoco.mj_setConst(derived, mujoco.MjData(derived))
    model.body_subtreemass[:] = derived.body_subtreemass
    reference_heavy = _reference_loop(currents, model)
    reference_nominal = _reference_loop(currents, build_model(PARAMS))
    assert np.abs(reference_heavy[-1, :3] - reference_nominal[-1, :3]).max() > 1e-3  # it matters
    assert np.abs(qpos[:, 0, :3] - reference_nominal[:, :3]).max() < POSITION_TOL
    assert np.abs(qpos[:, 1, :3] - reference_heavy[:, :3]).max() < POSITION_TOL


def test_on_a_slope_the_imu_reads_gravity_not_the_floor(sim):
    """Gravity tilted 10 degrees (a slope rising along the robot's +x): dropped level onto the
    floor the inclinometer reads 10 degrees nose up, and standing on it its reading is the
    torso's tilt in a world where the floor is rotated by the slope; the MJX engine's model
    takes the same gravity (the dynamics per robot: `test_each_robot_steps_its_own_physics`)."""
    a = np.radians(10.0)
    nominal = sim.nominal_variation().replace(noise_scale=jnp.zeros(()))
    slope = nominal.replace(gravity=jnp.asarray(9.81 * np.array([-np.sin(a), 0.0, -np.cos(a)]), jnp.float32))
    variation = jax.tree_util.tree_map(lambda x, y: jnp.stack([x, y]), nominal, slope)
    state = sim.reset(jax.random.PRNGKey(0), 2, variation)
    assert abs(float(state.readings.roll_pitch[1, 1]) + a) < 1e-3  # dropped level onto the floor
    hold = jnp.asarray(np.repeat(_currents(1)[:1], 2, axis=0), jnp.float32)
    state = jax.jit(lambda s: jax.lax.fori_loop(0, 100, lambda _, s: sim.step(s, hold), s))(state)
    readings = state.readings  # standing on the hold currents after 0.4 s
    roll_pitch = np.asarray(readings.roll_pitch)
    quat = np.asarray(sim.torso_quat(state.data), np.float64)
    assert np.abs(roll_pitch[0] - sensors.roll_pitch_from_quat(quat[0])).max() < 1e-6  # flat
    # the slope in a real world: the floor rises along +x, rotated by -a about y; the torso there
    world = np.zeros(4)
    mujoco.mju_mulQuat(world, np.array([np.cos(-a / 2), 0.0, np.sin(-a / 2), 0.0]), quat[1])
    assert np.allclose(roll_pitch[1], sensors.roll_pitch_from_quat(world), atol=1e-5)
    mjx_model = HexapodSim(PARAMS).model_for(slope)
    assert np.array_equal(np.asarray(mjx_model.opt.gravity), np.asarray(slope.gravity))


def test_walk_agrees_with_mjx(sim):
    """The sim-to-sim check between the engines: the same robots, starts and controller."""
    ctrl = walking.WalkingController()
    schedule = [[Segment(0.0, 0.15)]]
    c_metrics, c_series = walk_rollouts(ctrl, schedule, 3.0, 4, seed=0, sim=sim)
    x_metrics, x_series = walk_rollouts(ctrl, schedule, 3.0, 4, seed=0, sim=HexapodSim(PARAMS))
    c, x = c_metrics[0], x_metrics[0]
    assert c["speed_mps"] > 0.1
    assert abs(c["speed_mps"] - x["speed_mps"]) < 0.05 * x["speed_mps"]
    assert abs(c["cost_of_transport"] - x["cost_of_transport"]) < 0.05 * x["cost_of_transport"]
    assert abs(c["height_mean"] - x["height_mean"]) < 2e-3
    assert np.abs(c_series.base[:, :, :2] - x_series.base[:, :, :2]).max() < 0.02  # m, over 3 s
    # the same feet touch: true contacts agree on nearly every tick
    agree = np.mean(np.asarray(c_series.foot_contact) == np.asarray(x_series.foot_contact))
    assert agree > 0.95


def test_randomized_reset_and_read_outs(sim):
    """Fresh robots read the same sensors and feet from both engines."""
    mjx_sim = HexapodSim(PARAMS)
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    variation = jax.vmap(lambda k: randomize.sample_variation(k, sim, randomize.RandomizationParams()))(keys)
    c = sim.reset(jax.random.PRNGKey(1), 3, variation)
    x = mjx_sim.reset(jax.random.PRNGKey(1), 3, variation)
    for fn in ("foot_positions", "torso_quat", "torso_subtree_com", "foot_contact"):
        a = jax.vmap(getattr(sim, fn))(c.data)
        b = jax.vmap(getattr(mjx_sim, fn))(x.data)
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), atol=1e-5, err_msg=fn)
    # at rest the accelerometer reads the one-iteration Newton solve of each engine: 1 % of g
    np.testing.assert_allclose(c.readings.accelerometer, x.readings.accelerometer, atol=0.1)
    np.testing.assert_array_equal(c.readings.joint_angle, x.readings.joint_angle)
    # the C state is float64 bit for bit: MjData of the simulator's model round-trips qpos
    d = sim.mj_data(c, 1)
    np.testing.assert_allclose(d.qpos, np.asarray(c.data.qpos[1], np.float64), atol=1e-6)


def test_non_finite_physics_is_flagged_and_frozen(sim):
    state = sim.reset(jax.random.PRNGKey(0), 2)
    current = jnp.zeros((2, 18)).at[1, 0].set(jnp.nan)
    for _ in range(4):  # the NaN reaches the physics after the delay line
        state = sim.step(state, current)
    assert np.asarray(state.diverged).tolist() == [False, True]
    assert np.all(np.isfinite(np.asarray(state.data.qpos)))
    assert all(np.all(np.isfinite(np.asarray(r))) for r in jax.tree_util.tree_leaves(state.readings))


def test_no_gradients_and_bad_arguments(sim):
    state = sim.reset(jax.random.PRNGKey(0), 1)
    assert np.isfinite(np.asarray(sim.step(state, jnp.zeros((1, 18))).data.qpos)).all()  # one robot
    assert not sim.differentiable and HexapodSim(PARAMS).differentiable
    with pytest.raises(Exception, match="(?i)callback|differentiat|jvp"):
        jax.grad(lambda c: sim.step(state, c).data.qpos.sum())(jnp.zeros((1, 18)))
    with pytest.raises(ValueError, match="HexapodSim.engine"):
        HexapodSim(PARAMS, engine="warp")
    with pytest.raises(ValueError, match="threads"):
        HexapodSim(PARAMS, engine="mujoco", threads=0)


def test_engine_model_keeps_the_dynamics():
    """The engine's additions (sensors, a contact gap, no auto-reset) leave one mj_step as it is."""
    from hexapod_mjx.engine_mujoco import engine_mjcf

    plain = build_model(PARAMS)
    extended = mujoco.MjModel.from_xml_string(engine_mjcf(dataclasses.replace(PARAMS)))
    out = []
    for m in (plain, extended):
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, m.key(C.HOME_KEY).id)
        d.qpos[2] -= 1e-3  # feet pressed 1 mm into the floor
        for _ in range(50):
            mujoco.mj_step(m, d)
        out.append(d.qpos.copy())
    np.testing.assert_array_equal(out[0], out[1])
