"""Gymnasium front ends of the hexapod task: `HexapodGymEnv` (one robot, ``gymnasium.Env``) and
`HexapodVectorEnv` (one MJX batch, ``gymnasium.vector.VectorEnv``, NEXT_STEP autoreset).

Both wrap the functional `hexapod_env.HexapodEnv` (jitted; the first reset and step compile) and
add what gymnasium expects: numpy observations (a dict ``{"state", "privileged_state"}`` of float32
vectors), Python scalars or numpy arrays for reward and flags, seeding through ``np_random``, and a
time limit (``episode_seconds``, default `TaskParams.episode_seconds`) reported as truncation;
termination is the fall (``State.done``). Registered ids (``hexapod_mjx.envs``):
``HexapodResidual-v0`` and ``HexapodPlain-v0``, each with a vector entry point::

    import gymnasium, hexapod_mjx.envs
    env = gymnasium.make("HexapodResidual-v0", render_mode="rgb_array")
    venv = gymnasium.make_vec("HexapodResidual-v0", num_envs=64)  # HexapodVectorEnv

Actions are checked, not repaired (unlike the functional env, which clips and flags): an action
of the wrong shape, of a dtype other than float32/float64, with NaN/Inf or outside [-1, 1] raises
ValueError naming the problem and the allowed range.

Rendering (``render_mode="rgb_array"``) draws the robot offscreen with ``mujoco.Renderer`` from a
free camera that follows the torso (`HexapodGymEnv.camera`; change its distance, azimuth,
elevation freely). MuJoCo picks its OpenGL backend once, when ``mujoco`` is first imported, from
the ``MUJOCO_GL`` environment variable; without it, Linux uses GLFW, which needs a display. So this
module sets ``MUJOCO_GL=egl`` (headless; Mesa's software renderer works where there is no GPU) if
it is unset, before importing mujoco. That only takes effect if nothing in the process imported
mujoco (or brax, or ``hexapod_mjx.sim``) earlier: on a headless machine set ``MUJOCO_GL=egl`` in
the environment, or import this module first.
"""

# ruff: noqa: E402  (MUJOCO_GL must be set before mujoco is imported, see the docstring)
from __future__ import annotations

import os
import sys

if sys.platform.startswith("linux"):  # egl is not a valid MUJOCO_GL elsewhere
    os.environ.setdefault("MUJOCO_GL", "egl")

import functools
import math
import numbers
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from hexapod_mjx.controllers import residual
from hexapod_mjx.envs.batched import BatchedEnv
from hexapod_mjx.envs.hexapod_env import HexapodEnv
from hexapod_mjx.envs.task import TASKS, TaskParams

ACTION_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))
MAX_SEED = 2**31  # JAX seeds are taken as int32 (the same with and without jax_enable_x64)


# --- shared pieces ---------------------------------------------------------------------------------
class _Compiled:
    """A functional env with its jitted single-robot reset and step (compiled on first call)."""

    def __init__(self, env: HexapodEnv):
        self.env = env
        self.reset = jax.jit(env.reset)
        self.step = jax.jit(env.step)


@functools.lru_cache(maxsize=8)
def _cached(task_params: TaskParams, env_items: tuple[tuple[str, Any], ...]) -> _Compiled:
    return _Compiled(HexapodEnv(task_params, **dict(env_items)))


def _compiled(task_params: TaskParams, env_kwargs: dict[str, Any]) -> _Compiled:
    """The functional env for these settings, shared by every front end built with equal (hashable)
    settings in this process, so a second instance (``spec.make``, ``check_env``) compiles nothing."""
    items = tuple(sorted(env_kwargs.items()))
    try:
        hash((task_params, items))
    except TypeError:  # unhashable settings: an env of its own
        return _Compiled(HexapodEnv(task_params, **env_kwargs))
    return _cached(task_params, items)


