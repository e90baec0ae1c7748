"""The joint controllers of thesis 7.1.2-7.1.3: the discretized lead + low-pass, and joint tracking
of a swing trajectory with the leg in the air (Fig. 7.5, Fig. 7.6).

The tracking experiment welds the body 1 m up (`fixed_base`, gravity on), closes the 18 loops on
the joint encoder readings (4096 counts/rev, kinematic angles turned into the dynamic convention
of eq. 4.3, as on the hardware) at the default 250 Hz, and makes every joint of every leg follow a
"second-order" trajectory about the home pose: piecewise-constant acceleration (bang-bang, a
square wave of +-32 A / P^2), so the position is a C1 chain of parabolas swinging between
home - A and home + A with zero velocity at the turning points, and velocity and acceleration
references exist for the feedforward (7.1.3). A = 0.2 / 0.15 / 0.15 rad for joints 1 / 2 / 3,
in phase. It starts mid-swing (q_ref = home at full speed); the first period is skipped.

One jitted `lax.scan` over `HexapodSim.step` (batch 4: 0.5 Hz feedback only, 0.5 Hz with
feedforward, 1.5 Hz feedback only, 1.5 Hz with feedforward) runs 10 s: one MJX compile.
The feedforward adds J_eff ddq_ref + b dq_ref and the static gravity torque at home (the spring
preload, from C MuJoCo's qfrc_bias). The feedback-only runs have no gravity compensation at all.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy import signal

from hexapod_mjx import actuator, kinematics
from hexapod_mjx import constants as C
from hexapod_mjx import identification as ident
from hexapod_mjx.controllers import joint_control as jc
from hexapod_mjx.params import HexapodParams
from hexapod_mjx.sim import HexapodSim

CTRL = jc.JointControlParams()
DT = HexapodParams().sim.ctrl_dt
AMPLITUDE = np.array([0.2, 0.15, 0.15])  # rad, joints 1, 2, 3 (dynamic convention)
DURATION = 10.0  # s
FREQS = (0.5, 0.5, 1.5, 1.5)  # Hz per environment
WITH_FF = np.array([False, True, False, True])


def swing(t: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit second-order swing p(t) in [-1, 1] and its derivatives: bang-bang acceleration.

    Each half period moves between -1 and +1, accelerating for a quarter period at 32 / P^2 and
    decelerating for the next; the phase starts at a quarter period (p = 0, full speed).
    """
    u = (t / period + 0.25) % 1.0
    half = u % 0.5
    direction = np.where(u < 0.5, 1.0, -1.0)
    first = half < 0.25
    p = np.where(first, -1 + 16 * half**2, 1 - 16 * (0.5 - half) ** 2)
    dp = np.where(first, 32 * half, 32 * (0.5 - half)) / period
    ddp = np.where(first, 32.0, -32.0) / period**2
    return direction * p, direction * dp, direction * ddp


def test_swing_is_a_consistent_second_order_trajectory():
    t = np.arange(0, 4.0, 1e-4)
    p, dp, ddp = swing(t, 2.0)
    assert p.min() == pytest.approx(-1, abs=1e-6) and p.max() == pytest.approx(1, abs=1e-6)
    assert np.allclose(np.gradient(p, t)[5:-5], dp[5:-5], atol=2e-3)  # C1: velocity continuous
    assert np.allclose(np.cumsum(ddp) * 1e-4 + dp[0], dp, atol=5e-3)
    assert set(np.unique(np.round(ddp, 9))) == {-8.0, 8.0}  # piecewise-constant acceleration


# --- the discrete filter ---------------------------------------------------------------------
def continuous_tf(k, fz, fp, fl):
    """Numerator and denominator of C(s) in powers of s, built independently with numpy."""
    wz, wp, wl = (2 * np.pi * f for f in (fz, fp, fl))
    return k * np.array([1 / wz, 1.0]), np.polymul([1 / wp, 1.0], [1 / wl, 1.0])


