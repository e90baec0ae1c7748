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
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import random
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rsl_rl.runners import OnPolicyRunner

from hexapod_mjx import provenance
from hexapod_mjx.controllers import config as controller_config
from hexapod_mjx.envs.hexapod_env import HexapodEnv
from hexapod_mjx.envs.rsl_rl_env import RslRlVecEnv
from hexapod_mjx.envs.task import TaskParams
from hexapod_mjx.params import from_dict, to_dict
from hexapod_mjx.training.residual_config import TrainConfig, rsl_rl_config
from hexapod_mjx.training.tune import run_metadata

META = "meta.json"
STATE = "state.pt"
HISTORY = "history.json"


def task_params(cfg: TrainConfig) -> TaskParams:
    """The residual task of a run: the env defaults with the run's pushes, time limit, residual
    current scale and reward scales."""
    return TaskParams(
        push_force=cfg.push_force,
        episode_seconds=cfg.episode_seconds,
        current_scale=cfg.current_scale,
        rewards=cfg.rewards,
    )


def make_env(cfg: TrainConfig, controller: controller_config.ControllerFile | None = None) -> RslRlVecEnv:
    """The training batch: the residual task over `controller` (default: the tuned gait)."""
    base = controller or controller_config.default_controller()
    env = HexapodEnv(task_params(cfg), ctrl=base.controller)
    return RslRlVecEnv(env, num_envs=cfg.num_envs, seed=cfg.seed)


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
            minutes = max(1, int(self.pushed.sum())) * self.steps * self.env.env.dt / 60.0
            self.fall_rate = self.falls / minutes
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
        seed_everything(cfg.seed)
        self.env = env if env is not None else make_env(cfg, self.base)
        if env is not None:
            self.env.reset(cfg.seed)  # the curriculum sets its push scales
        self.curriculum = PushCurriculum(self.env, cfg)
        with _quiet():
            self.runner = OnPolicyRunner(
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
            now = time.perf_counter()
            self.elapsed += now - clock[0]
            row = {
                "iteration": self.iteration + 1,
                "mean_reward": float(np.mean(logger.rewbuffer)) if logger.rewbuffer else float("nan"),
                "mean_episode_length": float(np.mean(logger.lenbuffer)) if logger.lenbuffer else float("nan"),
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
        for extra in (self.run_dir / "tensorboard").glob("model_*.pt"):  # rsl-rl's own; see save()
            extra.unlink()

    def save(self) -> Path:
        """Writes the checkpoint (see the module docstring) and removes the previous model file."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        model = self.run_dir / f"model_{self.iteration}.pt"
        self.runner.save(str(model))
        torch.save(
            {
                "iteration": self.iteration,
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
        model = self.run_dir / f"model_{state['iteration']}.pt"
        self.runner.load(str(model))
        self.env.set_state(state)
        self.curriculum.load_state_dict(state["curriculum"])
        torch.set_rng_state(state["torch_rng"])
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


def stored_config(run_dir: str | Path) -> TrainConfig:
    """The `TrainConfig` a run in `run_dir` was started with (its meta.json).

    Raises:
      ValueError: the stored config lacks a field (a run of an older version): resuming would
        train on today's defaults for it, which that run did not use.
    """
    meta_path = Path(run_dir) / META
    config = json.loads(meta_path.read_text())["config"]
    missing = sorted({f.name for f in dataclasses.fields(TrainConfig)} - set(config))
    if missing:
        raise ValueError(
            f"{meta_path}: the stored config has no {', '.join(missing)} (written before those "
            "settings existed); resuming would train on today's defaults for them"
        )
    return from_dict(TrainConfig, config)


def run(
    cfg: TrainConfig,
    run_dir: str | Path,
    resume: bool = False,
    progress: Callable[[dict[str, float]], None] | None = None,
    env: RslRlVecEnv | None = None,
) -> Trainer:
    """Trains until the budget or ``max_iterations`` is spent, checkpointing every
    ``save_interval`` iterations (see the module docstring). Returns the trainer.

    The budget is the run's total wall clock, construction and compilation included, summed
    over resumed processes. With ``resume`` the run's stored config is used, except
    ``budget_minutes`` and ``max_iterations``, which come from `cfg` (to extend a run); a stored
    config that lacks a field (a run of an older version) is refused with ValueError. `env`: an
    existing batch to reuse (`Trainer`).
    """
    run_dir = Path(run_dir)
    meta_path = run_dir / META
    if resume:
        stored = stored_config(run_dir)
        cfg = dataclasses.replace(
            stored, budget_minutes=cfg.budget_minutes, max_iterations=cfg.max_iterations
        )
    elif meta_path.exists():
        raise FileExistsError(
            f"{run_dir} already holds a training run ({META}); resume it with --resume or choose "
            "another --run-dir"
        )
    trainer = Trainer(cfg, run_dir, env)
    if resume:
        trainer.restore()
    else:
        run_dir.mkdir(parents=True, exist_ok=True)
        meta = {
            "config": to_dict(cfg),
            **run_metadata((*provenance.PACKAGES, "torch", "rsl-rl-lib")),
            "base_controller": f"checkpoints/{controller_config.DEFAULT_FILE}",
        }
        meta_path.write_text(json.dumps(meta, indent=2) + "\n")
    while True:
        done = trainer.iteration
        if cfg.max_iterations and done >= cfg.max_iterations:
            break
        per_iteration = trainer.history[-1]["elapsed_s"] / done if done else 0.0
        left = cfg.budget_minutes * 60.0 - trainer.wall_seconds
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
