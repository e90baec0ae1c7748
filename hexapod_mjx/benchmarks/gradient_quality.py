"""How well the pathwise gradients of the gait-tuning objective point, as JSON (issue 27 part 2):
the cosine between the gradient ``hexapod tune --method grad`` steps on and a large-sample
evolution-strategies estimate of the gradient of the same objective smoothed in expectation.

    hexapod bench-gradients [--seconds 2,4] [--robots 4,16] [--pairs 64] [--sigma 0.1] [--json FILE]
        [--plot FILE.png]           (or --from-json FILE: plot a stored result, measure nothing)

For each rollout length: `robots` (the largest of ``--robots``) randomized robot starts; the
reference is the antithetic ES estimate of the gradient of J(u) = E_eps L(u + sigma eps) at the
thesis controller's u, L the mean loss over those robots (`Objective.evaluate`, the real forward
model, common random numbers):

    g_ES = 1 / (2 N sigma) sum_i (L(u + sigma eps_i) - L(u - sigma eps_i)) eps_i,   N = pairs.

Its own noise is stated by the cosine between its two halves (``es_half_cosine``): a
pathwise gradient cannot be expected to agree with the reference better than the reference
agrees with itself. Each pathwise gradient (``backward`` ``exact``: MJX's own, ``smoothed``: the
softer contact's of `params.ContactSmoothing`, `engine_mjx.with_smoothed_backward`) is that of
``Objective.mean_loss(u, starts, truncate=True)`` on the first k robots, k in ``--robots``.
"""

from __future__ import annotations

import json
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from hexapod_mjx.benchmarks.gradient import grad_tuner
from hexapod_mjx.training.objective import initial_states
from hexapod_mjx.training.tune import BACKWARDS, Tuner

CHUNK = 8  # ES candidates per compiled call (times the robots: 128 rollouts at 16 robots)


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    """a . b / (|a| |b|); NaN if either is zero."""
    norm = float(np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.dot(a, b) / norm) if norm > 0 else float("nan")


