"""State estimation from the robot's own sensors (thesis 6.2.3): ground contact and body height.

Ground contact: the robot has no force or touch sensors, so a virtual sensor compares the joint
and motor encoders of joint 2. The spring deflection q_2 - phi_2 (eq. 4.14) is the torque the
leg carries over k_s; on the ground it is positive (+0.0186 rad, 12 joint-encoder counts, with
all six feet down at the home pose; about twice that in a tripod), hanging in the air slightly
negative (-1.7 mrad: the leg's own weight). Where the thesis uses one threshold, a hysteresis band
keeps the flag from chattering on encoder quantization (a reading is off by up to half a joint
count plus half a motor count, 1.9 mrad, so 3.7 mrad peak to peak); a ramp across the band gives
a continuous contact weight for blending (`force_distribution.distribute_wrench_weighted`).

Height (eq. 6.1): on flat ground, minus the weighted mean world-z of the stance feet's lowest
points relative to the body, with R_B^W from the IMU roll and pitch (yaw does not change a z
component) and the feet from forward kinematics of the joint encoders.

Written once against an array namespace ``xp`` (numpy or jax.numpy), no value-dependent Python
branching: jit, vmap and grad safe. Arrays are leg-major as in `hexapod_mjx.sim.Readings`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from hexapod_mjx import constants as C
from hexapod_mjx import frames, kinematics
from hexapod_mjx.controllers.body_control import rotation_world_from_body
from hexapod_mjx.params import HexapodParams, Validated, param

JOINT_COUNT = 2 * math.pi / 4096  # one joint-encoder count (SensorParams.joint_encoder_counts)


@dataclass(frozen=True)
class ContactParams(Validated):
    """Hysteresis thresholds on the joint-2 spring deflection q_2 - phi_2 (6.2.3 virtual sensor)."""

    on_threshold: float = param(
        8 * JOINT_COUNT,
        unit="rad",
        lo=0.0,
        hi=0.2,
        lo_open=True,
        source="chosen",
        why="8 joint counts (12.3 mrad): 2/3 of the 12-count (18.6 mrad) deflection of a foot "
        "carrying its even share of the weight at the home pose",
    )
    off_threshold: float = param(
        3 * JOINT_COUNT,
        unit="rad",
        lo=0.0,
        hi=0.2,
        source="chosen",
        why="3 joint counts (4.6 mrad): above the hanging leg (-1.7 mrad) plus the 1.9 mrad reading "
        "error; the 5-count (7.7 mrad) band is twice the 3.7 mrad peak-to-peak quantization",
    )

    def _check_relations(self) -> None:
        if not self.off_threshold < self.on_threshold:
            raise ValueError(
                f"ContactParams.off_threshold = {self.off_threshold} rad; allowed range: "
                f"< ContactParams.on_threshold = {self.on_threshold} rad"
            )


class ContactState(NamedTuple):
    """The virtual contact sensor's memory, a pytree: (..., 6) booleans, True = on the ground."""

    in_contact: Any


class HeightEstimate(NamedTuple):
    """Eq. 6.1: height (...) in m, and valid (...), False where no leg is on the ground (height 0)."""

    height: Any
    valid: Any


def joint2_deflection(joint_angle: Any, motor_angle: Any, xp: Any = np) -> Any:
    """Spring deflection q_2 - phi_2 per leg, (..., 18) encoder readings -> (..., 6) rad.

    Joint 2 is the same in the kinematic and dynamic conventions (eq. 4.3), so the readings
    subtract directly.
    """
    legs = joint_angle.shape[:-1] + (C.NUM_LEGS, C.JOINTS_PER_LEG)
    return xp.reshape(joint_angle, legs)[..., 1] - xp.reshape(motor_angle, legs)[..., 1]


def init_contact(standing: bool = True, xp: Any = np, batch_shape: tuple[int, ...] = ()) -> ContactState:
    """Sensor memory with all six feet down (the robot starts standing) or all up."""
    return ContactState(in_contact=xp.full(tuple(batch_shape) + (C.NUM_LEGS,), bool(standing)))