def _resolve_env(
    task: str | None, task_params: TaskParams | None, env: HexapodEnv | None, env_kwargs: dict[str, Any]
) -> _Compiled:
    """The functional env from the front ends' arguments (see `HexapodGymEnv`)."""
    if env is not None:
        if task_params is not None or env_kwargs:
            raise ValueError("pass either env (a HexapodEnv) or task_params / HexapodEnv arguments, not both")
        if not isinstance(env, HexapodEnv):
            raise ValueError(f"env = {type(env).__name__}; allowed: a HexapodEnv")
        if task is not None and env.task.task != task:
            raise ValueError(f"task = {task!r} but env.task.task = {env.task.task!r}; they must agree")
        return _Compiled(env)
    if task is not None and task not in TASKS:
        raise ValueError(f"task = {task!r}; allowed: one of {TASKS}")
    if task_params is None:
        task_params = TaskParams(task=task or "residual")
    elif not isinstance(task_params, TaskParams):
        raise ValueError(f"task_params = {type(task_params).__name__}; allowed: a TaskParams")
    elif task is not None and task_params.task != task:
        raise ValueError(
            f"task = {task!r} (e.g. from the registered id) but task_params.task = {task_params.task!r}; "
            f"use TaskParams(task={task!r}, ...) or the other id"
        )
    return _compiled(task_params, env_kwargs)


def _max_episode_steps(env: HexapodEnv, episode_seconds: float | None) -> int:
    """Control steps per episode, rounded as in `BatchedEnv`."""
    seconds = env.task.episode_seconds if episode_seconds is None else episode_seconds
    if isinstance(seconds, bool) or not isinstance(seconds, numbers.Real) or not 0 < seconds < math.inf:
        raise ValueError(f"episode_seconds = {seconds!r}; allowed range: finite, > 0 s")
    return max(1, int(round(seconds / env.dt)))


def _observation_space(env: HexapodEnv) -> spaces.Dict:
    return spaces.Dict(
        {k: spaces.Box(-np.inf, np.inf, shape, np.float32) for k, shape in env.observation_size.items()}
    )


def _to_numpy(obs: dict[str, Any]) -> dict[str, np.ndarray]:
    """Fresh float32 numpy copies (never views of JAX buffers or of each other)."""
    return {k: np.array(v, dtype=np.float32) for k, v in obs.items()}


def check_action(action: Any, shape: tuple[int, ...], name: str = "action") -> np.ndarray:
    """`action` as a numpy array after checking it: float32 or float64, this shape, finite, every
    element in [-1, 1]; ValueError (naming the problem and the allowed range) otherwise."""
    expected = f"a float32/float64 array of shape {shape} with finite values in [-1, 1]"
    try:
        a = np.asarray(action)
    except Exception as e:  # ragged nesting and the like
        raise ValueError(f"{name} is not an array ({e}); expected {expected}") from e
    if a.dtype not in ACTION_DTYPES:
        raise ValueError(f"{name} dtype {a.dtype}; allowed: float32 or float64 ({expected})")
    if a.shape != shape:
        raise ValueError(f"{name} shape {a.shape}; expected {shape} ({expected})")
    residual.sanitize_action(a, "gym", name=name)  # refuses non-finite or out-of-range elements
    return a


