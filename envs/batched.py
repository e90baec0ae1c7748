"""A batch of functional envs with a time limit and automatic reset, jitted: the engine under the
gymnasium vector env and the rsl-rl adapter (one MJX batch, not N copies of a single env).

Termination (the robot fell: ``State.done`` of `HexapodEnv`) and truncation (the episode reached
``max_episode_steps``) are reported apart. Two autoreset modes:

* ``same_step`` (rsl-rl, Brax): a robot whose episode ended is reset in the same call; the
  returned observation is the new episode's first, `terminated`/`truncated` describe the episode
  that just ended, and ``final_obs`` holds its last observation.
* ``next_step`` (gymnasium 1.x ``AutoresetMode.NEXT_STEP``): the call that ends an episode
  returns its last observation; the next call ignores that robot's action, resets it and
  returns the first observation with reward 0 and both flags False.

Seeding: ``reset(seed)`` gives robot i the key ``split(PRNGKey(seed), num_envs)[i]`` for its
first `HexapodEnv.reset`, so ``jax.vmap(env.reset)(split(PRNGKey(seed), n))`` is the same batch;
later resets of robot i draw from its own key stream.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from brax.envs.base import State

from hexapod_mjx.envs.hexapod_env import HexapodEnv

AUTORESET_MODES = ("same_step", "next_step")


class BatchState(NamedTuple):
    """The batch: env states (leading axis num_envs), steps taken in the episode, each robot's key
    stream and (next_step mode) which robots reset on the next call."""

    env: State
    steps: jax.Array  # (n,) int32
    rng: jax.Array  # (n, 2)
    needs_reset: jax.Array  # (n,) bool


class StepResult(NamedTuple):
    """What one batched step returns (all with leading axis num_envs)."""

    obs: dict[str, jax.Array]
    reward: jax.Array
    terminated: jax.Array  # bool: fell
    truncated: jax.Array  # bool: reached the time limit without falling
    final_obs: dict[str, jax.Array]  # last observation of the episode that ended (same_step)
    metrics: dict[str, jax.Array]


class BatchedEnv:
    """`num_envs` robots of `env`, with the time limit and autoreset above; `reset` and `step`
    are jitted.

    Args:
      env: the functional env.
      num_envs: batch size (>= 1).
      episode_seconds: time limit (default ``env.task.episode_seconds``).
      autoreset: ``same_step`` or ``next_step``.
    """

    def __init__(
        self,
        env: HexapodEnv,
        num_envs: int,
        episode_seconds: float | None = None,
        autoreset: str = "same_step",
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r}; allowed range: integer >= 1")
        if autoreset not in AUTORESET_MODES:
            raise ValueError(f"autoreset = {autoreset!r}; allowed: one of {AUTORESET_MODES}")
        seconds = env.task.episode_seconds if episode_seconds is None else episode_seconds
        if not (seconds > 0 and math.isfinite(seconds)):
            raise ValueError(f"episode_seconds = {seconds!r}; allowed range: finite, > 0 s")
        self.env = env
        self.num_envs = num_envs
        self.autoreset = autoreset
        self.max_episode_steps = max(1, int(round(seconds / env.dt)))
        self.reset = jax.jit(self._reset)
        self.step = jax.jit(self._step)

    def _reset(self, seed: jax.Array) -> tuple[BatchState, dict[str, jax.Array]]:
        keys = jax.random.split(jax.random.PRNGKey(seed), self.num_envs)
        env_state = jax.vmap(self.env.reset)(keys)
        n = self.num_envs
        streams = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)
        state = BatchState(env_state, jnp.zeros((n,), jnp.int32), streams, jnp.zeros((n,), bool))
        return state, env_state.obs

    def _fresh(self, rng: jax.Array) -> tuple[State, jax.Array]:
        stream, key = jax.vmap(jax.random.split, out_axes=1)(rng)
        return jax.vmap(self.env.reset)(key), stream

    def _pick_fresh(self, mask: jax.Array, rng: jax.Array, stepped: State) -> tuple[State, jax.Array]:
        """``stepped`` with the robots of `mask` replaced by fresh episodes (`_fresh` of their
        streams), and the streams; the resets are computed only on a step where some robot
        needs one (``lax.cond``: most steps of an episode end none, and a reset costs about half
        a physics step of every robot), with the same result as computing them every step."""

        def reset(_):
            fresh, stream = self._fresh(rng)
            return _pick(mask, fresh, stepped), jnp.where(mask[:, None], stream, rng)

        return jax.lax.cond(jnp.any(mask), reset, lambda _: (stepped, rng), None)

    def _step(self, state: BatchState, action: jax.Array) -> tuple[BatchState, StepResult]:
        stepped = jax.vmap(self.env.step)(state.env, action)
        steps = state.steps + 1
        terminated = stepped.done > 0.5
        truncated = (steps >= self.max_episode_steps) & ~terminated
        ended = terminated | truncated
        if self.autoreset == "same_step":
            env_state, rng = self._pick_fresh(ended, state.rng, stepped)
            result = StepResult(
                obs=env_state.obs,
                reward=stepped.reward,
                terminated=terminated,
                truncated=truncated,
                final_obs=stepped.obs,
                metrics=stepped.metrics,
            )
            new = BatchState(env_state, jnp.where(ended, 0, steps), rng, jnp.zeros_like(ended))
            return new, result
        # next_step: robots flagged last call are reset now, the others step
        resetting = state.needs_reset
        env_state, rng = self._pick_fresh(resetting, state.rng, stepped)
        terminated = terminated & ~resetting
        truncated = truncated & ~resetting
        result = StepResult(
            obs=env_state.obs,
            reward=jnp.where(resetting, 0.0, stepped.reward),
            terminated=terminated,
            truncated=truncated,
            final_obs=env_state.obs,
            metrics=env_state.metrics,
        )
        new = BatchState(env_state, jnp.where(resetting, 0, steps), rng, terminated | truncated)
        return new, result


def _pick(mask: jax.Array, a: Any, b: Any) -> Any:
    """`a` where `mask` (batch,), else `b`, leaf by leaf."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(mask.reshape(-1, *([1] * (x.ndim - 1))), x, y), a, b)
