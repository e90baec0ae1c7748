"""The cost of a gradient of the gait-tuning objective, as JSON (``hexapod bench``'s ``grad_*``
keys): the forward and the forward+backward rollout of `training.objective.Objective.mean_loss`
(the loss ``hexapod tune --method grad`` steps on, its windows truncated) side by side, at the
same robots and horizon.

`gradient_cost` compiles each program with JAX's persistent compilation cache off (cold
compiles: ``grad_forward_compile_s``, ``grad_compile_s``), reads XLA's memory analysis of each
compiled program (``grad_forward_memory_mb``, ``grad_memory_mb``: arguments, outputs and
temporaries, less what is aliased),
then times each after one untimed call. Throughput counts control ticks of the robots (env-steps,
`RslRlVecEnv.step`'s unit; a tick is `SimParams.n_substeps` physics steps);
``grad_to_forward_ratio`` is the forward+backward env-steps/s (``grad_env_steps_per_s``) over the
forward's (``grad_forward_env_steps_per_s``), so 1/4 means a gradient costs four forward rollouts.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from hexapod_mjx.benchmarks.physics import persistent_cache_disabled, ratio
from hexapod_mjx.sim import HexapodSim, resolve_engine
from hexapod_mjx.training.objective import Objective, initial_states
from hexapod_mjx.training.tunable import TuningSpace
from hexapod_mjx.training.tune import TuneConfig

MB = 1024.0**2


def _memory_mb(compiled: Any) -> float:
    """XLA's memory analysis of a compiled program: arguments + outputs + temporaries - aliased
    (MB); NaN where the backend gives none."""
    stats = compiled.memory_analysis()
    if stats is None:
        return float("nan")
    total = (
        stats.argument_size_in_bytes
        + stats.output_size_in_bytes
        + stats.temp_size_in_bytes
        - stats.alias_size_in_bytes
    )
    return total / MB


def _compile(fn: Callable, args: tuple, cold: bool) -> tuple[Any, float]:
    """(the compiled program, seconds to lower and compile it), the persistent cache off if `cold`."""
    start = time.perf_counter()
    if cold:
        with persistent_cache_disabled():
            compiled = fn.lower(*args).compile()
    else:
        compiled = fn.lower(*args).compile()
    return compiled, time.perf_counter() - start


def _calls_per_s(fn: Callable[[], Any], seconds: float) -> tuple[float, float, Any]:
    """(first call's seconds, calls per second after it: at least one timed call, until `seconds`
    have passed, the last call's output)."""
    start = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - start
    calls, start = 0, time.perf_counter()
    while True:
        out = jax.block_until_ready(fn())
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return first, calls / elapsed, out


def gradient_cost(
    objective: Objective,
    u: jax.Array,
    starts: Any,
    seconds: float = 0.0,
    cold: bool = True,
    log: Callable[[str], None] = lambda _msg: None,
) -> tuple[dict[str, Any], Callable]:
    """The forward and the forward+backward of ``objective.mean_loss(u, starts, truncate=True)``
    (u (dim,), `starts` batched over robots) compiled, measured and timed side by side.

    Returns (the figures, the compiled value-and-gradient program, called as ``program(u,
    starts)`` -> (loss, gradient)); `seconds` is each timing window (at least one call).

    Raises:
      FloatingPointError: the loss or the gradient at `u` is not finite.
    """
    robots = int(starts.diverged.shape[0])
    config = objective.config
    dt = objective.dt
    window = max(1, int(round(config.window_seconds / dt)))
    windows = -(-int(round(config.seconds / dt)) // window)
    ticks = windows * window  # what `rollout_totals` steps: whole windows

    def value(u: jax.Array, starts: Any) -> jax.Array:
        return objective.mean_loss(u, starts, truncate=True)[0]

    figures: dict[str, Any] = {"grad_robots": robots, "grad_ticks": ticks, "grad_window_ticks": window}
    programs = {}
    for name, fn in (("forward", jax.jit(value)), ("grad", jax.jit(jax.value_and_grad(value)))):
        cache = "persistent cache off" if cold else "cache on"
        log(f"{name}: compiling {robots} robots x {ticks} ticks ({cache})")
        compiled, compile_s = _compile(fn, (u, starts), cold)
        log(f"{name}: timing")
        first, rate, out = _calls_per_s(lambda c=compiled: c(u, starts), seconds)
        finite = all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jax.tree_util.tree_leaves(out))
        if not finite:
            raise FloatingPointError(f"the {name} rollout's output is not finite at the start point")
        prefix = "grad_forward" if name == "forward" else "grad"
        figures |= {
            f"{prefix}_compile_s": round(compile_s, 2),
            f"{prefix}_first_call_s": round(first, 3),
            f"{prefix}_env_steps_per_s": round(rate * robots * ticks, 1),
            f"{prefix}_memory_mb": round(_memory_mb(compiled), 1),
        }
        programs[name] = compiled
    figures["grad_to_forward_ratio"] = ratio(
        figures["grad_env_steps_per_s"], figures["grad_forward_env_steps_per_s"]
    )
    return figures, programs["grad"]


def run_gradient_benchmark(
    robots: int | None = None,
    seconds: float | None = None,
    timing_seconds: float = 0.0,
    log: Callable[[str], None] = lambda _msg: None,
) -> dict[str, Any]:
    """`gradient_cost` of the gradient step of ``hexapod tune --method grad`` on its defaults
    (`training.tune.TuneConfig`: its dtype, rollout and weights, the thesis controller as the
    start, randomized robots): `robots` (default ``TuneConfig.grad_seeds``) of `seconds` each
    (default ``RolloutConfig.seconds``)."""
    tune = TuneConfig()
    rollout = tune.rollout if seconds is None else dataclasses.replace(tune.rollout, seconds=seconds)
    robots = tune.grad_seeds if robots is None else robots
    dtype = jnp.float64 if tune.dtype == "float64" else jnp.float32
    space = TuningSpace()
    sim = HexapodSim(space.base.robot, dtype, resolve_engine("mjx", gradients=True))
    objective = Objective(sim, space, tune.weights, rollout)
    starts = jax.jit(lambda key: initial_states(sim, key, robots, rollout.randomize))(
        jax.random.PRNGKey(tune.seed)
    )
    u = space.to_unconstrained(space.initial_values()).astype(dtype)
    figures, _ = gradient_cost(objective, u, starts, timing_seconds, log=log)
    return {**figures, "grad_dtype": tune.dtype, "grad_seconds": float(rollout.seconds)}
