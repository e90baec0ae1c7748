"""The batched MJX simulator: standing on the floor, delay line, dtypes, bad input, NaN guard."""

from __future__ import annotations

import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hexapod_mjx import constants as C
from hexapod_mjx import frames, kinematics
from hexapod_mjx.controllers.stand import HoldGains, hold_current, home_hold_reference
from hexapod_mjx.params import HexapodParams
from hexapod_mjx.sim import HexapodSim

PARAMS = HexapodParams()
SETTLE_S, HOLD_S = 2.0, 5.0


@pytest.fixture(scope="module")
def sim() -> HexapodSim:
    return HexapodSim(PARAMS)


@pytest.fixture(scope="module")
def standing(sim):
    """Hold the home pose (motor PD + static feed-forward) for SETTLE_S + HOLD_S seconds."""
    ref = home_hold_reference(PARAMS, xp=jnp)
    gains = HoldGains()
    n = int(round((SETTLE_S + HOLD_S) / PARAMS.sim.ctrl_dt))

    @jax.jit
    def run(state):
        def body(state, _):
            phi = state.data.qpos[:, sim.rotor_qpos]
            dphi = state.data.qvel[:, sim.rotor_dof]  # true rotor speed: a velocity observer
            state = sim.step(state, hold_current(phi, dphi, ref, gains, PARAMS))
            return state, (state.data.qpos[:, :7], state.readings.current_saturated.any(axis=-1))

        return jax.lax.scan(body, state, None, length=n)

    final, (base, saturated) = run(sim.reset(jax.random.PRNGKey(0), 2))
    return final, np.asarray(base), np.asarray(saturated), ref


def test_stands_at_documented_height_without_drift(standing):
    final, base, saturated, _ = standing
    window = base[int(round(SETTLE_S / PARAMS.sim.ctrl_dt)) :, 0]  # first env, after settling
    assert not saturated.any() and not bool(final.diverged.any())
    assert abs(window[:, 2].mean() - PARAMS.pose.standing_height) < 2e-3
    assert np.ptp(window[:, 2]) < 2e-4  # no vertical drift over HOLD_S
    assert np.abs(window[:, :2] - window[0, :2]).max() < 5e-4  # no horizontal creep
    roll_pitch = np.asarray(final.readings.roll_pitch[0])
    assert np.abs(roll_pitch).max() < 0.02  # level (readings include the IMU noise, 5 mrad std)


def test_six_feet_loaded_and_spring_deflection_is_static_torque_over_k(sim, standing):
    """k_s * deflection = J^T f (eq. 4.25, 4.14) with f the contact force C MuJoCo computes."""
    final, *_, ref = standing
    m = sim.mj_model
    d = sim.mj_data(final, 0)
    mujoco.mj_forward(m, d)
    assert d.ncon == 6
    forces = np.zeros((6, 3))
    for i in range(d.ncon):
        c = d.contact[i]
        local = np.zeros(6)
        mujoco.mj_contactForce(m, d, i, local)
        world = c.frame.reshape(3, 3).T @ local[:3]  # force on geom2 from geom1, world frame
        foot = {m.geom(c.geom1).name, m.geom(c.geom2).name} - {C.FLOOR}
        sign = 1.0 if m.geom(c.geom2).name != C.FLOOR else -1.0
        forces[C.FOOT_GEOMS.index(foot.pop())] = sign * world
    assert np.all(forces[:, 2] > 0.1 * PARAMS.total_mass * 9.81 / 6)  # every foot carries load
    assert forces[:, 2].sum() == pytest.approx(PARAMS.total_mass * 9.81, rel=1e-3)
    # joint angles in the dynamic convention, from the body-frame contact forces
    theta = d.qpos[sim.link_qpos].reshape(6, 3)
    q = kinematics.dynamic_angles(theta)
    torso = d.xmat[m.body(C.TORSO).id].reshape(3, 3)
    f_leg = frames.body_to_leg(forces @ torso)  # world -> body (eq. 4.26) -> leg frames
    contact_torque = kinematics.joint_torques_from_foot_force(q, f_leg, PARAMS.leg.geometry)
    # link gravity in the same coordinates: qfrc_bias at rest, chain rule for vartheta3 (eq. 4.3)
    dofs = np.array([m.jnt_dofadr[m.joint(n).id] for n in C.LINK_JOINTS]).reshape(6, 3)
    g = d.qfrc_bias[dofs]
    gravity = np.stack([g[:, 0], g[:, 1] - g[:, 2], g[:, 2]], axis=1)
    deflection = np.asarray(sim.spring_deflection(final))[0].reshape(6, 3)
    k = np.asarray(PARAMS.actuator.spring_stiffness)
    np.testing.assert_allclose(k * deflection, contact_torque - gravity, atol=0.02)
    # and the thesis statics (eq. 4.24 weight shared evenly) predicts the same within 10 %
    np.testing.assert_allclose(
        deflection, np.asarray(ref.joint_torque).reshape(6, 3) / k, rtol=0.1, atol=2e-4
    )


