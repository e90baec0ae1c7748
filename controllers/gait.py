"""Gait generator: foot targets for walking in any direction and turning (thesis ch. 5, eq. 5.1-5.7).

Each leg k follows a cycle of period t_c with duty factor beta and phase offset Phi_k (5.1): its
phase is psi_k = (t / t_c - Phi_k) mod 1 (eq. 5.1-5.2); it is in stance for psi_k < beta.
The thesis walks straight along the heading zeta_gamma with stroke R (5.3-5.6) and has a separate
turning gait. Here both are one formula: in stance the foot is fixed on the ground while the body
moves with the planar twist (v, omega), so relative to the body it moves with
``dp/dt = -(v + omega x p)``, an arc about the instantaneous centre of rotation that passes the
nominal (home) foot position p_k at mid-stance. Its velocity there is ``-s_k / (beta t_c)`` with
the stroke ``s_k = (v + omega x p_k) beta t_c``; for omega = 0 the arc is the thesis's straight
stroke from +s/2 to -s/2 with R = |v| beta t_c along zeta_gamma (5.3 first case, 5.5-5.6), for
v = 0 it is the turning gait, with the feet on circles about the body centre.

Improvements over the thesis (ch. 8): the swing is a quintic Hermite spline that matches the
stance position, velocity and acceleration at lift-off and touch-down, and the lift
``zeta_h 64 u^3 (1-u)^3`` has zero vertical velocity and acceleration at both ends, so every
foot target is twice continuously differentiable and leaves and meets the ground at zero velocity
relative to it (no touch-down impact from the reference). Direction, speed and gait change on the
fly: the command velocity, phase offsets and duty factor are low-pass filtered in `gait_step`,
and the foot target is continuous in all of them.

Written once against ``xp`` (numpy or jax.numpy), jit/vmap/grad-safe; one robot per call (batch
with ``jax.vmap``). State and command are NamedTuples: JAX pytrees without importing jax here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from hexapod_mjx import frames
from hexapod_mjx.memo import numpy_constant
from hexapod_mjx.params import HexapodParams, Validated, param

_SEQUENCE = (0.0, 4 / 6, 1 / 6, 3 / 6, 5 / 6, 2 / 6)  # swing order 1,3,6,4,2,5: no neighbours in turn
_PRESETS = {
    "tripod": ((0.0, 0.5, 0.0, 0.5, 0.0, 0.5), 0.5),  # legs 1,3,5 against 2,4,6 (ch. 5.1)
    "wave": (_SEQUENCE, 5 / 6),  # one leg in swing at a time
    "ripple": (_SEQUENCE, 2 / 3),  # two legs in swing, offset by half a swing
}
GAITS = tuple(_PRESETS)


def gait_preset(name: str) -> tuple[np.ndarray, float]:
    """Phase offsets Phi_k (6,) and duty factor beta of a named gait (thesis 5.1).

    Raises:
        ValueError: for a name not in ``GAITS``.
    """
    if name not in _PRESETS:
        raise ValueError(f"unknown gait {name!r}; allowed: {', '.join(map(repr, GAITS))}")
    phases, duty = _PRESETS[name]
    return np.asarray(phases), duty


@dataclass(frozen=True)
class GaitParams(Validated):
    """Timing and shape of the gait; foot placement comes from the robot's `HexapodParams`.

    The stance radius zeta_r (5.5-5.6) and body offset zeta_z (5.7) are those of the home pose,
    ``PoseParams.foot_reach`` + ``BodyParams.hip_radius`` and ``-PoseParams.standing_height``
    (foot centre), see `nominal_foot_positions`. Fields that are JAX tracers (a parameter under
    ``jax.grad``) cannot be range-checked and are accepted as they are. The swing lasts
    (1 - beta) t_c: the wave (t_c / 6) needs t_c >= ~1.5 s to keep the joints under their 7.5 rad/s
    no-load speed at 0.1 m/s; the tripod at t_c = 1 s needs < 3.5 rad/s at 0.2 m/s.
    """

    cycle_time: float = param(
        1.0, unit="s", lo=0.1, hi=10.0, source="thesis 5.1", why="t_c; ~1-2 s on the real robot"
    )
    pattern: str = param("tripod", unit="", choices=GAITS, source="thesis 5.1", why="initial Phi_k preset")
    duty_factor: float = param(
        0.5, unit="-", lo=0.0, hi=1.0, lo_open=True, hi_open=True, source="thesis 5.1", why="initial beta"
    )
    step_height: float = param(
        0.03,
        unit="m",
        lo=0.0,
        hi=0.15,
        source="chosen",
        why="zeta_h; 64 tripod walkers at 0.12 m/s, 20 s: 0.03 m keeps roll/pitch within 0.034 rad, "
        "0.04 m saturates joint 2 more and peaks at 0.07 rad, 0.06 m at 0.14 rad",
    )
    command_time_constant: float = param(
        0.3, unit="s", lo=0.0, hi=10.0, lo_open=True, source="chosen", why="filter of (vx, vy, yaw_rate)"
    )
    transition_cycles: float = param(
        1.0,
        unit="cycle",
        lo=0.5,
        hi=20.0,
        source="chosen",
        why="Phi_k and beta blend time constant / t_c; >= 0.5: offsets move < 1 / t_c, phases advance",
    )
    min_swing_time: float = param(
        0.25,
        unit="s",
        lo=0.0,
        source="chosen",
        why="shortest swing (1 - beta) t_c allowed: the wave at t_c = 1 s (0.17 s) lifts and "
        "accelerates the feet faster than the joints follow (falls); t_c >= 1.5 s walks",
    )
    load_ramp: float = param(
        0.05,
        unit="cycle",
        lo=0.0,
        hi=0.5,
        lo_open=True,
        source="chosen",
        why="stance-weight ramps centred on the events (clipped to beta, 1 - beta); tripod sum 3",
    )

    phase_shift: tuple[float, float, float, float, float, float] = param(
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        unit="cycle",
        lo=-0.5,
        hi=0.5,
        source="chosen",
        why="added to the pattern's phase offsets Phi_k of legs 1-6 (eq. 5.1); 0: the preset. "
        "Gait tuning moves them",
    )

    def _check_relations(self) -> None:
        check_swing_time(self, self.duty_factor, f"GaitParams.pattern = {self.pattern!r}")
        if len(self.phase_shift) != 6:
            raise ValueError(
                f"GaitParams.phase_shift has {len(self.phase_shift)} values; allowed: 6 (legs 1-6)"
            )

    def phase_offsets(self, xp: Any = np) -> Any:
        """Phi_k (6,) of this gait: the pattern's preset plus ``phase_shift``, in [0, 1)."""
        return xp.mod(
            xp.asarray(gait_preset(self.pattern)[0]) + xp.stack([xp.asarray(v) for v in self.phase_shift]),
            1.0,
        )


