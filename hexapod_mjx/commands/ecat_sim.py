"""``hexapod ecat-sim``: the robot's two EtherCAT slaves simulated on a network interface.

    hexapod ecat-sim --ifname IF [--bundle DIR] [--seed N] [--idle-timeout S] [--truth FILE.npy]
        [--fault none|lost-frames|wrong-wkc|safe-op|al-error|cable|wrong-product|stale-toggle]
        [--fault-at SAMPLE] [--fault-count N]
    hexapod ecat-sim --write-esi DIR

Answers EtherCAT frames on IF (raw frames: root or CAP_NET_RAW) until none arrived for the idle
timeout, then prints its counters as JSON (`runtime.ethercat_sim`). ``--write-esi DIR`` writes the
ESI XML of each slave, generated from the process-data layout, and exits.
"""

from __future__ import annotations

import argparse
import json
import pathlib

from hexapod_mjx.commands.args import positive_float_arg, positive_int_arg, ranged_arg, refuse


def esi_file_name(slave) -> str:
    """The ESI file of a slave: ``hexapod_<name>.xml``."""
    return "hexapod_" + slave.name.lower().replace(" ", "_") + ".xml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``hexapod ecat-sim``."""
    from hexapod_mjx.runtime.ethercat_sim import FAULTS

    parser.add_argument("--ifname", metavar="IF", help="the network interface to answer frames on")
    parser.add_argument("--bundle", metavar="DIR", help="simulate this bundle's robot (default: nominal)")
    parser.add_argument("--seed", type=int, default=0, help="sensor noise and start pose")
    parser.add_argument("--idle-timeout", type=positive_float_arg, default=10.0, metavar="S")
    parser.add_argument("--truth", metavar="FILE.npy", help="write the simulated torso pose of every sample")
    parser.add_argument("--fault", choices=FAULTS, default="none", help="inject this bus fault")
    parser.add_argument(
        "--fault-at", type=ranged_arg(int, 0, 1e9), default=0, metavar="SAMPLE", help="from this sample on"
    )
    parser.add_argument(
        "--fault-count", type=positive_int_arg, default=3, metavar="N", help="lost-frames: how many in a row"
    )
    parser.add_argument("--write-esi", metavar="DIR", help="write the slaves' ESI XML files to DIR and exit")


def _bundle_robot(path: str):
    """The robot of the bundle at `path` (`ValueError` for a bundle that does not load)."""
    from hexapod_mjx.runtime.bundle import load_bundle

    return load_bundle(path).controller.controller.robot


def run(args: argparse.Namespace) -> int:
    """Serves the simulated segment until idle; prints its counters."""
    from hexapod_mjx.params import HexapodParams
    from hexapod_mjx.runtime import ethercat_layout, ethercat_sim

    if args.write_esi:
        layout = ethercat_layout.load_layout()
        out = pathlib.Path(args.write_esi)
        out.mkdir(parents=True, exist_ok=True)
        for slave in layout.slaves:
            (out / esi_file_name(slave)).write_text(ethercat_layout.esi_xml(layout, slave), encoding="utf-8")
        return 0
    if not args.ifname:
        return refuse("ecat-sim", "--ifname IF is required (the network interface of the simulated segment)")
    try:
        robot = HexapodParams() if not args.bundle else _bundle_robot(args.bundle)
    except ValueError as e:
        return refuse("ecat-sim", e)
    try:
        counters = ethercat_sim.serve(
            args.ifname,
            robot,
            seed=args.seed,
            fault=args.fault,
            fault_at=int(args.fault_at),
            fault_count=args.fault_count,
            idle_timeout=args.idle_timeout,
            truth=args.truth,
        )
    except OSError as e:
        return refuse(
            "ecat-sim",
            f"--ifname {args.ifname}: cannot answer raw frames there ({e}; needs root or CAP_NET_RAW)",
        )
    print(json.dumps(counters), flush=True)
    return 0
