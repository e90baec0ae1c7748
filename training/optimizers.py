"""Optimizers in plain JAX (no optax): Adam, OpenAI-ES, guided ES and CMA-ES, as pure ask/tell functions.

Conventions shared by all three:

* **Minimization.** Every optimizer *minimizes*: Adam steps against the gradient, the evolution
  strategies rank lower fitness as better. To maximize a reward, pass ``-reward``.
* **Functional core.** States are ``flax.struct.dataclass`` pytrees of arrays, so they pass through
  ``jax.jit``, ``jax.vmap`` (e.g. over seeds) and ``jax.lax.scan`` (a whole optimization run in one
  compiled loop). Updates return new states; nothing is mutated.
* **Hyper-parameters are static.** ``AdamParams``, ``ESParams`` and ``CMAParams`` are frozen,
  hashable dataclasses whose fields are range-checked on construction (``hexapod_mjx.params``). They
  fix array shapes (population sizes) and Python-level constants, so close over them or mark them
  static (``jax.jit(f, static_argnames="params")``); they are never traced.
* **Non-finite values.** A non-finite gradient makes Adam skip the step (counted in
  ``AdamState.skipped``). A non-finite fitness (NaN, +inf *or* -inf) is ranked worst by both
  evolution strategies, so a candidate whose rollout blew up never pulls the search towards it.

References:

* Adam: D. P. Kingma, J. Ba, "Adam: A Method for Stochastic Optimization", ICLR 2015, Algorithm 1.
  Global-norm clipping as in R. Pascanu, T. Mikolov, Y. Bengio, "On the difficulty of training
  recurrent neural networks", ICML 2013, Algorithm 2.
* OpenAI-ES: T. Salimans, J. Ho, X. Chen, S. Sidor, I. Sutskever, "Evolution Strategies as a
  Scalable Alternative to Reinforcement Learning", arXiv:1703.03864 (2017), Algorithm 1 with
  mirrored (antithetic) sampling and centred-rank fitness shaping (their Sec. 2.2 and the
  reference implementation), the update applied by Adam, optional L2 weight decay.
* Guided ES: N. Maheswaranathan, L. Metz, G. Tucker, D. Choi, J. Sohl-Dickstein, "Guided
  evolutionary strategies: augmenting random search with surrogate gradients", ICML 2019: the
  perturbations are drawn from alpha/n I + (1 - alpha)/k U U^T, U an orthonormal basis of the k
  most recent surrogate gradients (their Algorithm 1), here with OpenAI-ES's mirrored sampling,
  centred ranks and Adam on the mean.
* CMA-ES: N. Hansen, "The CMA Evolution Strategy: A Tutorial", arXiv:1604.00772 (2016), the
  algorithm summary of its Appendix A and the default parameters of its Table 1, with positive
  recombination weights only (no active CMA, i.e. w_i = 0 for i > mu).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hexapod_mjx.params import Validated, param

__all__ = [
    "AdamParams",
    "AdamState",
    "adam_init",
    "adam_update",
    "clip_by_global_norm",
    "global_norm",
    "ESParams",
    "ESState",
    "es_init",
    "es_ask",
    "es_tell",
    "es_gradient",
    "centered_ranks",
    "GuidedESParams",
    "GuidedESState",
    "guided_es_init",
    "guided_es_guide",
    "guided_es_ask",
    "guided_es_tell",
    "CMAParams",
    "CMAState",
    "CMAConstants",
    "cmaes_constants",
    "cmaes_init",
    "cmaes_ask",
    "cmaes_tell",
]


# --------------------------------------------------------------------------------------------------
# Adam
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AdamParams(Validated):
    """Adam's hyper-parameters (Kingma & Ba 2015, Algorithm 1) plus global-norm clipping."""

    learning_rate: float = param(
        1e-3, unit="-", lo=0.0, lo_open=True, source="Kingma & Ba 2015", why="step size alpha"
    )
    beta1: float = param(
        0.9,
        unit="-",
        lo=0.0,
        hi=1.0,
        hi_open=True,
        source="Kingma & Ba 2015",
        why="exponential decay rate of the first-moment estimate",
    )
    beta2: float = param(
        0.999,
        unit="-",
        lo=0.0,
        hi=1.0,
        hi_open=True,
        source="Kingma & Ba 2015",
        why="exponential decay rate of the second-moment estimate",
    )
    eps: float = param(
        1e-8,
        unit="-",
        lo=0.0,
        lo_open=True,
        source="Kingma & Ba 2015",
        why="added to sqrt(v_hat) so the step stays bounded where the gradient vanishes",
    )
    max_grad_norm: float = param(
        0.0,
        unit="-",
        lo=0.0,
        source="Pascanu et al. 2013",
        why="global (all leaves) gradient norm above which the gradient is rescaled to this "
        "norm before the moments see it; 0 switches clipping off",
    )


