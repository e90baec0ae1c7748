"""The ``hexapod eval`` subcommand: the evaluation battery and its report.

    hexapod eval [--controllers default,tuned,residual,runtime] [--out DIR] [--quick] [--seed N]
                 [--dpi N] [--gif-seconds S]

Runs `battery.scenarios` for each available controller (`evaluate.CONTROLLERS`; the others are
listed with the reason they were skipped) and writes the report (`report.write_report`) to DIR.
Progress goes to stderr; stdout gets the paths written, as JSON. Heavy imports (jax, mujoco)
happen inside `run_eval`, after ``MUJOCO_GL`` is set for offscreen rendering.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from collections.abc import Callable

CONTROLLERS = ("default", "tuned", "residual", "runtime")  # see hexapod_mjx.eval.evaluate
DEFAULT_CONTROLLERS = ",".join(CONTROLLERS)


def controllers_arg(text: str) -> list[str]:
    """Parses ``--controllers`` ("default,tuned"): names of `CONTROLLERS` or controller files
    (*.json), each once; argparse reports errors under the option name."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    allowed = (
        f"allowed: a comma-separated list of {', '.join(CONTROLLERS)} or controller files ending in .json"
    )
    if not names:
        raise argparse.ArgumentTypeError(f"{text!r}: {allowed}")
    for n in names:
        if n not in CONTROLLERS and not n.endswith(".json"):
            raise argparse.ArgumentTypeError(f"unknown controller {n!r}; {allowed}")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise argparse.ArgumentTypeError(f"{', '.join(repeated)} given more than once")
    return names


def ranged_arg(convert: Callable[[str], float], lo: float, hi: float) -> Callable[[str], float]:
    """An argparse type: `convert` (int or float) of the text, within [lo, hi]; argparse reports
    errors under the option name."""

    def parse(text: str) -> float:
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not {'an integer' if convert is int else 'a number'}"
            ) from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text}: allowed range {lo:g} to {hi:g}")
        return value

    return parse


def add_eval_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hexapod eval``."""
    parser.add_argument(
        "--controllers",
        type=controllers_arg,
        default=list(CONTROLLERS),
        metavar="A,B,...",
        help="controllers to evaluate: default (thesis), tuned, residual, runtime, or controller files "
        f"(*.json); unavailable ones are skipped with a note (default: {DEFAULT_CONTROLLERS})",
    )
    parser.add_argument(
        "--out", default="eval_report", metavar="DIR", help="report folder (default: eval_report)"
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="2 robots x 4 s per scenario, flat scenarios only (about 2 minutes; CI runs it)",
    )
    parser.add_argument(
        "--seed", type=int, default=None, help="first seed of the battery (default: held-out 8000)"
    )
    parser.add_argument(
        "--dpi",
        type=ranged_arg(int, 30, 300),
        default=80,
        metavar="N",
        help="figure resolution, 30-300 dots per inch (default: 80)",
    )
    parser.add_argument(
        "--gif-seconds",
        type=ranged_arg(float, 0.5, 20.0),
        default=6.0,
        metavar="S",
        help="seconds of the nominal walk in walk.gif, 0.5-20 (default: 6)",
    )


def run_eval(args: argparse.Namespace) -> int:
    """Runs the battery and writes the report; exit status 0, or 1 when every controller was
    skipped (argparse exits with 2 on a bad --controllers)."""
    if sys.platform.startswith("linux"):
        os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering of the GIF (eval.render)
    with contextlib.redirect_stdout(sys.stderr):
        from hexapod_mjx.eval import battery, evaluate, report

        start = time.perf_counter()
        size = battery.QUICK if args.quick else battery.FULL
        seed = battery.SEED if args.seed is None else args.seed
        evaluation = evaluate.evaluate(
            args.controllers, size, seed, log=lambda m: print(f"[eval] {m}", flush=True)
        )
        evaluation.timings["battery_s"] = time.perf_counter() - start
        if not evaluation.results:
            print(
                "hexapod eval: no controller could be evaluated (see the skip reasons above)", file=sys.stderr
            )
            return 1
        paths = report.write_report(evaluation, args.out, dpi=args.dpi, gif_seconds=args.gif_seconds)
        total = time.perf_counter() - start
        print(f"[eval] report in {args.out} after {total:.0f} s", flush=True)
    sys.stdout.write(json.dumps({**paths, "wall_s": round(total, 1)}, indent=2) + "\n")
    return 0
