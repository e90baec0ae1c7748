"""Held-out comparison of a residual policy with the tuned base alone (what issue "residual
learning" asks to show), on the training env's step program.

`compare(env, actor)` runs the same held-out robots (reset keys from `HELDOUT_SEED`, a stream
training never draws: training resets from its own seed's keys) twice, once with the policy's
deterministic actions (as deployed, at a residual gain: `deployed`) and once with zero actions
(the base controller exactly), in two scenarios:

* ``push``: pushes at full strength (``push_scale`` 1: magnitudes uniform up to the task's
  ``push_force``, every ``push_interval``), randomized physics, random commands: the fraction of
  robots that never fall within the window (survival).
* ``flat``: no pushes, the same randomized robots and commands: velocity-tracking RMS (body-frame
  horizontal velocity against the command, |v_xy - v_cmd|), yaw-rate tracking RMS and the
  electrical cost of transport `actuator.cost_of_transport` of the batch's mean power drawn and
  mean speed over the scored steps (P: `actuator.power_drawn`; v: the env's ``speed`` metric;
  m: the nominal total mass).

Only robots still in their first episode count (a robot that fell is reset by the env and
leaves the statistics), and the first ``settle_seconds`` are skipped. Each scenario also reports
``scored_robot_steps`` (the robot-steps the tracking sums cover: with none, the tracking RMS is
NaN, not 0) and ``time_outs`` (episodes ended by the time limit inside the window: 0 unless the
window is longer than the task's episode or the env's episode counters are wrong; `compare`
warns through `log` when it is not 0).

``hexapod residual-eval RUN_DIR [--residual-gain G] [--seed S]`` (`commands.residual_eval`) runs the
comparison on a checkpointed run (its ``model_<it>.pt`` and ``state.pt``, which stay out of git)
without writing into it: a gain or a reset stream other than the ones ``hexapod train`` used.
``--policy POLICY.json`` runs it on an exported policy instead (``policy.json`` and the
``policy.npz`` operations beside it, e.g. the shipped ``checkpoints/residual_policy.json``): the
env is rebuilt from the policy's own ``task`` and ``base_controller``, the actor is the exported
chain (`exported_actor`, the runtime's `apply_ops`, float64), and the gain defaults to the
policy's ``residual_gain``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from tensordict import TensorDict

from hexapod_mjx import actuator
from hexapod_mjx.controllers import residual

if TYPE_CHECKING:
    from hexapod_mjx.envs.rsl_rl_env import RslRlVecEnv

HELDOUT_SEED = 1_000_003


def _offset(name: str) -> int:
    """Start of a slice of the sensed observation (`residual.OBSERVATION_LAYOUT`)."""
    start = 0
    for n, size in residual.OBSERVATION_LAYOUT:
        if n == name:
            return start
        start += size
    raise KeyError(name)


COMMAND = slice(_offset("command"), _offset("command") + 3)
BASE_VELOCITY = slice(residual.observation_size(), residual.observation_size() + 3)  # privileged
BASE_ANGULAR_VELOCITY = slice(BASE_VELOCITY.stop, BASE_VELOCITY.stop + 3)


def rollout(
    env: RslRlVecEnv,
    actor: Callable[[TensorDict], torch.Tensor] | None,
    seconds: float,
    push_scale: float,
    seed: int = HELDOUT_SEED,
    settle_seconds: float = 1.0,
) -> dict[str, float]:
    """One scenario with `actor` (None: zero actions, the base alone); see the module docstring."""
    n = env.num_envs
    env.reset(seed)
    env.push_scale = push_scale
    obs = env.get_observations()
    alive = torch.ones(n, dtype=torch.bool)
    zeros = torch.zeros(n, env.num_actions)
    sq_v = sq_w = count = power = speed = 0.0
    time_outs = 0
    steps = int(round(seconds / env.env.dt))
    settle = int(round(settle_seconds / env.env.dt))
    with torch.inference_mode():
        for k in range(steps):
            action = zeros if actor is None else actor(obs)
            obs, _, dones, extras = env.step(action)
            last = extras["final_obs"]
            fell = dones & ~extras["time_outs"]
            if k >= settle:
                state, privileged = last["state"], last["privileged_state"]
                mask = (alive & ~fell).float()
                command = state[:, COMMAND]
                v_err = privileged[:, BASE_VELOCITY][:, :2] - command[:, :2]
                w_err = privileged[:, BASE_ANGULAR_VELOCITY][:, 2] - command[:, 2]
                sq_v += float((mask * (v_err**2).sum(-1)).sum())
                sq_w += float((mask * w_err**2).sum())
                count += float(mask.sum())
                power += float(extras["log"]["Metrics/electrical_power_w"])
                speed += float(extras["log"]["Metrics/speed"])
            time_outs += int(extras["time_outs"].sum())
            alive &= ~(fell | extras["time_outs"])
    mass = env.env.ctrl.robot.total_mass
    scored = max(steps - settle, 1)
    return {
        "survival": float(alive.float().mean()),
        "velocity_tracking_rms": float(np.sqrt(sq_v / count)) if count else float("nan"),
        "yaw_rate_tracking_rms": float(np.sqrt(sq_w / count)) if count else float("nan"),
        "cost_of_transport": float(actuator.cost_of_transport(power / scored, mass, speed / scored)),
        "robots": float(n),
        "seconds": seconds,
        "scored_robot_steps": count,
        "time_outs": time_outs,
    }


def deployed(
    actor: Callable[[TensorDict], torch.Tensor], residual_gain: float
) -> Callable[[TensorDict], torch.Tensor]:
    """`actor` as a deployment applies it: `residual.policy_action` (clipped, times
    `residual_gain`), the function the runtime and the evaluation's rollouts call."""
    return lambda obs: residual.policy_action(actor(obs), residual_gain, torch)[0]


