"""Plain-JAX optimizers (training/optimizers.py): Adam, OpenAI-ES, CMA-ES.

CMA-ES is checked against pycma (``cma``, pinned in constraints.txt), which follows Hansen's
tutorial with these differences in pycma 4.5.0, each configured away where a test compares exactly:

* c_sigma: pycma uses (mu_eff + 2) / (n + mu_eff + 3), capped at 1/2; the tutorial's denominator
  is n + mu_eff + 5. Matched by ``CMAParams(c_sigma_offset=3)`` (the cap is not reached for n >= 5
  at the default lambda; ``cma.sigma_adaptation._CSA_cs_max = 1`` lifts it for large lambda).
* c_mu: pycma adds 1/4 to the tutorial's numerator (mu_eff - 2 + 1/mu_eff). ``c_mu_offset=0.25``.
* d_sigma: pycma's damping has an extra inner factor for mu_eff > n + 1 (large populations); with
  ``cma.sigma_adaptation._CSA_dampfac_mueff_inner = 1`` it is the tutorial's formula, and at the
  default lambda the two agree anyway.
* h_sigma: pycma tests the squared path length, |p_s|^2 / (1 - (1-c_s)^(2g)) / n - 1 < 1 + 4/(n+1),
  the tutorial |p_s| / sqrt(1 - (1-c_s)^(2g)) < (1.4 + 2/(n+1)) E|N(0,I)|; the exact test replaces
  pycma's ``hsig`` with the tutorial's (and counts the generations where they would disagree).
* pycma's initial covariance is diag(exp(1e-4 i / n)), not I: passed as ``cov0``.
* pycma decomposes C lazily (every 1/(c_1 + c_mu)/n/10 generations): ``updatecovwait=0``
  makes it decompose every generation, as ``cmaes_tell`` does.
* Active CMA (negative weights) is pycma's default: ``CMA_active=False``. Mirrored sampling is off
  for lambda >= 6 by default (``CMA_mirrors=0`` is set anyway). pycma also clips the log step-size
  change to +-1, which never triggers here.
"""

from __future__ import annotations

import dataclasses
import math

import cma  # pycma: a test dependency (the "test" extra), pinned in constraints.txt
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexapod_mjx.training import optimizers as opt

# pycma-equivalent constants (see the module docstring)
PYCMA_LIKE = opt.CMAParams(c_sigma_offset=3.0, c_mu_offset=0.25)
PYCMA_EXACT_OPTS = {
    "CMA_active": False,
    "CMA_mirrors": 0,
    "CMA_diagonal": False,
    "updatecovwait": 0,
    "verbose": -9,
}


def sphere(x):
    return jnp.sum(x**2, axis=-1)


def ellipsoid(x):
    """Axis-parallel ellipsoid with condition number 1e6 (pycma's ``cma.ff.elli``)."""
    n = x.shape[-1]
    return jnp.sum(1e6 ** (jnp.arange(n) / (n - 1)) * x**2, axis=-1)


def rosenbrock(x):
    return jnp.sum(100.0 * (x[..., 1:] - x[..., :-1] ** 2) ** 2 + (1.0 - x[..., :-1]) ** 2, axis=-1)


def linear(x):
    return x[..., 0]


def _chi_n(n):
    return math.sqrt(2.0) * math.exp(math.lgamma((n + 1) / 2) - math.lgamma(n / 2))