def test_batch_envs_are_identical_without_noise_coupling(standing):
    final, *_ = standing
    assert np.allclose(final.data.qpos[0], final.data.qpos[1], atol=1e-6)
    assert not np.allclose(final.readings.gyro[0], final.readings.gyro[1])  # independent noise


def test_float32_default_dtype(sim, standing):
    final, *_ = standing
    assert final.data.qpos.dtype == jnp.float32 and final.readings.gyro.dtype == jnp.float32
    joint = np.asarray(final.readings.joint_angle, dtype=np.float64)
    counts = joint / (2 * np.pi / 4096)
    assert np.allclose(counts, np.round(counts), atol=1e-2)  # 4096-count encoder quantization


@pytest.fixture(scope="module")
def fast_sim() -> HexapodSim:
    """ctrl_dt = sim_dt so every physics step is visible (delay line, NaN guard)."""
    return HexapodSim(PARAMS.replace(sim=dict(ctrl_dt=PARAMS.sim.sim_dt)), dtype=jnp.float64)


def test_actuation_delay_line(fast_sim):
    """A current step reaches the motor after 9 ms = 4.5 steps: 0,0,0,0,0.5,1 (linear interp)."""
    state = fast_sim.reset(jax.random.PRNGKey(1), 1)
    command = jnp.zeros((1, 18)).at[0, 0].set(1.0)
    applied = []
    for _ in range(7):
        state = fast_sim.step(state, command)
        applied.append(float(state.readings.motor_current[0, 0]))
        assert float(state.data.time[0]) == pytest.approx(len(applied) * PARAMS.sim.sim_dt)
    np.testing.assert_allclose(applied, [0, 0, 0, 0, 0.5, 1, 1], atol=1e-12)


def test_non_finite_state_is_flagged_and_frozen(fast_sim):
    state = fast_sim.reset(jax.random.PRNGKey(2), 2)
    command = jnp.zeros((2, 18))
    for _ in range(6):
        state = fast_sim.step(state, command.at[0, 4].set(jnp.nan))  # env 0 receives a NaN
    before = state
    state = fast_sim.step(state, command.at[0, 4].set(jnp.nan))
    assert state.diverged.tolist() == [True, False]
    assert np.array_equal(state.data.qpos[0], before.data.qpos[0])  # frozen at last finite state
    assert float(state.data.time[1]) > float(before.data.time[1])  # the healthy env moves on
    leaves = jax.tree_util.tree_leaves(state.readings)
    assert all(np.isfinite(np.asarray(x, dtype=np.float64)).all() for x in leaves)
    assert np.isfinite(np.asarray(state.data.qpos)).all()


def test_float64_on_request(fast_sim):
    state = fast_sim.reset(jax.random.PRNGKey(3), 1)
    assert state.data.qpos.dtype == jnp.float64 and state.readings.gyro.dtype == jnp.float64


def test_bad_batch_and_command_shape(sim):
    for batch in (0, -3, 1.5, True):
        with pytest.raises(ValueError, match="batch .* allowed range: integer >= 1"):
            sim.reset(jax.random.PRNGKey(0), batch)
    state = sim.reset(jax.random.PRNGKey(0), 2)
    with pytest.raises(ValueError, match=r"motor_current shape \(2, 12\); expected \(batch, 18\)"):
        sim.step(state, jnp.zeros((2, 12)))


def test_float64_without_x64_is_refused():
    code = (
        "import jax.numpy as jnp\nfrom hexapod_mjx.sim import HexapodSim\n"
        "try:\n    HexapodSim(dtype=jnp.float64)\nexcept ValueError as e:\n    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "jax_enable_x64" in out.stdout