def exported_actor(ops: list) -> Callable[[TensorDict], torch.Tensor]:
    """The exported policy's operations (`runtime.policy.apply_ops`, NumPy, float64: the
    runtime's arithmetic) as a batched actor on the env's observations (float32 out)."""
    from hexapod_mjx.runtime.policy import apply_ops

    def actor(obs: TensorDict) -> torch.Tensor:
        state = obs["state"].numpy().astype(np.float64)
        return torch.from_numpy(np.asarray(apply_ops(ops, state), dtype=np.float32))

    return actor


def compare(
    env: RslRlVecEnv,
    actor: Callable[[TensorDict], torch.Tensor],
    seconds: float = 12.0,
    seed: int = HELDOUT_SEED,
    log: Callable[[str], None] = lambda _: None,
    residual_gain: float = 1.0,
) -> dict[str, Any]:
    """{scenario: {"residual": metrics, "base": metrics, "change": relative change}} for the
    ``push`` and ``flat`` scenarios (see the module docstring), with the actor's actions as
    deployed at `residual_gain` (`deployed`); ``residual_gain`` is recorded."""
    actor = deployed(actor, residual_gain)
    out: dict[str, Any] = {"residual_gain": residual_gain}
    for scenario, push_scale in (("push", 1.0), ("flat", 0.0)):
        row = {}
        for name, policy in (("residual", actor), ("base", None)):
            row[name] = rollout(env, policy, seconds, push_scale, seed)
            log(f"{scenario} {name}: {row[name]}")
            if row[name]["time_outs"] or not row[name]["scored_robot_steps"]:
                log(
                    f"WARNING: {scenario} {name}: {row[name]['time_outs']} time-outs and "
                    f"{row[name]['scored_robot_steps']:.0f} scored robot-steps in the window"
                )
        row["change"] = {
            k: (row["residual"][k] - row["base"][k]) / abs(row["base"][k]) if row["base"][k] else float("nan")
            for k in ("survival", "velocity_tracking_rms", "yaw_rate_tracking_rms", "cost_of_transport")
        }
        out[scenario] = row
    return out