# --------------------------------------------------------------------------------------------------
# CMA-ES vs pycma
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [5, 6, 7, 8, 9, 10])
def test_cmaes_constants_match_pycma(n):
    es = cma.CMAEvolutionStrategy(np.zeros(n), 1.0, {"CMA_active": False, "verbose": -9})
    k = opt.cmaes_constants(n, PYCMA_LIKE)
    assert k.popsize == es.sp.popsize == 4 + int(3 * math.log(n))
    assert k.mu == es.sp.weights.mu
    w = np.asarray(es.sp.weights)
    np.testing.assert_allclose(k.weights, w[: k.mu], rtol=1e-14)
    assert np.all(w[k.mu :] == 0)
    sm = es.sm.parameters(mueff=es.sp.weights.mueff, lam=es.sp.weights.lambda_)
    for mine, theirs in [
        (k.mu_eff, es.sp.weights.mueff),
        (k.c_sigma, es.adapt_sigma.cs),
        (k.d_sigma, es.adapt_sigma.damps),
        (k.c_c, es.sp.cc),
        (k.c_1, sm["c1"]),
        (k.c_1, es.sp.c1),
        (k.c_mu, sm["cmu"]),
        (k.c_mu, es.sp.cmu),
        (k.chi_n, cma.utilities.math.Mh.chiN(n)),
    ]:
        assert mine == pytest.approx(theirs, rel=1e-14, abs=0)
    # the defaults are the tutorial's Table 1
    t = opt.cmaes_constants(n, opt.CMAParams())
    mueff = t.mu_eff
    assert t.c_sigma == pytest.approx((mueff + 2) / (n + mueff + 5), rel=1e-15)
    assert t.c_mu == pytest.approx(
        min(1 - t.c_1, 2 * (mueff - 2 + 1 / mueff) / ((n + 2) ** 2 + mueff)), rel=1e-15
    )
    assert t.d_sigma == pytest.approx(1 + 2 * max(0, math.sqrt((mueff - 1) / (n + 1)) - 1) + t.c_sigma)


def test_cmaes_damping_large_population_matches_pycma_tutorial_mode(monkeypatch):
    """lambda = 100 in 5-D: mu_eff > n + 1 exercises the max(0, sqrt(...) - 1) term of d_sigma."""
    monkeypatch.setattr(cma.sigma_adaptation, "_CSA_dampfac_mueff_inner", 1)
    monkeypatch.setattr(cma.sigma_adaptation, "_CSA_cs_max", 1.0)  # c_sigma = 0.83 here, over the cap
    n = 5
    es = cma.CMAEvolutionStrategy(np.zeros(n), 1.0, {"CMA_active": False, "popsize": 100, "verbose": -9})
    p = opt.CMAParams(popsize=100, c_sigma_offset=3.0, c_mu_offset=0.25)
    k = opt.cmaes_constants(n, p)
    assert math.sqrt((k.mu_eff - 1) / (n + 1)) > 1.5
    np.testing.assert_allclose(k.weights, np.asarray(es.sp.weights)[: k.mu], rtol=1e-14)
    assert k.d_sigma == pytest.approx(es.adapt_sigma.damps, rel=1e-14)
    assert k.c_mu == pytest.approx(es.sp.cmu, rel=1e-14)
    assert k.c_sigma == pytest.approx(es.adapt_sigma.cs, rel=1e-14)


