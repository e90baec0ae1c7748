"""Gait tuning by vectorized rollouts: CMA-ES, OpenAI-ES, guided ES or Adam on analytic gradients.

One generation is one jitted function of (optimizer state, generation index): it draws that
generation's robots (randomized physics and start poses from ``fold_in(seed, generation)``),
evaluates the candidates on all of them at once (`objective.Objective`: population x seeds
robots, common random numbers across candidates) and updates the optimizer
(`training.optimizers`). Because a generation depends only on the state and its index, a run that
is stopped and resumed from its checkpoint continues exactly as if it had not stopped.

* ``cmaes``: Hansen's CMA-ES; the distribution mean is evaluated every generation with the
  candidates (it is the recommended solution).
* ``es``: OpenAI-ES (mirrored sampling, centred ranks, Adam on the mean).
* ``grad``: Adam on ``jax.grad`` of the mean loss over ``grad_seeds`` robots through the MJX
  rollout, truncated to ``RolloutConfig.window_seconds`` windows (`objective.rollout_totals`);
  a non-finite gradient skips the step (counted).
* ``guided``: guided ES (Maheswaranathan et al. 2019): each generation first takes the pathwise
  gradient of ``grad``'s loss at the mean on ``grad_seeds`` robots (MJX), then draws OpenAI-ES's
  mirrored candidates from a covariance that leans towards the recent gradients
  (``guide_alpha``, ``guide_subspace``) and rolls them out on the run's engine (the C engine on a
  CPU): a first/zeroth-order hybrid whose ranking is zeroth order, so a gradient that points
  wrongly costs samples but cannot pull the mean by itself.

Scale-out, in one process: the robot batch is sharded over the process's devices
(``jax.local_devices()``) along one mesh axis (``robots``) with ``jax.sharding``; XLA partitions
the vmapped rollout, so one device and many give the same numbers. Over several processes
(`hexapod_mjx.scaleout`: ``hexapod --processes N tune``, or torchrun on several machines) a
generation is three steps: every process asks the optimizer for the same candidates (same state,
same key), rolls out its contiguous share of the candidates x robots (`scaleout.share`), and
the per-robot terms are all-gathered, so every process tells the optimizer the same fitness and
keeps the same state (compared bit for bit every generation, `scaleout.check_identical`).
Process 0 alone writes the checkpoint; a resume reads it on process 0 and broadcasts it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from hexapod_mjx import provenance, scaleout
from hexapod_mjx.constants import THESIS_TILT_BAND
from hexapod_mjx.controllers import config as controller_config
from hexapod_mjx.params import ContactSmoothing, Validated, from_dict, param, to_dict
from hexapod_mjx.sim import HexapodSim, engine_param, resolve_engine
from hexapod_mjx.training import optimizers as opt
from hexapod_mjx.training.objective import (
    Objective,
    ObjectiveWeights,
    RolloutConfig,
    initial_states,
)
from hexapod_mjx.training.tunable import TuningSpace, concrete

METHODS = ("cmaes", "es", "grad", "guided")
GRADIENT_METHODS = ("grad", "guided")  # the methods that differentiate the MJX rollout
BACKWARDS = ("exact", "smoothed")
CHECKPOINT_SCHEMA = 1


@dataclass(frozen=True)
class TuneConfig(Validated):
    """Everything that determines a tuning run (stored in its checkpoint)."""

    method: str = param("cmaes", unit="", choices=METHODS, source="chosen", why="optimizer")
    seed: int = param(0, unit="-", lo=0, hi=2**31 - 1, source="chosen", why="all randomness of the run")
    budget_minutes: float = param(
        10.0, unit="min", lo=0.0, lo_open=True, source="chosen", why="wall clock incl. compilation"
    )
    generations: int = param(0, unit="-", lo=0, source="chosen", why="stop after this many; 0: budget only")
    population: int = param(
        12,
        unit="-",
        lo=2,
        hi=4096,
        source="Hansen 2016",
        why="candidates per generation (CMA-ES 4 + 3 ln 19)",
    )
    seeds: int = param(4, unit="-", lo=1, hi=4096, source="chosen", why="robots per candidate")
    sigma: float = param(
        0.5, unit="-", lo=0.0, lo_open=True, source="chosen", why="initial step size in the unconstrained u"
    )
    learning_rate: float = param(
        0.05, unit="-", lo=0.0, lo_open=True, source="chosen", why="Adam step on u (es, grad)"
    )
    grad_seeds: int = param(
        16,
        unit="-",
        lo=1,
        hi=4096,
        source="chosen",
        why="robots per gradient step (grad; guided: per surrogate gradient)",
    )
    guide_alpha: float = param(
        0.5,
        unit="-",
        lo=0.0,
        hi=1.0,
        source="Maheswaranathan et al. 2019",
        why="guided: share of the perturbation variance in the full space (1: plain ES)",
    )
    guide_subspace: int = param(
        1, unit="-", lo=1, hi=64, source="chosen", why="guided: pathwise gradients the search leans on"
    )
    dtype: str = param(
        "float32", unit="", choices=("float32", "float64"), source="chosen", why="rollout precision"
    )
    engine: str = engine_param()
    backward: str = param(
        "exact",
        unit="",
        choices=BACKWARDS,
        source="chosen",
        why="grad, guided: the physics' gradient, the real contact's (exact) or the softer contact's of "
        "`smoothing` at the same states (smoothed; the forward stays the real model)",
    )
    smoothing: ContactSmoothing = dataclasses.field(default_factory=ContactSmoothing)
    rollout: RolloutConfig = dataclasses.field(default_factory=RolloutConfig)
    weights: ObjectiveWeights = dataclasses.field(default_factory=ObjectiveWeights)

    def _check_relations(self) -> None:
        if self.method in ("es", "guided") and self.population % 2:
            raise ValueError(
                f"TuneConfig.population = {self.population}; {self.method} needs an even population"
            )
        if self.backward == "smoothed" and self.method not in GRADIENT_METHODS:
            raise ValueError(
                "TuneConfig.backward = 'smoothed' shapes gradients; allowed with method "
                f"{self.method!r}: 'exact'"
            )
        if self.method == "grad" and self.engine == "mujoco":
            raise ValueError(
                "TuneConfig.engine = 'mujoco' has no gradients; allowed with method 'grad': 'mjx' or 'auto'"
            )


def robots_per_generation(config: TuneConfig) -> int:
    """Robots one generation simulates (the mean is evaluated with the CMA-ES/ES candidates;
    guided ES adds its gradient's robots)."""
    return population_robots(config) + (config.grad_seeds if config.method in GRADIENT_METHODS else 0)


def population_robots(config: TuneConfig) -> int:
    """Robots of a generation's candidates and mean (CMA-ES, ES, guided ES); 0 for grad."""
    return 0 if config.method == "grad" else (config.population + 1) * config.seeds


def run_metadata(packages: tuple[str, ...] = provenance.PACKAGES) -> dict[str, Any]:
    """What a run records about where it ran: package versions, source commit, machine."""
    return {
        "versions": provenance.installed_versions(packages),
        "commit": provenance.commit_label(),
        "machine": platform.platform(),
    }


class Tuner:
    """A tuning run: builds the simulator, objective, optimizer and the jitted generation.

    Args:
      config: the run. space: the tuned parameters (default `TuningSpace()`).
      devices: this process's devices to shard its robots over (default ``jax.local_devices()``).

    With several processes (`scaleout`) a generation runs as ask, the process's share of the
    rollouts, all-gather, tell (module docstring); one process runs it as one jitted function.
    """

    def __init__(self, config: TuneConfig, space: TuningSpace | None = None, devices=None):
        self.config = config
        self.space = space or TuningSpace()
        dtype = jnp.float64 if config.dtype == "float64" else jnp.float32
        engine = resolve_engine(config.engine, gradients=config.method == "grad")
        backward = config.smoothing if config.backward == "smoothed" else None
        differentiates = config.method in GRADIENT_METHODS
        # the rollouts that are ranked or scored (and held out) step `sim`; gradients `grad_sim`
        robot = self.space.base.robot
        self.sim = HexapodSim(robot, dtype, engine, backward=backward if engine == "mjx" else None)
        self.objective = Objective(self.sim, self.space, config.weights, config.rollout)
        self.grad_sim, self.grad_objective = self.sim, self.objective
        if differentiates and engine != "mjx":
            self.grad_sim = HexapodSim(robot, dtype, "mjx", backward=backward)
            self.grad_objective = Objective(self.grad_sim, self.space, config.weights, config.rollout)
        self.devices = list(devices or jax.local_devices())
        self.processes = jax.process_count()
        if self.processes > 1 and differentiates and config.grad_seeds % self.processes:
            raise ValueError(
                f"TuneConfig: grad_seeds = {config.grad_seeds} must be a multiple of the "
                f"{self.processes} processes it is split over"
            )
        shares = {"(population + 1) * seeds": (population_robots(config), None)}
        if differentiates:
            shares["grad_seeds"] = (config.grad_seeds, config.grad_seeds // self.processes)
        for what, (robots, per_process) in shares.items():
            per_process = len(scaleout.share(robots)) if per_process is None else per_process
            if robots and per_process % len(self.devices):
                raise ValueError(
                    f"TuneConfig: {what} = {robots} robots per generation ({per_process} per process) "
                    f"must be a multiple of the {len(self.devices)} devices they are sharded over"
                )
        self.mesh = Mesh(np.array(self.devices), ("robots",))
        self.robot_sharding = NamedSharding(self.mesh, PartitionSpec("robots"))
        self.x0 = self.space.to_unconstrained(self.space.initial_values()).astype(dtype)
        self._generation = jax.jit(self._generation_fn)
        self._ask = jax.jit(self._ask_fn)
        self._tell = jax.jit(self._tell_fn)
        self._share_terms = jax.jit(self._share_terms_fn, static_argnums=(0,))
        self._grad_share = jax.jit(self._grad_share_fn)
        self._heldout_programs: dict[RolloutConfig, tuple[Objective, Callable]] = {}

    # --- optimizer ---------------------------------------------------------------------------
    @property
    def cma_params(self) -> opt.CMAParams:
        return opt.CMAParams(popsize=self.config.population)

    @property
    def es_params(self) -> opt.ESParams:
        c = self.config
        return opt.ESParams(
            popsize=c.population, sigma=c.sigma, adam=opt.AdamParams(learning_rate=c.learning_rate)
        )

    @property
    def guided_params(self) -> opt.GuidedESParams:
        c = self.config
        return opt.GuidedESParams(es=self.es_params, alpha=c.guide_alpha, subspace=c.guide_subspace)

    @property
    def adam_params(self) -> opt.AdamParams:
        return opt.AdamParams(learning_rate=self.config.learning_rate, max_grad_norm=1.0)

    def init_state(self) -> Any:
        """The optimizer state at generation 0, started at the base controller's parameters.

        Its leaves get exactly the dtypes a generation returns (no weak types), so the jitted
        generation compiles once."""
        if self.config.method == "cmaes":
            state = opt.cmaes_init(self.x0, self.config.sigma, self.cma_params)
        elif self.config.method == "es":
            state = opt.es_init(self.x0, self.es_params)
        elif self.config.method == "guided":
            state = opt.guided_es_init(self.x0, self.guided_params)
        else:
            state = opt.adam_init(self.x0)
        shapes = jax.eval_shape(self._generation_fn, state, jnp.zeros((), jnp.int32))[0]
        return self.place(jax.tree_util.tree_map(lambda x, s: jnp.asarray(x, s.dtype), state, shapes))

    def place(self, state: Any) -> Any:
        """The optimizer state replicated on the mesh, as a generation returns it (a different
        input sharding would compile the generation again)."""
        return jax.device_put(state, NamedSharding(self.mesh, PartitionSpec()))

    @staticmethod
    def solution(state: Any) -> jax.Array:
        """The current recommended u: the CMA-ES / ES / guided-ES mean, Adam's iterate."""
        return state.mean if hasattr(state, "mean") else state.x

    # --- one generation ----------------------------------------------------------------------
    def _starts(self, key: jax.Array, robots: int, sim: HexapodSim | None = None):
        state = initial_states(sim or self.sim, key, robots, self.config.rollout.randomize)
        return jax.lax.with_sharding_constraint(state, self.robot_sharding)

    def _gradient_starts(self, generation: jax.Array):
        """The `grad_seeds` robots generation `generation` differentiates (on `grad_sim`)."""
        key = jax.random.fold_in(jax.random.PRNGKey(self.config.seed), generation)
        return self._starts(jax.random.split(key)[1], self.config.grad_seeds, self.grad_sim)

    def _value_and_grad(self, u: jax.Array, starts: Any) -> tuple:
        """((mean loss, mean terms), d loss / d u) of the truncated rollouts from `starts`."""
        return jax.value_and_grad(self.grad_objective.mean_loss, has_aux=True)(u, starts, True)

    def _generation_fn(self, state: Any, generation: jax.Array) -> tuple[Any, dict]:
        c = self.config
        if c.method == "grad":
            (value, terms), grad = self._value_and_grad(state.x, self._gradient_starts(generation))
            _, new_state = opt.adam_update(state, grad, self.adam_params)
            stats = dict(terms, best_candidate_loss=value, grad_norm=opt.global_norm(grad))
            return new_state, stats
        grad = None
        if c.method == "guided":
            _, grad = self._value_and_grad(state.mean, self._gradient_starts(generation))
            state = opt.guided_es_guide(state, grad)
        everyone, noise, starts = self._ask_fn(state, generation)
        result = self.objective.evaluate(everyone, starts, self.robot_sharding)
        return self._tell_fn(state, everyone, noise, result, grad)

    def _ask_fn(self, state: Any, generation: jax.Array) -> tuple[jax.Array, Any, Any]:
        """(the mean and the candidates (pop + 1, dim), ES noise or None, the robot starts)."""
        c = self.config
        key = jax.random.fold_in(jax.random.PRNGKey(c.seed), generation)
        k_ask, k_env = jax.random.split(key)
        starts = self._starts(k_env, c.seeds)
        if c.method == "cmaes":
            candidates, noise = opt.cmaes_ask(state, k_ask, self.cma_params), None
        elif c.method == "guided":
            candidates, noise = opt.guided_es_ask(state, k_ask, self.guided_params)
        else:
            candidates, noise = opt.es_ask(state, k_ask, self.es_params)
        return jnp.concatenate([self.solution(state)[None], candidates]), noise, starts

    def _tell_fn(
        self, state: Any, everyone: jax.Array, noise: Any, result: dict, grad: Any = None
    ) -> tuple[Any, dict]:
        """The optimizer step from the candidates' mean terms `result` (`Objective.evaluate`);
        `grad`: guided ES's pathwise gradient of this generation (reported as ``grad_norm``)."""
        fitness = result["loss"][1:]
        if self.config.method == "cmaes":
            new_state = opt.cmaes_tell(state, everyone[1:], fitness, self.cma_params)
        elif self.config.method == "guided":
            new_state = opt.guided_es_tell(state, noise, fitness, self.guided_params)
        else:
            new_state = opt.es_tell(state, noise, fitness, self.es_params)
        stats = {k: v[0] for k, v in result.items() if k != "loss_per_robot"}
        stats["best_candidate_loss"] = jnp.min(fitness)
        stats["sigma"] = new_state.sigma
        if grad is not None:
            stats["grad_norm"] = opt.global_norm(grad)
        return new_state, stats

    def _share_terms_fn(self, objective: Objective, u: jax.Array, starts: Any, rows: jax.Array) -> dict:
        """`Objective.robot_terms` of the robots `rows` of the flat batch (u (robots, dim), starts
        (robots)): this process's share."""
        take = lambda x: jnp.take(x, rows, axis=0)  # noqa: E731
        return objective.robot_terms(take(u), jax.tree_util.tree_map(take, starts))

    def split_terms(self, objective: Objective, u: jax.Array, starts: Any) -> dict[str, np.ndarray]:
        """`Objective.robot_terms` of a flat robot batch computed over all processes (each its
        `scaleout.share`), gathered: the same per-robot terms on every process."""
        robots = u.shape[0]
        rows = jnp.asarray(scaleout.share(robots), jnp.int32)
        return scaleout.gather_share(self._share_terms(objective, u, starts, rows), robots)

    def _split_generation(self, state: Any, index: jax.Array) -> tuple[Any, dict]:
        """One CMA-ES / ES / guided-ES generation over all processes (module docstring)."""
        grad = None
        if self.config.method == "guided":
            grad = self._split_gradient(state, index)[2]
            state = opt.guided_es_guide(state, grad)
        everyone, noise, starts = self._ask(state, index)
        pop, seeds = everyone.shape[0], self.config.seeds
        u = jnp.repeat(everyone, seeds, axis=0)
        tiled = jax.tree_util.tree_map(lambda x: jnp.tile(x, (pop,) + (1,) * (x.ndim - 1)), starts)
        terms = self.split_terms(self.objective, u, tiled)
        # Objective.evaluate's reduction: robot p * seeds + s runs candidate p from start s.
        per_robot = {k: v.reshape(pop, seeds) for k, v in terms.items()}
        result = {k: jnp.asarray(v.mean(axis=1)) for k, v in per_robot.items()}
        result["loss_per_robot"] = jnp.asarray(per_robot["loss"])
        return self._tell(state, everyone, noise, result, grad)

    def _grad_share_fn(self, state: Any, generation: jax.Array, rank: jax.Array) -> tuple:
        """This process's equal share of the gradient robots: (mean loss, mean terms, gradient)."""
        starts = self._gradient_starts(generation)
        per = self.config.grad_seeds // self.processes
        mine = jax.tree_util.tree_map(lambda x: jax.lax.dynamic_slice_in_dim(x, rank * per, per), starts)
        (value, terms), grad = self._value_and_grad(self.solution(state), mine)
        return value, terms, grad

    def _split_gradient(self, state: Any, index: jax.Array) -> tuple:
        """(mean loss, mean terms, gradient) over all processes: the mean of their equal shares."""
        rank = jnp.asarray(scaleout.place().rank, jnp.int32)
        shares = scaleout.allgather(
            jax.tree_util.tree_map(lambda x: x[None], self._grad_share(state, index, rank))
        )
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x.mean(axis=0)), shares)

    def _split_grad_step(self, state: Any, index: jax.Array) -> tuple[Any, dict]:
        """One Adam step over all processes: the mean of the processes' equal shares."""
        value, terms, grad = self._split_gradient(state, index)
        _, new_state = opt.adam_update(state, grad, self.adam_params)
        return new_state, dict(terms, best_candidate_loss=value, grad_norm=opt.global_norm(grad))

    def generation(self, state: Any, index: int) -> tuple[Any, dict[str, float]]:
        """Runs generation `index` from `state`: (new state, the solution's terms before the step).

        With several processes every process must call it with the same state and index; the
        new state is the same on all of them (`scaleout.check_identical` in `run`)."""
        index = jnp.asarray(index, jnp.int32)
        if self.processes == 1:
            new_state, stats = self._generation(state, index)
        elif self.config.method == "grad":
            new_state, stats = self._split_grad_step(state, index)
        else:
            new_state, stats = self._split_generation(state, index)
        return new_state, {k: float(v) for k, v in stats.items()}

    # --- evaluation on held-out robots ----------------------------------------------------------
    def heldout(
        self,
        candidates: dict[str, jax.Array],
        robots: int,
        seconds: float,
        settle_seconds: float,
        key: int = 10_000,
    ) -> dict[str, dict[str, float]]:
        """Each named u on `robots` randomized robots never used in tuning (a different key
        stream: ``PRNGKey(key)``, not ``fold_in(seed, g)``), ``seconds`` long of which the first
        ``settle_seconds`` are not scored, common random numbers across the candidates. Returns
        name -> {term: mean, ``<term>_std``, falls, the worst robot's peak tilt and current-limit
        fraction, the robots whose peak tilt left the thesis's 0.05 rad band}."""
        rollout = dataclasses.replace(self.config.rollout, seconds=seconds, settle_seconds=settle_seconds)
        if rollout not in self._heldout_programs:  # one compile per rollout, however many calls
            objective = Objective(self.sim, self.space, self.config.weights, rollout)
            self._heldout_programs[rollout] = (objective, jax.jit(objective.robot_terms))
        objective, robot_terms = self._heldout_programs[rollout]
        names = list(candidates)
        u = jnp.stack([jnp.asarray(candidates[n], self.sim.dtype) for n in names])
        starts = initial_states(self.sim, jax.random.PRNGKey(key), robots, rollout.randomize)
        pop = len(names)
        tiled = jax.tree_util.tree_map(lambda x: jnp.tile(x, (pop,) + (1,) * (x.ndim - 1)), starts)
        u_all = jnp.repeat(u, robots, axis=0)
        if self.processes == 1:
            terms = robot_terms(u_all, tiled)
        else:
            terms = self.split_terms(objective, u_all, tiled)
        out = {}
        for i, name in enumerate(names):
            sel = {k: np.asarray(v).reshape(pop, robots)[i] for k, v in terms.items()}
            ok = sel["fallen"] < 0.5
            row: dict[str, float] = {"robots": robots, "seconds": seconds, "falls": int((~ok).sum())}
            for k, v in sel.items():
                row[k] = float(v.mean())
                row[f"{k}_std"] = float(v.std())
            row["tilt_max_all"] = float(sel["tilt_max"].max())
            row["outside_tilt_band"] = int((sel["tilt_max"] > THESIS_TILT_BAND).sum())
            row["saturated_fraction_max"] = float(sel["saturated_fraction"].max())
            out[name] = row
        return out


