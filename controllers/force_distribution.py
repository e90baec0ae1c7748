"""Force distribution over the legs on the ground (thesis section 4.4, eq. 4.17-4.24).

The body wrench W = [F; M] equals J_FM f for the stacked foot forces f (eq. 4.23). The thesis
takes the minimum-norm solution f = J_FM^+ W (eq. 4.24, the SVD pseudo-inverse of its Eigen
implementation, 6.2.2), which spreads the load evenly; legs off the ground get zero columns.

Two extensions, for a smooth swing/stance hand-over and for the "additional constraints" that
4.4 mentions:

* `distribute_wrench_weighted`: per-leg weights w_k in [0, 1] (1 stance, 0 swing); minimizes
  sum_k |f_k|^2 / w_k subject to J_FM f = W, i.e. f = D J^T (J D J^T)^-1 W with D = diag(w),
  regularized (Tikhonov) so that w = 0 legs and rank-deficient stance sets stay finite.
* `distribute_wrench_friction`: the same cost as a penalty next to ||J_FM f - W||^2, with every
  foot force in its friction cone, solved by a fixed number of ADMM steps warm-started from the
  weighted solution (a fixed point when that already lies in the cones).

Moment rows are divided by the RMS foot distance ell (a unit change, N m -> N), which makes
J J^T better conditioned (condition number ~10 instead of ~30 for six feet); the constrained
minimum-norm solution does not depend on it. Written once against an array namespace ``xp``
(numpy or jax.numpy): no value-dependent Python branching and fixed iteration counts, so jit,
vmap and grad apply; `fixed_loop` runs the iterations as ``lax.fori_loop`` under jax.numpy (one
compiled body, ~1 s to compile instead of ~10 s unrolled) and as a Python loop under numpy.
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

    Args:
      foot_positions: (..., 6, 3) foot positions relative to the body centre.
      in_contact: (..., 6) contact flags.
      wrench: (..., 6) body wrench [F; M] the feet must provide (eq. 4.23).
      xp: array namespace.
    """
    j_fm = wrench_matrix(foot_positions, in_contact, xp)
    forces = xp.einsum("...ij,...j->...i", xp.linalg.pinv(j_fm), wrench)
    return forces.reshape(foot_positions.shape)


def fixed_loop(n: int, body: Callable[[Any], Any], carry: Any, xp: Any = np) -> Any:
    """carry = body(carry), n times (n a Python int): ``lax.fori_loop`` under jax.numpy, else a loop.

    The only place the namespace is inspected; the trip count is static, so reverse-mode
    differentiation works (fori_loop lowers to scan).
    """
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


def _scaled_system(foot_positions: Any, wrench: Any, xp: Any) -> tuple[Any, Any]:
    """S J_FM (all six legs, unmasked) and S W with S = diag(1, 1, 1, 1/ell, 1/ell, 1/ell)."""
    ell = xp.sqrt(xp.mean(xp.sum(foot_positions**2, axis=-1), axis=-1) + 1e-12)[..., None]
    scale = xp.concatenate([xp.ones_like(ell)] * 3 + [1 / ell] * 3, axis=-1)
    j_fm = wrench_matrix(foot_positions, xp.ones(foot_positions.shape[:-1]), xp)
    return j_fm * scale[..., :, None], xp.asarray(wrench, dtype=j_fm.dtype) * scale


def _regularization(js: Any, w: Any, rcond: float | None, xp: Any) -> Any:
    """eps = rcond (tr(S J D J^T S) / 6 + 1e-9); rcond None: 100 x the dtype's machine epsilon."""
    rcond = 100 * float(np.finfo(js.dtype).eps) if rcond is None else rcond
    block_sq = xp.sum(xp.sum(js * js, axis=-2).reshape(js.shape[:-2] + (6, 3)), axis=-1)  # |J_k|_F^2
    return rcond * (xp.sum(w * block_sq, axis=-1) / 6 + 1e-9)


def _weighted_solve(js: Any, w: Any, ws: Any, reg: Any, xp: Any) -> Any:
    """argmin ||js f - ws||^2 + reg sum_k |f_k|^2 / w_k = D js^T (js D js^T + reg I)^-1 ws, (..., 18)."""
    d = xp.repeat(w, 3, axis=-1)[..., None, :]  # diag(D), (..., 1, 18)
    a = xp.einsum("...ik,...jk->...ij", js * d, js) + reg[..., None, None] * xp.eye(6, dtype=js.dtype)
    return d[..., 0, :] * _rmatvec(js, xp.linalg.solve(a, ws[..., None])[..., 0], xp)


