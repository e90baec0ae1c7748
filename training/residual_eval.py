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
  electrical cost of transport sum(P) / (m g sum(v)) over the batch (P: `actuator.power_drawn`;
  m: the nominal total mass).

Only robots still in their first episode count (a robot that fell is reset by the env and
leaves the statistics), and the first ``settle_seconds`` are skipped. Each scenario also reports
``scored_robot_steps`` (the robot-steps the tracking sums cover: with none, the tracking RMS is
NaN, not 0) and ``time_outs`` (episodes ended by the time limit inside the window: 0 unless the
window is longer than the task's episode or the env's episode counters are wrong; `compare`
warns through `log` when it is not 0).

``python -m hexapod_mjx.training.residual_eval RUN_DIR [--residual-gain G] [--seed S]`` runs the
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

from hexapod_mjx.controllers import residual

if TYPE_CHECKING:
    from hexapod_mjx.envs.rsl_rl_env import RslRlVecEnv

HELDOUT_SEED = 1_000_003
GRAVITY = 9.81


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
    return {
        "survival": float(alive.float().mean()),
        "velocity_tracking_rms": float(np.sqrt(sq_v / count)) if count else float("nan"),
        "yaw_rate_tracking_rms": float(np.sqrt(sq_w / count)) if count else float("nan"),
        "cost_of_transport": power / (mass * GRAVITY * speed) if speed > 0 else float("nan"),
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


def main(argv: list[str] | None = None) -> int:
    """``python -m hexapod_mjx.training.residual_eval RUN_DIR | --policy POLICY.json``: the
    held-out comparison of a checkpointed ``hexapod train`` run (its latest model, its stored
    config and batch size) or of an exported policy, at a residual gain and on a reset stream of
    one's choice, writing into neither; prints the JSON."""
    import argparse
    import contextlib
    import sys
    from pathlib import Path

    from hexapod_mjx.cli import positive_float_arg, positive_int_arg, unit_fraction_arg, write_json_result

    parser = argparse.ArgumentParser(prog="python -m hexapod_mjx.training.residual_eval")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("run_dir", type=Path, nargs="?", help="a hexapod train run")
    source.add_argument("--policy", type=Path, metavar="JSON", help="an exported policy.json")
    parser.add_argument(
        "--residual-gain",
        type=unit_fraction_arg,
        default=None,
        metavar="G",
        help="share of the residual applied (default: 1 for a run, the policy's own with --policy)",
    )
    parser.add_argument("--seed", type=int, default=HELDOUT_SEED, help=f"reset key stream ({HELDOUT_SEED})")
    parser.add_argument("--seconds", type=positive_float_arg, default=12.0, metavar="S")
    parser.add_argument(
        "--robots",
        type=positive_int_arg,
        default=None,
        metavar="N",
        help="batch size with --policy (default: the policy's training batch)",
    )
    parser.add_argument("--json", metavar="FILE", help="also write the results to FILE")
    parser.add_argument("--jax-cache", default=None, metavar="DIR", help="JAX compilation cache")
    args = parser.parse_args(argv)
    if args.robots is not None and args.policy is None:
        parser.error("--robots goes with --policy (a run compares on its own batch)")
    with contextlib.redirect_stdout(sys.stderr):  # stdout carries only the JSON (mujoco.mjx prints there)
        results = _command_results(args)
    if isinstance(results, int):
        return results
    write_json_result(results, args.json)
    return 0


def _command_results(args: Any) -> dict[str, Any] | int:
    """The comparison `main` asked for, or the exit status 2 of a refused input (said on stderr)."""
    import sys

    import jax

    from hexapod_mjx.envs.rsl_rl_env import RslRlVecEnv
    from hexapod_mjx.training import residual_train

    if args.jax_cache:
        jax.config.update("jax_compilation_cache_dir", args.jax_cache)

    if args.policy is not None:
        from hexapod_mjx.envs.hexapod_env import HexapodEnv
        from hexapod_mjx.envs.task import TaskParams
        from hexapod_mjx.eval.evaluate import residual_policy
        from hexapod_mjx.params import from_dict

        npz = args.policy.with_suffix(".npz")
        missing = [str(f) for f in (args.policy, npz) if not f.is_file()]
        if missing:
            print(f"residual_eval: no {', '.join(missing)}", file=sys.stderr)
            return 2
        try:  # the loader `hexapod eval` uses: scales, gain, operations, base controller checked
            base, policy, doc = residual_policy(str(args.policy))
            if "task" not in doc:
                raise ValueError("has no 'task'")
            task = from_dict(TaskParams, doc["task"], f"{args.policy}: task")
        except (ValueError, KeyError) as e:
            print(f"residual_eval: {args.policy}: {e}", file=sys.stderr)
            return 2
        gain = policy.residual_gain if args.residual_gain is None else args.residual_gain
        robots = args.robots or int(doc.get("training", {}).get("config", {}).get("num_envs", 256))
        described = {"policy": str(args.policy), "robots": robots}
        env = RslRlVecEnv(HexapodEnv(task, ctrl=base.controller), num_envs=robots)
        actor = exported_actor(policy.ops)
    else:
        run_dir = args.run_dir
        needed = (residual_train.META, residual_train.STATE)
        missing = [name for name in needed if not (run_dir / name).is_file()]
        if missing:
            print(f"residual_eval: {run_dir} has no {', '.join(missing)}", file=sys.stderr)
            return 2
        try:
            cfg = residual_train.stored_config(run_dir)
        except ValueError as e:
            print(f"residual_eval: {e}", file=sys.stderr)
            return 2
        gain = 1.0 if args.residual_gain is None else args.residual_gain
        trainer = residual_train.Trainer(cfg, run_dir)
        trainer.restore()  # reads the run only: rsl-rl opens its TensorBoard writer in learn()
        env, actor = trainer.env, trainer.runner.alg.actor.eval()
        described = {"run_dir": str(run_dir), "iterations": trainer.iteration}
    return {
        **described,
        "seed": args.seed,
        "heldout": compare(
            env,
            actor,
            args.seconds,
            args.seed,
            log=lambda s: print(f"[eval] {s}", file=sys.stderr),
            residual_gain=gain,
        ),
    }


if __name__ == "__main__":
    raise SystemExit(main())
