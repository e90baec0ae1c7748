"""``hexapod bench-scaling``: ``hexapod tune`` or ``hexapod train`` with one process and with N,
in turns, as JSON (`hexapod_mjx.benchmarks.scaling`).

    hexapod bench-scaling tune [--many N] [--generations 4] [--repeats 2] [--json FILE]
    hexapod bench-scaling train [--many N] [--iterations 6] [--repeats 2] [--json FILE]
    hexapod bench-scaling tune|train --engines      (both physics engines, side by side)
"""

from __future__ import annotations

import argparse
import subprocess
import sys

from hexapod_mjx import scaleout
from hexapod_mjx.commands.args import ranged_arg, write_json_result


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hexapod bench-scaling``."""
    parser.add_argument("workload", choices=("tune", "train"))
    parser.add_argument(
        "--many",
        type=ranged_arg(int, 2, scaleout.MAX_PROCESSES),
        default=None,
        metavar="N",
        help="the process count compared with one process (default: one per CPU core, at least 2)",
    )
    parser.add_argument(
        "--generations", type=ranged_arg(int, 2, 10_000), default=4, metavar="G", help="tune: per run"
    )
    parser.add_argument(
        "--iterations", type=ranged_arg(int, 2, 100_000), default=6, metavar="I", help="train: per run"
    )
    parser.add_argument("--repeats", type=ranged_arg(int, 1, 100), default=2, metavar="R")
    parser.add_argument(
        "--engines",
        action="store_true",
        help="run each physics engine (mjx, mujoco) with 1 and N processes; report their ratio",
    )
    parser.add_argument("--json", metavar="FILE", help="also write the results to FILE")


def run(args: argparse.Namespace) -> int:
    from hexapod_mjx.benchmarks.scaling import compare

    many = args.many or max(2, scaleout.default_processes())
    try:
        result = compare(args.workload, many, args.generations, args.iterations, args.repeats, args.engines)
    except subprocess.CalledProcessError as e:  # the run's own error is on stderr above
        print(f"hexapod bench-scaling: `{' '.join(e.cmd[1:])}` exited with {e.returncode}", file=sys.stderr)
        return e.returncode
    write_json_result(result, args.json)
    return 0