@pytest.mark.parametrize(
    "fun, n, x0, sigma0, gens",
    [
        (linear, 5, 0.0, 1e-3, 25),  # sigma grows fast, the path is long: h_sigma = 0 happens
        (sphere, 10, 3.0, 1.0, 120),
        (ellipsoid, 8, 3.0, 1.0, 300),
        (rosenbrock, 6, 0.0, 0.5, 250),
    ],
    ids=["linear5", "sphere10", "ellipsoid8", "rosenbrock6"],
)
def test_cmaes_generations_match_pycma_exactly(monkeypatch, fun, n, x0, sigma0, gens):
    """pycma samples; both tell the same candidates and fitness; states agree to ~1e-12 each gen."""
    disagreements = []
    h_zero = []

    def tutorial_hsig(self, es):
        self._update_ps(es)
        norm2 = float(np.sum(self.ps**2)) / (1 - (1 - self.cs) ** (2 * es.countiter))
        tutorial = math.sqrt(norm2) < (1.4 + 2 / (es.N + 1)) * _chi_n(es.N)
        pycma = norm2 / es.N - 1 < 1 + 4.0 / (es.N + 1)
        disagreements.append(tutorial != pycma)
        h_zero.append(not tutorial)
        return tutorial

    monkeypatch.setattr(cma.sigma_adaptation.CMAAdaptSigmaBase, "hsig", tutorial_hsig)
    es = cma.CMAEvolutionStrategy(np.full(n, x0), sigma0, dict(PYCMA_EXACT_OPTS, seed=7))
    state = opt.cmaes_init(np.full(n, x0), sigma0, PYCMA_LIKE, cov0=es.sm.C)
    tell = jax.jit(opt.cmaes_tell, static_argnames="params")
    worst = 0.0
    for _ in range(gens):
        x = np.asarray(es.ask())
        f = np.asarray(fun(jnp.asarray(x)))
        es.tell(list(x), list(f))
        state = tell(state, x, f, params=PYCMA_LIKE)
        scale_c = np.max(np.abs(es.sm.C))
        errs = [
            np.max(np.abs(state.mean - es.mean)) / max(1.0, np.max(np.abs(es.mean))),
            abs(float(state.sigma) - es.sigma) / es.sigma,
            np.max(np.abs(state.cov - es.sm.C)) / scale_c,
            np.max(np.abs(state.p_sigma - es.adapt_sigma.ps)),
            np.max(np.abs(state.p_c - es.pc)),
        ]
        worst = max(worst, *errs)
        assert max(errs) < 1e-10, errs
    print(
        f"{fun.__name__} n={n}: {gens} generations, worst relative state difference {worst:.1e}, "
        f"h_sigma=0 in {sum(h_zero)}, pycma's h_sigma would differ in {sum(disagreements)}"
    )
    if fun is linear:
        assert sum(h_zero) > 0  # the h_sigma = 0 branch (delta(h_sigma) in C) was compared too


def _evals_to_target_mine(fun, n, x0, sigma0, gens, seeds, target=1e-8):
    params = opt.CMAParams()
    lam = params.population(n)

    def run(key):
        state = opt.cmaes_init(jnp.full(n, x0), sigma0, params)

        def body(state, k):
            x = opt.cmaes_ask(state, k, params)
            f = fun(x)
            return opt.cmaes_tell(state, x, f, params), jnp.min(f)

        _, best = jax.lax.scan(body, state, jax.random.split(key, gens))
        hit = best < target
        return jnp.where(jnp.any(hit), (jnp.argmax(hit) + 1) * lam, -1)

    keys = jax.random.split(jax.random.key(0), seeds)
    return np.asarray(jax.jit(jax.vmap(run))(keys))


def _evals_to_target_pycma(fun, n, x0, sigma0, max_evals, seeds, target=1e-8):
    out = []
    for seed in range(1, seeds + 1):
        opts = {
            "CMA_active": False,
            "CMA_diagonal": False,
            "seed": seed,
            "verbose": -9,
            "tolfun": 0,
            "tolx": 0,
            "tolfunhist": 0,
            "tolflatfitness": 10**9,
            "tolstagnation": 10**9,
        }
        es = cma.CMAEvolutionStrategy(np.full(n, x0), sigma0, opts)
        evals = -1
        while es.countevals < max_evals:
            x = es.ask()
            f = np.asarray(fun(jnp.asarray(np.asarray(x))))
            es.tell(x, list(f))
            if f.min() < target:
                evals = es.countevals
                break
        out.append(evals)
    return np.asarray(out)


@pytest.mark.parametrize(
    "fun, n, x0, sigma0, gens",
    [(sphere, 10, 3.0, 1.0, 400), (ellipsoid, 8, 3.0, 1.0, 1500), (rosenbrock, 6, 0.0, 0.5, 1500)],
    ids=["sphere10", "ellipsoid8", "rosenbrock6"],
)
def test_cmaes_convergence_like_pycma(fun, n, x0, sigma0, gens):
    """Evaluations to f < 1e-8, tutorial constants vs pycma's defaults (no active CMA), 6 seeds."""
    seeds = 6
    mine = _evals_to_target_mine(fun, n, x0, sigma0, gens, seeds)
    theirs = _evals_to_target_pycma(fun, n, x0, sigma0, gens * opt.CMAParams().population(n), seeds)
    print(f"{fun.__name__} n={n}: evals to 1e-8 mine {mine.tolist()} pycma {theirs.tolist()}")
    assert np.sum(mine > 0) >= seeds - 1 and np.sum(theirs > 0) >= seeds - 1
    med_mine = np.median(np.where(mine > 0, mine, np.inf))
    med_theirs = np.median(np.where(theirs > 0, theirs, np.inf))
    ratio = med_mine / med_theirs
    print(f"  median mine {med_mine:.0f}, pycma {med_theirs:.0f}, ratio {ratio:.2f}")
    assert 0.5 < ratio < 2.0


