"""``hexapod bench-gradients``: how well the pathwise gradients of the gait-tuning objective point,
as JSON (`hexapod_mjx.benchmarks.gradient_quality`: cosines to an ES reference per rollout
length, robots and backward).

    hexapod bench-gradients [--seconds 2,4] [--robots 4,16] [--pairs 64] [--sigma 0.1] [--json FILE]
        [--plot FILE.png]
    hexapod bench-gradients --from-json quality.json --plot quality.png   (plots a stored result)
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

from hexapod_mjx.commands.args import (
    batch_sizes_arg,
    positive_float_arg,
    positive_floats_arg,
    ranged_arg,
    refuse,
    rollout_seconds_error,
    write_json_result,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hexapod bench-gradients``."""
    parser.add_argument(
        "--seconds",
        type=positive_floats_arg,
        default=(2.0, 4.0),
        metavar="S,S,...",
        help="rollout lengths (default 2,4)",
    )
    parser.add_argument(
        "--robots",
        type=batch_sizes_arg,
        default=(4, 16),
        metavar="N,N,...",
        help="robots per pathwise gradient; the ES reference uses the largest (default 4,16)",
    )
    parser.add_argument(
        "--pairs",
        type=ranged_arg(int, 2, 4096),
        default=64,
        metavar="N",
        help="ES antithetic pairs (default 64)",
    )
    parser.add_argument(
        "--sigma",
        type=positive_float_arg,
        default=0.1,
        metavar="S",
        help="ES perturbation in u (default 0.1)",
    )
    parser.add_argument("--seed", type=ranged_arg(int, 0, 2**31 - 1), default=0)
    parser.add_argument("--json", metavar="FILE", help="also write the results to FILE")
    parser.add_argument(
        "--plot", metavar="FILE", help="draw the cosines against the rollout length (.png, .svg, .pdf)"
    )
    parser.add_argument(
        "--from-json", metavar="FILE", help="measure nothing: read a stored result (--json) to --plot it"
    )


def run(args: argparse.Namespace) -> int:
    if args.from_json:
        if not args.plot:
            return refuse("bench-gradients", "--from-json only redraws a stored result; give --plot FILE")
        try:
            result = json.loads(Path(args.from_json).read_text())
            result["rows"], result["dimension"]  # noqa: B018 (the keys the figure reads)
        except (OSError, ValueError, KeyError, TypeError) as e:
            return refuse(
                "bench-gradients", f"--from-json {args.from_json}: not a bench-gradients result ({e})"
            )
    else:
        if error := rollout_seconds_error("--seconds", args.seconds):
            return refuse("bench-gradients", error)
        with contextlib.redirect_stdout(sys.stderr):  # stdout carries only the JSON
            from hexapod_mjx.benchmarks.gradient_quality import gradient_quality

            try:
                result = gradient_quality(
                    args.seconds,
                    args.robots,
                    args.pairs,
                    args.sigma,
                    args.seed,
                    log=lambda m: print(f"[bench-gradients] {m}", file=sys.stderr, flush=True),
                )
            except FloatingPointError as e:
                print(f"hexapod bench-gradients: {e}; no results written", file=sys.stderr, flush=True)
                return 1
        write_json_result(result, args.json)
    if args.plot:
        from hexapod_mjx.benchmarks.gradient_quality import plot_gradient_quality

        plot_gradient_quality(result, args.plot)
    return 0
