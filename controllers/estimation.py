"""State estimation from the robot's own sensors: ground contact (6.2.3) and body height (6.1).

The robot has no foot sensors: contact is a virtual sensor on the joint-2 spring deflection
(encoder theta2 minus motor phi2), switched with hysteresis, plus a smooth weight between the two
thresholds for blending. The height averages the stance feet's depth below the body, rotated to
the world by the IMU's roll and pitch (eq. 6.1). Written once against an array namespace ``xp``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from hexapod_mjx.controllers.body_control import rotation_world_from_body
from hexapod_mjx.params import HexapodParams, Validated, param

_COUNT = 2 * np.pi / 4096  # one joint-encoder count (rad)


@dataclass(frozen=True)
class ContactParams(Validated):
    """Thresholds of the contact virtual sensor on the joint-2 spring deflection (rad)."""

    on_threshold: float = param(
        8 * _COUNT,
        unit="rad",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="8 encoder counts: ~2/3 of the 12-count standing deflection (0.0186 rad)",
    )
    off_threshold: float = param(
        3 * _COUNT,
        unit="rad",
        lo=0.0,
        source="chosen",
        why="3 counts: a 5-count hysteresis band above the quantization noise",
    )

    def _check_relations(self) -> None:
        if not self.off_threshold < self.on_threshold:
            raise ValueError(
                f"ContactParams.off_threshold = {self.off_threshold} rad must be < "
                f"ContactParams.on_threshold = {self.on_threshold} rad"
            )


class ContactState(NamedTuple):
    """Latched contact per leg (6,), 1.0 in contact, 0.0 in the air."""

    in_contact: Any


def init_contact(standing: bool = True, xp: Any = np) -> ContactState:
    """All six feet down (the robot starts standing) or all up."""
    return ContactState(in_contact=xp.full((6,), 1.0 if standing else 0.0))


def contact_update(state: ContactState, deflection: Any, params: ContactParams, xp: Any = np):
    """Hysteresis switch on the joint-2 deflection (6,); returns (state, smooth weight (6,))."""
    on = deflection > params.on_threshold
    off = deflection < params.off_threshold
    latched = xp.where(on, 1.0, xp.where(off, 0.0, state.in_contact))
    ramp = (deflection - params.off_threshold) / (params.on_threshold - params.off_threshold)
    weight = xp.clip(ramp, 0.0, 1.0)
    return ContactState(in_contact=latched), weight


def height_estimate(feet_body: Any, weights: Any, roll_pitch: Any, robot: HexapodParams, xp: Any = np):
    """Body (hip-plane) height above the floor, eq. 6.1, and whether any foot supports it.

    h = -(1/p) sum_k w_k [R_B^W (x_k - r_foot e_z)]_z over the stance legs; with no stance leg
    the thesis returns 0; here the estimate is flagged invalid instead.
    """
    rot = rotation_world_from_body(roll_pitch, xp)
    depth = xp.einsum("...ij,...kj->...ki", rot, feet_body)[..., 2] - robot.leg.foot_radius
    total = xp.sum(weights, axis=-1)
    valid = total > 1e-3
    height = -xp.sum(weights * depth, axis=-1) / xp.maximum(total, 1e-3)
    return xp.where(valid, height, 0.0), valid