@struct.dataclass
class AdamState:
    """Adam's iterate and moments; ``x`` may be any pytree (``m``, ``v`` share its structure).

    ``count`` is Algorithm 1's timestep t (steps taken); ``skipped`` counts steps refused because the
    gradient was not finite (those leave every other field unchanged).
    """

    x: Any
    m: Any
    v: Any
    count: jax.Array
    skipped: jax.Array


def global_norm(tree: Any) -> jax.Array:
    """Euclidean norm of all leaves of ``tree`` taken together."""
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.sqrt(sum(jnp.sum(jnp.square(leaf)) for leaf in leaves))


def clip_by_global_norm(tree: Any, max_norm: float) -> tuple[Any, jax.Array]:
    """Rescale ``tree`` to global norm ``max_norm`` if it is longer (Pascanu et al. 2013, Alg. 2).

    Returns ``(clipped, norm_before)``. ``max_norm <= 0`` returns the tree unchanged.
    """
    norm = global_norm(tree)
    if max_norm <= 0:
        return tree, norm
    scale = jnp.where(norm > max_norm, max_norm / jnp.where(norm > 0, norm, 1.0), 1.0)
    return jax.tree_util.tree_map(lambda g: g * scale.astype(g.dtype), tree), norm


def adam_init(x0: Any) -> AdamState:
    """Adam state at iterate ``x0`` (a pytree of float arrays) with zero moments, t = 0."""
    x0 = jax.tree_util.tree_map(jnp.asarray, x0)
    zeros = jax.tree_util.tree_map(jnp.zeros_like, x0)
    return AdamState(x=x0, m=zeros, v=zeros, count=jnp.zeros((), jnp.int32), skipped=jnp.zeros((), jnp.int32))


def _guarded(state: AdamState, new: AdamState, grad_norm: jax.Array) -> AdamState:
    """``new`` where the gradient was finite, else ``state`` with one more skipped step."""
    ok = jnp.isfinite(grad_norm)
    keep = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new, state)
    return keep.replace(skipped=state.skipped + jnp.where(ok, 0, 1).astype(state.skipped.dtype))


def adam_update(state: AdamState, grad: Any, params: AdamParams) -> tuple[Any, AdamState]:
    """One Adam step (Kingma & Ba 2015, Algorithm 1), minimizing: returns ``(new_x, new_state)``.

    With ``g`` the gradient, clipped to global norm ``max_grad_norm`` first when that is positive::

        t <- t + 1
        m <- beta1 m + (1 - beta1) g
        v <- beta2 v + (1 - beta2) g**2
        x <- x - lr (m / (1 - beta1**t)) / (sqrt(v / (1 - beta2**t)) + eps)

    If any gradient entry is non-finite the step is skipped: ``x``, ``m``, ``v`` and ``t`` stay as
    they were and ``skipped`` is incremented (jit/vmap-safe: a select, not a Python branch).
    """
    grad, norm = clip_by_global_norm(grad, params.max_grad_norm)
    t = state.count + 1
    b1, b2 = params.beta1, params.beta2
    m = jax.tree_util.tree_map(lambda m_, g: b1 * m_ + (1.0 - b1) * g, state.m, grad)
    v = jax.tree_util.tree_map(lambda v_, g: b2 * v_ + (1.0 - b2) * jnp.square(g), state.v, grad)
    tf = t.astype(jnp.result_type(float))
    c1 = 1.0 - b1**tf
    c2 = 1.0 - b2**tf

    def step(x, m_, v_):
        upd = params.learning_rate * (m_ / c1) / (jnp.sqrt(v_ / c2) + params.eps)
        return x - upd.astype(x.dtype)

    x = jax.tree_util.tree_map(step, state.x, m, v)
    new = _guarded(state, AdamState(x=x, m=m, v=v, count=t, skipped=state.skipped), norm)
    return new.x, new


