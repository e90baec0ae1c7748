"""Analytic kinematics of one series-elastic hexapod leg (Willems 2011, sec. 4.1-4.2, app. A).

All functions are written once against an array namespace ``xp`` (``numpy`` by
default, ``jax.numpy`` for the JAX path). They use no value-dependent Python
branching and no in-place updates, so they are safe under ``jax.jit``,
``jax.vmap`` and ``jax.grad``. Angle arrays may carry leading batch dimensions;
their last axis has size 3.

Conventions (thesis, appendix A): joint-space coordinates are
``q = [theta1, theta2, vartheta3]`` where ``vartheta3 = theta2 + theta3`` is the
*dynamic* angle of the remotely (cable-) driven third link (eq. 4.3). Frame 0 is
the leg root at joint 1, ``z0`` up and ``x0`` radially outward.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

KNEE_UP = 1.0
"""``branch`` value for the standing ("knee up") IK solution, e.g. q = [0, 0, -pi/2]."""
KNEE_DOWN = -1.0
"""``branch`` value for the mirrored ("knee down") IK solution."""

_REACH_RTOL = 1e-12  # relative slack on the IK radicand, absorbs float round-off


@dataclass(frozen=True)
class LegGeometry:
    """Link lengths of one leg in meters (thesis Fig. 4.2b, eq. A.1-A.3).

    Attributes:
        a1: Coxa length, joint 1 to joint 2 (> 0).
        a2: Femur length, joint 2 to joint 3 / knee (> 0).
        a31: Tibia length along the x3 axis of frame 3 (> 0).
        a32: Foot offset along the y3 axis of frame 3 (>= 0).
    """

    a1: float
    a2: float
    a31: float
    a32: float

    def __post_init__(self) -> None:
        for name in ("a1", "a2", "a31", "a32"):
            value = getattr(self, name)
            strict = name != "a32"
            ok = np.isfinite(value) and (value > 0.0 if strict else value >= 0.0)
            if not ok:
                bound = "> 0 m" if strict else ">= 0 m"
                raise ValueError(f"LegGeometry.{name} = {value} m; allowed range: {bound}")


class IKResult(NamedTuple):
    """Result of :func:`inverse_kinematics`.

    Attributes:
        q: Joint angles ``[theta1, theta2, vartheta3]`` (dynamic convention), shape (..., 3).
        reachable: Boolean array, shape (...): target reachable and within joint limits.
    """

    q: Any
    reachable: Any


def dynamic_angles(theta: Any, xp: Any = np) -> Any:
    """Kinematic ``[theta1, theta2, theta3]`` -> dynamic ``[theta1, theta2, vartheta3]`` (eq. 4.3)."""
    theta = xp.asarray(theta)
    return xp.stack([theta[..., 0], theta[..., 1], theta[..., 1] + theta[..., 2]], axis=-1)


def kinematic_angles(q: Any, xp: Any = np) -> Any:
    """Dynamic ``[theta1, theta2, vartheta3]`` -> kinematic ``[theta1, theta2, theta3]`` (inverse of 4.3)."""
    q = xp.asarray(q)
    return xp.stack([q[..., 0], q[..., 1], q[..., 2] - q[..., 1]], axis=-1)


def foot_position(q: Any, geom: LegGeometry, xp: Any = np) -> Any:
    """Foot (tip) position in frame 0, eq. 4.6 / A.10.

    Args:
        q: Joint angles ``[theta1, theta2, vartheta3]`` (dynamic), shape (..., 3).
        geom: Leg link lengths.
        xp: Array namespace (``numpy`` or ``jax.numpy``).

    Returns:
        ``[x, y, z]``, shape (..., 3). ``q = 0`` gives ``[a1 + a2 + a31, 0, a32]`` (eq. 4.7).
    """
    q = xp.asarray(q)
    c1, s1 = xp.cos(q[..., 0]), xp.sin(q[..., 0])
    c2, s2 = xp.cos(q[..., 1]), xp.sin(q[..., 1])
    c3, s3 = xp.cos(q[..., 2]), xp.sin(q[..., 2])
    radial = geom.a1 + geom.a2 * c2 + geom.a31 * c3 - geom.a32 * s3
    z = geom.a2 * s2 + geom.a32 * c3 + geom.a31 * s3
    return xp.stack([c1 * radial, s1 * radial, z], axis=-1)


def foot_jacobian(q: Any, geom: LegGeometry, xp: Any = np) -> Any:
    """Linear-velocity Jacobian ``J_v = d foot_position / d q`` (top 3 rows of eq. 4.12).

    Args:
        q: Joint angles ``[theta1, theta2, vartheta3]`` (dynamic), shape (..., 3).
        geom: Leg link lengths.
        xp: Array namespace.

    Returns:
        Shape (..., 3, 3); columns correspond to ``theta1, theta2, vartheta3`` (eq. 4.10).
    """
    q = xp.asarray(q)
    c1, s1 = xp.cos(q[..., 0]), xp.sin(q[..., 0])
    c2, s2 = xp.cos(q[..., 1]), xp.sin(q[..., 1])
    c3, s3 = xp.cos(q[..., 2]), xp.sin(q[..., 2])
    tibia_x = geom.a31 * c3 - geom.a32 * s3  # a31 C3 - a32 S3
    tibia_z = geom.a32 * c3 + geom.a31 * s3  # a32 C3 + a31 S3
    radial = geom.a1 + geom.a2 * c2 + tibia_x
    zero = xp.zeros_like(c1)
    rows = [
        [-s1 * radial, -geom.a2 * c1 * s2, -c1 * tibia_z],
        [c1 * radial, -geom.a2 * s1 * s2, -s1 * tibia_z],
        [zero, geom.a2 * c2 + zero, tibia_x],
    ]
    return xp.stack([xp.stack(row, axis=-1) for row in rows], axis=-2)


def leg_jacobian(q: Any, geom: LegGeometry, xp: Any = np) -> Any:
    """Full geometric Jacobian ``[J_v; J_w]`` of eq. 4.12, shape (..., 6, 3).

    The angular rows are ``[0, 0, S1], [0, 0, -C1], [1, 0, 0]`` as printed in 4.12:
    column 1 is ``z0``, column 2 is zero (the cable-driven third link does not
    rotate with theta2, eq. 4.11) and column 3 is ``z2 = [S1, -C1, 0]`` (eq. A.13).
    """
    q = xp.asarray(q)
    c1, s1 = xp.cos(q[..., 0]), xp.sin(q[..., 0])
    zero, one = xp.zeros_like(c1), xp.ones_like(c1)
    angular = xp.stack(
        [
            xp.stack([zero, zero, s1], axis=-1),
            xp.stack([zero, zero, -c1], axis=-1),
            xp.stack([one, zero, zero], axis=-1),
        ],
        axis=-2,
    )
    return xp.concatenate([foot_jacobian(q, geom, xp=xp), angular], axis=-2)


def joint_torques_from_foot_force(q: Any, force: Any, geom: LegGeometry, xp: Any = np) -> Any:
    """Joint torques that balance a foot force, ``tau = J_v^T f`` (eq. 4.25).

    Args:
        q: Joint angles ``[theta1, theta2, vartheta3]`` (dynamic), shape (..., 3).
        force: Foot force expressed in frame 0, shape (..., 3).
        geom: Leg link lengths.
        xp: Array namespace.

    Returns:
        Torques conjugate to ``[theta1, theta2, vartheta3]``, shape (..., 3).
    """
    jac = foot_jacobian(q, geom, xp=xp)
    return xp.sum(jac * xp.asarray(force)[..., :, None], axis=-2)


def _safe_sqrt(x: Any, xp: Any) -> Any:
    """sqrt(max(x, 0)) with a finite gradient at and below 0 (double-where trick)."""
    positive = x > 0.0
    return xp.where(positive, xp.sqrt(xp.where(positive, x, 1.0)), 0.0)


def _wrap(angle: Any, xp: Any) -> Any:
    """Wrap an angle to (-pi, pi]."""
    return xp.arctan2(xp.sin(angle), xp.cos(angle))


def inverse_kinematics(
    p: Any,
    geom: LegGeometry,
    branch: Any = KNEE_UP,
    joint_lower: Any = None,
    joint_upper: Any = None,
    xp: Any = np,
) -> IKResult:
    """Closed-form inverse kinematics, eq. A.14-A.21.

    In the leg plane (radial coordinate ``u = x C1 + y S1 - a1 = -B`` and ``z``) the
    knee lies on the intersection of a circle of radius ``a2`` around joint 2 and a
    circle of radius ``a3`` (A.21) around the foot. Eliminating the knee gives
    ``A S2 + B C2 = D`` (A.17-A.19), solved by A.15; A.16 then gives the tibia
    direction. Every printed equation was checked numerically against eq. 4.6 and
    none needed a sign correction; note only that A.16 yields the *kinematic*
    ``theta3``, so the returned dynamic angle is ``vartheta3 = theta2 + theta3 =
    atan2(z - a2 S2, -B - a2 C2) - E``. Both angles are wrapped to (-pi, pi].
    A.14 picks the solution with the foot radially outward of joint 1 (``u + a1 > 0``).

    Args:
        p: Foot target ``[x, y, z]`` in frame 0, shape (..., 3).
        geom: Leg link lengths.
        branch: Sign of the square root in A.15, scalar or broadcastable to (...).
            ``KNEE_UP`` (+1) is the standing solution (femur about horizontal,
            tibia down, e.g. ``q = [0, 0, -pi/2]``): the foot lies below the femur
            line, i.e. ``theta3 + E`` in (-pi, 0). ``KNEE_DOWN`` (-1) mirrors the
            knee through the joint-2-to-foot line.
        joint_lower: Optional lower limits ``[theta1, theta2, vartheta3]``, shape (3,).
        joint_upper: Optional upper limits ``[theta1, theta2, vartheta3]``, shape (3,).
        xp: Array namespace.

    Returns:
        ``IKResult(q, reachable)``. For targets out of reach the radicand of A.15
        is clipped at 0, so ``q`` is the finite, fully stretched or folded pose
        pointing at the target, and ``reachable`` is False. A solution outside the
        joint limits is returned unclamped with ``reachable`` False.
    """
    p = xp.asarray(p)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    theta1 = xp.arctan2(y, x)  # A.14
    c1, s1 = xp.cos(theta1), xp.sin(theta1)
    a_coef = -z  # A.17
    b_coef = geom.a1 - (x * c1 + y * s1)  # A.18
    a3_sq = geom.a31**2 + geom.a32**2  # A.21 (squared)
    d_coef = (-(b_coef**2) + a3_sq - geom.a2**2 - z**2) / (2.0 * geom.a2)  # A.19
    e_offset = np.arctan2(geom.a32, geom.a31)  # A.20
    norm_sq = a_coef**2 + b_coef**2
    radicand = norm_sq - d_coef**2
    reachable = radicand >= -_REACH_RTOL * (norm_sq + a3_sq)
    root = branch * _safe_sqrt(radicand, xp)
    theta2 = _wrap(-xp.arctan2(b_coef, a_coef) + xp.arctan2(d_coef, root), xp)  # A.15
    c2, s2 = xp.cos(theta2), xp.sin(theta2)
    # A.16 gives theta3 = atan2(...) - theta2 - E; add theta2 back for vartheta3 (eq. 4.3).
    vartheta3 = _wrap(xp.arctan2(z - geom.a2 * s2, -b_coef - geom.a2 * c2) - e_offset, xp)
    q = xp.stack([theta1, theta2, vartheta3], axis=-1)
    if joint_lower is not None:
        reachable = reachable & xp.all(q >= xp.asarray(joint_lower), axis=-1)
    if joint_upper is not None:
        reachable = reachable & xp.all(q <= xp.asarray(joint_upper), axis=-1)
    return IKResult(q=q, reachable=reachable)
