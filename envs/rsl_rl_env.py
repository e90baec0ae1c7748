"""rsl-rl front end: `RslRlVecEnv`, an `rsl_rl.env.VecEnv` (rsl-rl-lib 5.x) over one jitted MJX
batch (`batched.BatchedEnv` with ``same_step`` autoreset), exchanging tensors with torch by DLPack.

Interface (what `rsl_rl.runners.OnPolicyRunner` reads):

* ``num_envs``, ``num_actions`` (36 residual, 18 plain), ``max_episode_length`` (control steps of
  the time limit), ``device``, ``cfg`` (the task, randomization and batch settings as a dict).
* ``episode_length_buf``: torch int64 (num_envs,), the steps taken in each robot's episode. It is
  the authority on episode lengths: every `step` first writes it into the JAX
  ``BatchState.steps`` and afterwards writes the new counts back into it (in place). So when the
  runner *replaces* it (``learn(init_at_random_ep_len=True)`` assigns a new random tensor) or
  someone edits it in place, the next step adopts those lengths and the time limits really are
  staggered. Negative entries count as 0; an entry >= ``max_episode_length - 1`` ends that
  episode by truncation at the next step.
* ``get_observations()`` -> ``TensorDict({"state": (n, 118), "privileged_state": (n, 178)})``
  (residual task sizes), float32, ``batch_size=[num_envs]``.
* ``step(actions)`` -> ``(obs, rewards (n,) float32, dones (n,) bool, extras)``: ``dones`` =
  fell or timed out (the robot is already reset and ``obs`` is its new episode's first
  observation); ``extras["time_outs"]`` (n,) bool is the truncation alone (rsl-rl bootstraps the
  value there); ``extras["final_obs"]`` the last observation of each episode that just ended
  (TensorDict; equal to ``obs`` for the others); ``extras["log"]`` the batch means of this step,
  keyed with a "/" so rsl-rl's Logger logs them under exactly that name: ``Reward/<term>``
  (every scaled reward term), ``Metrics/action_nonfinite`` and ``Metrics/action_clipped`` (the
  fraction of robots whose action had a NaN/inf element, replaced by 0, or an element outside
  [-1, 1], clipped: `hexapod_env.HexapodEnv` handles and flags them, never silently),
  ``Metrics/speed``, ``Metrics/power_w``, ``Metrics/electrical_power_w``, ``Metrics/terminated``,
  ``Metrics/truncated``.
* ``reset(seed=None)``: every robot anew (also done once at construction, with ``seed``).
* ``get_state()`` / ``set_state(saved)``: the batch as host arrays and back (checkpoints).
* ``push_scale`` (in [0, 1], default 1; one value for every robot or one per robot):
  multiplies the task's largest push (``TaskParams.push_force``) from the next step on, a traced
  (num_envs,) input of the step program (a push curriculum changes it without recompiling; 0
  keeps a robot unpushed). Reading it gives the (num_envs,) float64 array.

Zero-copy (tests/test_rsl_rl_env.py checks the pointers): observations, rewards, dones,
time-outs and the log vector are torch views of the JAX output buffers (`torch.from_dlpack`, bool
included); actions enter JAX without a copy (`jax.dlpack.from_dlpack`) when they are float32,
C-contiguous (a transposed 2-D tensor is aliased too) and on the env's device, with a data
pointer on a 64-byte boundary (every fresh torch CPU tensor; JAX's CPU client copies a view at
another offset itself). Copies happen, small and documented, for: actions of another dtype (cast
to float32) or with general strides (`contiguous()`; DLPack import refuses them), misaligned
views (above), and the episode counters (int64 in torch, int32 in the JAX state: n integers
each way per step). A `requires_grad` tensor is detached first (DLPack refuses it). The returned
tensors alias JAX buffers, which JAX assumes immutable: treat them as read-only (rsl-rl copies
them into its rollout storage).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from hexapod_mjx.envs.batched import BatchedEnv, BatchState
from hexapod_mjx.envs.hexapod_env import FLAG_METRICS, QUANTITY_METRICS, HexapodEnv

OBS_KEYS = ("state", "privileged_state")


def _jax_device(device: torch.device) -> jax.Device:
    """The JAX device holding the same memory as torch `device` (cpu, or cuda:k -> gpu k)."""
    if device.type == "cpu":
        return jax.devices("cpu")[0]
    if device.type == "cuda":
        return jax.devices("gpu")[device.index or 0]
    raise ValueError(f"device = {str(device)!r}; allowed: cpu or cuda[:k]")


class RslRlVecEnv(VecEnv):
    """`num_envs` hexapods for rsl-rl (see the module docstring).

    Args:
      env: the functional env (default `HexapodEnv()`: residual task, randomization on).
      num_envs: batch size.
      episode_seconds: time limit (default ``env.task.episode_seconds``).
      seed: seed of the construction reset (`BatchedEnv.reset`).
      device: torch device of every tensor in and out ("cpu"; "cuda" where JAX has that GPU).

    Attributes (besides the VecEnv ones): ``env`` and ``batched`` (the JAX envs), ``state`` (the
    `BatchState`), ``last_jax`` (the JAX arrays behind the tensors of the last `step`/`reset`).
    """

    def __init__(
        self,
        env: HexapodEnv | None = None,
        num_envs: int = 4096,
        episode_seconds: float | None = None,
        seed: int = 0,
        device: str | torch.device = "cpu",
    ):
        self.env = env if env is not None else HexapodEnv()
        self.batched = BatchedEnv(self.env, num_envs, episode_seconds, autoreset="same_step")
        self.num_envs = num_envs
        self.num_actions = self.env.action_size
        self.max_episode_length = self.batched.max_episode_steps
        self.device = torch.device(device)
        self._jax_device = _jax_device(self.device)
        self.seed = seed
        self._metric_keys = (
            tuple(self.env.task.rewards.__dataclass_fields__) + FLAG_METRICS + QUANTITY_METRICS
        )
        self._log_keys = tuple(
            f"Reward/{k}" if k in self.env.task.rewards.__dataclass_fields__ else f"Metrics/{k}"
            for k in self._metric_keys
        ) + ("Metrics/terminated", "Metrics/truncated")
        self.cfg: dict[str, Any] = {
            "task": dataclasses.asdict(self.env.task),
            "randomization": dataclasses.asdict(self.env.randomization),
            "num_envs": num_envs,
            "episode_seconds": self.max_episode_length * self.env.dt,
            "max_episode_length": self.max_episode_length,
            "ctrl_dt": self.env.dt,
            "seed": seed,
            "dtype": jnp.dtype(self.env.dtype).name,
        }
        self._step = jax.jit(self._step_fn)
        self._push_scale = np.ones(num_envs)
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self.reset(seed)

    # --- VecEnv interface ------------------------------------------------------------------------
    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        if tuple(actions.shape) != (self.num_envs, self.num_actions):
            raise ValueError(
                f"actions shape {tuple(actions.shape)}; expected ({self.num_envs}, {self.num_actions})"
            )
        steps_in = self._to_jax(self.episode_length_buf.to(torch.int32))
        push_scale = jnp.asarray(self._push_scale, self.env.dtype)  # (num_envs,)
        out = self._step(self.state, self._to_jax(actions.to(torch.float32)), steps_in, push_scale)
        self.state, obs, final_obs, reward, dones, time_outs, log, metrics = jax.block_until_ready(out)
        self.last_jax = {
            "obs": obs,
            "reward": reward,
            "dones": dones,
            "time_outs": time_outs,
            "log": log,
            "metrics": metrics,
        }
        self._write_lengths(torch.from_dlpack(self.state.steps))
        self._obs = self._tensordict(obs)
        log_t = torch.from_dlpack(log)
        extras = {
            "time_outs": torch.from_dlpack(time_outs),
            "final_obs": self._tensordict(final_obs),
            "log": {k: log_t[i] for i, k in enumerate(self._log_keys)},
        }
        return self._obs, torch.from_dlpack(reward), torch.from_dlpack(dones), extras

    # --- extras ----------------------------------------------------------------------------------
    @property
    def push_scale(self) -> np.ndarray:
        """Per robot, the fraction of ``TaskParams.push_force`` its pushes may reach (see the
        module docstring); a copy."""
        return self._push_scale.copy()

    @push_scale.setter
    def push_scale(self, value: float | np.ndarray) -> None:
        scale = np.asarray(value, dtype=np.float64)
        if scale.shape not in ((), (self.num_envs,)):
            raise ValueError(
                f"push_scale has shape {scale.shape}; allowed: a number or one per robot ({self.num_envs},)"
            )
        inside = (scale >= 0.0) & (scale <= 1.0)  # NaN is outside
        if not np.all(inside):
            shown = float(scale.flat[np.argmin(inside)])
            raise ValueError(f"push_scale = {shown!r}; allowed range: [0, 1]")
        self._push_scale = np.broadcast_to(scale, (self.num_envs,)).copy()

    def step_metrics(self) -> dict[str, np.ndarray]:
        """Each robot's ``metrics`` of the last `step` (`hexapod_env.HexapodEnv`: the scaled
        reward terms, the action flags and the physical quantities), (num_envs,) NumPy arrays:
        for a robot whose episode ended in that step, its last step's, not the new episode's."""
        return {k: np.asarray(v) for k, v in self.last_jax["metrics"].items()}

    def torso_xy(self) -> np.ndarray:
        """(num_envs, 2) each robot's torso position on the ground plane (m, world frame) now:
        after a reset, the new episode's start."""
        return np.asarray(self.state.env.pipeline_state.data.qpos[:, :2])

    def get_state(self) -> dict[str, Any]:
        """The batch as host arrays (``{"env_state": BatchState of NumPy arrays,
        "episode_length_buf": (num_envs,) int64 tensor}``): what `set_state` restores exactly."""
        return {
            "env_state": jax.tree_util.tree_map(np.asarray, self.state),
            "episode_length_buf": self.episode_length_buf.clone(),
        }

    def set_state(self, saved: dict[str, Any]) -> None:
        """Continues from a `get_state` snapshot of an env of the same task and batch size: the
        state goes back onto the env's device with its dtypes, the observations follow from it."""
        self.state = jax.tree_util.tree_map(
            lambda ref, x: jax.device_put(np.asarray(x, ref.dtype), self._jax_device),
            self.state,
            saved["env_state"],
        )
        self._write_lengths(saved["episode_length_buf"])
        self._obs = self._tensordict(self.state.env.obs)

    def reset(self, seed: int | None = None) -> TensorDict:
        """Every robot starts a new episode (`BatchedEnv.reset`; default: the constructor's seed);
        zeroes ``episode_length_buf``."""
        with jax.default_device(self._jax_device):
            state, obs = self.batched.reset(self.seed if seed is None else seed)
        # committed to the device like every step's output: otherwise the second step would see
        # a different signature and compile the whole step program again
        self.state, obs = jax.block_until_ready(jax.device_put((state, obs), self._jax_device))
        self._write_lengths(torch.zeros(self.num_envs, dtype=torch.long))
        self._obs = self._tensordict(obs)
        self.last_jax = {"obs": obs}
        return self._obs

    def close(self) -> None:
        """Nothing to release (kept for the usual env API)."""

    # --- pieces ----------------------------------------------------------------------------------
    def _step_fn(self, state: BatchState, actions: jax.Array, steps: jax.Array, push_scale: jax.Array):
        info = {**state.env.info, "push_scale": push_scale}
        state = state._replace(
            env=state.env.replace(info=info), steps=jnp.maximum(steps.astype(jnp.int32), 0)
        )
        new, res = self.batched.step(state, actions)
        means = [jnp.mean(res.metrics[k].astype(jnp.float32)) for k in self._metric_keys]
        means += [jnp.mean(res.terminated.astype(jnp.float32)), jnp.mean(res.truncated.astype(jnp.float32))]
        dones = res.terminated | res.truncated
        reward = res.reward.astype(jnp.float32)
        return new, res.obs, res.final_obs, reward, dones, res.truncated, jnp.stack(means), res.metrics

    def _to_jax(self, tensor: torch.Tensor) -> jax.Array:
        """A torch tensor as a JAX array on the env's device, zero-copy where DLPack allows."""
        tensor = tensor.detach().to(self.device)
        if not (tensor.is_contiguous() or (tensor.dim() == 2 and tensor.t().is_contiguous())):
            tensor = tensor.contiguous()
        return jax.dlpack.from_dlpack(tensor)

    def _write_lengths(self, steps: torch.Tensor) -> None:
        buf = self.episode_length_buf
        if buf.is_inference() and not torch.is_inference_mode_enabled():
            # an inference tensor cannot be written outside inference mode: replace it
            self.episode_length_buf = steps.to(device=self.device, dtype=torch.long, copy=True)
        else:
            buf.copy_(steps)

    def _tensordict(self, obs: dict[str, jax.Array]) -> TensorDict:
        return TensorDict(
            {k: torch.from_dlpack(obs[k]) for k in OBS_KEYS}, batch_size=[self.num_envs], device=self.device
        )