@pytest.mark.parametrize("joint", [0, 1, 2])
def test_discrete_filter_matches_continuous_below_20_hz(joint):
    k, fz, fp, fl = (getattr(CTRL, n)[joint] for n in ("gain", "lead_zero", "lead_pole", "lowpass_pole"))
    coeffs = jc.discretize_lead_lowpass(k, fz, fp, fl, DT)
    num, den = continuous_tf(k, fz, fp, fl)
    b_ref, a_ref = signal.bilinear(num, den, fs=1 / DT)  # Tustin, no prewarping
    assert np.allclose(coeffs.b, b_ref / a_ref[0]) and np.allclose(coeffs.a, a_ref / a_ref[0])
    assert coeffs.b.sum() / coeffs.a.sum() == pytest.approx(k, rel=1e-12)  # DC gain = K
    f = np.geomspace(0.05, 20.0, 300)
    _, c_cont = signal.freqs(num, den, worN=2 * np.pi * f)
    _, c_disc = signal.freqz(b_ref, a_ref, worN=f, fs=1 / DT)
    ours = jc.discrete_frequency_response(coeffs, f, DT)
    assert np.allclose(ours, c_disc, rtol=1e-10)
    assert np.allclose(jc.continuous_frequency_response(k, fz, fp, fl, f), c_cont, rtol=1e-12)
    assert np.max(np.abs(ours / c_cont - 1)) < 0.03
    assert jc.discrete_frequency_response(coeffs, [0.0], DT)[0] == pytest.approx(k, rel=1e-12)


def test_prewarping_matches_exactly_at_its_frequency():
    f_w = 10.0
    coeffs = jc.discretize_lead_lowpass(2.5, 1.7, 15.0, 25.0, DT, prewarp=f_w)
    num, den = continuous_tf(2.5, 1.7, 15.0, 25.0)
    _, expected = signal.freqs(num, den, worN=[2 * np.pi * f_w])
    assert jc.discrete_frequency_response(coeffs, [f_w], DT)[0] == pytest.approx(expected[0], rel=1e-9)
    assert coeffs.b.sum() / coeffs.a.sum() == pytest.approx(2.5, rel=1e-12)


def test_filter_step_equals_scipy_lfilter_in_numpy_and_jax():
    rng = np.random.default_rng(0)
    e = rng.normal(size=(200, 3, C.NUM_JOINTS))  # time, batch, joints
    params = dataclasses.replace(CTRL, feedforward=False)
    coeffs = jc.controller_biquad(params, DT)
    expected = np.stack(
        [signal.lfilter(coeffs.b[i], coeffs.a[i], e[:, :, i], axis=0) for i in range(C.NUM_JOINTS)], -1
    )

    state, outputs = jc.init_joint_control((3,)), []
    for err in e:  # numpy: a plain loop
        zero = np.zeros_like(err)
        state, out = jc.joint_control_step(state, err, zero, zero, zero, params, DT)
        outputs.append(out)

    def body(state, err):
        zero = jnp.zeros_like(err)
        return jc.joint_control_step(state, err, zero, zero, zero, params, DT, jnp)

    _, jax_out = jax.jit(lambda e: jax.lax.scan(body, jc.init_joint_control((3,), jnp), e))(e)
    assert np.allclose(np.stack(outputs), expected, atol=1e-10)
    assert np.allclose(np.asarray(jax_out), expected, atol=1e-10)


def test_feedforward_is_eq_7_7_of_the_inertia_torque():
    act = HexapodParams().actuator
    dq, ddq = np.full(C.NUM_JOINTS, 0.5), np.full(C.NUM_JOINTS, 2.0)
    torque = jc.per_joint(CTRL.inertia) * 2.0 + jc.per_joint(CTRL.viscous) * 0.5 + 0.1
    ff = jc.feedforward_current(dq, ddq, CTRL, act, static_torque=0.1)
    assert np.allclose(ff, actuator.current_for_torque(torque, act))
    off = dataclasses.replace(CTRL, feedforward=False)
    assert np.all(jc.feedforward_current(dq, ddq, off, act, static_torque=0.1) == 0.0)


