"""``hexapod run``: a bundle in the NumPy runtime on mujoco, udp, ethercat or replay hardware.

    hexapod run --bundle DIR --hardware mujoco|udp|ethercat|replay [--seconds T] [--log FILE]
        [--json FILE] [--ifname IF] [--tick-backend numpy|xla|native] [--realtime] [--spin-us US]

Prints a live status line to stderr and the summary JSON to stdout; its exit status is 0 for a
run without faults, 2 for a refused bundle, log or hardware, 3 when the supervisor stopped it
(the summary names the cause). It imports the runtime only (no JAX or torch) unless
``--tick-backend xla`` asks for JAX.

Without ``--tick-backend`` the walking tick is the bundle's generated C (``native``), compiled
at startup; where that is not possible (a bundle without tick.c, no C compiler, a compiler
error) it runs the NumPy tick and warns with the reason. A replay runs the tick backend that
recorded its log (the log's header names it; NumPy for a log without one).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from typing import Any

from hexapod_mjx.commands.args import nonnegative_float_arg, refuse, write_json_result
from hexapod_mjx.commands.args import positive_float_arg as _positive

DEFAULT_PORT = 9870
HARDWARE = ("mujoco", "udp", "ethercat", "replay")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``hexapod run``."""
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
    parser.add_argument("--ifname", metavar="IF", help="ethercat: the network interface of the segment")
    parser.add_argument(
        "--ecat-timeout", type=_positive, default=None, metavar="S", help="ethercat: wait per returning frame"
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
        default=None,
        help="the walking tick in NumPy, compiled by XLA at startup (needs JAX; see export.xla_tick), "
        "or the bundle's generated C compiled at startup (needs a C compiler; see runtime.native_tick); "
        "default: native, else numpy with a warning naming why (replay: the recorded log's)",
    )


def _hardware(args: argparse.Namespace, robot: Any, dt: float, bundle_interface: Any = None):
    if args.hardware == "mujoco":
        from hexapod_mjx.runtime.mujoco_backend import MujocoHardware

        return MujocoHardware(robot, seed=args.seed)
    if args.hardware == "udp":
        from hexapod_mjx.runtime.udp_backend import UdpHardware

        timeout = args.udp_timeout or (dt if args.free_run else 0.5 * dt)
        return UdpHardware(args.host, args.port, receive_timeout=timeout)
    if args.hardware == "ethercat":
        if not args.ifname:
            raise ValueError("--hardware ethercat needs --ifname IF (the network interface of the segment)")
        from hexapod_mjx.runtime.ethercat_backend import EthercatHardware

        timeout = args.ecat_timeout or (dt if args.free_run else 0.75 * dt)
        expected = (bundle_interface or {}).get("ethercat", {}).get("sha256")
        return EthercatHardware(args.ifname, expected_sha256=expected, receive_timeout=timeout)
    if not args.replay:
        raise ValueError("--hardware replay needs --replay LOG")
    from hexapod_mjx.runtime.replay_backend import ReplayHardware

    return ReplayHardware(args.replay)


def _controller(bundle: Any, tick_backend: str | None, recorded: str | None) -> tuple[Any, str | None]:
    """The runtime controller of `tick_backend`; by default (None) the one that recorded a replayed
    log (`recorded`), else the native tick, falling back to NumPy: (controller, the warning)."""
    from hexapod_mjx.runtime.controller import RuntimeController

    backend = tick_backend or recorded
    if backend == "xla":
        from hexapod_mjx.export import xla_tick

        xla_tick.prefer_inline_execution()  # before the controller starts JAX
    if backend is not None:
        return RuntimeController(bundle, tick_backend=backend), None
    try:
        return RuntimeController(bundle, tick_backend="native"), None
    except (ValueError, RuntimeError, OSError) as e:
        warning = f"the native tick is not available ({e}); running the NumPy tick"
        return RuntimeController(bundle, tick_backend="numpy"), warning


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


def run(args: argparse.Namespace) -> int:
    """Loads the bundle, runs the loop, prints the summary (exit 0; 2 refused; 3 safety stop)."""
    from hexapod_mjx.runtime import bundle as bundle_module
    from hexapod_mjx.runtime import loop
    from hexapod_mjx.runtime.hardware import HardwareError
    from hexapod_mjx.runtime.safety import Fault
    from hexapod_mjx.runtime.tick_log import TickLog

    try:
        bundle = bundle_module.load_bundle(args.bundle)
    except ValueError as e:
        print(f"hexapod run: refusing to run: {e}", file=sys.stderr)
        return 2
    hardware = None
    if args.hardware == "replay":  # first: its log names the tick backend that recorded it
        try:
            hardware = _hardware(args, None, 0.0)
        except (ValueError, OSError) as e:  # a replay log that is missing or not one
            return refuse("run", e)
    recorded = hardware.header.get("tick_backend", "numpy") if hardware is not None else None
    try:
        controller, fallback = _controller(bundle, args.tick_backend, recorded)
        if hardware is None:
            hardware = _hardware(args, controller.robot, controller.dt, bundle.interface)
    except (ValueError, RuntimeError, OSError, ImportError) as e:  # a tick backend or hardware not to be had
        return refuse("run", e)
    ticks = len(hardware.records) if args.hardware == "replay" else int(round(args.seconds / controller.dt))
    paced = not args.free_run
    try:
        hardware.open()
    except HardwareError as e:
        print(f"hexapod run: {e}", file=sys.stderr)
        return 2
    if fallback:
        print(f"hexapod run: warning: {fallback}", file=sys.stderr)
    _request_realtime(args, paced)
    manifest_hash = bundle_module.sha256(bundle.path / bundle_module.MANIFEST)
    header = {
        "backend": hardware.name,
        "tick_backend": controller.tick_backend,
        "control_dt": controller.dt,
        "bundle_manifest_sha256": manifest_hash,
    }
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
    out["tick_backend"] = controller.tick_backend
    for counter in ("received", "lost", "corrupted", "stale"):
        if hasattr(hardware, counter):
            out[f"{hardware.name}_{counter}"] = getattr(hardware, counter)
    if not args.quiet:
        print(file=sys.stderr)
    write_json_result(out, args.json)
    return 3 if result.faults != Fault.NONE else 0