def _sgd_update(state: AdamState, grad: Any, learning_rate: float, max_norm: float) -> AdamState:
    """Plain gradient descent on ``state.x`` with the same clipping and non-finite guard as Adam."""
    grad, norm = clip_by_global_norm(grad, max_norm)
    x = jax.tree_util.tree_map(lambda x_, g: x_ - (learning_rate * g).astype(x_.dtype), state.x, grad)
    return _guarded(state, state.replace(x=x, count=state.count + 1), norm)


# --------------------------------------------------------------------------------------------------
# OpenAI-ES
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ESParams(Validated):
    """OpenAI-ES hyper-parameters (Salimans et al. 2017); the mean's optimizer is ``adam``.

    ``adam.learning_rate`` is the step size on the mean when ``optimizer == "adam"``;
    ``learning_rate`` is used for ``optimizer == "sgd"``.
    """

    popsize: int = param(
        64,
        unit="-",
        lo=2,
        source="Salimans et al. 2017",
        why="candidates per generation; even: popsize/2 mirrored (antithetic) pairs",
    )
    sigma: float = param(
        0.02,
        unit="-",
        lo=0.0,
        lo_open=True,
        source="Salimans et al. 2017",
        why="initial standard deviation of the parameter perturbations",
    )
    sigma_decay: float = param(
        1.0,
        unit="-",
        lo=0.0,
        lo_open=True,
        hi=1.0,
        source="chosen",
        why="sigma is multiplied by this each generation; 1 keeps it fixed",
    )
    sigma_min: float = param(0.0, unit="-", lo=0.0, source="chosen", why="floor under a decaying sigma")
    optimizer: str = param(
        "adam",
        unit="-",
        choices=("adam", "sgd"),
        source="Salimans et al. 2017",
        why="how the gradient estimate moves the mean; the paper uses Adam",
    )
    learning_rate: float = param(
        0.01, unit="-", lo=0.0, lo_open=True, source="chosen", why="step size when optimizer='sgd'"
    )
    weight_decay: float = param(
        0.0,
        unit="-",
        lo=0.0,
        source="Salimans et al. 2017",
        why="L2 coefficient: weight_decay * mean is added to the gradient estimate (0.005 in "
        "the reference implementation); 0 switches it off",
    )
    adam: AdamParams = dataclasses.field(default_factory=lambda: AdamParams(learning_rate=0.01))

    def _check_relations(self) -> None:
        if self.popsize % 2:
            raise ValueError(f"ESParams.popsize = {self.popsize}; must be even (mirrored pairs)")
        if self.sigma_min > self.sigma:
            raise ValueError(f"ESParams.sigma_min = {self.sigma_min} must not exceed sigma = {self.sigma}")


@struct.dataclass
class ESState:
    """OpenAI-ES search state: the mean lives in ``opt.x`` (its Adam state), plus sigma."""

    opt: AdamState
    sigma: jax.Array
    generation: jax.Array

    @property
    def mean(self) -> jax.Array:
        return self.opt.x


def es_init(x0: jax.Array, params: ESParams) -> ESState:
    """ES state with mean ``x0`` (a 1-D vector), sigma ``params.sigma``, fresh Adam moments."""
    x0 = jnp.asarray(x0)
    if x0.ndim != 1:
        raise ValueError(f"es_init: x0 must be a 1-D vector, got shape {x0.shape}")
    return ESState(
        opt=adam_init(x0),
        sigma=jnp.asarray(params.sigma, x0.dtype),
        generation=jnp.zeros((), jnp.int32),
    )


