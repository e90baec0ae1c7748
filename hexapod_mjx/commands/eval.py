"""The ``hexapod eval`` subcommand: the evaluation battery and its report.

    hexapod eval [--controllers thesis,tuned,residual,runtime] [--out DIR] [--quick] [--seed N]
                 [--dpi N] [--gif-seconds S]

Runs `battery.scenarios` for each available controller of `CONTROLLERS` (resolved by
`evaluate.resolve_controller`; the others are listed with the reason they were skipped) and
writes the report (`report.write_report`) to DIR. Progress goes to stderr; stdout gets the
paths written, as JSON. Heavy imports (jax, mujoco) happen inside `run`, after ``MUJOCO_GL``
is set for offscreen rendering (`environment`, set by `cli.main` before any process starts).

``hexapod --processes N eval`` deals the controllers out to N processes
(`hexapod_mjx.scaleout`, `evaluate.evaluate` with ``split``); process 0 alone logs, writes the
report and prints its paths: the metrics of the one-process run.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from pathlib import Path

from hexapod_mjx import scaleout
from hexapod_mjx.commands.args import add_engine_argument, ranged_arg, refuse
from hexapod_mjx.controllers.config import NAMED_CONTROLLERS

# The names every command reads (thesis, tuned) and the two only an evaluation has.
CONTROLLERS = (*NAMED_CONTROLLERS, "residual", "runtime")
# Earlier versions called the thesis controller "default"; read as "thesis".
RENAMED = {"default": "thesis"}


def controllers_arg(text: str) -> list[str]:
    """Parses ``--controllers`` ("thesis,tuned"): names of `CONTROLLERS` or controller files
    (*.json), each once; argparse reports errors under the option name. ``default``, the
    thesis controller's earlier name, is read as ``thesis``."""
    names = [RENAMED.get(n.strip(), n.strip()) for n in text.split(",") if n.strip()]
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


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hexapod eval``."""
    parser.add_argument(
        "--controllers",
        type=controllers_arg,
        default=list(CONTROLLERS),
        metavar="A,B,...",
        help="controllers to evaluate: thesis, tuned, residual, runtime, or controller files "
        f"(*.json); unavailable ones are skipped with a note (default: {','.join(CONTROLLERS)})",
    )
    parser.add_argument(
        "--out",
        default="eval_report",
        metavar="DIR",
        help="report folder, new or empty: a saved report is not overwritten (default: eval_report)",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="2 robots x 4 s per scenario (the hard tier: 4), flat scenarios only (about 1-2 minutes; "
        "CI runs it)",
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
    add_engine_argument(parser)


def environment() -> dict[str, str]:
    """Environment defaults that must be set before anything loads mujoco (`cli.main` sets them
    first, and the processes of ``--processes N`` inherit them): ``MUJOCO_GL=egl`` on Linux, for
    the offscreen rendering of the GIF (`eval.render`)."""
    return {"MUJOCO_GL": "egl"} if sys.platform.startswith("linux") else {}


def run(args: argparse.Namespace) -> int:
    """Runs the battery and writes the report; exit status 0, or 1 when every controller was
    skipped (argparse exits with 2 on a bad --controllers)."""
    from hexapod_mjx.controllers import config

    for name in args.controllers:  # a controller file is the user's: refuse it before any work
        if name not in CONTROLLERS:
            try:
                config.load_controller(name)
            except (ValueError, OSError) as e:
                return refuse("eval", e)
    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):  # a saved report stays as it is
        return refuse("eval", f"--out {out} exists and is not an empty folder; choose a new report folder")
    for key, value in environment().items():  # as cli.main did, for callers of run() alone
        os.environ.setdefault(key, value)
    main = scaleout.is_main()  # one log and one report for a run's processes
    with contextlib.redirect_stdout(sys.stderr):
        from hexapod_mjx.eval import battery, evaluate, report

        start = time.perf_counter()
        size = battery.QUICK if args.quick else battery.FULL
        seed = battery.SEED if args.seed is None else args.seed
        log = (lambda m: print(f"[eval] {m}", flush=True)) if main else (lambda _m: None)
        from hexapod_mjx.sim import resolve_engine

        engine = resolve_engine(args.engine)
        log(f"engine: {engine}")
        evaluation = evaluate.evaluate(args.controllers, size, seed, log=log, split=True, engine=engine)
        evaluation.timings["battery_s"] = time.perf_counter() - start
        if not evaluation.results:
            if main:
                print(
                    "hexapod eval: no controller could be evaluated (see the skip reasons above)",
                    file=sys.stderr,
                )
            return 1
        if main:
            paths = report.write_report(evaluation, args.out, dpi=args.dpi, gif_seconds=args.gif_seconds)
            total = time.perf_counter() - start
            print(f"[eval] report in {args.out} after {total:.0f} s", flush=True)
    if main:
        sys.stdout.write(json.dumps({**paths, "wall_s": round(total, 1)}, indent=2) + "\n")
    scaleout.barrier()  # the others wait for process 0's report
    return 0
