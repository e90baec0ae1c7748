"""``hexapod train``: residual PPO on the tuned base, with progress, checkpoints, export and the
held-out comparison against the base alone.

    hexapod train --budget-minutes 60 --seed 0            (checkpoints/residual-s0)
    hexapod train --resume checkpoints/residual-s0 --budget-minutes 90   (continue; 90 in total)
    hexapod train --resume checkpoints/residual-s0 --max-iterations N --residual-gain 0.5
        (N: the run's iterations: no training, the export and the comparison at half gain)

At the end the policy is exported (``<run-dir>/export``: policy.onnx, policy.json,
recorded_observations.npz; `residual_export`) and compared with the base controller on
held-out robots (`eval.residual_compare.compare`); the JSON summary goes to stdout and to
``<run-dir>/summary.json``. JAX's persistent compilation cache (``--jax-cache``, `startup`) makes a
second run skip most of the 1-2 minute compilation.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from pathlib import Path
from typing import Any

from hexapod_mjx import scaleout
from hexapod_mjx.commands.args import add_engine_argument, positive_float_arg, refuse, unit_fraction_arg

DEFAULT_ROOT = Path("checkpoints")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hexapod train``."""

    parser.add_argument("--budget-minutes", type=positive_float_arg, default=60.0, metavar="M")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-iterations", type=int, default=0, metavar="N", help="0: budget only")
    parser.add_argument("--num-envs", type=int, default=None, metavar="N", help="robots (default 256)")
    parser.add_argument("--push-force", type=float, default=None, metavar="N", help="largest push (150)")
    parser.add_argument(
        "--run-dir", metavar="DIR", help="checkpoint directory (default checkpoints/residual-s<seed>)"
    )
    parser.add_argument("--resume", metavar="DIR", help="continue the run checkpointed in DIR")
    parser.add_argument("--eval-seconds", type=positive_float_arg, default=12.0, metavar="S")
    parser.add_argument("--no-eval", action="store_true", help="skip the held-out comparison")
    add_engine_argument(parser)
    parser.add_argument(
        "--residual-gain",
        type=unit_fraction_arg,
        default=1.0,
        metavar="G",
        help="share of the residual a deployment applies, in (0, 1]: written to the exported "
        "metadata and used by the held-out comparison (default 1: as trained)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a TrainConfig field (training/residual_config.py), VALUE as JSON (0.001, "
        "[64,64], relu); repeatable; e.g. --set entropy_coef=0",
    )
    parser.add_argument(
        "--reward",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override one of the training's reward scales (an envs.task.RewardScales field): "
        "--set rewards.NAME=VALUE; repeatable",
    )


def config_overrides(items: list[str]) -> dict[str, Any]:
    """``FIELD=VALUE`` items as a nested mapping for `params.from_dict` (``rewards.alive=1.5`` ->
    ``{"rewards": {"alive": 1.5}}``). VALUE is read as JSON, a bare word as a string.

    Raises ValueError naming the item when it has no ``=`` or its number is not finite (the
    field names, types and ranges are checked when the `TrainConfig` is built).
    """
    out: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise ValueError(f"{item!r}: expected FIELD=VALUE")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        numbers = value if isinstance(value, list) else [value]
        if any(isinstance(v, float) and not math.isfinite(v) for v in numbers):
            raise ValueError(f"{item!r}: VALUE must be finite")
        *parents, leaf = name.split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ValueError(f"{item!r}: {part} is set twice, as a value and as a group")
        node[leaf] = value
    return out