def es_ask(state: ESState, key: jax.Array, params: ESParams) -> tuple[jax.Array, jax.Array]:
    """Mirrored candidates ``mean + sigma * noise``: returns ``(candidates, noise)``, both (pop, dim).

    ``noise[:pop/2]`` are standard-normal draws eps and ``noise[pop/2:] = -eps``, so candidate
    ``i`` and ``i + pop/2`` are an antithetic pair whose average is the mean exactly.
    """
    half = params.popsize // 2
    mean = state.mean
    eps = jax.random.normal(key, (half, mean.shape[0]), mean.dtype)
    noise = jnp.concatenate([eps, -eps], axis=0)
    return mean + state.sigma * noise, noise


def centered_ranks(fitness: jax.Array) -> jax.Array:
    """Centred-rank fitness shaping (Salimans et al. 2017): rank / (n - 1) - 0.5.

    The lowest fitness gets -0.5, the highest +0.5; the values are the n equally spaced points of
    [-0.5, 0.5] and sum to 0. Non-finite values (NaN, +-inf) are ranked highest, i.e. worst under
    minimization. Ties are broken by position.
    """
    fitness = jnp.asarray(fitness)
    n = fitness.shape[0]
    clean = jnp.where(jnp.isfinite(fitness), fitness, jnp.inf)
    order = jnp.argsort(clean, stable=True)
    ranks = jnp.zeros((n,), jnp.int32).at[order].set(jnp.arange(n, dtype=jnp.int32))
    dtype = fitness.dtype if jnp.issubdtype(fitness.dtype, jnp.floating) else jnp.result_type(float)
    return ranks.astype(dtype) / max(n - 1, 1) - 0.5


def es_gradient(state: ESState, noise: jax.Array, fitness: jax.Array, params: ESParams) -> jax.Array:
    """ES estimate of the gradient of the (rank-shaped, Gaussian-smoothed) loss at the mean.

    ``g = sum_i u_i noise_i / (pop * sigma) + weight_decay * mean`` with ``u`` the centred ranks of
    ``fitness``. With mirrored pairs this is the antithetic estimator of Salimans et al. 2017; for a
    smooth loss and small sigma it points along the true gradient (up to a positive scale).
    """
    u = centered_ranks(fitness).astype(noise.dtype)
    g = u @ noise / (noise.shape[0] * state.sigma)
    return g + params.weight_decay * state.mean


def es_tell(state: ESState, noise: jax.Array, fitness: jax.Array, params: ESParams) -> ESState:
    """Update the mean with the ES gradient estimate (Adam or SGD, minimizing) and decay sigma.

    ``noise`` is the second output of ``es_ask``; ``fitness[i]`` the loss of ``candidates[i]``.
    """
    g = es_gradient(state, noise, fitness, params)
    if params.optimizer == "adam":
        _, opt = adam_update(state.opt, g, params.adam)
    else:
        opt = _sgd_update(state.opt, g, params.learning_rate, params.adam.max_grad_norm)
    sigma = jnp.maximum(state.sigma * params.sigma_decay, params.sigma_min).astype(state.sigma.dtype)
    return ESState(opt=opt, sigma=sigma, generation=state.generation + 1)


# --------------------------------------------------------------------------------------------------
# Guided ES
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GuidedESParams(Validated):
    """Guided ES (Maheswaranathan et al. 2019): OpenAI-ES (``es``) whose perturbations lean towards
    the subspace of the ``subspace`` most recent surrogate gradients."""

    es: ESParams = dataclasses.field(default_factory=ESParams)
    alpha: float = param(
        0.5,
        unit="-",
        lo=0.0,
        hi=1.0,
        source="Maheswaranathan et al. 2019",
        why="share of the perturbation variance in the full space; 1 is plain ES, 0 searches "
        "the gradients' subspace only",
    )
    subspace: int = param(
        1, unit="-", lo=1, hi=64, source="chosen", why="k: surrogate gradients kept, newest first"
    )