def test_gains_give_table_7_1_bandwidths_with_phase_margin():
    """The open loop (Tustin C) x (two-mass plant, eq. 7.1-7.3, of the model's armature, springs
    and link inertias at home) x (9 ms delay and the zero-order hold) crosses over near Table
    7.1's 2.6 / 3.2 / 3.3 Hz with > 30 deg phase margin and is stable (gain margin > 6 dB)."""
    params = HexapodParams()
    act = params.actuator
    link_inertia = np.array(CTRL.inertia) - act.armature
    f = np.geomspace(0.2, 100.0, 20000)
    w = 2 * np.pi * f
    for j, bandwidth in enumerate((2.6, 3.2, 3.3)):
        coeffs = jc.discretize_lead_lowpass(CTRL.gain[j], 1.7, 15.0, 25.0, DT)
        plant = ident.two_mass_frf(
            f,
            act.armature,
            link_inertia[j],
            act.spring_stiffness[j],
            act.spring_damping[j],
            act.motor_damping,
        ).joint
        hold = np.sinc(f * DT) * np.exp(-1j * w * (act.delay + DT / 2))
        loop = jc.discrete_frequency_response(coeffs, f, DT) * actuator.current_for_torque(1.0, act) ** -1
        loop = loop * plant * hold
        cross = np.nonzero(np.abs(loop) < 1)[0][0]
        phase_margin = 180 + np.degrees(np.angle(loop[cross]))
        phase = np.unwrap(np.angle(loop))
        gain_margin = -20 * np.log10(np.abs(loop[np.nonzero(phase < -np.pi)[0][0]]))
        assert f[cross] == pytest.approx(bandwidth, abs=0.1)
        assert phase_margin > 30.0 and gain_margin > 6.0


def test_discretization_is_jit_vmap_and_grad_safe():
    def magnitude(k, prewarp):
        coeffs = jc.discretize_lead_lowpass(k, 1.7, 15.0, 25.0, DT, prewarp, jnp)
        return jnp.abs(jc.discrete_frequency_response(coeffs, jnp.array([3.0]), DT, jnp))[0]

    for prewarp in (0.0, 3.0):  # the plain Tustin branch must not poison the gradient
        grad = jax.jit(jax.grad(magnitude))(2.5, prewarp)
        assert np.isfinite(grad) and float(grad) == pytest.approx(
            float(magnitude(2.5, prewarp)) / 2.5, rel=1e-9
        )
    batched = jax.vmap(magnitude, in_axes=(0, None))(jnp.array([1.0, 2.0]), 0.0)
    assert float(batched[1]) == pytest.approx(2 * float(batched[0]), rel=1e-12)


@pytest.mark.parametrize(
    "field, value",
    [
        ("gain", (0.0, 3.1, 3.2)),
        ("lead_zero", (1.7, -1.0, 1.7)),
        ("lowpass_pole", (25.0, 25.0, float("nan"))),
    ],
)
def test_bad_params_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"JointControlParams.{field}"):
        jc.JointControlParams(**{field: value})


def test_lead_zero_above_pole_is_rejected():
    with pytest.raises(ValueError, match="JointControlParams.lead_zero"):
        jc.JointControlParams(lead_zero=(20.0, 1.7, 1.7))
    with pytest.raises(ValueError, match="JointControlParams.feedforward"):
        jc.JointControlParams(feedforward="yes")
    with pytest.raises(ValueError, match="JointControlParams.prewarp"):
        jc.JointControlParams(prewarp=-1.0)


# --- tracking in the air (Fig. 7.5, 7.6) -----------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Tracking:
    error: np.ndarray  # (steps, 4, 18) q_ref - q, true dynamic angles
    saturated: np.ndarray  # (steps, 4) any current limit bound
    current: np.ndarray  # (steps, 4) max |commanded current| over the joints (A)
    skip: np.ndarray  # (4,) first steps (one period) to drop

    def mae(self, env: int) -> np.ndarray:
        """Mean absolute error per joint type (1, 2, 3) over the six legs, after one period."""
        e = np.abs(self.error[self.skip[env] :, env]).reshape(-1, C.NUM_LEGS, 3)
        return e.mean(axis=(0, 1))

    def peak_current(self, env: int) -> tuple[float, float]:
        """Largest |current| (A) over the whole run and after the first period."""
        return float(self.current[:, env].max()), float(self.current[self.skip[env] :, env].max())


