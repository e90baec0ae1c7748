"""Residual-policy training with rsl-rl-lib's PPO on the tuned base (``hexapod train``).

`train(cfg, run_dir)` builds the residual task over the shipped tuned gait
(`controllers.config.default_controller`) with pushes and domain randomization, wraps it in the
push curriculum (`PushCurriculum`), and runs `OnPolicyRunner.learn` in chunks of
``save_interval`` iterations until the wall-clock budget (compilation included) or
``max_iterations`` is spent. After every chunk the run directory holds a complete checkpoint:

    run_dir/
      meta.json          config, versions, commit (a new run refuses a directory that has one)
      model_<it>.pt      rsl-rl's checkpoint (actor, critic, normalizers, optimizer); the latest only
      state.pt           what rsl-rl does not save: the env batch, curriculum, torch RNG, clocks
      history.json       per iteration: reward, episode length, falls, push scale, steps/s
      tensorboard/       rsl-rl's TensorBoard scalars (+ Curriculum/push_scale)

``resume=True`` continues from the latest checkpoint with the same env state and RNG, so the
continued run is the run that did not stop (tests/test_residual_train.py). `export_policy`
writes the deployable artifact (`residual_export`).

Over several processes (``hexapod --processes N train``, `hexapod_mjx.scaleout`) each process
steps ``num_envs / N`` robots of its own (env and torch seeds ``seed * N + rank``) and rsl-rl's
own multi-GPU mechanism trains one policy: the parameters broadcast from process 0 at the start,
the gradients all-reduced every minibatch, over torch.distributed's gloo backend on CPU
(`ProcessGroupRunner`). The curriculum counts the falls of all processes, the history rows hold
means over all processes, every checkpoint first checks that the policy is bit for bit the same
on every process (`scaleout.check_identical`), and process 0 alone writes the checkpoint (with
every process's env state and torch RNG, so a run resumes with the same process count).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import random
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from rsl_rl.runners import OnPolicyRunner

from hexapod_mjx import provenance, scaleout
from hexapod_mjx.controllers import config as controller_config
from hexapod_mjx.controllers import residual
from hexapod_mjx.envs.hexapod_env import HexapodEnv
from hexapod_mjx.envs.randomize import RandomizationParams
from hexapod_mjx.envs.rsl_rl_env import RslRlVecEnv
from hexapod_mjx.envs.task import TaskParams
from hexapod_mjx.params import TerrainParams, from_dict, to_dict
from hexapod_mjx.sim import resolve_engine
from hexapod_mjx.training.residual_config import META, STATE, TrainConfig, rsl_rl_config
from hexapod_mjx.training.tune import run_metadata

HISTORY = "history.json"


def task_params(cfg: TrainConfig) -> TaskParams:
    """The residual task of a run: the env defaults with the run's pushes, time limit, residual
    current scale, disturbance gate and reward scales."""
    return TaskParams(
        push_force=cfg.push_force,
        episode_seconds=cfg.episode_seconds,
        current_scale=cfg.current_scale,
        gate_tilt=cfg.gate_tilt,
        gate_rate=cfg.gate_rate,
        rewards=cfg.rewards,
    )


def process_seed(cfg: TrainConfig) -> int:
    """The env and torch seed of this process: ``seed * processes + rank`` (``seed`` alone)."""
    where = scaleout.place()
    return cfg.seed * where.world_size + where.rank


def process_envs(cfg: TrainConfig) -> int:
    """Robots this process steps: ``num_envs / processes``.

    Raises:
      ValueError: num_envs is not a multiple of the process count.
    """
    processes = scaleout.place().world_size
    if cfg.num_envs % processes:
        raise ValueError(
            f"TrainConfig.num_envs = {cfg.num_envs}; allowed: a multiple of the {processes} processes"
        )
    return cfg.num_envs // processes


def make_env(
    cfg: TrainConfig, controller: controller_config.ControllerFile | None = None, num_envs: int | None = None
) -> RslRlVecEnv:
    """The training batch: the residual task over `controller` (default: the tuned gait); with
    several processes this process's share of it (`process_envs`, `process_seed`). `num_envs`:
    that many robots instead, seeded with ``cfg.seed`` (a benchmark's batch)."""
    base = controller or controller_config.default_controller()
    env = HexapodEnv(
        task_params(cfg),
        ctrl=base.controller,
        randomization=cfg.randomization,
        terrain=None if cfg.terrain.kind == "flat" else cfg.terrain,
        engine=resolve_engine(cfg.engine),
    )
    if num_envs is not None:
        return RslRlVecEnv(env, num_envs=num_envs, seed=cfg.seed)
    return RslRlVecEnv(env, num_envs=process_envs(cfg), seed=process_seed(cfg))


def comparison_env(cfg: TrainConfig, controller: controller_config.ControllerFile) -> RslRlVecEnv:
    """The held-out comparison's batch (`eval.residual_compare`): the run's task over
    `controller`, ``num_envs`` robots in one process, on the level plane (the randomization's
    ``slope`` (0, 0), flat ``terrain``), so a run's figures compare with those of runs trained
    without slopes or terrain."""
    level = dataclasses.replace(
        cfg, randomization=dataclasses.replace(cfg.randomization, slope=(0.0, 0.0)), terrain=TerrainParams()
    )
    return make_env(level, controller, num_envs=cfg.num_envs)


def _distributed() -> bool:
    return torch.distributed.is_available() and torch.distributed.is_initialized()


def sum_over_processes(*values: float) -> list[float]:
    """Each value summed over the processes of the run (torch.distributed all-reduce; float64)."""
    if not _distributed():
        return list(values)
    t = torch.tensor(values, dtype=torch.float64)
    torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.SUM)
    return t.tolist()


