"""Leg root frames on the body: the rotation R^B_{0,k} and origin of each leg's frame 0 (eq. 4.26).

Leg k's root lies on the hip circle at angle (k-1) pi/3 (eq. 5.5), its x axis radially outward,
z up. Written against an array namespace ``xp``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hexapod_mjx import constants as C
from hexapod_mjx import kinematics
from hexapod_mjx.memo import numpy_constant
from hexapod_mjx.params import HexapodParams


@numpy_constant
def leg_root_rotations(xp: Any = np) -> Any:
    """R^B_{0,k}: leg frame 0 -> body frame, a rotation about z by the leg angle, (6, 3, 3)."""
    angles = xp.asarray(C.LEG_ANGLES)
    c, s = xp.cos(angles), xp.sin(angles)
    zero, one = xp.zeros_like(c), xp.ones_like(c)
    rows = [xp.stack([c, -s, zero], -1), xp.stack([s, c, zero], -1), xp.stack([zero, zero, one], -1)]
    return xp.stack(rows, axis=-2)


@numpy_constant
def leg_root_positions(params: HexapodParams, xp: Any = np) -> Any:
    """Origins of the leg frames 0 in the body frame (on the hip plane), (6, 3)."""
    angles = xp.asarray(C.LEG_ANGLES)
    r = params.body.hip_radius
    return xp.stack([r * xp.cos(angles), r * xp.sin(angles), xp.zeros_like(angles)], axis=-1)


def foot_positions_in_body(q: Any, params: HexapodParams, xp: Any = np) -> Any:
    """Foot centres in the body frame for dynamic joint angles q (..., 6, 3) (eq. 4.6 per leg)."""
    local = kinematics.foot_position(q, params.leg.geometry, xp=xp)
    return xp.einsum("kij,...kj->...ki", leg_root_rotations(xp), local) + leg_root_positions(params, xp)


def body_to_leg(vectors: Any, xp: Any = np) -> Any:
    """Rotates per-leg body-frame vectors (..., 6, 3) into each leg's frame 0 (R^B_{0,k}^T)."""
    return xp.einsum("kji,...kj->...ki", leg_root_rotations(xp), vectors)
