"""Force distribution over the legs on the ground (thesis section 4.4, eq. 4.17-4.24).

The body wrench W = [F; M] equals J_FM f for the stacked foot forces f (eq. 4.23); the thesis
takes the minimum-norm f = J_FM^+ W (eq. 4.24, SVD in its Eigen code, 6.2.2). Extensions for a
smooth swing/stance hand-over and the "additional constraints" 4.4 mentions:

* `distribute_wrench_weighted`: leg weights w_k in [0, 1]; argmin sum_k |f_k|^2 / w_k s.t.
  J_FM f = W, Tikhonov-regularized so w = 0 legs and rank-deficient stance sets stay finite.
* `distribute_wrench_friction`: that cost as a penalty next to ||J_FM f - W||^2, every foot force
  in its friction cone; fixed-iteration ADMM warm-started from the weighted solution.

Moment rows are divided by the RMS foot distance ell (N m -> N): J J^T is better conditioned
(~10 instead of ~30 for six feet) and the constrained minimum-norm solution does not change.
Written once against an array namespace ``xp`` (numpy or jax.numpy), no value-dependent Python
branching, fixed iteration counts: jit, vmap and grad apply. `fixed_loop` runs iterations as
``lax.fori_loop`` under jax.numpy (compiles in ~1 s, unrolled ~10 s) and as a Python loop else.
"""

from __future__ import annotations

from collections.abc import Callable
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
        (the body centre, eq. 4.18), (..., 6, 3), in the frame of the wrench.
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

    Computed by `distribute_wrench_weighted` (a 6 x 6 solve, differentiable where the SVD of a
    symmetric stance is not), so in_contact may be weights in [0, 1]; equal to the pseudo-inverse
    for >= 3 non-collinear stance feet (relative 1e-11).

    Args:
      foot_positions: (..., 6, 3) foot positions relative to the body centre.
      in_contact: (..., 6) contact flags or weights.
      wrench: (..., 6) body wrench [F; M] the feet must provide (eq. 4.23).
      xp: array namespace.
    """
    return distribute_wrench_weighted(foot_positions, in_contact, wrench, xp=xp)


def fixed_loop(n: int, body: Callable[[Any], Any], carry: Any, xp: Any = np) -> Any:
    """carry = body(carry) n times: ``lax.fori_loop`` (static trip count, reverse-differentiable)
    under jax.numpy, a Python loop otherwise; the one place the namespace is inspected."""
    if getattr(xp, "__name__", "") == "jax.numpy":
        from jax import lax

        return lax.fori_loop(0, n, lambda _, c: body(c), carry)
    for _ in range(n):
        carry = body(carry)
    return carry


def _matvec(a: Any, v: Any, xp: Any) -> Any:
    return xp.einsum("...ij,...j->...i", a, v)


def _rmatvec(a: Any, v: Any, xp: Any) -> Any:
    return xp.einsum("...ij,...i->...j", a, v)


def _scaled_system(foot_positions: Any, weights: Any, wrench: Any, xp: Any) -> tuple[Any, Any, Any]:
    """S J_FM (all legs, unmasked), weights and S W, S = diag(1, 1, 1, 1/ell, 1/ell, 1/ell), broadcast."""
    ell = xp.sqrt(xp.mean(xp.sum(foot_positions**2, axis=-1), axis=-1) + 1e-12)[..., None]
    scale = xp.concatenate([xp.ones_like(ell)] * 3 + [1 / ell] * 3, axis=-1)
    js = wrench_matrix(foot_positions, xp.ones(foot_positions.shape[:-1]), xp) * scale[..., :, None]
    w, ws = xp.asarray(weights, dtype=js.dtype), xp.asarray(wrench, dtype=js.dtype) * scale
    batch = np.broadcast_shapes(js.shape[:-2], w.shape[:-1], ws.shape[:-1])
    bc = xp.broadcast_to
    return bc(js, batch + (6, 18)), bc(w, batch + (6,)), bc(ws, batch + (6,))


def _regularization(js: Any, w: Any, rcond: float | None, xp: Any) -> Any:
    """eps = rcond (tr(S J D J^T S) / 6 + 1e-9); rcond None: 100 x the dtype's machine epsilon."""
    rcond = 100 * float(np.finfo(js.dtype).eps) if rcond is None else rcond
    block_sq = xp.sum(xp.sum(js * js, axis=-2).reshape(js.shape[:-2] + (6, 3)), axis=-1)  # |J_k|_F^2
    return rcond * (xp.sum(w * block_sq, axis=-1) / 6 + 1e-9)


