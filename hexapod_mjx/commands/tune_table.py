"""``hexapod tune-table``: tuning runs compared at equal wall clock on the same held-out robots,
as JSON (`hexapod_mjx.benchmarks.tuning_table`: each run's solution at each budget, the mean over
seeds per method, the winner per budget).

    hexapod tune-table checkpoints/tune-cmaes-s1 checkpoints/tune-guided-s1 ... \\
        [--minutes 5,10] [--heldout-robots 16] [--heldout-seconds 10] [--json FILE]
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from hexapod_mjx.commands.args import (
    add_engine_argument,
    positive_floats_arg,
    positive_int_arg,
    refuse,
    write_json_result,
)
from hexapod_mjx.commands.tune import HELDOUT_SETTLE_SECONDS, heldout_seconds_arg


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hexapod tune-table``."""
    parser.add_argument("runs", nargs="+", metavar="RUN_DIR", help="tuning run directories (hexapod tune)")
    parser.add_argument(
        "--minutes",
        type=positive_floats_arg,
        default=(5.0, 10.0),
        metavar="M,M,...",
        help="budgets: each run's solution after M minutes of its wall clock (default 5,10)",
    )
    parser.add_argument("--heldout-robots", type=positive_int_arg, default=16, metavar="N")
    parser.add_argument("--heldout-seconds", type=heldout_seconds_arg, default=10.0, metavar="S")
    add_engine_argument(parser)
    parser.add_argument("--json", metavar="FILE", help="also write the table to FILE")


def run(args: argparse.Namespace) -> int:
    for run_dir in args.runs:
        if not (Path(run_dir) / "meta.json").exists():
            return refuse("tune-table", f"{run_dir}: no meta.json there; not a tuning run")
    with contextlib.redirect_stdout(sys.stderr):  # stdout carries only the JSON
        from hexapod_mjx.benchmarks.tuning_table import tuning_table

        try:
            result = tuning_table(
                [Path(d) for d in args.runs],
                args.minutes,
                args.heldout_robots,
                args.heldout_seconds,
                HELDOUT_SETTLE_SECONDS,
                args.engine,
                log=lambda m: print(f"[tune-table] {m}", file=sys.stderr, flush=True),
            )
        except ValueError as e:  # runs without per-generation solutions, or on other objectives
            return refuse("tune-table", e)
    write_json_result(result, args.json)
    return 0
