"""The ``hexapod export``, ``hexapod run`` and ``hexapod hw-sim`` subcommands (see `hexapod_mjx.cli`).

    hexapod export --out DIR [--params FILE] [--policy FILE.onnx] [--no-native-tick]
    hexapod run --bundle DIR --hardware mujoco|udp|replay [--seconds T] [--log FILE] [--json FILE]
        [--tick-backend numpy|xla|native]
    hexapod hw-sim [--bundle DIR] [--port 9870] [--loss 0.1]

``run`` prints a live status line to stderr and the summary JSON to stdout; its exit status is 0
for a run without faults, 3 when the supervisor stopped it (the summary names the cause).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import signal
import sys
from typing import Any

DEFAULT_PORT = 9870
HARDWARE = ("mujoco", "udp", "replay")


# --- export --------------------------------------------------------------------------------------
def add_export_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``hexapod export``."""
    from hexapod_mjx.cli import unit_fraction_arg  # here: hexapod_mjx.cli imports us

    parser.add_argument("--out", required=True, metavar="DIR", help="the bundle directory to create")
    parser.add_argument(
        "--params",
        metavar="FILE",
        help="controller parameter file (default: the tuned gait checkpoints/tuned_gait.json when "
        "installed, else the thesis controller)",
    )
    parser.add_argument("--policy", metavar="FILE.onnx", help="residual policy exported by rsl-rl (optional)")
    parser.add_argument(
        "--residual-gain",
        type=unit_fraction_arg,
        default=None,
        metavar="G",
        help="share of the policy's residual to apply, in (0, 1] (default: the policy metadata's "
        "residual_gain, else 1)",
    )
    parser.add_argument(
        "--no-native-tick",
        action="store_true",
        help="do not write tick.c, the walking tick as generated C (`hexapod run --tick-backend native` "
        "then refuses the bundle)",
    )


def default_controller_file():
    """The tuned default gait when it ships, else the thesis controller."""
    from hexapod_mjx.controllers import config

    try:
        return config.default_controller()
    except FileNotFoundError:
        return config.thesis_controller()


def policy_training_metadata(policy_onnx: str) -> dict | None:
    """The metadata that ``hexapod train`` writes beside its ONNX file, under the same name with
    ``.json`` (``export/policy.json``, or ``checkpoints/residual_policy.json`` for the shipped
    copy), or None."""
    path = pathlib.Path(policy_onnx).with_suffix(".json")
    if not path.is_file():
        return None
    doc = json.loads(path.read_text(encoding="utf-8"))
    if not isinstance(doc, dict) or doc.get("format") != "hexapod-mjx residual policy":
        raise ValueError(f"export: {path} is not a residual policy metadata file")
    return doc


def run_export(args: argparse.Namespace) -> int:
    """Writes the bundle and prints its manifest (exit 0; 2 when an input is refused).

    With a policy from ``hexapod train`` (its ``.json`` metadata beside the ONNX file), the action
    scales, the residual gain and, unless ``--params`` is given, the base controller come from
    that file, so the bundle runs the policy on the controller it was trained on; other ONNX files
    get the residual task's default scales. ``--residual-gain`` overrides the gain."""
    from hexapod_mjx.controllers import config
    from hexapod_mjx.runtime import bundle

    trained = policy_training_metadata(args.policy) if args.policy else None
    if args.params:
        controller = config.load_controller(args.params)
    elif trained is not None:
        controller = config.parse_controller_document(
            trained["base_controller"], "policy metadata base_controller"
        )
    else:
        controller = default_controller_file()
    scales = None
    if trained is not None:
        scales = bundle.policy_scales_of(trained)
    elif args.policy:
        from hexapod_mjx.envs.task import TaskParams  # the scales the residual task trains with

        task = TaskParams()
        scales = bundle.PolicyScales(task.foot_offset_scale, task.current_scale)
    if args.residual_gain is not None:
        if scales is None:
            print("hexapod export: --residual-gain needs --policy", file=sys.stderr)
            return 2
        scales = scales._replace(gain=args.residual_gain)
    try:
        out = bundle.export_bundle(
            args.out,
            controller,
            policy_onnx=args.policy,
            policy_scales=scales,
            native_tick=not args.no_native_tick,
        )
    except ValueError as e:  # a refused input (it names the field): one line, exit 2
        print(f"hexapod export: {e}", file=sys.stderr)
        return 2
    print(json.dumps(bundle.load_bundle(out).manifest, indent=2))
    return 0