def contact_weight(deflection: Any, params: ContactParams, xp: Any = np) -> Any:
    """Continuous contact weight in [0, 1]: 0 below off_threshold, 1 above on_threshold, linear between.

    Memoryless (no hysteresis), hence continuous in the deflection, for a smooth force hand-over.
    """
    ramp = (xp.asarray(deflection) - params.off_threshold) / (params.on_threshold - params.off_threshold)
    return xp.clip(ramp, 0.0, 1.0)


def contact_update(
    state: ContactState, deflection: Any, params: ContactParams, xp: Any = np
) -> tuple[ContactState, Any]:
    """One sample of the virtual sensor: the new state and the smooth `contact_weight`, (..., 6).

    Off -> on when d > on_threshold, on -> off when d < off_threshold; in between the previous
    state holds, so noise smaller than the band cannot chatter.
    """
    d = xp.asarray(deflection)
    latched = xp.where(state.in_contact, d >= params.off_threshold, d > params.on_threshold)
    return ContactState(in_contact=latched), contact_weight(d, params, xp)


def height_estimate(
    feet_body: Any, weights: Any, roll_pitch: Any, robot: HexapodParams, xp: Any = np, delta_z: float = 0.0
) -> HeightEstimate:
    """Body height above flat ground from the stance feet, eq. 6.1, contact-weighted.

    h = sum_i w_i (r - [R_B^W (x_i + dz)]_z) / sum_i w_i, with x_i the foot-sphere centre in the
    body frame, r the foot radius (the sphere touches the ground r below its centre in world z)
    and dz = (0, 0, delta_z). R_B^W = R_y(pitch) R_x(roll), yaw 0 (yaw leaves the z row alone).
    With delta_z = 0 it is the height of the body-frame origin, the hip plane (as
    `PoseParams.standing_height`); the thesis's Delta z, the distance from the body frame to the
    body bottom, gives the bottom's height. With no weight on the ground h = 0, as in the
    thesis, and valid is False.

    Args:
      feet_body: (..., 6, 3) foot-sphere centres in the body frame (`feet_from_encoders`).
      weights: (..., 6) contact flags or weights (e.g. `contact_weight`).
      roll_pitch: (..., 2) IMU roll and pitch (rad).
      robot: the robot (foot radius).
      xp: array namespace.
      delta_z: the body-frame offset Delta z of eq. 6.1, along the body z axis (m).
    """
    rot_z = rotation_world_from_body(xp.asarray(roll_pitch), xp)[..., 2, :]  # z row of R_B^W
    shifted = feet_body + xp.asarray([0.0, 0.0, delta_z], dtype=feet_body.dtype)
    depth = xp.einsum("...j,...kj->...k", rot_z, shifted) - robot.leg.foot_radius  # ground point
    w = xp.asarray(weights, dtype=feet_body.dtype)
    total = xp.sum(w, axis=-1)
    valid = total > 0
    height = -xp.sum(w * depth, axis=-1) / xp.where(valid, total, 1.0)
    return HeightEstimate(height=xp.where(valid, height, 0.0), valid=valid)


def feet_from_encoders(joint_angle: Any, robot: HexapodParams, xp: Any = np) -> Any:
    """Foot-sphere centres in the body frame (..., 6, 3) from (..., 18) kinematic encoder angles.

    Converts [theta1, theta2, theta3] to the dynamic [theta1, theta2, vartheta3] (eq. 4.3) and
    applies the forward kinematics (eq. 4.6) and the leg-root frames.
    """
    theta = xp.reshape(joint_angle, joint_angle.shape[:-1] + (C.NUM_LEGS, C.JOINTS_PER_LEG))
    return frames.foot_positions_in_body(kinematics.dynamic_angles(theta, xp), robot, xp)