@struct.dataclass
class GuidedESState:
    """Guided-ES state: the ES state and the k most recent surrogate gradients as unit rows
    (``guide`` (k, dim), newest first; a zero row is an empty slot or a non-finite gradient)."""

    es: ESState
    guide: jax.Array

    @property
    def mean(self) -> jax.Array:
        return self.es.mean

    @property
    def sigma(self) -> jax.Array:
        return self.es.sigma


def guided_es_init(x0: jax.Array, params: GuidedESParams) -> GuidedESState:
    """Guided-ES state with mean ``x0`` (1-D) and no surrogate gradient yet."""
    es = es_init(x0, params.es)
    return GuidedESState(es=es, guide=jnp.zeros((params.subspace, es.mean.shape[0]), es.mean.dtype))


def guided_es_guide(state: GuidedESState, surrogate: jax.Array) -> GuidedESState:
    """Pushes a surrogate gradient (e.g. a pathwise gradient of the loss at the mean), scaled to
    unit length, onto the front of ``guide``; the oldest drops out. Only its direction is used.
    A non-finite or zero gradient enters as a zero row, which `guided_es_ask` ignores."""
    norm = jnp.linalg.norm(surrogate)
    usable = jnp.isfinite(norm) & (norm > 0)
    row = jnp.where(usable, surrogate / jnp.where(usable, norm, 1.0), 0.0).astype(state.guide.dtype)
    return state.replace(guide=jnp.concatenate([row[None], state.guide[:-1]], axis=0))


def guided_es_ask(
    state: GuidedESState, key: jax.Array, params: GuidedESParams
) -> tuple[jax.Array, jax.Array]:
    """Mirrored candidates ``mean + sigma * noise`` with noise ~ N(0, alpha I + (1 - alpha) n/r U U^T).

    U (n, r) is an orthonormal basis (SVD) of the r linearly independent rows of ``guide``; the
    covariance has trace n, the same as plain ES's identity, so sigma means the same in both.
    With no usable surrogate gradient (r = 0) or ``alpha = 1`` the noise is `es_ask`'s draw for
    the same key exactly. Returns ``(candidates, noise)``, both (pop, n)."""
    half = params.es.popsize // 2
    mean = state.mean
    dim = mean.shape[0]
    iso = jax.random.normal(key, (half, dim), mean.dtype)
    # the kept rows are unit or zero: a singular value near 0 is an empty slot or a repeat
    basis, singular, _ = jnp.linalg.svd(state.guide.T, full_matrices=False)  # (n, k), (k,)
    independent = singular > 1e-3
    rank = jnp.sum(independent)
    alpha = jnp.where(rank > 0, params.alpha, 1.0).astype(mean.dtype)
    coeffs = jax.random.normal(jax.random.fold_in(key, 1), (half, params.subspace), mean.dtype)
    along = (coeffs * independent) @ basis.T
    scale = jnp.sqrt((1.0 - alpha) * dim / jnp.maximum(rank, 1)).astype(mean.dtype)
    eps = jnp.sqrt(alpha) * iso + scale * along
    noise = jnp.concatenate([eps, -eps], axis=0)
    return mean + state.sigma * noise, noise


def guided_es_tell(
    state: GuidedESState, noise: jax.Array, fitness: jax.Array, params: GuidedESParams
) -> GuidedESState:
    """`es_tell` on the guided draws: the centred-rank estimate along the perturbations taken
    (a descent direction of the smoothed loss, biased towards the guides' subspace)."""
    return state.replace(es=es_tell(state.es, noise, fitness, params.es))