def test_cmaes_nonfinite_fitness_ranked_worst_and_ask_shapes():
    params = opt.CMAParams()
    n = 6
    state = opt.cmaes_init(jnp.ones(n), 0.5, params)
    x = opt.cmaes_ask(state, jax.random.key(3), params)
    assert x.shape == (params.population(n), n) == (9, n)
    f = np.asarray(sphere(x))
    bad = f.copy()
    worst = np.argsort(f)[-3:]
    bad[worst] = [np.nan, np.inf, -np.inf]
    a = opt.cmaes_tell(state, x, f, params)
    b = opt.cmaes_tell(state, x, jnp.asarray(bad), params)
    for leaf_a, leaf_b in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_allclose(leaf_a, leaf_b, rtol=1e-14, atol=1e-15)
    assert np.all(np.isfinite(b.cov))


# --------------------------------------------------------------------------------------------------
# OpenAI-ES
# --------------------------------------------------------------------------------------------------


def test_es_antithetic_pairs_and_centered_ranks():
    params = opt.ESParams(popsize=16, sigma=0.3)
    state = opt.es_init(jnp.arange(5.0), params)
    x, noise = opt.es_ask(state, jax.random.key(0), params)
    assert x.shape == noise.shape == (16, 5)
    np.testing.assert_allclose((x[:8] + x[8:]) / 2, np.broadcast_to(state.mean, (8, 5)), atol=1e-14)
    np.testing.assert_allclose(noise[:8], -noise[8:], rtol=0, atol=0)

    f = jax.random.normal(jax.random.key(1), (101,))
    u = opt.centered_ranks(f)
    assert float(u.min()) == -0.5 and float(u.max()) == 0.5
    assert abs(float(u.sum())) < 1e-12
    np.testing.assert_array_equal(np.argsort(u), np.argsort(f))
    np.testing.assert_allclose(np.sort(u), np.linspace(-0.5, 0.5, 101), atol=1e-15)
    # non-finite values rank worst (highest)
    g = f.at[jnp.array([3, 50])].set(jnp.array([jnp.nan, -jnp.inf]))
    ug = opt.centered_ranks(g)
    assert sorted(np.asarray(ug[jnp.array([3, 50])]).tolist()) == [0.49, 0.5]


def test_es_gradient_points_along_true_gradient():
    a = jnp.linspace(1.0, 5.0, 20)
    x0 = jnp.linspace(-1.0, 1.0, 20) + 0.3
    params = opt.ESParams(popsize=20000, sigma=0.01)
    state = opt.es_init(x0, params)
    x, noise = opt.es_ask(state, jax.random.key(2), params)
    g = opt.es_gradient(state, noise, jnp.sum(a * x**2, axis=-1), params)
    true = 2 * a * x0
    cos = float(g @ true / jnp.linalg.norm(g) / jnp.linalg.norm(true))
    print(f"ES gradient cosine to the true gradient (20-D, pop 20000): {cos:.4f}")
    assert cos > 0.9
    # weight decay adds weight_decay * mean
    wd = opt.ESParams(popsize=20000, sigma=0.01, weight_decay=0.1)
    np.testing.assert_allclose(opt.es_gradient(state, noise, jnp.sum(a * x**2, -1), wd), g + 0.1 * x0)


