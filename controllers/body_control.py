"""Virtual-model body control (thesis 7.2): virtual springs and dampers on the body.

Eq. 7.5 puts springs and dampers on height h, roll alpha and pitch beta, plus the weight; eq. 7.6
adds dampers on the planar velocities and yaw rate. The sum is the wrench W (world frame) the
stance feet must provide, distributed by `force_distribution` (eq. 4.24) and turned into motor
torques by the Jacobian transpose with the world-to-body and body-to-leg rotations (eq. 4.25-4.26).
Written once against an array namespace ``xp``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from hexapod_mjx import frames, kinematics
from hexapod_mjx.constants import GRAVITY
from hexapod_mjx.params import HexapodParams, Validated, param


@dataclass(frozen=True)
class BodyControlParams(Validated):
    """Virtual spring/damper constants of eq. 7.5 and 7.6 (positive; signs are in the equations)."""

    k_height: float = param(
        3000.0, unit="N/m", lo=0.0, source="chosen", why="~2.8 Hz vertical mode of the 9.48 kg body"
    )
    b_height: float = param(
        150.0, unit="N s/m", lo=0.0, source="chosen", why="damping ratio ~0.45 of that mode"
    )
    k_roll_pitch: float = param(
        100.0,
        unit="N m/rad",
        lo=0.0,
        source="chosen",
        why="~5 Hz roll/pitch mode (inertia ~0.1 kg m^2); 40 let 4 of 64 tripod walkers pitch past 0.05 rad",
    )
    b_roll_pitch: float = param(
        5.0, unit="N m s/rad", lo=0.0, source="chosen", why="damping ratio ~0.8 of that mode"
    )
    b_velocity: float = param(
        0.0,
        unit="N s/m",
        lo=0.0,
        source="thesis 7.3",
        why="eq. 7.6 planar velocity dampers; 0: the thesis's walking mode does not use them",
    )
    b_yaw: float = param(0.0, unit="N m s/rad", lo=0.0, source="thesis 7.3", why="eq. 7.6 yaw damper; off")


def body_wrench(
    height_error: Any,
    height_rate: Any,
    roll_pitch_error: Any,
    roll_pitch_rate: Any,
    velocity_error: Any,
    yaw_rate_error: Any,
    mass: float,
    gains: BodyControlParams,
    xp: Any = np,
) -> Any:
    """The body wrench [F; M] (world frame, about the body centre) of eq. 7.5 + 7.6, shape (..., 6).

    Args:
      height_error: h_d - h (m), (...).
      height_rate: dh/dt (m/s), (...).
      roll_pitch_error: (alpha_d - alpha, beta_d - beta) (rad), (..., 2).
      roll_pitch_rate: (alpha', beta') (rad/s), (..., 2).
      velocity_error: (x'_d - x', y'_d - y') (m/s), (..., 2).
      yaw_rate_error: gamma'_d - gamma' (rad/s), (...).
      mass: the robot mass carried by the legs (kg), for the weight term of eq. 7.5.
      gains: spring and damper constants.
      xp: array namespace.
    """
    force_z = gains.k_height * height_error - gains.b_height * height_rate + mass * GRAVITY
    moment = gains.k_roll_pitch * roll_pitch_error - gains.b_roll_pitch * roll_pitch_rate
    planar = gains.b_velocity * velocity_error
    yaw = gains.b_yaw * yaw_rate_error
    return xp.concatenate([planar, force_z[..., None], moment, yaw[..., None]], axis=-1)


def rotation_world_from_body(roll_pitch: Any, xp: Any = np) -> Any:
    """R_B^W for roll alpha about x and pitch beta about y (yaw 0: the controller is heading-free)."""
    a, b = roll_pitch[..., 0], roll_pitch[..., 1]
    ca, sa, cb, sb = xp.cos(a), xp.sin(a), xp.cos(b), xp.sin(b)
    zero = xp.zeros_like(a)
    rows = [
        xp.stack([cb, sa * sb, ca * sb], -1),
        xp.stack([zero, ca, -sa], -1),
        xp.stack([-sb, sa * cb, ca * cb], -1),
    ]
    return xp.stack(rows, axis=-2)  # R_y(beta) @ R_x(alpha)


def stance_motor_torques(
    q: Any, foot_forces_world: Any, roll_pitch: Any, params: HexapodParams, xp: Any = np
) -> Any:
    """Motor torques (..., 6, 3) that make the feet push the ground reaction f (eq. 4.25-4.26).

    The ground must push foot k with f_k (world frame); the leg's joints must therefore hold
    tau_k = -J^T R_{0,k}^B^T R_B^W^T f_k, the torque the motors supply through the springs.
    """
    rot = rotation_world_from_body(roll_pitch, xp)
    f_body = xp.einsum("...ji,...kj->...ki", rot, foot_forces_world)  # R_B^W^T f
    f_leg = frames.body_to_leg(f_body, xp)
    return -kinematics.joint_torques_from_foot_force(q, f_leg, params.leg.geometry, xp)