# --------------------------------------------------------------------------------------------------
# CMA-ES
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CMAParams(Validated):
    """(mu/mu_w, lambda)-CMA-ES settings; the defaults are Hansen (2016) Table 1.

    ``c_sigma_offset`` and ``c_mu_offset`` generalize two Table 1 formulas so the constants of other
    implementations can be reproduced: pycma 4.x uses ``c_sigma_offset=3`` (and caps c_sigma at
    1/2) and ``c_mu_offset=0.25``.
    """

    popsize: int = param(
        0,
        unit="-",
        lo=0,
        source="Hansen 2016, Table 1",
        why="lambda, candidates per generation; 0 selects the default 4 + floor(3 ln n)",
    )
    c_m: float = param(
        1.0,
        unit="-",
        lo=0.0,
        lo_open=True,
        hi=1.0,
        source="Hansen 2016, Appendix A",
        why="learning rate of the mean",
    )
    alpha_cov: float = param(
        2.0,
        unit="-",
        lo=0.0,
        lo_open=True,
        source="Hansen 2016, Table 1",
        why="scales both covariance learning rates c_1 and c_mu",
    )
    c_sigma_offset: float = param(
        5.0,
        unit="-",
        lo=1.0,
        lo_open=True,
        source="Hansen 2016, Table 1",
        why="c_sigma = (mu_eff + 2) / (n + mu_eff + offset); the tutorial's 5 (pycma 4.x: 3)",
    )
    c_mu_offset: float = param(
        0.0,
        unit="-",
        lo=0.0,
        hi=1.0,
        source="Hansen 2016, Table 1",
        why="c_mu numerator alpha_cov (offset + mu_eff - 2 + 1/mu_eff); tutorial 0 (pycma 4.x: 0.25)",
    )
    hsig_threshold: float = param(
        1.4,
        unit="-",
        lo=0.0,
        lo_open=True,
        source="Hansen 2016, Appendix A",
        why="h_sigma = 1 while |p_sigma| / sqrt(1 - (1 - c_sigma)^(2(g+1))) < (this + 2/(n+1)) E|N(0,I)|",
    )

    def _check_relations(self) -> None:
        if self.popsize == 1:
            raise ValueError("CMAParams.popsize = 1; allowed: 0 (default) or >= 2")

    def population(self, dim: int) -> int:
        """lambda for a ``dim``-dimensional problem: ``popsize`` or 4 + floor(3 ln dim)."""
        return self.popsize if self.popsize else 4 + int(math.floor(3.0 * math.log(dim)))

    def parents(self, dim: int) -> int:
        """mu = floor(lambda / 2): the number of positively weighted (selected) candidates."""
        return self.population(dim) // 2


class CMAConstants(NamedTuple):
    """Derived strategy constants of Hansen (2016) Table 1 for one dimension (Python numbers)."""

    dim: int
    popsize: int
    mu: int
    weights: np.ndarray  # (mu,), positive, sum 1
    mu_eff: float
    c_sigma: float
    d_sigma: float
    c_c: float
    c_1: float
    c_mu: float
    chi_n: float  # E|N(0, I)|, exact