@pytest.fixture(scope="module")
def tracking() -> Tracking:
    params = HexapodParams().replace(sim=dict(fixed_base=True))
    sim = HexapodSim(params)
    home = np.tile(params.home_dynamic_angles(), C.NUM_LEGS)
    amplitude = np.tile(AMPLITUDE, C.NUM_LEGS)
    steps = int(round(DURATION / DT))
    t = np.arange(steps) * DT
    refs = [swing(t, 1 / f) for f in FREQS]  # each (p, dp, ddp), (steps,)
    q_ref, dq_ref, ddq_ref = (
        np.stack([r[i][:, None] * amplitude for r in refs], axis=1) for i in range(3)
    )  # (steps, 4, 18)
    q_ref = q_ref + home

    m, d = sim.mj_model, mujoco.MjData(sim.mj_model)
    d.qpos[:] = sim.home_qpos
    mujoco.mj_forward(m, d)
    bias = d.qfrc_bias[[m.jnt_dofadr[m.joint(n).id] for n in C.LINK_JOINTS]].reshape(C.NUM_LEGS, 3)
    static = np.stack([bias[:, 0], bias[:, 1] - bias[:, 2], bias[:, 2]], -1).reshape(-1)  # eq. 4.3

    fb, ff = dataclasses.replace(CTRL, feedforward=False), dataclasses.replace(CTRL, feedforward=True)
    with_ff = jnp.asarray(WITH_FF)[:, None]

    @jax.jit
    def run(q_ref, dq_ref, ddq_ref):
        def period(carry, ref):
            state, ctrl = carry
            qr, dqr, ddqr = ref
            encoder = state.readings.joint_angle.reshape(-1, C.NUM_LEGS, 3)
            q = kinematics.dynamic_angles(encoder, jnp).reshape(-1, C.NUM_JOINTS)
            new_ctrl, i_fb = jc.joint_control_step(ctrl, qr, q, dqr, ddqr, fb, DT, jnp)
            _, i_ff = jc.joint_control_step(ctrl, qr, q, dqr, ddqr, ff, DT, jnp, static_torque=static)
            current = jnp.where(with_ff, i_ff, i_fb)
            true = state.data.qpos[:, sim.link_qpos].reshape(-1, C.NUM_LEGS, 3)
            error = qr - kinematics.dynamic_angles(true, jnp).reshape(-1, C.NUM_JOINTS)
            new = sim.step(state, current)
            return (new, new_ctrl), (error, new.readings.current_saturated.any(-1), jnp.abs(current).max(-1))

        init = (sim.reset(jax.random.PRNGKey(0), len(FREQS)), jc.init_joint_control((len(FREQS),), jnp))
        return jax.lax.scan(period, init, (q_ref, dq_ref, ddq_ref))[1]

    error, saturated, current = (np.asarray(x) for x in run(q_ref, dq_ref, ddq_ref))
    skip = np.array([int(round(1 / (f * DT))) for f in FREQS])
    return Tracking(error=error, saturated=saturated, current=current, skip=skip)


def test_tracking_at_0_5_hz_meets_thesis_numbers(tracking):
    """Fig. 7.5: mean absolute error <= 0.033 rad with feedback only, <= 0.010 rad with
    feedforward, feedforward better on every joint, no current saturation."""
    fb, ff = tracking.mae(0), tracking.mae(1)
    print(
        f"0.5 Hz MAE per joint (rad): feedback {fb}, feedforward {ff}; peak current (A, all / "
        f"after one period): feedback {tracking.peak_current(0)}, feedforward {tracking.peak_current(1)}"
    )
    assert np.all(fb <= 0.033) and np.all(ff <= 0.010)
    assert np.all(ff < fb)
    assert not tracking.saturated[:, :2].any()


def test_tracking_at_1_5_hz(tracking):
    """Fig. 7.6 (1.5 Hz): feedforward still tracks and beats feedback. The thesis's feedback
    saturated its +-5 A amplifier; this model's light leg needs far less current, so no
    saturation is asserted either way, only reported."""
    fb, ff = tracking.mae(2), tracking.mae(3)
    print(
        f"1.5 Hz MAE per joint (rad): feedback {fb}, feedforward {ff}; peak current (A, all / "
        f"after one period): feedback {tracking.peak_current(2)}, feedforward {tracking.peak_current(3)}; "
        f"saturated per env {tracking.saturated.any(0)}"
    )
    assert np.all(ff < fb)
    assert np.all(ff <= 0.033)