def _safe_sqrt(x: Any, xp: Any) -> Any:
    """sqrt(max(x, 0)) with a zero (not infinite) gradient at 0 (double-where)."""
    positive = x > 0
    return xp.where(positive, xp.sqrt(xp.where(positive, x, 1.0)), 0.0)


def _safe_norm(v: Any, xp: Any) -> Any:
    """|v| over the last axis with a finite gradient at v = 0."""
    return _safe_sqrt(xp.sum(v * v, axis=-1), xp)


def _weighted_solve(js: Any, w: Any, ws: Any, reg: Any, xp: Any) -> Any:
    """argmin ||js f - ws||^2 + reg sum_k |f_k|^2 / w_k = D js^T (js D js^T + reg I)^-1 ws, (..., 18).

    With A = js D^1/2, QR of the stacked [A^T; reg^1/2 I] = Q R gives A A^T + reg I = R^T R and
    the solution D^1/2 Q_top R^-T ws: no normal equations, so a wrench component the feet cannot
    reach (rank-deficient set) is amplified by eps_mach / reg^1/2, not eps_mach / reg.
    """
    root = xp.repeat(_safe_sqrt(w, xp), 3, axis=-1)  # D^1/2, zero gradient at w = 0
    eye = xp.broadcast_to(xp.eye(6, dtype=js.dtype), js.shape[:-2] + (6, 6))
    stacked = xp.concatenate(
        [xp.swapaxes(js * root[..., None, :], -1, -2), xp.sqrt(reg)[..., None, None] * eye], -2
    )
    q, r = xp.linalg.qr(stacked)
    return root * _matvec(q[..., :18, :], xp.linalg.solve(xp.swapaxes(r, -1, -2), ws[..., None])[..., 0], xp)


def distribute_wrench_weighted(
    foot_positions: Any, weights: Any, wrench: Any, rcond: float | None = None, xp: Any = np
) -> Any:
    """Weighted minimum-norm forces: argmin sum_k |f_k|^2 / w_k s.t. J_FM f = W (eq. 4.23), (..., 6, 3).

    f = D J^T (J D J^T + eps I)^-1 W, D = diag(w_k), J and W moment-scaled: the exact minimizer of
    ||J f - W||^2 + eps sum_k |f_k|^2 / w_k, eps = rcond (tr(J D J^T) / 6 + 1e-9). Finite always:
    w = 0 legs carry exactly zero, all-zero weights give f = 0, rank-deficient stance sets (two or
    collinear feet) the least-squares solution in the scaled metric. Smooth (rational) in w >= 0.
    For w in {0, 1} and >= 3 non-collinear stance feet it is J_FM^+ W (eq. 4.24) to a relative
    ~eps / lambda_min(J D J^T), ~1e-11 in float64. Lifting a foot whose loss leaves a
    rank-deficient set hands over only near w ~ eps: the other feet cannot carry the wrench.

    Args:
      foot_positions: (..., 6, 3) foot positions relative to the body centre (frame of W).
      weights: (..., 6) leg weights in [0, 1] (booleans allowed): 1 stance, 0 swing.
      wrench: (..., 6) body wrench [F; M].
      rcond: relative regularization; None: 100 x the machine epsilon of the dtype.
      xp: array namespace.
    """
    js, w, ws = _scaled_system(foot_positions, weights, wrench, xp)
    return _weighted_solve(js, w, ws, _regularization(js, w, rcond, xp), xp).reshape(w.shape + (3,))


def project_friction_cone(forces: Any, mu: Any, normal: Any, f_min: Any = 0.0, xp: Any = np) -> Any:
    """Euclidean projection of forces (..., 3) onto {|f_t| <= mu f_n, f_n >= f_min}, f_n = f . n.

    Onto the second-order cone: unchanged inside, 0 in the polar cone, else onto the ray
    f_n = (f_n + mu |f_t|) / (1 + mu^2), |f_t| = mu f_n. If that violates f_n >= f_min (>= 0), the
    projection lies on the plane f_n = f_min: the tangential part clipped to mu f_min.
    """
    n = xp.asarray(normal, dtype=forces.dtype)
    n = n / xp.sqrt(xp.sum(n * n, axis=-1, keepdims=True))
    fn = xp.sum(forces * n, axis=-1)
    ft = forces - fn[..., None] * n
    nt = _safe_norm(ft, xp)
    unit_t = ft / xp.where(nt > 0, nt, 1.0)[..., None]
    s = xp.maximum((fn + mu * nt) / (1 + mu * mu), 0.0)
    inside = nt <= mu * fn
    pn, pt = xp.where(inside, fn, s), xp.where(inside, nt, mu * s)
    low = pn < f_min
    pn, pt = xp.where(low, f_min, pn), xp.where(low, xp.minimum(nt, mu * f_min), pt)
    return pn[..., None] * n + pt[..., None] * unit_t


