"""Held-out comparison of a residual policy with the tuned base alone, on the training env's step
program and from the env's own metrics.

`compare(env, actor)` runs the same held-out robots (reset keys from `HELDOUT_SEED`, a stream
training never draws: training resets from its own seed's keys) twice, once with the policy's
deterministic actions (as deployed, at a residual gain: `deployed`) and once with zero actions
(the base controller exactly), in two scenarios:

* ``push``: pushes at full strength (``push_scale`` 1: magnitudes uniform up to the task's
  ``push_force``, every ``push_interval``), randomized physics, random commands: the fraction of
  robots that never fall within the window (survival).
* ``flat``: no pushes, the same randomized robots and commands: velocity-tracking RMS (the env's
  ``velocity_tracking_error_mps``: body-frame horizontal velocity against the command,
  |v_xy - v_cmd|), yaw-rate tracking RMS (``yaw_rate_tracking_error_radps``) and the electrical
  cost of transport of the surviving robots, `actuator.cost_of_transport` of their mean power
  drawn (``electrical_power_w``, `actuator.power_drawn`) and their mean speed of progress
  (`actuator.speed_of_progress` over the scored time), m the nominal total mass: a ratio of
  means, which commands near standstill (random commands include them) do not dominate.

Only robots still in their first episode count (a robot that fell is reset by the env and
leaves the statistics), and the first ``settle_seconds`` are skipped. Each scenario also reports
``residual_gate_mean`` (the mean share of the action the policy's disturbance gate let through
over the scored robot-steps, `residual.disturbance_gate`: 1 without a gate),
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


def rollout(
    env: RslRlVecEnv,
    actor: Callable[[TensorDict], torch.Tensor] | None,
    seconds: float,
    push_scale: float,
    seed: int = HELDOUT_SEED,
    settle_seconds: float = 1.0,
) -> dict[str, float]:
    """One scenario with `actor` (None: zero actions, the base alone); see the module docstring.
    Every figure comes from the env's own per-robot metrics (`RslRlVecEnv.step_metrics`) and
    torso positions, over the robots still in their first episode."""
    n = env.num_envs
    dt = env.env.dt
    env.reset(seed)
    env.push_scale = push_scale
    obs = env.get_observations()
    alive = np.ones(n, dtype=bool)
    zeros = torch.zeros(n, env.num_actions)
    sq_v = sq_w = gate = count = 0.0
    energy = np.zeros(n)
    time_outs = 0
    steps = int(round(seconds / dt))
    settle = min(int(round(settle_seconds / dt)), steps)
    start_xy = env.torso_xy()
    with torch.inference_mode():
        for k in range(steps):
            action = zeros if actor is None else actor(obs)
            obs, _, dones, extras = env.step(action)
            timed_out = extras["time_outs"].numpy()
            fell = dones.numpy() & ~timed_out
            if k >= settle:
                m = env.step_metrics()
                scored = alive & ~fell
                sq_v += float(np.sum(scored * m["velocity_tracking_error_mps"] ** 2))
                sq_w += float(np.sum(scored * m["yaw_rate_tracking_error_radps"] ** 2))
                gate += float(np.sum(scored * m["residual_gate"]))
                count += float(scored.sum())
                energy += scored * m["electrical_power_w"] * dt
            time_outs += int(timed_out.sum())
            alive &= ~(fell | timed_out)
            if k + 1 == settle:
                start_xy = env.torso_xy()
    duration = max(steps - settle, 1) * dt
    speed = actuator.speed_of_progress(env.torso_xy() - start_xy, duration)
    mass = env.env.ctrl.robot.total_mass
    cot = (
        actuator.cost_of_transport(np.mean(energy[alive]) / duration, mass, np.mean(speed[alive]))
        if alive.any()
        else float("nan")
    )
    return {
        "survival": float(alive.mean()),
        "velocity_tracking_rms": float(np.sqrt(sq_v / count)) if count else float("nan"),
        "yaw_rate_tracking_rms": float(np.sqrt(sq_w / count)) if count else float("nan"),
        "cost_of_transport": float(cot),
        "residual_gate_mean": gate / count if count else float("nan"),
        "robots": float(n),
        "seconds": seconds,
        "scored_robot_steps": count,
        "time_outs": time_outs,
    }


def deployed(
    actor: Callable[[TensorDict], torch.Tensor], residual_gain: float
) -> Callable[[TensorDict], torch.Tensor]:
    """`actor` as a deployment applies it: `residual.sanitize_action` in ``deploy`` mode (clipped, times
    `residual_gain`), the function the runtime and the evaluation's rollouts call."""
    return lambda obs: residual.sanitize_action(actor(obs), "deploy", residual_gain, torch).action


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
    return compare_gains(env, actor, (residual_gain,), seconds, seed, log)[0]


def compare_gains(
    env: RslRlVecEnv,
    actor: Callable[[TensorDict], torch.Tensor],
    gains: tuple[float, ...],
    seconds: float = 12.0,
    seed: int = HELDOUT_SEED,
    log: Callable[[str], None] = lambda _: None,
) -> list[dict[str, Any]]:
    """`compare` at each of `gains`, on the same robots: the base's rollouts run once per scenario
    and are shared (one list entry per gain, in order)."""
    out: list[dict[str, Any]] = [{"residual_gain": g} for g in gains]
    for scenario, push_scale in (("push", 1.0), ("flat", 0.0)):
        base = _logged(log, scenario, "base", rollout(env, None, seconds, push_scale, seed))
        for gain, row in zip(gains, out, strict=True):
            name = "residual" if len(gains) == 1 else f"residual at gain {gain:g}"
            residual_metrics = rollout(env, deployed(actor, gain), seconds, push_scale, seed)
            row[scenario] = {"residual": _logged(log, scenario, name, residual_metrics), "base": base}
            row[scenario]["change"] = {
                k: (residual_metrics[k] - base[k]) / abs(base[k]) if base[k] else float("nan")
                for k in ("survival", "velocity_tracking_rms", "yaw_rate_tracking_rms", "cost_of_transport")
            }
    return out


def _logged(
    log: Callable[[str], None], scenario: str, name: str, metrics: dict[str, float]
) -> dict[str, float]:
    log(f"{scenario} {name}: {metrics}")
    if metrics["time_outs"] or not metrics["scored_robot_steps"]:
        log(
            f"WARNING: {scenario} {name}: {metrics['time_outs']} time-outs and "
            f"{metrics['scored_robot_steps']:.0f} scored robot-steps in the window"
        )
    return metrics
