"""Force distribution over the legs on the ground (thesis section 4.4, eq. 4.17-4.24).

The body wrench W = [F; M] equals J_FM f for the stacked foot forces f (eq. 4.23); the
minimum-norm solution f = J_FM^+ W (eq. 4.24, the SVD pseudo-inverse of the thesis's Eigen
implementation, 6.2.2) spreads the load evenly. Legs off the ground get zero columns, so they
carry no force. Written once against an array namespace ``xp`` (numpy or jax.numpy).
"""

from __future__ import annotations

from typing import Any

import numpy as np


def skew(x: Any, xp: Any = np) -> Any:
    """The cross-product matrix of x, (..., 3) -> (..., 3, 3): skew(x) f = x x f (eq. 4.22)."""
    zero = xp.zeros_like(x[..., 0])
    rows = [
        xp.stack([zero, -x[..., 2], x[..., 1]], axis=-1),
        xp.stack([x[..., 2], zero, -x[..., 0]], axis=-1),
        xp.stack([-x[..., 1], x[..., 0], zero], axis=-1),
    ]
    return xp.stack(rows, axis=-2)


def wrench_matrix(foot_positions: Any, in_contact: Any, xp: Any = np) -> Any:
    """J_FM of eq. 4.23 for p = 6 legs, masked by contact: (..., 6, 3) feet -> (..., 6, 18).

    Args:
      foot_positions: foot positions x_k relative to the point the wrench is taken about
        (the body centre, eq. 4.18), (..., 6, 3).
      in_contact: (..., 6) booleans or weights; a leg in the air contributes zero columns.
      xp: array namespace.
    """
    w = xp.asarray(in_contact, dtype=foot_positions.dtype)[..., None, None]
    eye = xp.broadcast_to(xp.eye(3, dtype=foot_positions.dtype), foot_positions.shape[:-1] + (3, 3))
    blocks = xp.concatenate([eye, skew(foot_positions, xp)], axis=-2) * w  # (..., 6 legs, 6, 3)
    legs = [blocks[..., k, :, :] for k in range(foot_positions.shape[-2])]
    return xp.concatenate(legs, axis=-1)


def distribute_wrench(foot_positions: Any, in_contact: Any, wrench: Any, xp: Any = np) -> Any:
    """Foot forces f = J_FM^+ W (eq. 4.24), shape (..., 6, 3); zero for legs in the air.

    Args:
      foot_positions: (..., 6, 3) foot positions relative to the body centre.
      in_contact: (..., 6) contact flags.
      wrench: (..., 6) body wrench [F; M] the feet must provide (eq. 4.23).
      xp: array namespace.
    """
    j_fm = wrench_matrix(foot_positions, in_contact, xp)
    forces = xp.einsum("...ij,...j->...i", xp.linalg.pinv(j_fm), wrench)
    return forces.reshape(foot_positions.shape)