def _run_es(params, x0, gens, key):
    def body(state, k):
        x, noise = opt.es_ask(state, k, params)
        return opt.es_tell(state, noise, sphere(x), params), sphere(state.mean)

    return jax.lax.scan(body, opt.es_init(x0, params), jax.random.split(key, gens))


def test_es_minimizes_sphere_10d():
    params = opt.ESParams(
        popsize=50, sigma=0.1, sigma_decay=0.995, sigma_min=0.005, adam=opt.AdamParams(learning_rate=0.05)
    )
    state, hist = jax.jit(_run_es, static_argnums=(0, 2))(params, jnp.ones(10), 500, jax.random.key(1))
    print(f"OpenAI-ES 10-D sphere: f {float(hist[0]):.1f} -> {float(sphere(state.mean)):.2e}")
    assert float(sphere(state.mean)) < 1e-2 * float(hist[0])
    assert float(state.sigma) == pytest.approx(max(0.1 * 0.995**500, 0.005))
    assert int(state.generation) == 500 and int(state.opt.skipped) == 0
    sgd = opt.ESParams(popsize=50, sigma=0.1, optimizer="sgd", learning_rate=0.005)
    state, hist = jax.jit(_run_es, static_argnums=(0, 2))(sgd, jnp.ones(10), 300, jax.random.key(2))
    assert float(sphere(state.mean)) < 0.1 * float(hist[0])


# --------------------------------------------------------------------------------------------------
# Guided ES
# --------------------------------------------------------------------------------------------------


def test_guided_es_samples_the_covariance_of_maheswaranathan_et_al():
    """noise ~ N(0, alpha I + (1 - alpha) n/r U U^T), U spanning the kept gradients (r of them)."""
    n, alpha = 6, 0.3
    params = opt.GuidedESParams(es=opt.ESParams(popsize=400_000, sigma=0.1), alpha=alpha, subspace=3)
    state = opt.guided_es_init(jnp.zeros(n), params)
    g1, g2 = jnp.array([3.0, 0, 0, 0, 0, 0]), jnp.array([1.0, 1, 0, 0, 0, 0])
    state = opt.guided_es_guide(opt.guided_es_guide(state, g1), g2)
    state = opt.guided_es_guide(state, jnp.full(n, jnp.nan))  # a non-finite gradient: an empty slot
    _, noise = opt.guided_es_ask(state, jax.random.key(0), params)
    span = np.zeros((n, n))
    span[0, 0] = span[1, 1] = 1.0  # the projector onto span{g1, g2}, r = 2
    expected = alpha * np.eye(n) + (1 - alpha) * n / 2 * span
    np.testing.assert_allclose(np.cov(np.asarray(noise).T), expected, atol=0.03)
    # alpha = 1, or no usable gradient: OpenAI-ES's draw for the same key, bit for bit
    plain = opt.es_ask(state.es, jax.random.key(1), params.es)[1]
    iso = dataclasses.replace(params, alpha=1.0)
    np.testing.assert_array_equal(opt.guided_es_ask(state, jax.random.key(1), iso)[1], plain)
    empty = opt.guided_es_init(jnp.zeros(n), params)
    np.testing.assert_array_equal(opt.guided_es_ask(empty, jax.random.key(1), params)[1], plain)


def _guided_run(alpha, surrogate, gens=150, key=0):
    """Guided ES on a 100-D ill-conditioned quadratic with 10 candidates a generation."""
    a = jnp.logspace(0, 2, 100)
    f = lambda x: jnp.sum(a * x**2, axis=-1)  # noqa: E731
    es = opt.ESParams(popsize=10, sigma=0.05, adam=opt.AdamParams(learning_rate=0.02))
    params = opt.GuidedESParams(es=es, alpha=alpha, subspace=2)

    def body(state, k):
        k_guide, k_ask = jax.random.split(k)
        state = opt.guided_es_guide(state, surrogate(state.mean, k_guide))
        x, noise = opt.guided_es_ask(state, k_ask, params)
        return opt.guided_es_tell(state, noise, f(x), params), None

    x0 = jnp.ones(100)
    state, _ = jax.lax.scan(body, opt.guided_es_init(x0, params), jax.random.split(jax.random.key(key), gens))
    return float(f(state.mean) / f(x0))


