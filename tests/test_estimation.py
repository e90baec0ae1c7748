"""Contact virtual sensor (6.2.3) and height estimate (eq. 6.1) of controllers/estimation.py.

The height references are built from geometry: a body posed at a known height, roll, pitch and yaw
above flat ground, feet placed on the ground and the joint angles solved by inverse kinematics.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexapod_mjx import frames, kinematics
from hexapod_mjx.controllers import estimation as est
from hexapod_mjx.controllers.stand import home_hold_reference
from hexapod_mjx.params import HexapodParams

PARAMS = HexapodParams()
CP = est.ContactParams()
JOINT_RES = 2 * np.pi / PARAMS.sensor.joint_encoder_counts
MOTOR_RES = 2 * np.pi / (PARAMS.sensor.motor_encoder_counts * PARAMS.actuator.gear_ratio)


def run_sensor(signal: np.ndarray, start_on: bool = False):
    """Feeds a (T, 6) deflection signal; returns the (T, 6) contact flags and weights."""
    state = est.init_contact(standing=start_on)
    flags, weights = [], []
    for d in signal:
        state, w = est.contact_update(state, d, CP)
        flags.append(state.in_contact)
        weights.append(w)
    return np.array(flags), np.array(weights)


def test_hysteresis_switches_exactly_at_the_thresholds():
    up = np.linspace(-0.005, 2 * CP.on_threshold, 400)
    signal = np.concatenate([up, up[::-1]])[:, None] + np.zeros(6)
    signal[:, 3] += 1e-4  # legs are independent
    flags, weights = run_sensor(signal)
    for leg in range(6):
        d, f = signal[:, leg], flags[:, leg]
        switches = np.flatnonzero(np.diff(f.astype(int)))
        assert len(switches) == 2  # once on, once off
        on, off = switches + 1
        assert d[on] > CP.on_threshold >= d[on - 1]
        assert d[off] < CP.off_threshold <= d[off - 1]
        # between the thresholds the flag depends on the history, the weight does not
        band = (d > CP.off_threshold) & (d < CP.on_threshold)
        assert np.any(f[band]) and not np.all(f[band])
    np.testing.assert_allclose(
        weights, np.clip((signal - CP.off_threshold) / (CP.on_threshold - CP.off_threshold), 0, 1)
    )


@pytest.mark.parametrize("start_on", [False, True])
def test_no_chatter_for_noise_smaller_than_the_band(start_on):
    rng = np.random.default_rng(0)
    mid, band = 0.5 * (CP.on_threshold + CP.off_threshold), CP.on_threshold - CP.off_threshold
    signal = mid + rng.uniform(-0.49, 0.49, (2000, 6)) * band
    flags, _ = run_sensor(signal, start_on)
    assert np.all(flags == start_on)
    # a loaded foot read through quantized encoders, true deflection at the band edges +- the error
    for true, expect in (
        (CP.on_threshold + 1.0 * (JOINT_RES + MOTOR_RES), True),
        (CP.off_threshold - (JOINT_RES + MOTOR_RES), False),
    ):
        theta2 = rng.uniform(-0.3, 0.3, (500, 6))
        reading = np.round(theta2 / JOINT_RES) * JOINT_RES - np.round((theta2 - true) / MOTOR_RES) * MOTOR_RES
        flags, _ = run_sensor(reading, start_on=not expect)
        assert np.all(flags[1:] == expect)


def test_default_thresholds_relative_to_standing_deflection_and_encoder_resolution():
    standing = (
        home_hold_reference(PARAMS).joint_torque.reshape(6, 3)[:, 1] / PARAMS.actuator.spring_stiffness[1]
    )
    assert standing == pytest.approx(0.0186, abs=2e-4) and standing / JOINT_RES == pytest.approx(
        12.1, abs=0.1
    )
    reading_error = 0.5 * (JOINT_RES + MOTOR_RES)  # half a count of each encoder
    hanging = -0.0017  # leg in the air: -qfrc_bias / k_s of theta2 at the home pose (C MuJoCo, fixed base)
    assert CP.on_threshold < 0.7 * standing.min()  # a foot with 2/3 of its even share reads on
    assert CP.off_threshold > hanging + reading_error  # a hanging leg never reads on
    assert CP.on_threshold - CP.off_threshold > 2 * (2 * reading_error)  # band > 2x peak-to-peak
    state, weight = est.contact_update(est.init_contact(standing=False), standing, CP)
    assert np.all(state.in_contact) and np.all(weight == 1.0)
    with pytest.raises(ValueError, match="ContactParams.off_threshold"):
        est.ContactParams(on_threshold=0.004, off_threshold=0.005)
    with pytest.raises(ValueError, match="ContactParams.on_threshold"):
        est.ContactParams(on_threshold=-0.01, off_threshold=0.0)


def test_joint2_deflection_reads_the_joint_2_encoders():
    joint = np.arange(18.0).reshape(1, 18) * 0.01
    motor = joint - np.tile([0.1, 0.02, 0.3], 6)
    np.testing.assert_allclose(est.joint2_deflection(joint, motor), np.full((1, 6), 0.02))


def rot_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (
        np.cos(roll),
        np.sin(roll),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(yaw),
        np.sin(yaw),
    )
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def posed_encoders(height: float, roll: float, pitch: float, yaw: float, lifted=()) -> np.ndarray:
    """Kinematic joint angles (18,) of a body at (0, 0, height) with feet on the floor z = 0.

    Each foot sphere rests on the floor under its home position: centre at world z = foot radius.
    Legs in `lifted` hold their foot 5 cm higher (not touching).
    """
    rot = rot_zyx(roll, pitch, yaw)
    body = np.array([0.0, 0.0, height])
    home = frames.foot_positions_in_body(np.broadcast_to(PARAMS.home_dynamic_angles(), (6, 3)), PARAMS)
    centre = body + home @ rot.T
    centre[:, 2] = PARAMS.leg.foot_radius + 0.05 * np.isin(np.arange(6), lifted)
    feet = (centre - body) @ rot  # R^T (c - p)
    local = frames.body_to_leg(feet - frames.leg_root_positions(PARAMS))
    ik = kinematics.inverse_kinematics(local, PARAMS.leg.geometry)
    assert np.all(ik.reachable)
    return kinematics.kinematic_angles(ik.q).reshape(18)


def test_height_of_the_level_home_pose_is_the_standing_height():
    theta = kinematics.kinematic_angles(np.broadcast_to(PARAMS.home_dynamic_angles(), (6, 3))).reshape(18)
    feet = est.feet_from_encoders(theta, PARAMS)
    h, valid = est.height_estimate(feet, np.ones(6), np.zeros(2), PARAMS)
    assert valid and h == pytest.approx(PARAMS.pose.standing_height, abs=1e-12)
    # Delta z of eq. 6.1: the height of a body point Delta z below the hip plane
    h, _ = est.height_estimate(feet, np.ones(6), np.zeros(2), PARAMS, delta_z=0.05)
    assert h == pytest.approx(PARAMS.pose.standing_height - 0.05, abs=1e-12)


@pytest.mark.parametrize(
    "height, roll, pitch, yaw, lifted",
    [
        (0.29, 0.1, 0.0, 0.0, ()),
        (0.30, 0.0, -0.08, 0.0, ()),
        (0.28, 0.07, 0.06, 0.4, ()),
        (0.31, -0.05, 0.09, -1.0, (1, 3, 5)),
    ],
)
def test_height_of_a_tilted_body_on_flat_ground(height, roll, pitch, yaw, lifted):
    theta = posed_encoders(height, roll, pitch, yaw, lifted)
    weights = np.where(np.isin(np.arange(6), lifted), 0.0, 1.0)
    feet = est.feet_from_encoders(theta, PARAMS)
    h, valid = est.height_estimate(feet, weights, np.array([roll, pitch]), PARAMS)
    assert valid and h == pytest.approx(height, abs=1e-10)
    if lifted:  # counting the lifted feet would be wrong by their lift
        assert est.height_estimate(feet, np.ones(6), np.array([roll, pitch]), PARAMS).height < height - 0.02
    # encoders quantized to one count: the error stays below a millimetre
    quantized = np.round(theta / JOINT_RES) * JOINT_RES
    h_q, _ = est.height_estimate(
        est.feet_from_encoders(quantized, PARAMS), weights, np.array([roll, pitch]), PARAMS
    )
    assert abs(h_q - height) < 1e-3


def test_no_contact_is_flagged_not_silently_zero():
    theta = posed_encoders(0.3, 0.0, 0.0, 0.0)
    feet = est.feet_from_encoders(theta, PARAMS)
    h, valid = est.height_estimate(feet, np.zeros(6), np.array([0.05, 0.02]), PARAMS)
    assert h == 0.0 and not valid
    grad = jax.grad(
        lambda q: (
            est.height_estimate(
                est.feet_from_encoders(q, PARAMS, jnp), jnp.zeros(6), jnp.zeros(2), PARAMS, jnp
            ).height
        )
    )
    assert np.all(np.asarray(grad(jnp.asarray(theta))) == 0.0)


def test_jit_vmap_grad_and_numpy_jax_agree():
    rng = np.random.default_rng(3)
    thetas = np.stack([posed_encoders(0.3, r, p, 0.0) for r, p in rng.uniform(-0.1, 0.1, (5, 2))])
    roll_pitch = rng.uniform(-0.1, 0.1, (5, 2))
    weights = rng.uniform(0.0, 1.0, (5, 6))
    deflection = rng.uniform(0.0, 0.02, (5, 6))

    def estimate(theta, rp, w, xp):
        return est.height_estimate(est.feet_from_encoders(theta, PARAMS, xp), w, rp, PARAMS, xp)

    h_np = estimate(thetas, roll_pitch, weights, np)
    h_jax = jax.jit(jax.vmap(lambda t, rp, w: estimate(t, rp, w, jnp)))(thetas, roll_pitch, weights)
    np.testing.assert_allclose(np.asarray(h_jax.height), h_np.height, atol=1e-12)
    assert np.array_equal(np.asarray(h_jax.valid), h_np.valid)
    g = jax.grad(lambda t: estimate(t, roll_pitch[0], weights[0], jnp).height)(jnp.asarray(thetas[0]))
    assert np.all(np.isfinite(np.asarray(g))) and np.abs(np.asarray(g)).max() > 0
    # the sensor as a lax.scan carry (pytree state) equals the numpy loop
    signal = rng.uniform(0.0, 0.02, (300, 6))

    def tick(state, d):
        state, w = est.contact_update(state, d, CP, jnp)
        return state, (state.in_contact, w)

    _, (flags, w) = jax.jit(lambda s: jax.lax.scan(tick, est.init_contact(False, jnp), s))(signal)
    flags_np, w_np = run_sensor(signal)
    assert np.array_equal(np.asarray(flags), flags_np)
    np.testing.assert_allclose(np.asarray(w), w_np, atol=1e-15)
    batch = est.init_contact(True, np, batch_shape=(5,))
    state, _ = est.contact_update(batch, deflection, CP)
    assert state.in_contact.shape == (5, 6)
    dw = jax.grad(lambda d: jnp.sum(est.contact_weight(d, CP, jnp)))(jnp.asarray(deflection))
    assert np.all(np.isfinite(np.asarray(dw)))