def distribute_wrench_friction(
    foot_positions: Any,
    weights: Any,
    wrench: Any,
    mu: Any,
    normal: Any = (0.0, 0.0, 1.0),
    iterations: int = 200,
    f_min: float = 0.0,
    rcond: float | None = None,
    rho: float = 0.3,
    relax: float = 1.6,
    xp: Any = np,
) -> Any:
    """Foot forces inside the friction cones that best produce W, (..., 6, 3).

    Minimizes ||J f - W||^2 + eps sum_k |f_k|^2 / w_k (J, W moment-scaled, eps of
    `distribute_wrench_weighted`) s.t. |f_t,k| <= mu f_n,k and f_n,k >= f_min w_k, f_n = f . normal
    (the ground reaction on the foot). Over-relaxed ADMM on f = z, z in the cones: the f-step is a
    direct solve (Woodbury, a 6 x 6 inverse formed once), so the ill-conditioned least squares does
    not slow it (FISTA still left 1e-3 relative residual after 1000 steps); the z-step is
    `project_friction_cone`. w = 0 legs get exactly zero force. It starts from the projected
    weighted solution and returns z: every output lies in the cones, and a weighted solution
    already inside them is a fixed point (returned unchanged). Accepted residual, 200 iterations,
    float64 (tests/test_force_distribution.py): cone-admissible wrenches median 1e-14 relative,
    worst 3e-8 of 300; others are met in least squares, median 1e-10 |W| above the optimal
    residual, worst ~1e-3 |W| of 84 (near-degenerate optima with unloaded feet).

    Args:
      foot_positions, weights, wrench: as in `distribute_wrench_weighted`.
      mu: friction coefficient, scalar or (..., 6).
      normal: ground normal, (3,) or (..., 6, 3), same frame.
      iterations: fixed number of ADMM steps.
      f_min: minimum normal force of a w = 1 leg (N); a leg of weight w gets f_min w.
      rcond: relative regularization (see `distribute_wrench_weighted`).
      rho: ADMM penalty, in the scaled units (0.3: best worst case of 0.1-1 in the tests' cases).
      relax: over-relaxation factor in (0, 2).
      xp: array namespace.
    """
    js, w, ws = _scaled_system(foot_positions, weights, wrench, xp)
    mu = xp.broadcast_to(xp.asarray(mu, dtype=js.dtype), w.shape)
    shape, flat = js.shape[:-2] + (6, 3), js.shape[:-2] + (18,)
    reg = _regularization(js, w, rcond, xp)
    e = xp.repeat(w / (2 * reg[..., None] + rho * w), 3, axis=-1)  # (2 eps D^-1 + rho I)^-1
    k = 0.5 * xp.eye(6, dtype=js.dtype) + xp.einsum("...ik,...jk->...ij", js * e[..., None, :], js)
    k_inv = xp.linalg.solve(k, xp.broadcast_to(xp.eye(6, dtype=js.dtype), k.shape))
    b = 2 * _rmatvec(js, ws, xp)

    def cone(v: Any) -> Any:
        return project_friction_cone(v.reshape(shape), mu, normal, f_min * w, xp).reshape(flat)

    def step(carry: tuple[Any, Any]) -> tuple[Any, Any]:
        z, u = carry
        r = e * (b + rho * (z - u))  # f-step: argmin of the cost + rho/2 |f - z + u|^2
        f = r - e * _rmatvec(js, _matvec(k_inv, _matvec(js, r, xp), xp), xp)
        f = relax * f + (1 - relax) * z
        z_new = cone(f + u)
        return z_new, u + f - z_new

    z0 = cone(_weighted_solve(js, w, ws, reg, xp))
    z, _ = fixed_loop(iterations, step, (z0, xp.zeros_like(z0)), xp)
    return z.reshape(shape)