def cmaes_constants(dim: int, params: CMAParams) -> CMAConstants:
    """Weights, mu_eff and the learning rates of Hansen (2016) Table 1 for dimension ``dim``.

    * w'_i = ln((lambda + 1)/2) - ln i for i = 1..mu, normalized to sum 1 (negative weights of the
      tutorial's active update are not used);
    * mu_eff = 1 / sum w_i^2;
    * c_sigma = (mu_eff + 2) / (n + mu_eff + 5);  d_sigma = 1 + 2 max(0, sqrt((mu_eff-1)/(n+1)) - 1)
      + c_sigma;
    * c_c = (4 + mu_eff/n) / (n + 4 + 2 mu_eff/n);
    * c_1 = alpha_cov / ((n + 1.3)^2 + mu_eff);
    * c_mu = min(1 - c_1, alpha_cov (mu_eff - 2 + 1/mu_eff) / ((n + 2)^2 + alpha_cov mu_eff / 2));
    * E|N(0,I)| = sqrt(2) Gamma((n+1)/2) / Gamma(n/2), exactly rather than the tutorial's series
      sqrt(n) (1 - 1/(4n) + 1/(21 n^2)) (they differ by < 1e-3 relative for n >= 2).

    The ``c_sigma_offset`` and ``c_mu_offset`` fields replace the 5 and the implicit 0 above.
    """
    n = int(dim)
    if n < 1:
        raise ValueError(f"cmaes_constants: dim = {dim}; must be >= 1")
    lam = params.population(n)
    mu = lam // 2
    w = np.log((lam + 1) / 2.0) - np.log(np.arange(1, mu + 1, dtype=np.float64))
    w = w / w.sum()
    mu_eff = float(1.0 / np.sum(w**2))
    c_sigma = (mu_eff + 2.0) / (n + mu_eff + params.c_sigma_offset)
    d_sigma = 1.0 + 2.0 * max(0.0, math.sqrt((mu_eff - 1.0) / (n + 1.0)) - 1.0) + c_sigma
    c_c = (4.0 + mu_eff / n) / (n + 4.0 + 2.0 * mu_eff / n)
    a = params.alpha_cov
    c_1 = a / ((n + 1.3) ** 2 + mu_eff)
    c_mu = min(
        1.0 - c_1,
        a * (params.c_mu_offset + mu_eff - 2.0 + 1.0 / mu_eff) / ((n + 2.0) ** 2 + a * mu_eff / 2.0),
    )
    chi_n = math.sqrt(2.0) * math.exp(math.lgamma((n + 1) / 2.0) - math.lgamma(n / 2.0))
    return CMAConstants(n, lam, mu, w, mu_eff, c_sigma, d_sigma, c_c, c_1, c_mu, chi_n)


@struct.dataclass
class CMAState:
    """CMA-ES search distribution N(mean, sigma^2 cov) and its evolution paths.

    ``basis`` (B) and ``scales`` (D) are the eigendecomposition ``cov = B diag(D^2) B^T`` used for
    sampling and for ``cov^{-1/2} = B diag(1/D) B^T``; ``generation`` is the tutorial's g.
    """

    mean: jax.Array
    sigma: jax.Array
    cov: jax.Array
    basis: jax.Array
    scales: jax.Array
    p_sigma: jax.Array
    p_c: jax.Array
    generation: jax.Array


