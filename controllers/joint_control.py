"""Joint position control of the SEA legs: lead filter + low-pass feedback and feedforward (thesis 7.1.2).

Per joint the feedback is the controller of Table 7.1 acting on the joint error in the dynamic
convention q = [theta1, theta2, vartheta3] (eq. 4.3; the SEA of joint 3 acts on vartheta3):

    C(s) = K (s / w_z + 1) / (s / w_p + 1) * 1 / (s / w_l + 1),

discretized at the control rate by Tustin, s = c (z - 1) / (z + 1) with c = 2 / T, or, prewarped
at f_w, c = w_w / tan(w_w T / 2) (exact match at f_w). The two first-order sections multiply into
one biquad per joint, run in direct form II transposed. The output is motor current (A); the
gain K is in A/rad. The feedforward of 7.1.3 adds the current (eq. 7.7) of
tau_ff = J_eff ddq_ref + b dq_ref + tau_static, with tau_static the static torque the springs carry
(gravity, eq. 4.14), given by the caller.

Written once against an array namespace ``xp`` (numpy or jax.numpy), with no value-dependent
Python branching: jit, vmap and grad safe. Arrays are (..., 18), leg-major, as in the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from hexapod_mjx import actuator
from hexapod_mjx import constants as C
from hexapod_mjx.memo import numpy_constant
from hexapod_mjx.params import ActuatorParams, Validated, param


@dataclass(frozen=True)
class JointControlParams(Validated):
    """Feedback filter (Table 7.1) and feedforward (7.1.3) per joint [joint 1, joint 2, joint 3]."""

    gain: tuple[float, float, float] = param(
        (2.5, 3.1, 3.2),
        unit="A/rad",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="Table 7.1's -10/5/-5 are hardware units; rescaled for this model so the open loop "
        "(two-mass plant, J_m 0.0337 + J_l 0.0038/0.0017/0.0020 kg m^2 at home, k_s 100 N m/rad, "
        "9 ms delay + ZOH, Tustin C at 250 Hz) crosses over at 2.6/3.2/3.3 Hz (Table 7.1 "
        "bandwidths) with phase margin 35/34/34 deg, gain margin 12/10/10 dB, modulus margin "
        "5.1/5.8/5.9 dB (Table 7.1: 4.2/5.9/6.0); = 5.6/6.9/7.2 N m/rad by eq. 7.7",
    )
    lead_zero: tuple[float, float, float] = param(
        (1.7, 1.7, 1.7), unit="Hz", lo=0.0, lo_open=True, source="thesis Table 7.1", why="lead zero"
    )
    lead_pole: tuple[float, float, float] = param(
        (15.0, 15.0, 15.0), unit="Hz", lo=0.0, lo_open=True, source="thesis Table 7.1", why="lead pole"
    )
    lowpass_pole: tuple[float, float, float] = param(
        (25.0, 25.0, 25.0),
        unit="Hz",
        lo=0.0,
        lo_open=True,
        source="thesis Table 7.1",
        why="first-order low-pass against encoder noise",
    )
    prewarp: float = param(
        0.0,
        unit="Hz",
        lo=0.0,
        source="chosen",
        why="0: plain Tustin (c = 2/T); > 0 (below the Nyquist frequency): Tustin prewarped to match "
        "C exactly there, e.g. at the crossover",
    )
    feedforward: bool = param(
        True,
        unit="",
        choices=(False, True),
        source="thesis 7.1.3",
        why="feedforward from the second-order reference: 0.033 -> 0.010 rad mean error (Fig. 7.5)",
    )
    inertia: tuple[float, float, float] = param(
        (0.0374, 0.0354, 0.0357),
        unit="kg m^2",
        lo=0.0,
        source="chosen",
        why="J_eff = J_m + J_l: armature 0.0337 plus the diagonal of the leg's mass matrix at "
        "home in the dynamic convention (0.0038, 0.0017, 0.0020; leg in the air)",
    )
    viscous: tuple[float, float, float] = param(
        (0.05, 0.05, 0.05),
        unit="N m s/rad",
        lo=0.0,
        source="chosen",
        why="= ActuatorParams.motor_damping, the viscous loss the motor must overcome",
    )

    def _check_relations(self) -> None:
        for j, (z, p) in enumerate(zip(self.lead_zero, self.lead_pole, strict=True)):
            if not z < p:
                raise ValueError(
                    f"JointControlParams.lead_zero = {self.lead_zero!r} Hz; joint {j + 1}: the lead "
                    f"zero must lie below the lead pole ({p} Hz), else the filter lags"
                )


class Biquad(NamedTuple):
    """H(z) = (b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2); b, a have shape (..., 3), a0 = 1."""

    b: Any
    a: Any


class JointControlState(NamedTuple):
    """Direct form II transposed filter state, (..., 18) each (a NamedTuple: a JAX pytree without
    importing JAX, so the NumPy runtime loads this module without it)."""

    z1: Any
    z2: Any


def _tustin_constant(dt: Any, prewarp_hz: Any, xp: Any) -> Any:
    """c of s = c (z - 1) / (z + 1): 2 / T, or w / tan(w T / 2) prewarped at w = 2 pi f_w > 0."""
    w = 2 * np.pi * xp.asarray(prewarp_hz, dtype=float)
    w_safe = xp.where(w > 0, w, 1.0)  # keeps the unused branch (and its gradient) finite
    return xp.where(w > 0, w_safe / xp.tan(w_safe * dt / 2), 2.0 / dt)


def discretize_lead_lowpass(
    gain: Any, lead_zero: Any, lead_pole: Any, lowpass_pole: Any, dt: Any, prewarp: Any = 0.0, xp: Any = np
) -> Biquad:
    """Tustin discretization of C(s) = K (s/w_z + 1) / ((s/w_p + 1)(s/w_l + 1)) (thesis 7.1.2).

    With s = c (z - 1)/(z + 1) each section (s/w_a + 1) becomes ((1 + c/w_a) + (1 - c/w_a) z^-1)
    / (1 + z^-1); the (1 + z^-1) factors cancel except the low-pass's, so
    B(z) = K (1 + c/w_z + (1 - c/w_z) z^-1)(1 + z^-1) and
    A(z) = (1 + c/w_p + (1 - c/w_p) z^-1)(1 + c/w_l + (1 - c/w_l) z^-1). DC gain B(1)/A(1) = K.

    Args:
      gain: K (output units per rad), any shape.
      lead_zero, lead_pole, lowpass_pole: f_z, f_p, f_l (Hz), broadcastable to gain.
      dt: sample time T (s).
      prewarp: f_w (Hz); 0 for plain Tustin, else below 1 / (2 T).
      xp: array namespace.

    Returns:
      The normalized biquad, b and a of shape (..., 3).
    """
    c = _tustin_constant(dt, prewarp, xp)
    rz, rp, rl = (c / (2 * np.pi * xp.asarray(f, dtype=float)) for f in (lead_zero, lead_pole, lowpass_pole))
    k = xp.asarray(gain, dtype=float)
    b = xp.stack([k * (1 + rz), k * 2.0, k * (1 - rz)], axis=-1)
    a = xp.stack(
        [(1 + rp) * (1 + rl), (1 + rp) * (1 - rl) + (1 - rp) * (1 + rl), (1 - rp) * (1 - rl)], axis=-1
    )
    return Biquad(b=b / a[..., :1], a=a / a[..., :1])


def discrete_frequency_response(coeffs: Biquad, f: Any, dt: Any, xp: Any = np) -> Any:
    """H(e^{j 2 pi f T}) of a biquad, shape (..., len(f)) for coefficients (..., 3)."""
    zinv = xp.exp(-2j * np.pi * xp.asarray(f, dtype=float) * dt)
    powers = xp.stack([xp.ones_like(zinv), zinv, zinv * zinv], axis=-1)  # (F, 3)
    return (coeffs.b[..., None, :] * powers).sum(-1) / (coeffs.a[..., None, :] * powers).sum(-1)


def continuous_frequency_response(
    gain: Any, lead_zero: Any, lead_pole: Any, lowpass_pole: Any, f: Any, xp: Any = np
) -> Any:
    """C(j 2 pi f) of the continuous lead + low-pass, shape (..., len(f))."""
    s = 2j * np.pi * xp.asarray(f, dtype=float)
    zero, pole, lowpass = (
        s / (2 * np.pi * xp.asarray(f_a, dtype=float)[..., None]) + 1
        for f_a in (lead_zero, lead_pole, lowpass_pole)
    )
    return xp.asarray(gain, dtype=float)[..., None] * zero / (pole * lowpass)


@numpy_constant
def per_joint(values: Any, xp: Any = np) -> Any:
    """A per-joint 3-tuple [joint 1, joint 2, joint 3] tiled to the leg-major (18,) layout."""
    return xp.tile(xp.asarray(values, dtype=float), C.NUM_LEGS)


@numpy_constant
def controller_biquad(params: JointControlParams, dt: Any, xp: Any = np) -> Biquad:
    """The 18 discrete joint controllers, b and a of shape (18, 3)."""
    fields = (params.gain, params.lead_zero, params.lead_pole, params.lowpass_pole)
    return discretize_lead_lowpass(*(per_joint(v, xp) for v in fields), dt, params.prewarp, xp)


def init_joint_control(
    batch_shape: tuple[int, ...] = (), xp: Any = np, dtype: Any = float
) -> JointControlState:
    """A filter at rest (zero error history), arrays of shape (*batch_shape, 18)."""
    zeros = xp.zeros((*tuple(batch_shape), C.NUM_JOINTS), dtype=dtype)
    return JointControlState(z1=zeros, z2=zeros)


def feedforward_current(
    dq_ref: Any,
    ddq_ref: Any,
    params: JointControlParams,
    act: ActuatorParams,
    static_torque: Any = 0.0,
    xp: Any = np,
) -> Any:
    """Current (eq. 7.7) of tau_ff = J_eff ddq_ref + b dq_ref + tau_static, zero if feedforward is off."""
    torque = per_joint(params.inertia, xp) * ddq_ref + per_joint(params.viscous, xp) * dq_ref + static_torque
    return float(params.feedforward) * actuator.current_for_torque(torque, act)


def joint_control_step(
    state: JointControlState,
    q_ref: Any,
    q: Any,
    dq_ref: Any,
    ddq_ref: Any,
    params: JointControlParams,
    dt: Any,
    xp: Any = np,
    *,
    static_torque: Any = 0.0,
    act: ActuatorParams | None = None,
) -> tuple[JointControlState, Any]:
    """One control period: feedback C(z) on e = q_ref - q plus the feedforward current.

    Args:
      state: filter state from `init_joint_control` or the previous call.
      q_ref, q: reference and measured joint angles, dynamic convention [theta1, theta2,
        vartheta3] per leg (eq. 4.3), shape (..., 18) (q from the joint encoders on hardware).
      dq_ref, ddq_ref: reference velocity and acceleration (..., 18), e.g. of a second-order
        trajectory; they may be previewed by the actuator delay (9 ms).
      params: the controller.
      dt: control period T (s), e.g. `SimParams.ctrl_dt`.
      xp: array namespace.
      static_torque: joint torque the springs carry at rest (N m, dynamic convention), e.g. the
        gravity torque of the leg; part of the feedforward (off with it).
      act: actuator of eq. 7.7 for the feedforward; `ActuatorParams()` by default.

    Returns:
      (new state, motor current command (A), shape (..., 18)); the amplifier limits it.
    """
    coeffs = controller_biquad(params, dt, xp)
    b0, b1, b2 = (coeffs.b[:, i] for i in range(3))
    a1, a2 = coeffs.a[:, 1], coeffs.a[:, 2]
    error = q_ref - q
    feedback = b0 * error + state.z1
    new_state = JointControlState(
        z1=b1 * error - a1 * feedback + state.z2,
        z2=b2 * error - a2 * feedback,
    )
    ff = feedforward_current(dq_ref, ddq_ref, params, act or ActuatorParams(), static_torque, xp)
    return new_state, feedback + ff