def es_gradient(tuner: Tuner, u: jax.Array, starts: Any, pairs: int, sigma: float, key: jax.Array):
    """(the antithetic ES gradient over `pairs` directions, its two halves' estimates), every
    candidate on every robot of `starts`."""
    eps = jax.random.normal(key, (pairs, u.shape[0]), u.dtype)
    candidates = jnp.concatenate([u + sigma * eps, u - sigma * eps])
    # In chunks of CHUNK candidates, one compiled program: one call of all 2 x 64 candidates x
    # 16 robots (2,048 rollouts) hung at 0 % CPU in XLA's CPU runtime (jax 0.10.2, 2026-12-25).
    evaluate = jax.jit(lambda c: tuner.objective.evaluate(c, starts)["loss"])
    padded = -(-len(candidates) // CHUNK) * CHUNK
    candidates_padded = jnp.concatenate(
        [candidates, jnp.broadcast_to(u, (padded - len(candidates), u.shape[0]))]
    )
    chunks = [np.asarray(evaluate(candidates_padded[i : i + CHUNK])) for i in range(0, padded, CHUNK)]
    losses = np.concatenate(chunks).astype(np.float64)[: len(candidates)]
    if not np.all(np.isfinite(losses)):
        raise FloatingPointError("an ES candidate's loss is not finite")
    weights = (losses[:pairs] - losses[pairs:]) / (2.0 * sigma)
    e = np.asarray(eps, np.float64)
    half = pairs // 2
    estimate = lambda rows: weights[rows] @ e[rows] / len(weights[rows])  # noqa: E731
    return estimate(slice(None)), estimate(slice(0, half)), estimate(slice(half, None))


def gradient_quality(
    seconds: tuple[float, ...] = (2.0, 4.0),
    robots: tuple[int, ...] = (4, 16),
    pairs: int = 64,
    sigma: float = 0.1,
    seed: int = 0,
    log=lambda _msg: None,
) -> dict[str, Any]:
    """The cosines (module docstring) per rollout length, robot count and backward."""
    rows = []
    most = max(robots)
    for horizon in seconds:
        reference = grad_tuner(most, horizon, "exact", seed)
        key_starts, key_es = jax.random.split(jax.random.PRNGKey(seed))
        starts = jax.jit(lambda k, t=reference: initial_states(t.sim, k, most, t.config.rollout.randomize))(
            key_starts
        )
        u = reference.x0
        log(f"{horizon:g} s: ES reference, {2 * pairs} candidates x {most} robots")
        start = time.perf_counter()
        g_es, half_a, half_b = es_gradient(reference, u, starts, pairs, sigma, key_es)
        es_s = time.perf_counter() - start
        for backward in BACKWARDS:
            for k in robots:
                tuner = grad_tuner(k, horizon, backward, seed)
                first = jax.tree_util.tree_map(lambda x, k=k: x[:k], starts)
                log(f"{horizon:g} s: {backward} gradient on {k} robots (compiling)")
                start = time.perf_counter()
                grad = jax.jit(jax.grad(lambda v, s, t=tuner: t.objective.mean_loss(v, s, True)[0]))
                g = np.asarray(grad(u, first), np.float64)
                if not np.all(np.isfinite(g)):
                    raise FloatingPointError(f"the {backward} gradient is not finite")
                rows.append(
                    {
                        "seconds": horizon,
                        "robots": k,
                        "backward": backward,
                        "cosine_to_es": round(cosine(g, g_es), 4),
                        "norm": float(np.linalg.norm(g)),
                        "compile_and_call_s": round(time.perf_counter() - start, 1),
                    }
                )
                log(json.dumps(rows[-1]))
        rows.append(
            {
                "seconds": horizon,
                "robots": most,
                "backward": "es_reference",
                "es_half_cosine": round(cosine(half_a, half_b), 4),
                "norm": float(np.linalg.norm(g_es)),
                "es_s": round(es_s, 1),
            }
        )
    return {"pairs": pairs, "sigma": sigma, "seed": seed, "dimension": int(u.shape[0]), "rows": rows}


def true_gradient_cosine(half_cosine: float) -> float:
    """The cosine the whole ES reference has to the true smoothed gradient, from the cosine h
    between its two halves: each half is the truth plus independent noise, so
    h = |g|^2 / (|g|^2 + s^2) and the whole (noise s^2 / 2) is at sqrt(2 h / (1 + h)) to g.
    A gradient equal to the truth would read about this against the reference."""
    h = max(half_cosine, 0.0)
    return float(np.sqrt(2.0 * h / (1.0 + h)))


def plot_gradient_quality(result: dict[str, Any], path: str, dpi: int = 100) -> None:
    """The cosine of each pathwise gradient to the ES reference against the rollout length, one
    line per backward and robot count, with what the true gradient would read
    (`true_gradient_cosine`) and the +-1 standard deviation band of a random direction
    (1 / sqrt(dimension)); written to `path` (.png, .svg, .pdf)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    fig, ax = plt.subplots(figsize=(7, 4.2), constrained_layout=True)
    random_sd = 1.0 / np.sqrt(result["dimension"])
    ax.axhspan(
        -random_sd, random_sd, color="0.85", label=f"random direction, +-1 sd (1/sqrt({result['dimension']}))"
    )
    reference = [r for r in rows if r["backward"] == "es_reference"]
    ax.plot(
        [r["seconds"] for r in reference],
        [true_gradient_cosine(r["es_half_cosine"]) for r in reference],
        "k--",
        marker="s",
        label="the true gradient would read (from the reference's half-cosine)",
    )
    curves = sorted({(r["backward"], r["robots"]) for r in rows if r["backward"] != "es_reference"})
    for i, (backward, robots) in enumerate(curves):
        line = sorted(
            (r["seconds"], r["cosine_to_es"])
            for r in rows
            if (r["backward"], r["robots"]) == (backward, robots)
        )
        ax.plot(
            *zip(*line, strict=True), marker="o", color=f"C{i}", label=f"{backward} backward, {robots} robots"
        )
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("rollout length (s)")
    ax.set_ylabel("cosine to the ES reference")
    ax.set_ylim(-1.0, 1.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title(
        f"pathwise gradients vs ES ({result['pairs']} pairs, sigma {result['sigma']:g}) at the thesis u"
    )
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