def _merged(base: dict[str, Any], changes: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in changes.items():
        both = isinstance(value, dict) and isinstance(out.get(key), dict)
        out[key] = _merged(out[key], value) if both else value
    return out


def config_from_args(args: argparse.Namespace):
    """The `TrainConfig` of the command line (unknown fields, wrong kinds and range errors name
    the field)."""
    from hexapod_mjx.params import from_dict, to_dict
    from hexapod_mjx.training.residual_config import TrainConfig

    fields: dict[str, Any] = dict(
        seed=args.seed,
        budget_minutes=args.budget_minutes,
        max_iterations=args.max_iterations,
        engine=args.engine,
    )
    if args.num_envs is not None:
        fields["num_envs"] = args.num_envs
    if args.push_force is not None:
        fields["push_force"] = args.push_force
    config = TrainConfig(**fields)
    items = [*args.set, *(f"rewards.{item}" for item in args.reward)]
    if not items:
        return config
    return from_dict(TrainConfig, _merged(to_dict(config), config_overrides(items)))


def progress_line(row: dict[str, float], budget_s: float) -> str:
    """One iteration as a line: iteration, time against budget, return, falls, pushes, speed."""
    return (
        f"[train] it {row['iteration']:5d}  {row['wall_s'] / 60:6.1f}/{budget_s / 60:.0f} min  "
        f"reward {row['mean_reward']:8.2f}  ep len {row['mean_episode_length']:7.1f}  "
        f"falls {row['fall_rate_per_robot_min']:5.2f}/robot-min  push x{row['push_scale']:.2f}  "
        f"std {row['action_std']:.3f}  {row['steps_per_s']:6.0f} steps/s"
    )


def run(args: argparse.Namespace) -> int:
    """Runs ``hexapod train``; prints the JSON summary to stdout."""
    with contextlib.redirect_stdout(sys.stderr):
        from hexapod_mjx.training.residual_config import META

        try:  # the checks that need no torch, rsl-rl or envs first: a refusal in seconds
            config = config_from_args(args)
        except ValueError as e:
            return refuse("train", e)
        run_dir = Path(args.resume or args.run_dir or DEFAULT_ROOT / f"residual-s{config.seed}")
        if args.resume and not (run_dir / META).is_file():
            return refuse("train", f"--resume {run_dir}: no {META} there (not a training run's folder)")
        if not args.resume and (run_dir / META).exists():
            return refuse("train", f"{run_dir} already holds a run; --resume it or pick --run-dir")

        from hexapod_mjx.eval import residual_compare
        from hexapod_mjx.training import residual_export, residual_train

        try:
            residual_train.process_envs(config)  # num_envs splits over the run's processes
        except ValueError as e:
            return refuse("train", e)
        budget_s = config.budget_minutes * 60.0

        def progress(row: dict[str, float]) -> None:
            print(progress_line(row, budget_s), file=sys.stderr, flush=True)

        stored = None
        if args.resume:
            try:
                stored = residual_train.stored_run(run_dir)
                residual_train.check_resume_processes(run_dir)
            except (OSError, ValueError) as e:  # no run there, or one this version cannot resume
                return refuse("train", f"--resume {run_dir}: {e}")
        main = scaleout.is_main()  # process 0 reports, exports and compares; the others only train
        if main:
            print(f"[train] {run_dir}: building the env and compiling ...", file=sys.stderr, flush=True)
        trainer = residual_train.run(
            config, run_dir, resume=bool(args.resume), progress=progress if main else None, stored=stored
        )
        if not main:
            return 0
        onnx = residual_export.export_policy(trainer, run_dir / "export", residual_gain=args.residual_gain)
        if trainer.history:
            from hexapod_mjx.eval.plots import plot_learning_curve

            plot_learning_curve(trainer.history, str(run_dir / "learning_curve.png"), trainer.env.env.dt)
        summary: dict[str, Any] = {
            "run_dir": str(run_dir),
            "iterations": trainer.iteration,
            "env_steps": trainer.history[-1]["env_steps"] if trainer.history else 0,
            "wall_s": trainer.wall_seconds,
            "policy": str(onnx),
            "final": trainer.history[-1] if trainer.history else None,
        }
        if not args.no_eval:
            print("[train] held-out comparison with the base controller ...", file=sys.stderr, flush=True)
            actor = trainer.runner.alg.actor.eval()
            summary["heldout"] = residual_compare.compare(
                residual_train.comparison_env(trainer.cfg, trainer.base),
                actor,
                args.eval_seconds,
                log=lambda s: print(f"[train] {s}", file=sys.stderr),
                residual_gain=args.residual_gain,
            )
    text = json.dumps(summary, indent=2) + "\n"
    (run_dir / "summary.json").write_text(text)
    sys.stdout.write(text)
    return 0