def shortest_cycle_time(gait: GaitParams, pattern: str) -> float:
    """The shortest cycle time t_c at which the named preset swings for ``min_swing_time``."""
    return gait.min_swing_time / (1.0 - gait_preset(pattern)[1])


def check_swing_time(gait: GaitParams, duty_factor: Any, what: str) -> None:
    """Raises ValueError when the swing (1 - duty_factor) t_c is shorter than ``min_swing_time``
    (concrete values only: traced parameters pass)."""
    try:
        swing = (1.0 - float(duty_factor)) * float(gait.cycle_time)
    except TypeError:
        return
    if swing < gait.min_swing_time - 1e-12:
        need = gait.min_swing_time / (1.0 - float(duty_factor))
        raise ValueError(
            f"{what} with duty factor {float(duty_factor):.3f} swings for {swing:.3f} s at "
            f"GaitParams.cycle_time = {gait.cycle_time} s; allowed: cycle_time >= {need:.3f} s "
            f"(swing >= GaitParams.min_swing_time = {gait.min_swing_time} s)"
        )


class GaitCommand(NamedTuple):
    """What the gait should do: body velocity (vx, vy [m/s], yaw_rate [rad/s]) in the body
    frame (3,), requested phase offsets Phi_k (6,) and duty factor beta ()."""

    velocity: Any
    phases: Any
    duty_factor: Any


class GaitState(NamedTuple):
    """Gait state: global phase t/t_c mod 1 (), current (filtered) phase offsets Phi_k (6,),
    duty factor beta () and body velocity command (vx, vy, yaw_rate) (3,)."""

    phase: Any
    offsets: Any
    duty_factor: Any
    velocity: Any


class FootTargets(NamedTuple):
    """Foot-centre targets of the six legs: position, velocity, acceleration (6, 3) (time
    derivatives with the command held fixed), stance weight (6,) in [0, 1] (1 = stance),
    swing mask (6,) and leg phase psi_k (6,)."""

    position: Any
    velocity: Any
    acceleration: Any
    stance_weight: Any
    swing: Any
    leg_phase: Any


