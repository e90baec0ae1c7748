"""``hexapod bench``: C MuJoCo against batched MJX physics throughput, as JSON
(`hexapod_mjx.benchmarks.physics`).

    hexapod bench [--json FILE] [--batch-sizes 1,64,256,1024] [--seconds S] [--solver newton|cg]
    hexapod --processes 2 bench    (the scaling rows: 1 process and 2, side by side)
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from typing import Any

from hexapod_mjx import scaleout
from hexapod_mjx.commands.args import batch_sizes_arg, positive_float_arg, write_json_result
from hexapod_mjx.params import HexapodParams

# Shown in --help; bench.py imports jax, so the parser does not import it (a test keeps these equal).
BENCH_DEFAULT_BATCH_SIZES = "1,64,256,1024"
BENCH_DEFAULT_SECONDS = 2.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="also write the results to FILE")
    parser.add_argument(
        "--batch-sizes",
        type=batch_sizes_arg,
        default=None,
        metavar="N,N,...",
        help=f"MJX batch sizes, comma-separated (default: {BENCH_DEFAULT_BATCH_SIZES})",
    )
    parser.add_argument(
        "--seconds",
        type=positive_float_arg,
        default=None,
        metavar="S",
        help=f"timing window of each measurement in seconds (default: {BENCH_DEFAULT_SECONDS:g})",
    )
    parser.add_argument(
        "--solver",
        choices=("newton", "cg"),
        default=None,
        help="override SimParams.solver (default: the parameter default, newton)",
    )


def run(args: argparse.Namespace) -> int:
    params = HexapodParams()
    if args.solver is not None:
        params = params.replace(sim=dict(solver=args.solver))
    options: dict[str, Any] = {}
    if args.batch_sizes is not None:
        options["batch_sizes"] = args.batch_sizes
    if args.seconds is not None:
        options["seconds"] = args.seconds
    # stdout carries only the JSON: whatever the imports print (mujoco.mjx reports a missing
    # `warp` there) and the progress lines go to stderr.
    with contextlib.redirect_stdout(sys.stderr):
        from hexapod_mjx.benchmarks.physics import run_benchmark

        results = run_benchmark(
            params=params,
            log=lambda msg: print(f"[bench] {msg}", file=sys.stderr, flush=True),
            **options,
        )
    if scaleout.is_main():  # the run's other processes return no results
        write_json_result(results, args.json)
    return 0