def distribute_wrench_weighted(
    foot_positions: Any, weights: Any, wrench: Any, rcond: float | None = None, xp: Any = np
) -> Any:
    """Weighted minimum-norm forces: argmin sum_k |f_k|^2 / w_k s.t. J_FM f = W (eq. 4.23), (..., 6, 3).

    With D = diag(w_k) the solution is f = D J^T (J D J^T + eps I)^-1 W (J, W moment-scaled,
    module docstring), the exact minimizer of ||J f - W||^2 + eps sum_k |f_k|^2 / w_k with the
    Tikhonov term eps = rcond (tr(J D J^T) / 6 + 1e-9). It keeps every case finite: w = 0 legs carry
    exactly zero force, all-zero weights give f = 0, and rank-deficient stance sets (two feet,
    collinear feet) give the least-squares solution in the scaled metric. f is a smooth (rational)
    function of w >= 0. For w in {0, 1} and at least three non-collinear stance feet it is J_FM^+ W
    of eq. 4.24 up to a relative error ~eps / lambda_min(J D J^T) (~1e-11 in float64, measured in
    tests/test_force_distribution.py). Lifting the last foot that keeps the set full-rank hands
    over only at w ~ eps: the remaining feet cannot carry the wrench.

    Args:
      foot_positions: (..., 6, 3) foot positions relative to the body centre (frame of W).
      weights: (..., 6) leg weights in [0, 1] (booleans allowed): 1 stance, 0 swing.
      wrench: (..., 6) body wrench [F; M].
      rcond: relative regularization; None: 100 x the machine epsilon of the dtype.
      xp: array namespace.
    """
    js, ws = _scaled_system(foot_positions, wrench, xp)
    w = xp.asarray(weights, dtype=js.dtype)
    return _weighted_solve(js, w, ws, _regularization(js, w, rcond, xp), xp).reshape(foot_positions.shape)


def _safe_norm(v: Any, xp: Any) -> Any:
    """|v| over the last axis with a finite gradient at v = 0 (double-where)."""
    sq = xp.sum(v * v, axis=-1)
    positive = sq > 0
    return xp.where(positive, xp.sqrt(xp.where(positive, sq, 1.0)), 0.0)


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

    Minimizes ||J f - W||^2 + eps sum_k |f_k|^2 / w_k (J, W moment-scaled; eps as in
    `distribute_wrench_weighted`) subject to |f_t,k| <= mu f_n,k and f_n,k >= f_min w_k, with
    f_n = f . normal, the ground reaction on the foot. Over-relaxed ADMM on f = z, z in the cones:
    the f-step is a direct solve (Woodbury on a 6 x 6 matrix, factored once), so the badly
    conditioned least-squares part costs nothing in convergence; the z-step is
    `project_friction_cone`. A w = 0 leg gets exactly zero force. It starts from the projected
    weighted solution and returns z, so every output lies in the cones; when the weighted solution
    is already inside them it is a fixed point and comes back unchanged. Accepted residual
    (measured in tests/test_force_distribution.py, default 200 iterations, float64): a wrench the
    cones admit is reproduced to ~1e-8 relative; one they do not is met in least squares, within
    ~2e-4 |W| of the optimal residual (residual-optimality gap; the worst cases are the nearly
    feasible ones).

    Args:
      foot_positions: (..., 6, 3) foot positions relative to the body centre (frame of W).
      weights: (..., 6) leg weights in [0, 1].
      wrench: (..., 6) body wrench [F; M].
      mu: friction coefficient, scalar or (..., 6).
      normal: ground normal, (3,) or (..., 6, 3), same frame.
      iterations: fixed number of ADMM steps.
      f_min: minimum normal force of a w = 1 leg (N); a leg of weight w gets f_min w.
      rcond: relative regularization of the minimum-norm term (see `distribute_wrench_weighted`).
      rho: ADMM penalty (dimensionless in the scaled units; 0.3 measured best of 0.03-3).
      relax: over-relaxation factor in (0, 2).
      xp: array namespace.
    """
    js, ws = _scaled_system(foot_positions, wrench, xp)
    w = xp.asarray(weights, dtype=js.dtype)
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