def gait_command(
    gait: GaitParams,
    vx: Any = 0.0,
    vy: Any = 0.0,
    yaw_rate: Any = 0.0,
    pattern: str | None = None,
    xp: Any = np,
) -> GaitCommand:
    """A command for the named gait (``None``: ``gait.pattern`` with ``gait.duty_factor``).

    Raises:
        ValueError: for an unknown pattern, or one whose swing at ``gait.cycle_time`` is shorter
        than ``gait.min_swing_time`` (see `check_swing_time`).
    """
    phases, duty = (gait.phase_offsets(xp), gait.duty_factor) if pattern is None else gait_preset(pattern)
    if pattern is not None:
        check_swing_time(gait, duty, f"gait_command pattern {pattern!r}")
    velocity = xp.stack([xp.asarray(v) for v in (vx, vy, yaw_rate)]) * 1.0
    return GaitCommand(velocity=velocity, phases=xp.asarray(phases), duty_factor=xp.asarray(duty))


def initial_state(gait: GaitParams, xp: Any = np) -> GaitState:
    """Standing start: phase 0, `GaitParams.phase_offsets`, ``gait.duty_factor``, zero velocity."""
    return GaitState(
        phase=xp.asarray(0.0),
        offsets=gait.phase_offsets(xp),
        duty_factor=xp.asarray(gait.duty_factor),
        velocity=xp.zeros(3),
    )


def gait_step(
    state: GaitState,
    command: GaitCommand,
    gait: GaitParams,
    robot_params: HexapodParams,
    dt: Any = None,
    xp: Any = np,
) -> GaitState:
    """Advances the gait by dt (default ``robot_params.sim.ctrl_dt``).

    The phase advances by dt / t_c (eq. 5.1-5.2). The velocity follows the command through a
    first-order filter (``command_time_constant``); offsets and duty factor follow theirs with
    time constant ``transition_cycles * t_c``, the offsets along the shorter way round the
    circle. The foot targets are continuous in all three, so changes need no stop (cf. ch. 8).

    Args:
        state: Current `GaitState`. command: The wanted `GaitCommand`. gait: Timing parameters.
        robot_params: The robot (for the default dt). dt: Time step [s]. xp: Array namespace.
    """
    dt = robot_params.sim.ctrl_dt if dt is None else dt
    t_c = gait.cycle_time
    a_vel = 1.0 - xp.exp(-dt / gait.command_time_constant)
    a_gait = 1.0 - xp.exp(-dt / (gait.transition_cycles * t_c))
    d_phase = command.phases - state.offsets
    d_phase = d_phase - xp.floor(d_phase + 0.5)  # wrapped to [-0.5, 0.5)
    return GaitState(
        phase=xp.mod(state.phase + dt / t_c, 1.0),
        offsets=xp.mod(state.offsets + a_gait * d_phase, 1.0),
        duty_factor=state.duty_factor + a_gait * (command.duty_factor - state.duty_factor),
        velocity=state.velocity + a_vel * (command.velocity - state.velocity),
    )


@numpy_constant
def nominal_foot_positions(robot_params: HexapodParams, xp: Any = np) -> Any:
    """Home foot centres p_k in the body frame (6, 3): radius zeta_r, height zeta_z (eq. 5.5-5.7)."""
    home = robot_params.home_foot_target(xp)
    rotated = xp.einsum("kij,j->ki", frames.leg_root_rotations(xp), home)
    return frames.leg_root_positions(robot_params, xp) + rotated


def _stance(tau: Any, nominal: Any, velocity: Any, xp: Any) -> Any:
    """Stance foot tau seconds after mid-stance: stacked position, velocity, acceleration (3, 6, 3).

    Exact solution of dp/dt = -(v + omega x p) with p(0) = p_k: the body-relative rotation
    R(-omega tau) about the instantaneous centre, written with sinc so omega = 0 is regular.
    """
    vx, vy, wz = velocity[0], velocity[1], velocity[2]
    phi = wz * tau
    c, s = xp.cos(phi), xp.sin(phi)
    g = xp.sinc(phi / np.pi)  # sin(phi) / phi
    f = xp.sin(0.5 * phi) * xp.sinc(0.5 * phi / np.pi)  # (1 - cos(phi)) / phi
    x0, y0, z0 = nominal[:, 0], nominal[:, 1], nominal[:, 2]
    x = c * x0 + s * y0 - tau * (g * vx + f * vy)
    y = c * y0 - s * x0 + tau * (f * vx - g * vy)
    vel_x, vel_y, zero = wz * y - vx, -wz * x - vy, 0.0 * x
    return xp.stack(
        [
            xp.stack([x, y, z0 + zero], axis=-1),
            xp.stack([vel_x, vel_y, zero], axis=-1),
            xp.stack([wz * vel_y, -wz * vel_x, zero], axis=-1),
        ]
    )


