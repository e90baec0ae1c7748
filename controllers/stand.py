"""Holding the home pose: motor-side PD on the motor encoders plus static feed-forward.

The feed-forward is the thesis's statics: the weight is shared by the six feet through the
pseudo-inverse force distribution (eq. 4.24), each foot force becomes joint torques through the
Jacobian transpose (eq. 4.25 with the body-to-leg rotation of eq. 4.26), and the motor is set
back by the spring deflection tau / k_s (eq. 4.14), so the joints, not the motors, sit at the home
angles and the body settles at `PoseParams.standing_height`. Currents follow eq. 7.7.
Written against an array namespace ``xp``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from hexapod_mjx import actuator, frames
from hexapod_mjx.controllers import body_control
from hexapod_mjx.controllers.force_distribution import distribute_wrench
from hexapod_mjx.params import HexapodParams, Validated, param


@dataclass(frozen=True)
class HoldGains(Validated):
    """Motor-side PD gains at the joint side (torque per motor angle error)."""

    kp: float = param(
        30.0,
        unit="N m/rad",
        lo=0.0,
        source="chosen",
        why="motor loop ~30 rad/s with the 0.034 kg m^2 armature: stable with the 9 ms delay",
    )
    kd: float = param(1.0, unit="N m s/rad", lo=0.0, source="chosen", why="damping ratio ~0.5")


class HoldReference(NamedTuple):
    """Motor angle references and feed-forward torques of the home pose, (18,) leg-major."""

    motor_angle: Any
    feedforward_torque: Any
    joint_torque: Any  # static joint torques J^T f (eq. 4.25), = spring torque k_s * deflection


def home_hold_reference(params: HexapodParams, xp: Any = np) -> HoldReference:
    """The static hold of the home pose on flat ground with all six feet down."""
    q = xp.broadcast_to(xp.asarray(params.home_dynamic_angles()), (6, 3))
    zero = xp.zeros(())
    level = xp.zeros(2)
    # eq. 7.5 at rest: only the weight; shared by the six feet (eq. 4.24)
    wrench = body_control.body_wrench(
        zero, zero, level, level, level, zero, params.total_mass, body_control.BodyControlParams(), xp
    )
    forces = distribute_wrench(
        frames.foot_positions_in_body(q, params, xp), xp.ones(6, dtype=bool), wrench, xp
    )
    motor_torque = body_control.stance_motor_torques(q, forces, level, params, xp)  # eq. 4.25-4.26
    stiffness = xp.asarray(params.actuator.spring_stiffness)
    deflection = -motor_torque / stiffness  # eq. 4.14: q - phi = tau / k_s
    return HoldReference(
        motor_angle=(q - deflection).reshape(-1),
        feedforward_torque=motor_torque.reshape(-1),
        joint_torque=(-motor_torque).reshape(-1),
    )


def hold_current(
    motor_angle: Any, motor_velocity: Any, ref: HoldReference, gains: HoldGains, params: HexapodParams
) -> Any:
    """Motor currents (A) holding the reference: I = (tau_ff + kp e - kd phi') / (eta k_t n)."""
    torque = ref.feedforward_torque + gains.kp * (ref.motor_angle - motor_angle) - gains.kd * motor_velocity
    return actuator.current_for_torque(torque, params.actuator)