# --- checkpoints ---------------------------------------------------------------------------------
def save_checkpoint(
    run_dir: Path,
    tuner: Tuner,
    state: Any,
    generation: int,
    elapsed: float,
    history: list,
    solutions: list[np.ndarray] | None = None,
):
    """Writes the optimizer state (exact, .npz), the history and the metadata of a run, and
    `solutions`: the recommended u after each generation (``solutions.npy``, (generations, dim);
    `solution_at` reads it for equal-wall-clock comparisons)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    leaves = jax.tree_util.tree_leaves(state)
    tmp = run_dir / "state.tmp.npz"
    np.savez(tmp, *[np.asarray(x) for x in leaves])
    os.replace(tmp, run_dir / "state.npz")
    if solutions is not None:
        with open(run_dir / "solutions.tmp.npy", "wb") as f:
            np.save(f, np.asarray(solutions, np.float64).reshape(len(solutions), -1))
        os.replace(run_dir / "solutions.tmp.npy", run_dir / "solutions.npy")
    meta = {
        "schema": CHECKPOINT_SCHEMA,
        "config": to_dict(tuner.config),
        "generation": generation,
        "elapsed_seconds": elapsed,
        "devices": len(tuner.devices),
        "processes": tuner.processes,
        "labels": tuner.space.labels(),
        **run_metadata(),
    }
    (run_dir / "meta.tmp.json").write_text(json.dumps(meta, indent=2) + "\n")
    os.replace(run_dir / "meta.tmp.json", run_dir / "meta.json")
    (run_dir / "history.tmp.json").write_text(json.dumps(history) + "\n")
    os.replace(run_dir / "history.tmp.json", run_dir / "history.json")


def load_checkpoint(run_dir: Path) -> tuple[TuneConfig, dict, list, list[np.ndarray]]:
    """(config, metadata, history, state leaves) of a run directory.

    Raises:
      ValueError: when the directory holds no checkpoint or one of another schema.
    """
    meta_path = run_dir / "meta.json"
    if not meta_path.exists():
        raise ValueError(f"{run_dir}: no meta.json there; not a tuning checkpoint")
    meta = json.loads(meta_path.read_text())
    if meta.get("schema") != CHECKPOINT_SCHEMA:
        raise ValueError(
            f"{meta_path}: schema {meta.get('schema')!r}; this version reads {CHECKPOINT_SCHEMA}"
        )
    # a run from before the engine setting stepped MJX: it resumes on MJX, exactly
    config = from_dict(TuneConfig, {"engine": "mjx", **meta["config"]})
    history = json.loads((run_dir / "history.json").read_text())
    with np.load(run_dir / "state.npz") as z:
        leaves = [z[f"arr_{i}"] for i in range(len(z.files))]
    return config, meta, history, leaves


def load_solutions(run_dir: Path) -> list[np.ndarray]:
    """The recommended u after each generation of a run (empty for a run saved before
    ``solutions.npy`` was written)."""
    path = run_dir / "solutions.npy"
    return list(np.load(path)) if path.exists() else []


def solution_at(run_dir: Path, minutes: float) -> tuple[np.ndarray | None, dict | None]:
    """The solution a run recommended after `minutes` of its wall clock (compilation included):
    that of the last generation finished by then, with its history record; (None, None) when no
    generation had finished. This is what a budget of `minutes` would have returned, so one long
    run gives the shorter budgets' results as well (the comparisons of docs/TUNING.md).

    Raises:
      ValueError: the run holds no per-generation solutions, or fewer than its history.
    """
    _, _, history, _ = load_checkpoint(run_dir)
    solutions = load_solutions(run_dir)
    if len(solutions) < len(history):
        raise ValueError(
            f"{run_dir}: {len(solutions)} per-generation solutions for {len(history)} generations; "
            "the run was made before solutions.npy was kept"
        )
    done = [i for i, r in enumerate(history) if r["elapsed_seconds"] <= minutes * 60.0]
    if not done:
        return None, None
    return solutions[done[-1]], history[done[-1]]


def restore_state(tuner: Tuner, leaves: list[np.ndarray]) -> Any:
    """The optimizer state from saved leaves (structure from a fresh state of the same config)."""
    template = tuner.init_state()
    treedef = jax.tree_util.tree_structure(template)
    if treedef.num_leaves != len(leaves):
        raise ValueError("checkpoint state does not match the configured method")
    typed = [
        jnp.asarray(x, t.dtype) for x, t in zip(leaves, jax.tree_util.tree_leaves(template), strict=True)
    ]
    return tuner.place(jax.tree_util.tree_unflatten(treedef, typed))


# --- the run -------------------------------------------------------------------------------------
def run(
    config: TuneConfig,
    run_dir: Path,
    resume: bool = False,
    progress: Callable[[dict], None] | None = None,
    tensorboard: bool = True,
    space: TuningSpace | None = None,
    tuner: Tuner | None = None,
) -> dict[str, Any]:
    """Tunes until the budget or the generation count is reached, checkpointing every generation.

    Args:
      config: the run (ignored when resuming: the checkpoint's config is used).
      run_dir: checkpoint directory (``checkpoints/<run>``).
      resume: continue the run in `run_dir`.
      progress: called with each generation's record.
      tensorboard: write TensorBoard scalars to ``run_dir/tensorboard``.
      space: the tuned parameters (default `TuningSpace()`).
      tuner: reuse this `Tuner` (its compiled generation) instead of building one; it must have
        been built for the same config.

    Returns:
      A summary: config, generations, evaluations (robot rollouts), wall time, the solution's
      u and parameter values, and the history of per-generation records.
    """
    start = time.perf_counter()
    history: list[dict] = []
    solutions: list[np.ndarray] = []
    elapsed_before = 0.0
    if resume:
        config, meta, history, leaves = scaleout.from_main(lambda: load_checkpoint(run_dir))
        solutions = scaleout.from_main(lambda: load_solutions(run_dir))
    elif scaleout.from_main((run_dir / "meta.json").exists):
        raise ValueError(
            f"{run_dir} already holds a tuning run; continue it with --resume {run_dir} or choose "
            "another --run-dir"
        )
    if tuner is None:
        tuner = Tuner(config, space)
    elif tuner.config != config:
        raise ValueError("run: the tuner was built for another TuneConfig than the run's")
    if resume:
        state = restore_state(tuner, leaves)
        generation, elapsed_before = int(meta["generation"]), float(meta["elapsed_seconds"])
    else:
        state, generation = tuner.init_state(), 0
    main = scaleout.is_main()  # process 0 writes the checkpoint, TensorBoard and progress
    writer = _tensorboard(run_dir) if tensorboard and main else None
    budget = config.budget_minutes * 60.0
    robots = robots_per_generation(config)
    while True:
        elapsed = elapsed_before + time.perf_counter() - start
        # Process 0's clock decides for every process, so all of them run the same generations.
        done = bool(config.generations) and generation >= config.generations or elapsed >= budget
        if scaleout.broadcast(done):
            break
        state, stats = tuner.generation(state, generation)
        generation += 1
        elapsed = elapsed_before + time.perf_counter() - start
        record = {"generation": generation, "elapsed_seconds": elapsed, "evaluations": generation * robots}
        record.update(stats)
        history.append(record)
        scaleout.check_identical(state, f"the optimizer state after generation {generation}")
        if main:
            solutions.append(np.asarray(tuner.solution(state), np.float64))
            save_checkpoint(run_dir, tuner, state, generation, elapsed, history, solutions)
        if writer is not None:
            for k, v in record.items():
                if k != "generation" and math.isfinite(v):
                    writer.add_scalar(f"tune/{k}", v, generation)
            writer.flush()
        if progress is not None and main:
            progress(record)
    if writer is not None:
        writer.close()
    u = np.asarray(tuner.solution(state), float)
    values = tuner.space.from_unconstrained(jnp.asarray(u))
    return {
        "config": to_dict(config),
        "generations": generation,
        "evaluations": generation * robots,
        "wall_seconds": elapsed_before + time.perf_counter() - start,
        "u": u.tolist(),
        "values": tuner.space.describe(concrete(values)),
        "history": history,
        "tuner": tuner,
    }


def _tensorboard(run_dir: Path):
    from tensorboardX import SummaryWriter

    return SummaryWriter(str(run_dir / "tensorboard"))


def save_solution(path: Path, tuner: Tuner, u: np.ndarray, metadata: dict[str, Any]) -> None:
    """Writes a controller file (`controllers.config`) of the tuned parameter set u."""
    values = concrete(tuner.space.from_unconstrained(jnp.asarray(u)))
    ctrl = tuner.space.controller(values)
    controller_config.save_controller(path, ctrl, tuner.space.command(values), metadata)
