"""``hexapod bench``: C MuJoCo against batched MJX physics throughput, as JSON
(`hexapod_mjx.benchmarks.physics`).

    hexapod bench [--json FILE] [--batch-sizes 1,64,256,1024] [--seconds S] [--solver newton|cg]
                  [--grad-robots N] [--grad-seconds S] [--grad-backward exact|smoothed | --no-grad]
    hexapod --processes 2 bench    (the scaling rows: 1 process and 2, side by side)

After the physics, the cost of a gradient of the gait-tuning objective
(`hexapod_mjx.benchmarks.gradient`: the ``grad_*`` keys, forward and forward+backward side by
side, cold compiles) on process 0.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from typing import Any

from hexapod_mjx import scaleout
from hexapod_mjx.commands.args import (
    batch_sizes_arg,
    positive_float_arg,
    positive_int_arg,
    refuse,
    rollout_seconds_error,
    write_json_result,
)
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
        "--grad-robots",
        type=positive_int_arg,
        default=None,
        metavar="N",
        help="robots of the gradient benchmark (default: hexapod tune's grad_seeds, 16)",
    )
    parser.add_argument(
        "--grad-seconds",
        type=positive_float_arg,
        default=None,
        metavar="S",
        help="rollout length of the gradient benchmark, longer than its 1 s settle "
        "(default: hexapod tune's, 4 s)",
    )
    parser.add_argument(
        "--grad-backward",
        choices=("exact", "smoothed"),
        default="exact",
        help="the gradient benchmark's physics gradient (hexapod tune --backward; default: exact)",
    )
    parser.add_argument(
        "--no-grad", action="store_true", help="skip the gradient benchmark (its cold compiles take minutes)"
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
    grad_seconds = () if args.grad_seconds is None else (args.grad_seconds,)
    if error := rollout_seconds_error("--grad-seconds", grad_seconds):
        return refuse("bench", error)
    if args.no_grad and (
        args.grad_seconds is not None or args.grad_robots is not None or args.grad_backward != "exact"
    ):
        return refuse("bench", "--no-grad goes without --grad-robots, --grad-seconds and --grad-backward")
    # stdout carries only the JSON: whatever the imports print (mujoco.mjx reports a missing
    # `warp` there) and the progress lines go to stderr.
    with contextlib.redirect_stdout(sys.stderr):
        from hexapod_mjx.benchmarks import gradient, physics

        def say(msg: str) -> None:
            print(f"[bench] {msg}", file=sys.stderr, flush=True)

        try:
            results = physics.run_benchmark(params=params, log=say, **options)
            if scaleout.is_main() and not args.no_grad:
                results |= gradient.run_gradient_benchmark(
                    args.grad_robots,
                    args.grad_seconds,
                    options.get("seconds", physics.DEFAULT_SECONDS),
                    log=say,
                    backward=args.grad_backward,
                )
        except FloatingPointError as e:  # a diverged simulation: one line, not a traceback
            print(f"hexapod bench: {e}; no results written", file=sys.stderr, flush=True)
            return 1
    if scaleout.is_main():  # the run's other processes return no results
        write_json_result(results, args.json)
    return 0