def _decompose(cov: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Symmetrize ``cov`` and return ``(cov, B, D)`` with eigenvalues floored at the dtype's tiny."""
    cov = 0.5 * (cov + cov.T)
    eigvals, basis = jnp.linalg.eigh(cov)
    scales = jnp.sqrt(jnp.maximum(eigvals, jnp.finfo(cov.dtype).tiny))
    return cov, basis, scales


def cmaes_init(x0: jax.Array, sigma0: float, params: CMAParams, cov0: jax.Array | None = None) -> CMAState:
    """CMA-ES state at mean ``x0`` (1-D), step size ``sigma0``, covariance ``cov0`` (default I)."""
    del params  # the constants depend only on the (static) dimension; kept for a uniform API
    mean = jnp.asarray(x0)
    if not jnp.issubdtype(mean.dtype, jnp.floating):
        mean = mean.astype(jnp.result_type(float))
    if mean.ndim != 1:
        raise ValueError(f"cmaes_init: x0 must be a 1-D vector, got shape {mean.shape}")
    n = mean.shape[0]
    cov = jnp.eye(n, dtype=mean.dtype) if cov0 is None else jnp.asarray(cov0, mean.dtype)
    cov, basis, scales = _decompose(cov)
    zeros = jnp.zeros((n,), mean.dtype)
    return CMAState(
        mean=mean,
        sigma=jnp.asarray(sigma0, mean.dtype),
        cov=cov,
        basis=basis,
        scales=scales,
        p_sigma=zeros,
        p_c=zeros,
        generation=jnp.zeros((), jnp.int32),
    )


def cmaes_ask(state: CMAState, key: jax.Array, params: CMAParams) -> jax.Array:
    """lambda candidates x_k = m + sigma B (D * z_k), z_k ~ N(0, I): shape (lambda, dim)."""
    n = state.mean.shape[0]
    lam = params.population(n)
    z = jax.random.normal(key, (lam, n), state.mean.dtype)
    y = (z * state.scales) @ state.basis.T
    return state.mean + state.sigma * y


def cmaes_tell(state: CMAState, candidates: jax.Array, fitness: jax.Array, params: CMAParams) -> CMAState:
    """One CMA-ES generation update from evaluated ``candidates`` (lambda, dim), minimizing.

    Hansen (2016), Appendix A, with y_i = (x_{i:lambda} - m) / sigma the mu best steps:

    * mean:     m' = m + c_m sigma sum_i w_i y_i
    * path:     p_s <- (1 - c_s) p_s + sqrt(c_s (2 - c_s) mu_eff) C^{-1/2} (m' - m) / (c_m sigma)
    * h_sigma:  1 if |p_s| / sqrt(1 - (1 - c_s)^(2(g+1))) < (1.4 + 2/(n+1)) E|N(0,I)|, else 0
    * path:     p_c <- (1 - c_c) p_c + h_sigma sqrt(c_c (2 - c_c) mu_eff) (m' - m) / (c_m sigma)
    * cov:      C <- (1 + c_1 delta(h_sigma) - c_1 - c_mu sum w) C + c_1 p_c p_c^T
                     + c_mu sum_i w_i y_i y_i^T,   delta(h_sigma) = (1 - h_sigma) c_c (2 - c_c)
    * sigma:    sigma <- sigma exp((c_s / d_s) (|p_s| / E|N(0,I)| - 1))
    * then C is symmetrized and eigendecomposed (``jnp.linalg.eigh``) for the next ask.

    ``candidates`` need not come from ``cmaes_ask`` (repaired or injected points are used as
    given). Non-finite fitness values rank worst; ties keep their order.
    """
    k = cmaes_constants(state.mean.shape[0], params)
    dtype = state.mean.dtype
    n = k.dim
    fitness = jnp.asarray(fitness)
    clean = jnp.where(jnp.isfinite(fitness), fitness, jnp.inf)
    order = jnp.argsort(clean, stable=True)[: k.mu]
    w = jnp.asarray(k.weights, dtype)
    sigma, mean = state.sigma, state.mean
    y = (jnp.asarray(candidates, dtype)[order] - mean) / sigma  # (mu, n)
    y_w = w @ y
    new_mean = mean + params.c_m * sigma * y_w
    step = (new_mean - mean) / (params.c_m * sigma)  # = y_w

    inv_sqrt_c_step = state.basis @ ((state.basis.T @ step) / state.scales)
    cs = k.c_sigma
    p_sigma = (1.0 - cs) * state.p_sigma + math.sqrt(cs * (2.0 - cs) * k.mu_eff) * inv_sqrt_c_step
    norm_ps = jnp.linalg.norm(p_sigma)
    g1 = (state.generation + 1).astype(dtype)
    h_sigma = (
        norm_ps / jnp.sqrt(1.0 - (1.0 - cs) ** (2.0 * g1))
        < (params.hsig_threshold + 2.0 / (n + 1.0)) * k.chi_n
    ).astype(dtype)
    cc = k.c_c
    p_c = (1.0 - cc) * state.p_c + h_sigma * math.sqrt(cc * (2.0 - cc) * k.mu_eff) * step

    delta_h = (1.0 - h_sigma) * cc * (2.0 - cc)
    rank_mu = (y.T * w) @ y
    cov = (
        (1.0 + k.c_1 * delta_h - k.c_1 - k.c_mu * float(np.sum(k.weights))) * state.cov
        + k.c_1 * jnp.outer(p_c, p_c)
        + k.c_mu * rank_mu
    )
    new_sigma = sigma * jnp.exp((cs / k.d_sigma) * (norm_ps / k.chi_n - 1.0))
    cov, basis, scales = _decompose(cov)
    return CMAState(
        mean=new_mean,
        sigma=new_sigma,
        cov=cov,
        basis=basis,
        scales=scales,
        p_sigma=p_sigma,
        p_c=p_c,
        generation=state.generation + 1,
    )