# --- run -----------------------------------------------------------------------------------------
def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``hexapod run``."""
    from hexapod_mjx.cli import nonnegative_float_arg  # here: hexapod_mjx.cli imports us
    from hexapod_mjx.cli import positive_float_arg as _positive
    from hexapod_mjx.runtime.controller import TICK_BACKENDS

    parser.add_argument("--bundle", required=True, metavar="DIR", help="bundle from hexapod export")
    parser.add_argument("--hardware", choices=HARDWARE, default="mujoco")
    parser.add_argument("--seconds", type=_positive, default=10.0, metavar="T")
    parser.add_argument("--seed", type=int, default=0, help="mujoco: sensor noise and start pose")
    parser.add_argument("--host", default="127.0.0.1", help="udp: the hardware process")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help="udp: its port")
    parser.add_argument(
        "--udp-timeout", type=_positive, default=None, metavar="S", help="udp: wait per sensor frame"
    )
    parser.add_argument("--replay", metavar="LOG", help="replay: the tick log to play back")
    parser.add_argument("--log", metavar="FILE", help="write the per-tick binary log (and FILE.events.jsonl)")
    parser.add_argument("--json", metavar="FILE", help="also write the summary to FILE")
    parser.add_argument(
        "--free-run", action="store_true", help="no pacing: run as fast as possible (simulator, replay)"
    )
    parser.add_argument(
        "--realtime",
        action="store_true",
        help="request SCHED_FIFO, mlockall and CPU pinning (warns for each the system refuses)",
    )
    parser.add_argument("--rt-priority", type=int, default=80, choices=range(1, 100), metavar="1-99")
    parser.add_argument("--cpu", type=int, default=None, help="with --realtime: the CPU (default: the last)")
    parser.add_argument(
        "--spin-us",
        type=nonnegative_float_arg,
        default=0.0,
        metavar="US",
        help="busy-wait the last US microseconds before each deadline instead of sleeping (>= the "
        "period: never sleep; for a CPU reserved to the loop, see runtime.loop.run_loop)",
    )
    parser.add_argument("--quiet", action="store_true", help="no status line")
    parser.add_argument(
        "--tick-backend",
        choices=TICK_BACKENDS,
        default="numpy",
        help="the walking tick in NumPy, compiled by XLA at startup (needs JAX; see runtime.xla_tick), "
        "or the bundle's generated C compiled at startup (needs a C compiler; see runtime.native_tick)",
    )


def _hardware(args: argparse.Namespace, robot: Any, dt: float):
    if args.hardware == "mujoco":
        from hexapod_mjx.runtime.mujoco_backend import MujocoHardware

        return MujocoHardware(robot, seed=args.seed)
    if args.hardware == "udp":
        from hexapod_mjx.runtime.udp_backend import UdpHardware

        timeout = args.udp_timeout or (dt if args.free_run else 0.5 * dt)
        return UdpHardware(args.host, args.port, receive_timeout=timeout)
    if not args.replay:
        raise SystemExit("hexapod run: --hardware replay needs --replay LOG")
    from hexapod_mjx.runtime.replay_backend import ReplayHardware

    return ReplayHardware(args.replay)


def _report_event(event: Any) -> None:
    """A safety event as a line on stderr."""
    print(
        f"\nhexapod run: safety {event.kind} at tick {event.tick} ({event.time:.3f} s): {event.cause}",
        file=sys.stderr,
        flush=True,
    )


def _status_printer(dt: float):
    """The live status line (rewritten in place on a terminal, one line a second otherwise)."""
    from hexapod_mjx.runtime.bringup import Stage
    from hexapod_mjx.runtime.loop import percentile_us

    tty = sys.stderr.isatty()

    def status(tick: int, r: Any) -> None:
        p99 = percentile_us(r.compute_ns[: tick + 1], 99)
        line = (
            f"t {tick * dt:7.2f} s  stage {Stage(int(r.stages[tick])).name:<11} "
            f"tick p99 {p99:7.0f} us  overruns {r.overruns}  events {len(r.events)}"
        )
        print(("\r" if tty else "") + line, end="" if tty else "\n", file=sys.stderr, flush=True)

    return status


def _request_realtime(args: argparse.Namespace, paced: bool) -> None:
    from hexapod_mjx.runtime.loop import configure_realtime

    if args.realtime:
        cpu = args.cpu if args.cpu is not None else max(os.sched_getaffinity(0))
        for warning in configure_realtime(args.rt_priority, cpu):
            print(f"hexapod run: warning: {warning}", file=sys.stderr)
    elif paced:
        print(
            "hexapod run: warning: no real-time scheduling (pass --realtime to request it)", file=sys.stderr
        )


def run_run(args: argparse.Namespace) -> int:
    """Loads the bundle, runs the loop, prints the summary (exit 0; 2 refused; 3 safety stop)."""
    from hexapod_mjx.cli import write_json_result  # here: hexapod_mjx.cli imports us
    from hexapod_mjx.runtime import bundle as bundle_module
    from hexapod_mjx.runtime import loop
    from hexapod_mjx.runtime.controller import RuntimeController
    from hexapod_mjx.runtime.hardware import HardwareError
    from hexapod_mjx.runtime.safety import Fault
    from hexapod_mjx.runtime.tick_log import TickLog

    try:
        bundle = bundle_module.load_bundle(args.bundle)
    except ValueError as e:
        print(f"hexapod run: refusing to run: {e}", file=sys.stderr)
        return 2
    if args.tick_backend == "xla":
        from hexapod_mjx.runtime import xla_tick

        xla_tick.prefer_inline_execution()  # before the controller starts JAX
    controller = RuntimeController(bundle, tick_backend=args.tick_backend)
    hardware = _hardware(args, controller.robot, controller.dt)
    ticks = len(hardware.records) if args.hardware == "replay" else int(round(args.seconds / controller.dt))
    paced = not args.free_run
    try:
        hardware.open()
    except HardwareError as e:
        print(f"hexapod run: {e}", file=sys.stderr)
        return 2
    _request_realtime(args, paced)
    manifest_hash = bundle_module.sha256(bundle.path / bundle_module.MANIFEST)
    header = {"backend": hardware.name, "control_dt": controller.dt, "bundle_manifest_sha256": manifest_hash}
    log = TickLog(args.log, header) if args.log else None
    estop: list[str] = []

    def on_signal(signum: int, _frame: Any) -> None:
        estop.append(f"signal {signal.Signals(signum).name}")

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        result = loop.run_loop(
            hardware,
            controller,
            ticks,
            paced=paced,
            log=log,
            report=_report_event,
            status=None if args.quiet else _status_printer(controller.dt),
            estop=estop,
            spin_us=args.spin_us,
        )
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        hardware.close()
        if log is not None:
            log.close()
    out = {**loop.summary(result, controller, paced), "hardware": hardware.name}
    for counter in ("received", "lost", "corrupted"):
        if hasattr(hardware, counter):
            out[f"udp_{counter}"] = getattr(hardware, counter)
    if not args.quiet:
        print(file=sys.stderr)
    write_json_result(out, args.json)
    return 3 if result.faults != Fault.NONE else 0


# --- hw-sim --------------------------------------------------------------------------------------
def add_hw_sim_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``hexapod hw-sim``."""
    from hexapod_mjx.cli import positive_float_arg, probability_arg  # here: hexapod_mjx.cli imports us

    parser.add_argument("--bundle", metavar="DIR", help="simulate this bundle's robot (default: nominal)")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help="0: any free port (printed)")
    parser.add_argument(
        "--loss", type=probability_arg, default=0.0, help="drop each datagram with this probability"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--idle-timeout", type=positive_float_arg, default=10.0, metavar="S")


def run_hw_sim(args: argparse.Namespace) -> int:
    """Serves the simulated robot until idle; prints its counters."""
    from hexapod_mjx.params import HexapodParams
    from hexapod_mjx.runtime.hw_sim import serve

    robot = HexapodParams()
    if args.bundle:
        from hexapod_mjx.runtime.bundle import load_bundle

        robot = load_bundle(args.bundle).controller.controller.robot
    counters = serve(robot, args.host, args.port, args.loss, args.seed, args.idle_timeout)
    print(json.dumps(counters), flush=True)
    return 0
