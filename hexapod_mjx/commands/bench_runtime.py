"""``hexapod bench-runtime``: the runtime's benchmarks as JSON (`hexapod_mjx.benchmarks.runtime`):
tick compute time, and sim-to-sim walking of the runtime against MJX.

    hexapod bench-runtime tick [--seconds S] [--backends numpy,xla,native] [--cpu N]
        [--hardware mujoco,udp,ethercat] [--priority P] [--spin-us US,...] [--policy FILE.onnx]
        [--native-update compiled,python] [--json FILE]
    hexapod bench-runtime sim2sim [--seeds 10] [--seconds 12] [--json FILE]
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from hexapod_mjx.commands.args import (
    choices_list_arg,
    nonnegative_float_arg,
    positive_float_arg,
    positive_int_arg,
    write_json_result,
)

# The native backend's walking update: one call of the generated hexapod_update, or the Python
# update around hexapod_tick (`benchmarks.runtime.tick_benchmark`'s native_updates).
NATIVE_UPDATES = ("compiled", "python")


def _spins_arg(text: str) -> tuple[float, ...]:
    try:
        return tuple(nonnegative_float_arg(v) for v in text.split(","))
    except argparse.ArgumentTypeError as e:
        raise argparse.ArgumentTypeError(f"{text!r}: comma-separated microseconds; {e}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hexapod bench-runtime``."""
    from hexapod_mjx.runtime.controller import TICK_BACKENDS

    parser.add_argument("which", choices=("tick", "sim2sim"))
    parser.add_argument(
        "--seconds",
        type=positive_float_arg,
        default=None,
        metavar="S",
        help="tick: seconds per run (default 6); sim2sim: seconds per walk (default 12)",
    )
    parser.add_argument("--seeds", type=positive_int_arg, default=10, metavar="N", help="sim2sim: runs")
    parser.add_argument("--json", metavar="FILE", help="also write the results to FILE")
    parser.add_argument(
        "--backends",
        type=choices_list_arg(TICK_BACKENDS),
        default=TICK_BACKENDS,
        metavar="B,...",
        help=f"tick: the tick backends to time, comma-separated (of {', '.join(TICK_BACKENDS)})",
    )
    parser.add_argument("--cpu", type=int, default=None, help="tick: pin the process to this CPU first")
    parser.add_argument(
        "--priority",
        type=int,
        default=None,
        choices=range(1, 100),
        metavar="1-99",
        help="tick: run each loop under SCHED_FIFO at this priority",
    )
    parser.add_argument(
        "--hardware",
        type=choices_list_arg(("mujoco", "udp", "ethercat")),
        default=("mujoco",),
        metavar="H,...",
        help="tick: hardware backends, comma-separated (mujoco: in-process; udp: hexapod hw-sim in "
        "another process, on another CPU than --cpu; ethercat: SOEM against hexapod ecat-sim over a "
        "veth pair the benchmark makes, needs root)",
    )
    parser.add_argument(
        "--spin-us",
        type=_spins_arg,
        default=(0.0,),
        metavar="US,...",
        help="tick: the paced loops busy-wait the last US microseconds of each period; one run each "
        "(e.g. 0,1000: sleeping, and never sleeping at 1 kHz)",
    )
    parser.add_argument(
        "--policy",
        type=Path,
        default=None,
        metavar="FILE.onnx",
        help="tick: the policy from hexapod train (default: a random 118-256-128-36 one)",
    )
    parser.add_argument(
        "--native-update",
        type=choices_list_arg(NATIVE_UPDATES),
        default=("compiled",),
        metavar="PATH,...",
        help="tick: the native backend's walking update, comma-separated; one run each (compiled: "
        "one call of the generated hexapod_update; python: the Python update around hexapod_tick)",
    )


def run(args: argparse.Namespace) -> int:
    """Runs the benchmark; prints the JSON (and writes --json FILE)."""
    from hexapod_mjx.benchmarks import runtime

    # stdout is the JSON's: what the work prints (torch.onnx's export of the random policy) goes to stderr
    with contextlib.redirect_stdout(sys.stderr):
        if args.which == "tick":
            results = runtime.tick_benchmark(
                args.seconds or 6.0,
                args.backends,
                args.cpu,
                args.hardware,
                args.priority,
                args.spin_us,
                args.policy,
                args.native_update,
            )
        else:
            results = runtime.sim_to_sim(args.seeds, args.seconds or 12.0)
    write_json_result(results, args.json)
    return 0
