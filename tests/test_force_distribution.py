"""Force distribution (thesis 4.4, eq. 4.17-4.24) of controllers/force_distribution.py.

References are independent: numpy.linalg.lstsq minimum-norm solves over the stance legs only, the
variational inequality of a Euclidean projection, and scipy's SLSQP for the friction-cone QP.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import minimize

from hexapod_mjx import frames
from hexapod_mjx.controllers import force_distribution as fd
from hexapod_mjx.params import HexapodParams

PARAMS = HexapodParams()
HOME = frames.foot_positions_in_body(np.broadcast_to(PARAMS.home_dynamic_angles(), (6, 3)), PARAMS)
MG = PARAMS.total_mass * 9.81


def random_cases(n: int, seed: int, lateral: float = 0.2, min_legs: int = 3):
    """n footprints around the home pose, stance sets of >= min_legs legs, wrenches about the weight."""
    rng = np.random.default_rng(seed)
    feet = HOME + rng.normal(0.0, 0.03, (n, 6, 3))
    stance = np.zeros((n, 6))
    for i in range(n):
        stance[i, rng.choice(6, rng.integers(min_legs, 7), replace=False)] = 1.0
    force = np.concatenate([rng.normal(0, lateral * MG, (n, 2)), MG * rng.uniform(0.5, 1.5, (n, 1))], -1)
    wrench = np.concatenate([force, rng.normal(0.0, 3.0, (n, 3))], -1)
    return feet, stance, wrench


def leg_block(x: np.ndarray) -> np.ndarray:
    """[I; skew(x)], the 6 x 3 column block of one foot in eq. 4.23 (written out, eq. 4.22)."""
    return np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]])


def stance_matrix(feet: np.ndarray, legs: np.ndarray) -> np.ndarray:
    return np.concatenate([leg_block(feet[k]) for k in legs], axis=1)


def wrench_of(feet: np.ndarray, forces: np.ndarray) -> np.ndarray:
    """[sum f_k; sum x_k x f_k] (eq. 4.17, 4.18)."""
    return np.concatenate([forces.sum(-2), np.cross(feet, forces).sum(-2)], -1)


def cone_violation(forces: np.ndarray, mu) -> np.ndarray:
    """max(|f_t| - mu f_n, -f_n) per foot (<= 0 inside the cone about +z)."""
    return np.maximum(
        np.hypot(forces[..., 0], forces[..., 1]) - np.asarray(mu) * forces[..., 2], -forces[..., 2]
    )


def test_weighted_reproduces_wrench_and_matches_lstsq_over_stance_legs():
    feet, stance, wrench = random_cases(300, seed=0)
    forces = fd.distribute_wrench_weighted(feet, stance, wrench)
    assert np.array_equal(forces, fd.distribute_wrench(feet, stance.astype(bool), wrench))
    for i in range(len(feet)):
        legs = np.flatnonzero(stance[i])
        ref = np.linalg.lstsq(stance_matrix(feet[i], legs), wrench[i], rcond=None)[0].reshape(-1, 3)
        scale = np.abs(wrench[i]).max()
        np.testing.assert_allclose(wrench_of(feet[i], forces[i]), wrench[i], rtol=0, atol=1e-9 * scale)
        np.testing.assert_allclose(forces[i, legs], ref, rtol=0, atol=1e-9 * scale)
        assert np.all(forces[i, stance[i] == 0] == 0.0)  # swing legs carry exactly nothing
        # the thesis's eq. 4.24 as written: pinv of the masked 6 x 18 matrix
        pinv = np.linalg.pinv(fd.wrench_matrix(feet[i], stance[i])) @ wrench[i]
        np.testing.assert_allclose(forces[i].reshape(-1), pinv, rtol=0, atol=1e-9 * scale)


def test_weighted_is_continuous_in_the_weights():
    feet, _, wrench = random_cases(50, seed=1)
    rng = np.random.default_rng(1)
    w = rng.uniform(0.05, 1.0, (50, 6))
    f0 = fd.distribute_wrench_weighted(feet, w, wrench)
    f1 = fd.distribute_wrench_weighted(feet, w + rng.uniform(-1e-7, 1e-7, w.shape), wrench)
    assert np.abs(f1 - f0).max() < 1e-4 * np.abs(f0).max()  # Lipschitz ~1e3 N per unit weight
    # hand-over of one leg from six-leg stance: smooth all the way to w = 0, where it carries 0
    sweep = np.linspace(1.0, 0.0, 201)
    w = np.ones((201, 6))
    w[:, 2] = sweep
    wrench = np.array([20.0, -10.0, MG, 1.0, -2.0, 0.5])
    f = fd.distribute_wrench_weighted(HOME, w, wrench)
    assert np.abs(np.diff(f, axis=0)).max() < 0.02 * np.abs(f).max()
    assert np.all(f[-1, 2] == 0.0) and np.abs(f[-2, 2]).max() < 0.02 * np.abs(f).max()
    nearly_off = w[-1].copy()
    nearly_off[2] = 1e-10
    np.testing.assert_allclose(fd.distribute_wrench_weighted(HOME, nearly_off, wrench), f[-1], atol=1e-7)
    np.testing.assert_allclose(f[0], fd.distribute_wrench(HOME, np.ones(6, bool), wrench), atol=1e-12)


def test_weighted_stays_finite_for_degenerate_stance_sets():
    wrench = np.array([10.0, 3.0, MG, 1.0, 2.0, 3.0])
    assert np.all(fd.distribute_wrench_weighted(HOME, np.zeros(6), wrench) == 0.0)
    ell = np.sqrt(np.mean(np.sum(HOME**2, -1)))
    scale = np.array([1, 1, 1, 1 / ell, 1 / ell, 1 / ell])
    for legs in ([0], [0, 3], [1, 2]):
        w = np.zeros(6)
        w[legs] = 1.0
        f = fd.distribute_wrench_weighted(HOME, w, wrench)
        # least squares in the moment-scaled metric (wrench not reachable with these feet)
        ref = np.linalg.lstsq(scale[:, None] * stance_matrix(HOME, legs), scale * wrench, rcond=None)[0]
        assert np.all(np.isfinite(f)) and np.all(f[w == 0] == 0.0)
        np.testing.assert_allclose(f[legs].reshape(-1), ref, atol=1e-6 * MG)


def test_projection_onto_the_friction_cone():
    rng = np.random.default_rng(2)
    v = rng.normal(0.0, 10.0, (2000, 3))
    for mu, normal, f_min in ((0.6, (0.0, 0.0, 1.0), 0.0), (0.3, (0.2, -0.1, 1.0), 2.0)):
        n = np.asarray(normal) / np.linalg.norm(normal)
        p = fd.project_friction_cone(v, mu, normal, f_min)
        pn = p @ n
        pt = np.linalg.norm(p - pn[:, None] * n, axis=-1)
        assert np.all(pt <= mu * pn + 1e-12) and np.all(pn >= f_min - 1e-12)
        np.testing.assert_allclose(fd.project_friction_cone(p, mu, normal, f_min), p, atol=1e-12)
        # variational inequality (v - p) . (c - p) <= 0 for points c of the set
        c = p[rng.permutation(len(p))]
        assert np.all(np.einsum("ij,ij->i", v - p, c - p) <= 1e-9)


def test_friction_forces_never_leave_the_cone():
    feet, stance, wrench = random_cases(400, seed=3, lateral=0.5)
    mu = np.random.default_rng(3).uniform(0.2, 1.0, (400, 1))
    forces = fd.distribute_wrench_friction(feet, stance, wrench, mu)
    pinv = fd.distribute_wrench(feet, stance, wrench)
    assert np.mean(np.max(cone_violation(pinv, mu), -1) > 0) > 0.5  # most cases need the cone
    assert np.all(cone_violation(forces, mu) <= 1e-9 * MG)
    assert np.all(forces[stance == 0] == 0.0)
    # a minimum normal force for stance legs
    forces = fd.distribute_wrench_friction(feet, stance, wrench, mu, f_min=5.0)
    assert np.all(forces[..., 2][stance == 1] >= 5.0 - 1e-9) and np.all(forces[stance == 0] == 0.0)
    assert np.all(cone_violation(forces, mu) <= 1e-9 * MG)


def test_friction_returns_pinv_when_it_is_inside_the_cone():
    feet, stance, wrench = random_cases(200, seed=4, lateral=0.1)
    pinv = fd.distribute_wrench(feet, stance, wrench)
    ratio = np.hypot(pinv[..., 0], pinv[..., 1]) / np.where(stance > 0, pinv[..., 2], 1.0)
    ok = np.all((pinv[..., 2] > 0) | (stance == 0), -1)
    mu = 1.2 * ratio.max(-1, keepdims=True)
    forces = fd.distribute_wrench_friction(feet[ok], stance[ok], wrench[ok], mu[ok])
    assert ok.sum() > 100
    np.testing.assert_allclose(forces, pinv[ok], rtol=0, atol=1e-9 * MG)
    # fractional weights (a hand-over in progress): the weighted solution, when inside the cones
    w = stance * np.random.default_rng(4).uniform(0.3, 1.0, stance.shape)
    weighted = fd.distribute_wrench_weighted(feet, w, wrench)
    ratio = np.hypot(weighted[..., 0], weighted[..., 1]) / np.where(w > 0, weighted[..., 2], 1.0)
    ok = np.all((weighted[..., 2] > 0) | (w == 0), -1)
    forces = fd.distribute_wrench_friction(
        feet[ok], w[ok], wrench[ok], 1.2 * ratio.max(-1, keepdims=True)[ok]
    )
    np.testing.assert_allclose(forces, weighted[ok], rtol=0, atol=1e-9 * MG)


def test_friction_reproduces_admissible_wrenches_the_pinv_puts_outside_the_cone():
    """W = J f_true with f_true strictly inside the cones: the QP must find an exact solution."""
    rng = np.random.default_rng(5)
    feet, stance, _ = random_cases(300, seed=5)
    mu = 0.4
    normal_force = rng.uniform(0.05, 2.0, (300, 6)) * MG / 6
    angle = rng.uniform(0, 2 * np.pi, (300, 6))
    tangential = mu * rng.uniform(0.5, 0.95, (300, 6)) * normal_force
    f_true = np.stack([tangential * np.cos(angle), tangential * np.sin(angle), normal_force], -1)
    f_true *= stance[..., None]
    wrench = wrench_of(feet, f_true)
    pinv = fd.distribute_wrench(feet, stance, wrench)
    outside = np.max(cone_violation(pinv, mu), -1) > 0
    assert outside.mean() > 0.3
    forces = fd.distribute_wrench_friction(feet, stance, wrench, mu)
    residual = np.linalg.norm(wrench_of(feet, forces) - wrench, axis=-1) / np.linalg.norm(wrench, axis=-1)
    assert np.all(cone_violation(forces, mu) <= 1e-9 * MG)
    assert residual.max() < 1e-6 and np.median(residual) < 1e-12, residual.max()  # worst: 3e-8


def test_friction_infeasible_wrench_is_near_the_least_squares_optimum():
    """Against SLSQP on min ||S (J f - W)||^2 s.t. the cones, started from the pseudo-inverse."""
    feet, stance, wrench = random_cases(12, seed=6, lateral=0.6)
    mu = 0.4
    forces = fd.distribute_wrench_friction(feet, stance, wrench, mu)
    excess = []
    for i in range(len(feet)):
        legs = np.flatnonzero(stance[i])
        js, _, ws = fd._scaled_system(feet[i], stance[i], wrench[i], np)
        jl = js.reshape(6, 6, 3)[:, legs].reshape(6, -1)
        cons = [
            {
                "type": "ineq",
                "fun": lambda z, j=j: mu**2 * z[3 * j + 2] ** 2 - z[3 * j] ** 2 - z[3 * j + 1] ** 2,
            }
            for j in range(len(legs))
        ] + [{"type": "ineq", "fun": lambda z, j=j: z[3 * j + 2]} for j in range(len(legs))]
        start = fd.distribute_wrench(feet[i], stance[i], wrench[i])[legs].reshape(-1)
        ref = minimize(
            lambda z, jl=jl, ws=ws: np.sum((jl @ z - ws) ** 2),
            start,
            jac=lambda z, jl=jl, ws=ws: 2 * jl.T @ (jl @ z - ws),
            constraints=cons,
            method="SLSQP",
            options=dict(ftol=1e-14, maxiter=300),
        ).x
        ours = np.linalg.norm(js @ forces[i].reshape(-1) - ws)
        excess.append((ours - np.linalg.norm(jl @ ref - ws)) / np.linalg.norm(ws))
    assert max(excess) < 2e-3 and np.median(excess) < 1e-6, excess


def test_jit_vmap_grad_and_numpy_jax_agree():
    feet, stance, wrench = random_cases(8, seed=7, lateral=0.5)
    stance[:, 0] = 0.3  # a leg half-way through its hand-over
    mu = 0.5
    for fn in (
        lambda x, w, wr, xp: fd.distribute_wrench_weighted(x, w, wr, xp=xp),
        lambda x, w, wr, xp: fd.distribute_wrench_friction(x, w, wr, mu, xp=xp),
    ):
        ref = fn(feet, stance, wrench, np)
        single = jax.jit(lambda x, w, wr, fn=fn: fn(x, w, wr, jnp))
        batched = jax.jit(jax.vmap(lambda x, w, wr, fn=fn: fn(x, w, wr, jnp)))
        np.testing.assert_allclose(np.asarray(batched(feet, stance, wrench)), ref, rtol=0, atol=1e-9 * MG)
        np.testing.assert_allclose(np.asarray(single(feet[0], stance[0], wrench[0])), ref[0], atol=1e-9 * MG)
        grad = jax.jit(jax.grad(lambda wr, fn=fn: jnp.sum(fn(jnp.asarray(HOME), jnp.ones(6), wr, jnp) ** 2)))
        g = np.asarray(grad(jnp.array([0.0, 0.0, MG, 0.0, 0.0, 0.0])))  # symmetric: pinv's SVD grad is NaN
        gb = np.asarray(
            jax.vmap(jax.grad(lambda wr, x, w, fn=fn: jnp.sum(fn(x, w, wr, jnp) ** 2)))(wrench, feet, stance)
        )
        assert np.all(np.isfinite(g)) and np.all(np.isfinite(gb)) and np.abs(g).max() > 0


def test_float32_stays_finite_and_close():
    feet, stance, wrench = random_cases(20, seed=8, min_legs=4)  # float32: ~1e-5 / lambda_min bias
    ref = fd.distribute_wrench_weighted(feet, stance, wrench)
    f32 = fd.distribute_wrench_weighted(feet.astype(np.float32), stance, wrench.astype(np.float32))
    assert f32.dtype == np.float32 and np.abs(f32 - ref).max() < 1e-3 * MG
    zero = fd.distribute_wrench_weighted(HOME.astype(np.float32), np.zeros(6), wrench[0].astype(np.float32))
    assert np.all(zero == 0.0)
    fr = fd.distribute_wrench_friction(feet.astype(np.float32), stance, wrench.astype(np.float32), 0.5)
    assert np.all(np.isfinite(fr)) and np.all(cone_violation(fr, 0.5) <= 1e-5 * MG)


@pytest.mark.parametrize("iterations", [0, 1])
def test_friction_output_is_in_the_cone_after_any_iteration_count(iterations):
    feet, stance, wrench = random_cases(50, seed=9, lateral=0.8)
    forces = fd.distribute_wrench_friction(feet, stance, wrench, 0.3, iterations=iterations)
    assert np.all(cone_violation(forces, 0.3) <= 1e-9 * MG)