def test_guided_es_uses_a_biased_surrogate_gradient_and_survives_a_useless_one():
    """A surrogate correlated with the true gradient (the gradient plus a fixed bias and noise,
    together about as large: cosine ~0.6) speeds the search up; with a surrogate of pure noise
    the search still converges, at the price of the variance it spends on it."""
    a = jnp.logspace(0, 2, 100)
    bias = jax.random.normal(jax.random.key(7), (100,))

    def biased(x, k):
        g = 2 * a * x
        scale = jnp.linalg.norm(g) / 10.0
        return g + scale * (bias + jax.random.normal(k, (100,)))

    plain = _guided_run(1.0, biased)
    guided = _guided_run(0.5, biased)
    useless = _guided_run(0.5, lambda x, k: jax.random.normal(k, (100,)))
    print(
        f"100-D quadratic, f/f0 after 150 generations: ES {plain:.3f}, guided {guided:.3f}, "
        f"noise-guided {useless:.3f}"
    )
    assert guided < 0.7 * plain  # observed 0.53-0.61 over keys 0-2
    assert useless < 0.3 and useless < 2.0 * plain  # still converging; observed 1.5-1.7x plain


# --------------------------------------------------------------------------------------------------
# Adam
# --------------------------------------------------------------------------------------------------


def _adam_reference(x, grads, lr, b1, b2, eps):
    """Kingma & Ba 2015, Algorithm 1, written out in NumPy."""
    m = np.zeros_like(x)
    v = np.zeros_like(x)
    for t, g in enumerate(grads, start=1):
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        m_hat = m / (1 - b1**t)
        v_hat = v / (1 - b2**t)
        x = x - lr * m_hat / (np.sqrt(v_hat) + eps)
    return x, m, v


def test_adam_matches_numpy_reference_on_a_pytree():
    rng = np.random.default_rng(0)
    x0 = {"a": rng.normal(size=(3,)), "b": rng.normal(size=(2, 2))}
    grads = [{"a": rng.normal(size=(3,)), "b": rng.normal(size=(2, 2))} for _ in range(5)]
    params = opt.AdamParams(learning_rate=0.1, beta1=0.8, beta2=0.95, eps=1e-6)
    state = opt.adam_init(x0)
    update = jax.jit(opt.adam_update, static_argnames="params")
    for g in grads:
        x, state = update(state, g, params=params)
    for name in ("a", "b"):
        ref_x, ref_m, ref_v = _adam_reference(x0[name], [g[name] for g in grads], 0.1, 0.8, 0.95, 1e-6)
        np.testing.assert_allclose(x[name], ref_x, rtol=1e-13)
        np.testing.assert_allclose(state.m[name], ref_m, rtol=1e-13)
        np.testing.assert_allclose(state.v[name], ref_v, rtol=1e-13)
    assert int(state.count) == 5 and int(state.skipped) == 0