def _gather_objects(value: Any) -> list[Any]:
    """Every process's `value`, in rank order (torch.distributed all-gather)."""
    every: list[Any] = [None] * torch.distributed.get_world_size()
    torch.distributed.all_gather_object(every, value)
    return every


def _from_main(value: Any) -> Any:
    """Process 0's `value` on every process (torch.distributed broadcast)."""
    if not _distributed():
        return value
    box = [value]
    torch.distributed.broadcast_object_list(box, src=0)
    return box[0]


_NO_WRITER = object()  # stands in for rsl-rl's writer in `ProcessGroupRunner._episodes_only`


class ProcessGroupRunner(OnPolicyRunner):
    """rsl-rl's `OnPolicyRunner` whose multi-process training also runs on CPU.

    rsl-rl-lib 5.5.1's ``_configure_multi_gpu`` hard-codes the nccl backend and the device
    ``cuda:LOCAL_RANK``; the rest of its mechanism (`PPO.broadcast_parameters`, the bucketed
    gradient all-reduce, the KL all-reduce, logging on rank 0 only) is backend-agnostic. On CPU
    the process group uses gloo, from torchrun's variables (`scaleout.Place`); on CUDA the
    parent's method runs unchanged.
    """

    def __init__(self, env: Any, train_cfg: dict, log_dir: str | None = None, device: str = "cpu") -> None:
        super().__init__(env, train_cfg, log_dir=log_dir, device=device)
        if self.is_distributed and self.gpu_global_rank != 0:
            self.logger.process_env_step = self._episodes_only

    def _episodes_only(self, *args: Any, **kwargs: Any) -> None:
        """rsl-rl's `Logger.process_env_step` on processes other than 0: rsl-rl keeps the
        finished episodes' returns and lengths only where a writer exists (process 0); here they
        are kept too (the history's means count every process's episodes), nothing is written."""
        logger = self.logger
        logger.writer = _NO_WRITER
        try:
            type(logger).process_env_step(logger, *args, **kwargs)
        finally:
            logger.writer = None
            logger.ep_extras.clear()

    def _configure_multi_gpu(self) -> None:
        if str(self.device).startswith("cuda"):
            super()._configure_multi_gpu()
            return
        where = scaleout.place()
        self.gpu_world_size = where.world_size
        self.is_distributed = where.world_size > 1
        self.gpu_local_rank, self.gpu_global_rank = where.local_rank, where.rank
        if not self.is_distributed:
            self.cfg["multi_gpu"] = None
            return
        self.cfg["multi_gpu"] = {
            "global_rank": where.rank,
            "local_rank": where.local_rank,
            "world_size": where.world_size,
        }
        if not torch.distributed.is_initialized():
            torch.distributed.init_process_group(backend="gloo", rank=where.rank, world_size=where.world_size)
        # one process per core: the machine's cores shared by its processes, not each using all
        torch.set_num_threads(max(1, len(os.sched_getaffinity(0)) // where.local_world_size))


class PushCurriculum:
    """The rsl-rl env with a curriculum on push strength (a `VecEnv` for `OnPolicyRunner`).

    The first ``unpushed_fraction`` of the robots are never pushed (push scale 0); the others'
    pushes reach ``level`` times ``TrainConfig.push_force``. After ``curriculum_window`` PPO
    iterations (of ``num_steps_per_env`` steps) at one level, the falls of the pushed robots over
    that window per pushed robot-minute (runs 1-4 counted the whole batch, the unpushed robots'
    rare falls and time included) move the level up by ``curriculum_step`` below
    ``promote_fall_rate`` and down above ``demote_fall_rate``, within [``curriculum_start``, 1],
    and a new window starts. It adds ``Curriculum/push_scale`` and ``Curriculum/fall_rate``
    (the last full window's) to the logged extras. It has what `OnPolicyRunner` uses of a
    `VecEnv` (sizes, device, ``cfg``: the `TrainConfig`, ``episode_length_buf``,
    `get_observations`, `step`, `reset`); the env itself is ``env``.
    """

    def __init__(self, env: RslRlVecEnv, cfg: TrainConfig):
        self.env = env
        self.cfg = cfg
        self.num_envs, self.num_actions = env.num_envs, env.num_actions
        self.max_episode_length, self.device = env.max_episode_length, env.device
        self.pushed = np.arange(self.num_envs) >= round(cfg.unpushed_fraction * self.num_envs)
        self._pushed = torch.as_tensor(self.pushed)
        self.level = cfg.curriculum_start
        self.steps = 0
        self.falls = 0.0
        self.fall_rate = 0.0
        self._apply()

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self.env.episode_length_buf

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.env.episode_length_buf = value

    def get_observations(self):
        return self.env.get_observations()

    def step(self, actions: torch.Tensor):
        obs, reward, dones, extras = self.env.step(actions)
        fell = dones.bool() & ~extras["time_outs"].bool()
        self.falls += float((fell & self._pushed).sum())
        self.steps += 1
        if self.steps == self.cfg.num_steps_per_env * self.cfg.curriculum_window:
            falls, pushed = sum_over_processes(self.falls, float(self.pushed.sum()))  # every process's
            minutes = max(1.0, pushed) * self.steps * self.env.env.dt / 60.0
            self.fall_rate = falls / minutes
            if self.fall_rate < self.cfg.promote_fall_rate:
                self.level = min(1.0, self.level + self.cfg.curriculum_step)
            elif self.fall_rate > self.cfg.demote_fall_rate:
                self.level = max(self.cfg.curriculum_start, self.level - self.cfg.curriculum_step)
            self._apply()
            self.steps, self.falls = 0, 0.0
        extras["log"]["Curriculum/push_scale"] = torch.tensor(self.level)
        extras["log"]["Curriculum/fall_rate"] = torch.tensor(self.fall_rate)
        return obs, reward, dones, extras

    def reset(self, seed: int | None = None):
        return self.env.reset(seed)

    def _apply(self) -> None:
        self.env.push_scale = np.where(self.pushed, self.level, 0.0)

    def state_dict(self) -> dict[str, Any]:
        return {"level": self.level, "steps": self.steps, "falls": self.falls, "fall_rate": self.fall_rate}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.level, self.steps = float(state["level"]), int(state["steps"])
        self.falls, self.fall_rate = float(state["falls"]), float(state["fall_rate"])
        self._apply()


def seed_everything(seed: int) -> None:
    """torch, NumPy and Python RNGs (the env draws from its own JAX keys)."""
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


class Trainer:
    """One training run: the env, the curriculum, rsl-rl's runner and the run directory.

    Args:
      cfg: the run's settings. run_dir: its directory.
      env: an existing batch to reuse (its step program is then not compiled again; it is reset
        with ``cfg.seed``); it must be `make_env(cfg, base)`'s equal.
      base: the base controller file (default: the shipped tuned gait).
    """

    def __init__(
        self,
        cfg: TrainConfig,
        run_dir: str | Path,
        env: RslRlVecEnv | None = None,
        base: controller_config.ControllerFile | None = None,
    ):
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.base = base or controller_config.default_controller()
        self.base_name = (
            f"the tuned gait (checkpoints/{controller_config.DEFAULT_FILE})"
            if base is None
            else str(base.metadata.get("name", "a given controller file"))
        )
        seed_everything(process_seed(cfg))
        self.env = env if env is not None else make_env(cfg, self.base)
        if env is not None:
            self.env.reset(process_seed(cfg))  # the curriculum sets its push scales
        self.curriculum = PushCurriculum(self.env, cfg)
        with _quiet():
            self.runner = ProcessGroupRunner(
                self.curriculum, rsl_rl_config(cfg), log_dir=str(self.run_dir / "tensorboard"), device="cpu"
            )
        self.history: list[dict[str, float]] = []
        self.elapsed = 0.0  # seconds spent in PPO iterations, all processes of the run
        self.wall_before = 0.0  # wall-clock seconds of the run's earlier processes (resume)
        self.started = time.perf_counter()

    @property
    def wall_seconds(self) -> float:
        """Wall-clock seconds of the whole run so far (construction and compilation included)."""
        return self.wall_before + time.perf_counter() - self.started

    @property
    def iteration(self) -> int:
        """PPO iterations done."""
        return len(self.history)

    def learn(self, iterations: int, progress: Callable[[dict[str, float]], None] | None = None) -> None:
        """`iterations` more PPO iterations (one `OnPolicyRunner.learn` call), recording each in
        ``history`` and passing its row to `progress`."""
        logger = self.runner.logger
        original = logger.log
        clock = [time.perf_counter(), logger.tot_timesteps]

        def log(**kw: Any) -> None:  # rsl-rl calls this once per iteration, after the update
            with _quiet():
                original(**kw)
            # the means over every process's finished episodes
            rewards, lengths, episodes = sum_over_processes(
                float(np.sum(logger.rewbuffer)), float(np.sum(logger.lenbuffer)), float(len(logger.rewbuffer))
            )
            now = time.perf_counter()
            self.elapsed += now - clock[0]
            row = {
                "iteration": self.iteration + 1,
                "mean_reward": rewards / episodes if episodes else float("nan"),
                "mean_episode_length": lengths / episodes if episodes else float("nan"),
                "fall_rate_per_robot_min": self.curriculum.fall_rate,
                "push_scale": self.curriculum.level,
                "action_std": float(kw["action_std"].detach().mean()),
                "env_steps": float(logger.tot_timesteps),
                "steps_per_s": (logger.tot_timesteps - clock[1]) / (now - clock[0]),
                "elapsed_s": self.elapsed,
                "wall_s": self.wall_seconds,
            }
            clock[:] = [now, logger.tot_timesteps]
            self.history.append(row)
            if progress is not None:
                progress(row)

        logger.log = log
        try:
            self.runner.learn(iterations)
        finally:
            del logger.log
            _close_writer(self.runner)
        self.runner.current_learning_iteration = self.iteration
        if scaleout.is_main():  # rsl-rl saves its own model files where its writer is: process 0
            for extra in (self.run_dir / "tensorboard").glob("model_*.pt"):  # see save()
                extra.unlink()

    def _process_states(self) -> list[dict[str, Any]] | None:
        """Every process's env state and torch RNG, on process 0 (None elsewhere and alone)."""
        if not _distributed():
            return None
        mine = {**self.env.get_state(), "torch_rng": torch.get_rng_state()}
        states: list[Any] | None = [None] * scaleout.place().world_size if scaleout.is_main() else None
        torch.distributed.gather_object(mine, states, dst=0)
        return states

    def save(self) -> Path:
        """Writes the checkpoint (see the module docstring) and removes the previous model file;
        with several processes process 0 writes it, with every process's env state."""
        model = self.run_dir / f"model_{self.iteration}.pt"
        learned = {k: v.detach().cpu().numpy() for k, v in self.parameters().items()}
        scaleout.check_identical(learned, f"the policy after iteration {self.iteration}", _gather_objects)
        processes = self._process_states()
        if not scaleout.is_main():
            return model
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.runner.save(str(model))
        torch.save(
            {
                "iteration": self.iteration,
                "processes": processes,
                **self.env.get_state(),
                "curriculum": self.curriculum.state_dict(),
                "torch_rng": torch.get_rng_state(),
                "elapsed": self.elapsed,
                "wall_s": self.wall_seconds,
                "logger": {
                    "tot_timesteps": self.runner.logger.tot_timesteps,
                    "tot_time": self.runner.logger.tot_time,
                },
            },
            self.run_dir / STATE,
        )
        (self.run_dir / HISTORY).write_text(json.dumps(self.history, indent=1) + "\n")
        for old in self.run_dir.glob("model_*.pt"):
            if old != model:
                old.unlink()
        return model

    def restore(self) -> None:
        """Loads the latest checkpoint of ``run_dir`` (model, optimizer, env, curriculum, RNG)."""
        state = torch.load(self.run_dir / STATE, weights_only=False)
        check_resume_processes(self.run_dir, state)
        model = self.run_dir / f"model_{state['iteration']}.pt"
        self.runner.load(str(model))
        processes = state.get("processes")
        mine = processes[scaleout.place().rank] if processes else state
        self.env.set_state(mine)
        self.curriculum.load_state_dict(state["curriculum"])
        torch.set_rng_state(mine["torch_rng"])
        self.elapsed = float(state["elapsed"])
        self.wall_before = float(state["wall_s"])
        self.runner.logger.tot_timesteps = state["logger"]["tot_timesteps"]
        self.runner.logger.tot_time = state["logger"]["tot_time"]
        self.history = json.loads((self.run_dir / HISTORY).read_text())
        self.runner.current_learning_iteration = self.iteration

    def parameters(self) -> dict[str, torch.Tensor]:
        """Every learned tensor (actor, critic, normalizers) by name."""
        alg = self.runner.alg
        return {
            **{f"actor.{k}": v for k, v in alg.actor.state_dict().items()},
            **{f"critic.{k}": v for k, v in alg.critic.state_dict().items()},
        }


def check_resume_processes(run_dir: str | Path, state: dict[str, Any] | None = None) -> None:
    """Refuses to resume the run in `run_dir` (its checkpoint `state`, read if not given) with a
    process count other than its own (each process continues its own share of the batch).

    Raises:
      ValueError: naming the run's process count and this run's.
    """
    if state is None:
        state = torch.load(Path(run_dir) / STATE, weights_only=False)
    processes = state.get("processes")
    stored, world = len(processes) if processes else 1, scaleout.place().world_size
    if stored != world:
        raise ValueError(
            f"a run of {stored} process{'es' * (stored > 1)}; allowed: --processes {stored} (not {world})"
        )


class StoredRun(NamedTuple):
    """What a run directory's meta.json says the run was started with."""

    config: TrainConfig  # its settings
    base: controller_config.ControllerFile | None  # its base controller; None: a run from before
    # meta.json held it, which names only ``checkpoints/tuned_gait.json`` (today's file)


def stored_run(run_dir: str | Path) -> StoredRun:
    """The config and the base controller a run in `run_dir` was started with (its meta.json).

    A run from before meta.json kept its base controller names only today's file, which may not
    be the one that run used: its base is None, and a warning on stderr says so.

    Raises:
      ValueError: the stored config lacks a field (a run of an older version: resuming would
        train on today's defaults for it, which that run did not use), or the stored base is not
        a valid controller document.
    """
    meta_path = Path(run_dir) / META
    meta = json.loads(meta_path.read_text())
    # a run from before the engine setting stepped MJX: it resumes on MJX; one from before
    # slopes and terrain trained on the level plane with `RandomizationParams`' other defaults;
    # one of 2026-12-24 (638f392 to 8a01219) held the two slope settings beside the others; one
    # from before the disturbance gate (3ea898e) applied its whole action: no gate
    no_gate = {name: list(residual.NO_GATE) for name in residual.GATE_BANDS}
    config = {"engine": "mjx", "terrain": to_dict(TerrainParams()), **no_gate, **meta["config"]}
    if "randomization" not in config:
        slopes = {k: config.pop(k) for k in ("slope", "sloped_fraction") if k in config}
        config["randomization"] = {**to_dict(RandomizationParams()), **slopes}
    missing = sorted({f.name for f in dataclasses.fields(TrainConfig)} - set(config))
    if missing:
        raise ValueError(
            f"{meta_path}: the stored config has no {', '.join(missing)} (written before those "
            "settings existed); resuming would train on today's defaults for them"
        )
    if "base_controller_document" in meta:
        base = controller_config.parse_controller_document(
            meta["base_controller_document"], f"{meta_path}: base_controller_document"
        )
    else:
        base = None
        print(
            f"WARNING: {meta_path} names its base only as {meta.get('base_controller')!r}; using "
            "today's file (the default gait changed on 2026-12-24: runs before it used "
            "checkpoints/tune-cmaes-s0/tuned_gait.json)",
            file=sys.stderr,
        )
    return StoredRun(from_dict(TrainConfig, config), base)


def restore_actor(run_dir: str | Path, cfg: TrainConfig, env: Any) -> tuple[torch.nn.Module, int]:
    """The actor of the latest checkpoint of the run in `run_dir` (in eval mode) and its
    iteration. It is built over `env`, any batch with the run's observations and actions (the
    held-out comparison's, `comparison_env`), so no training batch is built and a run of any
    process count loads in one process; `cfg` is the run's config (`stored_run`)."""
    run_dir = Path(run_dir)
    iteration = int(torch.load(run_dir / STATE, weights_only=False)["iteration"])
    with _quiet():
        runner = ProcessGroupRunner(env, rsl_rl_config(cfg), log_dir=None, device="cpu")
    runner.load(str(run_dir / f"model_{iteration}.pt"))
    return runner.alg.actor.eval(), iteration


def run(
    cfg: TrainConfig,
    run_dir: str | Path,
    resume: bool = False,
    progress: Callable[[dict[str, float]], None] | None = None,
    env: RslRlVecEnv | None = None,
    stored: StoredRun | None = None,
) -> Trainer:
    """Trains until the budget or ``max_iterations`` is spent, checkpointing every
    ``save_interval`` iterations (see the module docstring). Returns the trainer.

    The budget is the run's total wall clock, construction and compilation included, summed
    over resumed processes. With ``resume`` the run's stored config is used, except
    ``budget_minutes`` and ``max_iterations``, which come from `cfg` (to extend a run); a stored
    config that lacks a field (a run of an older version) is refused with ValueError. `env`: an
    existing batch to reuse (`Trainer`). `stored`: the run's `stored_run`, where the caller has
    read it already (a resume reads meta.json once).
    """
    run_dir = Path(run_dir)
    meta_path = run_dir / META
    base = None
    if resume:
        stored_cfg, base = stored if stored is not None else stored_run(run_dir)
        cfg = dataclasses.replace(
            stored_cfg, budget_minutes=cfg.budget_minutes, max_iterations=cfg.max_iterations
        )
    elif meta_path.exists():
        raise FileExistsError(
            f"{run_dir} already holds a training run ({META}); resume it with --resume or choose "
            "another --run-dir"
        )
    trainer = Trainer(cfg, run_dir, env, base=base)
    if resume:
        trainer.restore()
    elif scaleout.is_main():
        run_dir.mkdir(parents=True, exist_ok=True)
        meta = {
            "config": to_dict(cfg),
            **run_metadata((*provenance.PACKAGES, "torch", "rsl-rl-lib")),
            "base_controller": f"checkpoints/{controller_config.DEFAULT_FILE}",
            "base_controller_document": controller_config.controller_document(*trainer.base),
        }
        meta_path.write_text(json.dumps(meta, indent=2) + "\n")
    while True:
        done = trainer.iteration
        if cfg.max_iterations and done >= cfg.max_iterations:
            break
        # process 0's clocks decide for every process, so all of them run the same iterations
        per_iteration, left = _from_main(
            (
                trainer.history[-1]["elapsed_s"] / done if done else 0.0,
                cfg.budget_minutes * 60.0 - trainer.wall_seconds,
            )
        )
        if left <= 0.5 * per_iteration:
            break
        chunk = cfg.save_interval - done % cfg.save_interval
        if per_iteration > 0:
            chunk = max(1, min(chunk, int(left / per_iteration)))
        if cfg.max_iterations:
            chunk = min(chunk, cfg.max_iterations - done)
        trainer.learn(chunk, progress)
        trainer.save()
    return trainer


def _close_writer(runner: OnPolicyRunner) -> None:
    """rsl-rl opens a TensorBoard writer per `learn` call and leaves it open: close it."""
    writer = runner.logger.writer
    if writer is not None and hasattr(writer, "close"):
        writer.close()


def _quiet() -> contextlib.AbstractContextManager:
    """Sends rsl-rl's console report (a page per iteration) to nowhere; `progress` reports instead."""
    return contextlib.redirect_stdout(io.StringIO())
