"""``hexapod hw-sim``: the C MuJoCo robot served on UDP as a stand-in hardware process.

    hexapod hw-sim [--bundle DIR] [--host H] [--port 9870] [--loss P] [--seed N] [--idle-timeout S]

Serves until no datagram arrived for the idle timeout, then prints its counters as JSON.
"""

from __future__ import annotations

import argparse
import json

from hexapod_mjx.commands.args import positive_float_arg, probability_arg, refuse
from hexapod_mjx.commands.run import DEFAULT_PORT


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``hexapod hw-sim``."""

    parser.add_argument("--bundle", metavar="DIR", help="simulate this bundle's robot (default: nominal)")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help="0: any free port (printed)")
    parser.add_argument(
        "--loss", type=probability_arg, default=0.0, help="drop each datagram with this probability"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--idle-timeout", type=positive_float_arg, default=10.0, metavar="S")


def run(args: argparse.Namespace) -> int:
    """Serves the simulated robot until idle; prints its counters."""
    from hexapod_mjx.params import HexapodParams
    from hexapod_mjx.runtime.hw_sim import serve

    robot = HexapodParams()
    if args.bundle:
        from hexapod_mjx.runtime.bundle import load_bundle

        try:
            robot = load_bundle(args.bundle).controller.controller.robot
        except ValueError as e:
            return refuse("hw-sim", e)
    counters = serve(robot, args.host, args.port, args.loss, args.seed, args.idle_timeout)
    print(json.dumps(counters), flush=True)
    return 0