def test_adam_global_norm_clipping_is_exact():
    g = {"a": jnp.array([3.0, 4.0]), "b": jnp.array([12.0])}  # global norm 13
    clipped, norm = opt.clip_by_global_norm(g, 2.0)
    assert float(norm) == 13.0
    assert float(opt.global_norm(clipped)) == pytest.approx(2.0, rel=1e-15)
    np.testing.assert_allclose(clipped["a"], np.array([3.0, 4.0]) * 2 / 13, rtol=1e-15)
    same, _ = opt.clip_by_global_norm(g, 20.0)  # below the threshold: unchanged
    np.testing.assert_array_equal(same["b"], g["b"])
    params = opt.AdamParams(learning_rate=0.1, max_grad_norm=2.0)
    _, state = opt.adam_update(opt.adam_init({"a": jnp.zeros(2), "b": jnp.zeros(1)}), g, params)
    # first moment after one step is (1 - beta1) * clipped gradient
    assert float(opt.global_norm(state.m)) == pytest.approx((1 - params.beta1) * 2.0, rel=1e-14)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_adam_nonfinite_gradient_skips_the_step(bad):
    params = opt.AdamParams(learning_rate=0.1)
    state = opt.adam_init(jnp.array([1.0, -2.0]))
    x, state = opt.adam_update(state, jnp.array([0.5, 1.0]), params)
    x_bad, state_bad = opt.adam_update(state, jnp.array([bad, 1.0]), params)
    np.testing.assert_array_equal(x_bad, x)
    np.testing.assert_array_equal(state_bad.m, state.m)
    np.testing.assert_array_equal(state_bad.v, state.v)
    assert int(state_bad.count) == 1 and int(state_bad.skipped) == 1
    x2, state2 = opt.adam_update(state_bad, jnp.array([0.5, 1.0]), params)
    ref_x, _, _ = _adam_reference(np.array([1.0, -2.0]), [np.array([0.5, 1.0])] * 2, 0.1, 0.9, 0.999, 1e-8)
    np.testing.assert_allclose(x2, ref_x, rtol=1e-14)
    assert int(state2.count) == 2 and int(state2.skipped) == 1


def test_params_are_validated():
    with pytest.raises(ValueError, match="AdamParams.learning_rate"):
        opt.AdamParams(learning_rate=0.0)
    with pytest.raises(ValueError, match="AdamParams.beta2"):
        opt.AdamParams(beta2=1.0)
    with pytest.raises(ValueError, match="ESParams.popsize"):
        opt.ESParams(popsize=7)
    with pytest.raises(ValueError, match="ESParams.optimizer"):
        opt.ESParams(optimizer="rmsprop")
    with pytest.raises(ValueError, match="CMAParams.popsize"):
        opt.CMAParams(popsize=1)
    assert opt.CMAParams().population(10) == 10 and opt.CMAParams().parents(10) == 5
    assert opt.CMAParams(popsize=32).population(10) == 32


# --------------------------------------------------------------------------------------------------
# jit / scan / vmap
# --------------------------------------------------------------------------------------------------


def test_full_loops_inside_one_scan():
    """Each optimizer's whole run is one jitted ``lax.scan`` (CMA-ES also vmapped over seeds)."""
    # Adam on an ill-conditioned quadratic
    a = jnp.array([1.0, 10.0, 100.0])
    adam = opt.AdamParams(learning_rate=0.05, max_grad_norm=10.0)

    @jax.jit
    def adam_run(x0):
        def body(state, _):
            g = jax.grad(lambda x: jnp.sum(a * x**2))(state.x)
            _, state = opt.adam_update(state, g, adam)
            return state, None

        return jax.lax.scan(body, opt.adam_init(x0), None, length=500)[0]

    state = adam_run(jnp.array([1.0, 1.0, 1.0]))
    assert float(jnp.max(jnp.abs(state.x))) < 1e-2 and int(state.count) == 500

    # OpenAI-ES
    es = opt.ESParams(popsize=20, sigma=0.05, adam=opt.AdamParams(learning_rate=0.02))
    es_state, _ = jax.jit(_run_es, static_argnums=(0, 2))(es, jnp.full(4, 0.5), 300, jax.random.key(5))
    assert float(sphere(es_state.mean)) < 0.05

    # CMA-ES, 4 seeds at once
    cma_params = opt.CMAParams()

    @jax.jit
    def cma_run(key):
        def body(state, k):
            x = opt.cmaes_ask(state, k, cma_params)
            return opt.cmaes_tell(state, x, rosenbrock(x), cma_params), None

        state = opt.cmaes_init(jnp.zeros(5), 0.5, cma_params)
        return jax.lax.scan(body, state, jax.random.split(key, 600))[0]

    states = jax.vmap(cma_run)(jax.random.split(jax.random.key(9), 4))
    assert states.mean.shape == (4, 5)
    f_final = rosenbrock(states.mean)
    assert int(jnp.sum(f_final < 1e-8)) >= 3, f_final