# --- single robot ----------------------------------------------------------------------------------
class HexapodGymEnv(gymnasium.Env):
    """One robot of the hexapod task as a ``gymnasium.Env`` (see the module docstring).

    Args:
      task: "residual" or "plain" (the registered ids set it); must agree with `task_params`.
      task_params: the task (default ``TaskParams(task=task)``).
      episode_seconds: time limit (default ``task_params.episode_seconds``); reaching it without a
        fall ends the episode with ``truncated=True``.
      render_mode: None or "rgb_array".
      render_width, render_height: frame size in pixels (at most the model's offscreen buffer,
        640 x 480).
      env: an existing `HexapodEnv` to wrap (instead of `task_params` and `env_kwargs`).
      **env_kwargs: further `HexapodEnv` arguments (ctrl, randomization, terrain, dtype).

    ``reset`` derives the JAX key from ``self.np_random``, so ``reset(seed=s)`` repeats exactly.
    ``step`` returns ``(obs, reward: float, terminated: bool, truncated: bool, info)`` with every
    `HexapodEnv` metric (the scaled reward terms, speed, power) as a float, plus ``time`` (s) and
    ``elapsed_steps``. Stepping a finished episode (or before the first reset) raises RuntimeError.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 250}

    def __init__(
        self,
        task: str | None = None,
        task_params: TaskParams | None = None,
        episode_seconds: float | None = None,
        render_mode: str | None = None,
        render_width: int = 320,
        render_height: int = 240,
        env: HexapodEnv | None = None,
        **env_kwargs: Any,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode = {render_mode!r}; allowed: None or 'rgb_array'")
        for name, value in (("render_width", render_width), ("render_height", render_height)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} = {value!r}; allowed range: integer >= 1")
        self._fn = _resolve_env(task, task_params, env, env_kwargs)
        self._env = self._fn.env
        self.max_episode_steps = _max_episode_steps(self._env, episode_seconds)
        self.metadata = {**type(self).metadata, "render_fps": int(round(1.0 / self._env.dt))}
        self.render_mode = render_mode
        self.render_width, self.render_height = render_width, render_height
        self.observation_space = _observation_space(self._env)
        self.action_space = spaces.Box(-1.0, 1.0, (self._env.action_size,), np.float32)
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.distance, self.camera.azimuth, self.camera.elevation = 1.2, 135.0, -25.0
        self._renderer: mujoco.Renderer | None = None
        self._state = None
        self._steps = 0
        self._ended = False

    @property
    def functional_env(self) -> HexapodEnv:
        """The wrapped functional env."""
        return self._env

    @property
    def state(self):
        """The current brax ``State`` (None before the first reset)."""
        return self._state

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"options = {options!r}; allowed: None or {{}} (no reset options)")
        key = jax.random.PRNGKey(int(self.np_random.integers(0, MAX_SEED)))
        self._state = self._fn.reset(key)
        self._steps, self._ended = 0, False
        obs, time = jax.device_get((self._state.obs, self._state.info["time"]))
        return _to_numpy(obs), {"time": float(time), "elapsed_steps": 0}

    def step(self, action: Any):
        if self._state is None:
            raise RuntimeError("step() before reset(): call reset() first")
        if self._ended:
            raise RuntimeError("the episode ended (terminated or truncated): call reset() before step()")
        a = check_action(action, self.action_space.shape)
        state = self._fn.step(self._state, jnp.asarray(a.astype(self._env.dtype)))
        self._state = state
        self._steps += 1
        obs, reward, done, metrics, time = jax.device_get(
            (state.obs, state.reward, state.done, state.metrics, state.info["time"])
        )
        terminated = bool(done > 0.5)
        truncated = (not terminated) and self._steps >= self.max_episode_steps
        self._ended = terminated or truncated
        info = {k: float(v) for k, v in metrics.items()}
        info.update(time=float(time), elapsed_steps=self._steps)
        return _to_numpy(obs), float(reward), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The current frame, uint8 (render_height, render_width, 3), camera on the torso."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() without a render_mode: make the env with render_mode='rgb_array'")
            return None
        if self._state is None:
            raise RuntimeError("render() before reset(): call reset() first")
        model = self._env.sim.mj_model
        if self._renderer is None:
            self._renderer = mujoco.Renderer(model, self.render_height, self.render_width)
        data = self._env.sim.mj_data(self._state.pipeline_state, None)
        self.camera.lookat[:] = data.xpos[self._env.sim.torso_id]
        self._renderer.update_scene(data, camera=self.camera)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()


# --- one batch -------------------------------------------------------------------------------------
class HexapodVectorEnv(VectorEnv):
    """`num_envs` robots as one jitted MJX batch (`batched.BatchedEnv`, ``autoreset="next_step"``):
    a ``gymnasium.vector.VectorEnv`` with ``AutoresetMode.NEXT_STEP``.

    Args:
      num_envs: batch size (>= 1).
      task, task_params, episode_seconds, env, **env_kwargs: as `HexapodGymEnv`.
      render_mode: None only (render single robots with `HexapodGymEnv`).

    ``reset(seed=s)`` gives robot i the key ``split(PRNGKey(s), num_envs)[i]`` (the `BatchedEnv`
    convention: the same batch as ``jax.vmap(env.reset)(split(PRNGKey(s), num_envs))``); without a
    seed, s is drawn from ``self.np_random``. ``step`` returns ``(obs, rewards (n,) float64,
    terminations (n,) bool, truncations (n,) bool, infos)``; a robot whose episode ended on the
    previous step ignores its action, resets, and returns its first observation with reward 0 and
    both flags False. ``infos`` holds every metric as an (n,) array with gymnasium's ``_<name>``
    mask (False for the robots that reset in this step), ``time`` and ``elapsed_steps``.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        task: str | None = None,
        task_params: TaskParams | None = None,
        episode_seconds: float | None = None,
        render_mode: str | None = None,
        env: HexapodEnv | None = None,
        **env_kwargs: Any,
    ):
        if render_mode is not None:
            raise ValueError(f"render_mode = {render_mode!r}; allowed: None (render with HexapodGymEnv)")
        functional = _resolve_env(task, task_params, env, env_kwargs).env
        _max_episode_steps(functional, episode_seconds)  # same check and message as the single env
        self.batched = BatchedEnv(functional, num_envs, episode_seconds, autoreset="next_step")
        self.num_envs = num_envs
        self.max_episode_steps = self.batched.max_episode_steps
        self.render_mode = None
        self.single_observation_space = _observation_space(functional)
        self.single_action_space = spaces.Box(-1.0, 1.0, (functional.action_size,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._state = None
        self._needs_reset = np.zeros(num_envs, bool)

    @property
    def functional_env(self) -> HexapodEnv:
        """The wrapped functional env."""
        return self.batched.env

    @property
    def state(self):
        """The current `batched.BatchState` (None before the first reset)."""
        return self._state

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None and (
            isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < MAX_SEED
        ):
            raise ValueError(
                f"seed = {seed!r}; allowed: None or one integer in [0, 2**31) for the whole batch"
            )
        super().reset(seed=seed)
        if options:
            raise ValueError(f"options = {options!r}; allowed: None or {{}} (no reset options)")
        if seed is None:
            seed = int(self.np_random.integers(0, MAX_SEED))
        self._state, obs = self.batched.reset(np.int32(seed))
        self._needs_reset = np.zeros(self.num_envs, bool)
        obs, time = jax.device_get((obs, self._state.env.info["time"]))
        return _to_numpy(obs), self._info({}, time, np.zeros(self.num_envs, np.int64))

    def step(self, actions: Any):
        if self._state is None:
            raise RuntimeError("step() before reset(): call reset() first")
        a = check_action(actions, self.action_space.shape, "actions")
        resetting = self._needs_reset
        self._state, result = self.batched.step(self._state, jnp.asarray(a.astype(self.batched.env.dtype)))
        obs, reward, terminated, truncated, metrics, time, steps = jax.device_get(
            (
                result.obs,
                result.reward,
                result.terminated,
                result.truncated,
                result.metrics,
                self._state.env.info["time"],
                self._state.steps,
            )
        )
        terminated, truncated = np.array(terminated, bool), np.array(truncated, bool)
        self._needs_reset = terminated | truncated
        infos: dict[str, Any] = {}
        for name, value in metrics.items():
            infos[name] = np.array(value, np.float64)
            infos[f"_{name}"] = ~resetting
        infos = self._info(infos, time, steps)
        return _to_numpy(obs), np.array(reward, np.float64), terminated, truncated, infos

    def _info(self, infos: dict[str, Any], time: Any, steps: Any) -> dict[str, Any]:
        everyone = np.ones(self.num_envs, bool)
        infos.update(time=np.array(time, np.float64), _time=everyone)
        infos.update(elapsed_steps=np.array(steps, np.int64), _elapsed_steps=everyone.copy())
        return infos

    def close_extras(self, **kwargs: Any) -> None:
        self._state = None


__all__ = ["HexapodGymEnv", "HexapodVectorEnv", "check_action"]