# Quintic Hermite basis on [0, 1]; rows: p(0), v(0), a(0), a(1), v(1), p(1); columns: u^0..u^5.
# fmt: off
_HERMITE5 = np.array([
    [1.0, 0.0, 0.0, -10.0, 15.0, -6.0], [0.0, 1.0, 0.0, -6.0, 8.0, -3.0],
    [0.0, 0.0, 0.5, -1.5, 1.5, -0.5], [0.0, 0.0, 0.0, 0.5, -1.0, 0.5],
    [0.0, 0.0, 0.0, -4.0, 7.0, -3.0], [0.0, 0.0, 0.0, 10.0, -15.0, 6.0],
])
# fmt: on


def _smoothstep(x: Any, xp: Any) -> Any:
    t = xp.clip(x, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def foot_targets(
    state: GaitState, gait: GaitParams, robot_params: HexapodParams, xp: Any = np
) -> FootTargets:
    """Foot targets in the body frame (eq. 5.1-5.7 generalized, see the module docstring).

    Stance (psi < beta): the arc of `_stance` at tau = (psi - beta/2) t_c. Swing, u = (psi - beta)
    / (1 - beta): quintic Hermite from the lift-off state (tau = +beta t_c / 2) to the touch-down
    state (tau = -beta t_c / 2) over (1 - beta) t_c, plus the lift zeta_h 64 u^3 (1 - u)^3 (peak
    zeta_h at u = 1/2; cf. the sine of 5.3-5.4). Stance weight: smoothstep ramps of width
    ``load_ramp`` (cycles) centred on touch-down and lift-off, 0.5 at the events.

    Args:
        state: `GaitState`. gait: `GaitParams`. robot_params: Robot (home pose). xp: Array namespace.

    Returns:
        `FootTargets` of the foot centres in the body frame.
    """
    nominal = nominal_foot_positions(robot_params, xp)
    t_c, beta, cmd = gait.cycle_time, state.duty_factor, state.velocity
    psi = xp.mod(state.phase - state.offsets, 1.0)  # eq. 5.1-5.2 in cycles
    swing = psi >= beta
    stance = _stance((psi - 0.5 * beta) * t_c, nominal, cmd, xp)
    (p0, v0, a0), (p1, v1, a1) = (
        _stance(0.5 * beta * t_c, nominal, cmd, xp),
        _stance(-0.5 * beta * t_c, nominal, cmd, xp),
    )
    t_sw = (1.0 - beta) * t_c
    u = xp.clip((psi - beta) / (1.0 - beta), 0.0, 1.0)
    one, zero, w = u**0, 0.0 * u, u * (1.0 - u)
    powers = xp.stack(  # u^0..u^5 and their first and second derivatives, (3, 6, 6 legs)
        [
            xp.stack([one, u, u**2, u**3, u**4, u**5]),
            xp.stack([zero, one, 2 * u, 3 * u**2, 4 * u**3, 5 * u**4]),
            xp.stack([zero, zero, 2 * one, 6 * u, 12 * u**2, 20 * u**3]),
        ]
    )
    knots = xp.stack([p0, t_sw * v0, t_sw**2 * a0, t_sw**2 * a1, t_sw * v1, p1])  # (6, 6 legs, 3)
    lift = gait.step_height * xp.stack(
        [64 * w**3, 192 * w**2 * (1 - 2 * u), 384 * w * ((1 - 2 * u) ** 2 - w)]
    )
    up = xp.asarray([0.0, 0.0, 1.0])
    per_u = xp.einsum("bi,dil,blc->dlc", xp.asarray(_HERMITE5), powers, knots) + lift[:, :, None] * up
    scale = xp.stack([one[0], 1.0 / t_sw, 1.0 / t_sw**2])  # d/dt = d/du / t_sw
    targets = xp.where(swing[None, :, None], per_u * scale[:, None, None], stance)
    ramp = xp.minimum(xp.minimum(gait.load_ramp, beta), 1.0 - beta)
    weight = _smoothstep((psi + 0.5 * ramp) / ramp, xp) * _smoothstep((beta - psi + 0.5 * ramp) / ramp, xp)
    weight = weight + _smoothstep((psi - 1.0 + 0.5 * ramp) / ramp, xp)
    return FootTargets(targets[0], targets[1], targets[2], weight, swing, psi)


def foot_targets_leg_frame(
    state: GaitState, gait: GaitParams, robot_params: HexapodParams, xp: Any = np
) -> FootTargets:
    """`foot_targets` in each leg's frame 0 (eq. 4.26 rotation), for `kinematics.inverse_kinematics`."""
    body = foot_targets(state, gait, robot_params, xp)
    relative = body.position - frames.leg_root_positions(robot_params, xp)
    return body._replace(
        position=frames.body_to_leg(relative, xp),
        velocity=frames.body_to_leg(body.velocity, xp),
        acceleration=frames.body_to_leg(body.acceleration, xp),
    )
