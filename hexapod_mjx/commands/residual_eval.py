"""``hexapod residual-eval``: the held-out comparison of a residual policy with its base alone
(`hexapod_mjx.eval.residual_compare.compare`), for a checkpointed ``hexapod train`` run or an
exported policy, at a residual gain and on a reset stream of one's choice, writing into neither.

    hexapod residual-eval RUN_DIR [--residual-gain G] [--seed S] [--seconds S] [--json FILE]
    hexapod residual-eval --policy POLICY.json [--robots N] [--residual-gain G[,G...]] [--seed S]

With several gains the JSON's ``heldout`` is a list, one comparison per gain (the base's rollouts
shared); with one, that comparison.

Both take ``--engine`` (default: C MuJoCo on a CPU, as ``hexapod train``).

Prints the JSON on stdout; a refused input (a run or policy that is missing or does not
validate, ``--robots`` without ``--policy``) is one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import sys
from pathlib import Path
from typing import Any

from hexapod_mjx.commands.args import (
    add_engine_argument,
    positive_float_arg,
    positive_int_arg,
    refuse,
    unit_fractions_arg,
    write_json_result,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hexapod residual-eval``."""
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("run_dir", type=Path, nargs="?", help="a hexapod train run")
    source.add_argument("--policy", type=Path, metavar="JSON", help="an exported policy.json")
    parser.add_argument(
        "--residual-gain",
        type=unit_fractions_arg,
        default=None,
        metavar="G[,G...]",
        help="share of the residual applied (default: 1 for a run, the policy's own with --policy); "
        "several, comma-separated: one comparison per gain on the same robots, the base run once",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        help="reset key stream (default: the held-out stream training never draws)",
    )
    parser.add_argument("--seconds", type=positive_float_arg, default=12.0, metavar="S")
    parser.add_argument(
        "--robots",
        type=positive_int_arg,
        default=None,
        metavar="N",
        help="batch size with --policy (default: the policy's training batch)",
    )
    add_engine_argument(parser)
    parser.add_argument("--json", metavar="FILE", help="also write the results to FILE")


def run(args: argparse.Namespace) -> int:
    """Runs the comparison; prints the JSON (exit 0; 2 for a refused input)."""
    if args.robots is not None and args.policy is None:
        return refuse("residual-eval", "--robots goes with --policy (a run compares on its own batch)")
    missing = _missing_files(args)  # before the envs, torch and rsl-rl load: a refusal in seconds
    if missing:
        return refuse("residual-eval", missing)
    with contextlib.redirect_stdout(sys.stderr):  # stdout carries only the JSON (mujoco.mjx prints there)
        results = _command_results(args)
    if isinstance(results, int):
        return results
    write_json_result(results, args.json)
    return 0


def _missing_files(args: Any) -> str:
    """What the comparison needs and is not there: the policy and its weights (--policy), or a
    run folder's meta.json and PPO state; "" when all are."""
    from hexapod_mjx.training.residual_config import META, STATE

    if args.policy is not None:
        missing = [str(f) for f in (args.policy, args.policy.with_suffix(".npz")) if not f.is_file()]
        return f"no {', '.join(missing)}" if missing else ""
    missing = [name for name in (META, STATE) if not (args.run_dir / name).is_file()]
    return f"{args.run_dir} has no {', '.join(missing)}" if missing else ""


def _command_results(args: Any) -> dict[str, Any] | int:
    """The comparison `run` asked for, or the exit status 2 of a refused input (said on stderr)."""
    from hexapod_mjx.controllers.config import default_controller
    from hexapod_mjx.envs.rsl_rl_env import RslRlVecEnv
    from hexapod_mjx.eval.residual_compare import HELDOUT_SEED, compare_gains, exported_actor
    from hexapod_mjx.sim import resolve_engine
    from hexapod_mjx.training import residual_train

    if args.seed is None:
        args.seed = HELDOUT_SEED

    if args.policy is not None:
        from hexapod_mjx.envs.hexapod_env import HexapodEnv
        from hexapod_mjx.envs.task import TaskParams
        from hexapod_mjx.eval.evaluate import residual_policy
        from hexapod_mjx.params import from_dict

        try:  # the loader `hexapod eval` uses: scales, gain, operations, base controller checked
            base, policy, doc = residual_policy(str(args.policy))
            if "task" not in doc:
                raise ValueError("has no 'task'")
            task = from_dict(TaskParams, doc["task"], f"{args.policy}: task")
        except (ValueError, KeyError) as e:
            print(f"hexapod residual-eval: {args.policy}: {e}", file=sys.stderr)
            return 2
        gains = (policy.scales.gain,) if args.residual_gain is None else args.residual_gain
        robots = args.robots or int(doc.get("training", {}).get("config", {}).get("num_envs", 256))
        described = {"policy": str(args.policy), "robots": robots}
        env = RslRlVecEnv(
            HexapodEnv(task, ctrl=base.controller, engine=resolve_engine(args.engine)), num_envs=robots
        )
        actor = exported_actor(policy.ops)
    else:
        run_dir = args.run_dir
        try:
            cfg, base = residual_train.stored_run(run_dir)
        except ValueError as e:
            print(f"hexapod residual-eval: {e}", file=sys.stderr)
            return 2
        gains = (1.0,) if args.residual_gain is None else args.residual_gain
        env = residual_train.comparison_env(
            dataclasses.replace(cfg, engine=args.engine), base or default_controller()
        )
        actor, iterations = residual_train.restore_actor(run_dir, cfg, env)
        described = {"run_dir": str(run_dir), "iterations": iterations}
    heldout = compare_gains(
        env, actor, gains, args.seconds, args.seed, log=lambda s: print(f"[eval] {s}", file=sys.stderr)
    )
    return {
        **described,
        "seed": args.seed,
        "heldout": heldout[0] if len(heldout) == 1 else heldout,
    }
