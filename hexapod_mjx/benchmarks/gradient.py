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

import contextlib
import dataclasses
import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

from hexapod_mjx.benchmarks.physics import persistent_cache_disabled, ratio, time_calls
from hexapod_mjx.training.objective import Objective, initial_states
from hexapod_mjx.training.tune import TuneConfig, Tuner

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
    with persistent_cache_disabled() if cold else contextlib.nullcontext():
        compiled = fn.lower(*args).compile()
    return compiled, time.perf_counter() - start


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
    window, windows = objective.config.windows(objective.dt)
    ticks = windows * window  # what `rollout_totals` steps

    def value(u: jax.Array, starts: Any) -> jax.Array:
        return objective.mean_loss(u, starts, truncate=True)[0]

    figures: dict[str, Any] = {"grad_robots": robots, "grad_ticks": ticks, "grad_window_ticks": window}
    programs = {}
    for name, fn in (("forward", jax.jit(value)), ("grad", jax.jit(jax.value_and_grad(value)))):
        cache = "persistent cache off" if cold else "cache on"
        log(f"{name}: compiling {robots} robots x {ticks} ticks ({cache})")
        compiled, compile_s = _compile(fn, (u, starts), cold)
        log(f"{name}: timing")
        start = time.perf_counter()
        out = jax.block_until_ready(compiled(u, starts))
        first = time.perf_counter() - start
        calls, elapsed = time_calls(lambda c=compiled: jax.block_until_ready(c(u, starts)), seconds)
        rate = calls / elapsed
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


def grad_tuner(
    robots: int | None = None, seconds: float | None = None, backward: str = "exact", seed: int = 0
) -> Tuner:
    """The `Tuner` of ``hexapod tune --method grad`` on its defaults, with `robots` per gradient
    (``grad_seeds``), rollouts of `seconds`, `backward` and `seed` where given: the gradient the
    benchmarks measure (cost here, direction in `gradient_quality`)."""
    tune = TuneConfig(method="grad", backward=backward, seed=seed)
    if robots is not None:
        tune = dataclasses.replace(tune, grad_seeds=robots)
    if seconds is not None:
        tune = dataclasses.replace(tune, rollout=dataclasses.replace(tune.rollout, seconds=seconds))
    return Tuner(tune)


def run_gradient_benchmark(
    robots: int | None = None,
    seconds: float | None = None,
    timing_seconds: float = 0.0,
    log: Callable[[str], None] = lambda _msg: None,
    backward: str = "exact",
) -> dict[str, Any]:
    """`gradient_cost` of the gradient step of ``hexapod tune --method grad`` on its defaults
    (`training.tune.TuneConfig`: its dtype, rollout and weights, the thesis controller as the
    start, randomized robots): `robots` (default ``TuneConfig.grad_seeds``) of `seconds` each
    (default ``RolloutConfig.seconds``); `backward` is ``TuneConfig.backward`` (the smoothed
    contact's backward costs one more forward of the physics)."""
    tuner = grad_tuner(robots, seconds, backward)  # the tuner's own simulator, objective, start
    tune = tuner.config
    rollout = tune.rollout
    key = jax.random.PRNGKey(tune.seed)
    starts = jax.jit(lambda k: initial_states(tuner.sim, k, tune.grad_seeds, rollout.randomize))(key)
    u = tuner.x0
    figures, _ = gradient_cost(tuner.objective, u, starts, timing_seconds, log=log)
    return {
        **figures,
        "grad_dtype": tune.dtype,
        "grad_seconds": float(rollout.seconds),
        "grad_backward": backward,
    }


def step_stage_costs(robots: int = 16, seconds: float = 1.0) -> dict[str, Any]:
    """Where the gradient's cost sits inside one MJX physics step: each stage of ``mjx.step``
    (`mujoco.mjx._src.forward`'s order) jitted and vmapped over `robots` standing robots alone,
    forward and ``jax.grad`` of the sum of its output's floating leaves with respect to its input
    data, timed side by side for `seconds` each; and the whole step the same way. Returns
    {stage: {"forward_us", "grad_us", "ratio"}} (float32, the simulator's model, 0.4 s after a
    reset so all six feet are on the ground). The stages run one jitted call each, so their sum
    exceeds the fused step's time; the ratios are what they are for."""
    import jax.numpy as jnp
    from mujoco.mjx._src import collision_driver, constraint, forward, smooth, solver

    from hexapod_mjx.sim import HexapodSim

    sim = HexapodSim()
    model = sim.engine.model
    state = sim.reset(jax.random.PRNGKey(0), robots)
    for _ in range(100):
        state = sim.step(state, jnp.zeros((robots, 18), sim.dtype))
    stages = (
        ("kinematics", smooth.kinematics),
        ("com_pos", smooth.com_pos),
        ("crb", smooth.crb),
        ("factor_m", smooth.factor_m),
        ("collision", collision_driver.collision),
        ("make_constraint", constraint.make_constraint),
        ("transmission", smooth.transmission),
        ("fwd_velocity", forward.fwd_velocity),
        ("fwd_actuation", forward.fwd_actuation),
        ("fwd_acceleration", forward.fwd_acceleration),
        ("solve", solver.solve),
        ("euler", forward.euler),
    )

    def float_sum(data: Any) -> jax.Array:
        leaves = jax.tree_util.tree_leaves(data)
        return sum(jnp.sum(x) for x in leaves if jnp.issubdtype(x.dtype, jnp.floating))

    def timed(fn: Callable, data: Any) -> float:
        jax.block_until_ready(fn(data))
        calls, elapsed = time_calls(lambda: jax.block_until_ready(fn(data)), seconds)
        return elapsed / calls * 1e6

    def measure(stage: Callable, data: Any) -> dict[str, float]:
        fwd = jax.jit(jax.vmap(lambda d: stage(model, d)))
        grad = jax.jit(jax.vmap(jax.grad(lambda d: float_sum(stage(model, d)), allow_int=True)))
        f_us, g_us = timed(fwd, data), timed(grad, data)
        return {"forward_us": round(f_us, 1), "grad_us": round(g_us, 1), "ratio": ratio(g_us, f_us)}

    out: dict[str, Any] = {}
    data = state.data
    out["step"] = measure(forward.step, data)
    for name, stage in stages:
        out[name] = measure(stage, data)
        data = jax.jit(jax.vmap(lambda d, s=stage: s(model, d)))(data)
    return {"robots": robots, "stages": out}
