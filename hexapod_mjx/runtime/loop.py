"""The fixed-rate read -> update -> write loop of the runtime, its real-time setup and statistics.

Each tick: read the hardware (`Hardware.read`), convert counts to angles, run the supervisor's
checks, the controller (`RuntimeController.tick`) and the supervisor's command limit, write the
currents, log the tick. With a native bundle the update of each walking tick (conversion, the
margin of the supervisor's one-pass check, the controller, the clamp) is one call of the
compiled update (`RuntimeController.update`); the supervisor then only compares two numbers, and
takes its per-check path when either is off. Deadlines are absolute (start + k dt), so a late
tick does not shift the ones after it; a tick that ends past its deadline counts as an overrun.
Buffers are allocated before the loop and the garbage collector is frozen and disabled inside it.

`configure_realtime` asks for SCHED_FIFO, mlockall and CPU pinning (of every thread of the
process, `pin_process`: the compiled tick backend's worker threads run beside the loop); each that
the system refuses is reported as a warning (running without them is allowed, and said so).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hexapod_mjx import constants as C
from hexapod_mjx import sensors
from hexapod_mjx.runtime.bringup import Stage
from hexapod_mjx.runtime.controller import RuntimeController
from hexapod_mjx.runtime.hardware import (
    Hardware,
    HardwareError,
    SensorBuffer,
    count_resolution,
    encoder_angles,
)
from hexapod_mjx.runtime.replay_backend import EndOfLogError
from hexapod_mjx.runtime.safety import Fault, SafetyEvent, Supervisor
from hexapod_mjx.runtime.tick_log import TickLog

MCL_CURRENT, MCL_FUTURE = 1, 2


def pin_process(cpu: int) -> None:
    """Pins every thread of this process (and the threads they start later) to one CPU.

    ``os.sched_setaffinity(0, ...)`` pins the calling thread only; worker threads that already
    exist (XLA's, with ``--tick-backend xla``) are pinned through ``/proc/self/task``: on a virtual
    machine waking a thread on another, idle CPU costs tens to hundreds of microseconds.

    Raises:
      OSError, ValueError: the system refused (no such CPU, not permitted).
    """
    os.sched_setaffinity(0, {cpu})
    tasks = "/proc/self/task"
    for tid in os.listdir(tasks) if os.path.isdir(tasks) else ():
        try:
            os.sched_setaffinity(int(tid), {cpu})
        except ProcessLookupError:  # the thread ended meanwhile
            pass


def configure_realtime(priority: int | None, cpu: int | None) -> list[str]:
    """Requests real-time scheduling; returns a warning for each request the system refused.

    Args:
      priority: SCHED_FIFO priority (1-99), None to stay on the normal scheduler.
      cpu: the CPU to pin the process to, None for no pinning.
    """
    warnings = []
    if priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (PermissionError, OSError) as e:
            warnings.append(f"SCHED_FIFO priority {priority} refused ({e}); running on the normal scheduler")
    libc_name = ctypes.util.find_library("c")
    libc = ctypes.CDLL(libc_name, use_errno=True) if libc_name else None
    if libc is None or libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        errno = ctypes.get_errno() if libc is not None else 0
        warnings.append(f"mlockall refused ({os.strerror(errno) if errno else 'no libc'}); memory may page")
    if cpu is not None:
        try:
            pin_process(cpu)
        except (OSError, ValueError) as e:
            warnings.append(f"pinning to CPU {cpu} refused ({e})")
    return warnings


@dataclass
class LoopResult:
    """What a run did: per-tick timing, the stage reached, events, the end reason.

    ``compute_ns`` is the update alone (counts to angles, supervisor, controller, command limit:
    from the end of `Hardware.read` to the start of `Hardware.write`); ``period_ns`` is the time
    between tick starts."""

    ticks: int
    overruns: int
    compute_ns: np.ndarray
    period_ns: np.ndarray
    stages: np.ndarray
    base: np.ndarray  # (ticks, 7) simulated torso pose (NaN on hardware)
    faults: int
    events: list[SafetyEvent] = field(default_factory=list)
    end: str = "time"
    compiled_updates: int = 0  # ticks whose update was one call of the compiled update


def _record(
    rec: np.ndarray,
    tick: int,
    stage: int,
    fresh: bool,
    buffer: SensorBuffer,
    clamped: bool,
    overrun: bool,
    faults: int,
) -> None:
    """Fills a `tick_log.RECORD` with a tick's sensors and flags."""
    rec["tick"], rec["stage"], rec["fresh"], rec["estop"] = tick, stage, fresh, buffer.estop
    rec["clamped"], rec["overrun"], rec["faults"], rec["sequence"] = clamped, overrun, faults, buffer.sequence
    buffer.store(rec)


def _record_controller(rec: np.ndarray, controller: RuntimeController, current: Any, command: Any) -> None:
    """Fills a `tick_log.RECORD` with the controller's output and internal state."""
    rec["controller_current"], rec["command"] = current, command
    rec["action"], rec["action_clipped"] = controller.action, controller.action_clipped
    info = controller.info
    if info is not None:
        rec["height"], rec["contact"], rec["stance_weight"] = info.height, info.contact, info.stance_weight
        rec["gait_phase"] = controller.gait_phase


def wait_until(deadline_ns: int, spin_ns: int = 0) -> None:
    """Sleeps until `spin_ns` before the `time.monotonic_ns` deadline, then busy-waits for it
    (`spin_ns` 0: sleeps the whole way); returns at once when the deadline has passed."""
    remaining = deadline_ns - spin_ns - time.monotonic_ns()
    if remaining > 0:
        time.sleep(remaining * 1e-9)
    while spin_ns and time.monotonic_ns() < deadline_ns:
        pass


def run_loop(
    hardware: Hardware,
    controller: RuntimeController,
    ticks: int,
    *,
    paced: bool = True,
    log: TickLog | None = None,
    report: Callable[[SafetyEvent], None] | None = None,
    status: Callable[[int, LoopResult], None] | None = None,
    after_fault_seconds: float = 0.1,
    estop: list[str] | None = None,
    spin_us: float = 0.0,
    fused_update: bool = True,
) -> LoopResult:
    """Runs the controller on the hardware for up to `ticks` ticks.

    Args:
      hardware: an opened backend.
      controller: the bundle's controller.
      ticks: the number of ticks to run.
      paced: hold the control rate with absolute deadlines (False: as fast as possible, for
        simulator and replay backends).
      log: the per-tick log, or None.
      report: called with each safety event (after it is logged). A tick's events are logged and
        reported once its command is written: the file and terminal I/O never delay a command
        or count in the update's time.
      status: called about once a second of controller time with (tick, result so far).
      after_fault_seconds: the loop ends this long after a fault (drives disabled, zero current).
      estop: a software E-stop: the loop trips as soon as this list is non-empty (its first
        element is the cause, e.g. the signal a handler caught).
      spin_us: paced only: sleep until this long before each deadline, then busy-wait for it
        (0: sleep the whole way). A core that never sleeps keeps its caches and, on a virtual
        machine, its vCPU; for a CPU reserved to the loop (under SCHED_FIFO the kernel's
        real-time throttling preempts a loop that spins most of each period).
      fused_update: with a native bundle exported with it, run each walking tick's whole update
        as one call of the compiled update (`RuntimeController.update`: the same functions as
        the Python path, traced and generated into tick.c, bit-identical commands); False: the
        Python path around the compiled tick (for comparison).

    Raises:
      ValueError: `spin_us` is negative or not finite.
    """
    if not (np.isfinite(spin_us) and spin_us >= 0.0):
        raise ValueError(f"run_loop: spin_us = {spin_us}; allowed range: [0, inf) microseconds")
    robot = controller.robot
    dt = controller.dt
    bundle = controller.bundle
    result = LoopResult(
        ticks=0,
        overruns=0,
        compute_ns=np.zeros(ticks, np.int64),
        period_ns=np.zeros(ticks, np.int64),
        stages=np.zeros(ticks, np.uint8),
        base=np.full((ticks, 7), np.nan),
        faults=0,
    )

    pending: list[SafetyEvent] = []  # this tick's events, delivered once its command is written

    def on_event(event: SafetyEvent) -> None:
        result.events.append(event)
        pending.append(event)

    def deliver() -> None:  # the events file and the report: I/O kept out of the update's time
        while pending:  # each event once, even when a log or report raises
            event = pending.pop(0)
            if log is not None:
                log.event(event._asdict())
            if report is not None:
                report(event)

    supervisor = Supervisor(bundle.safety, robot, dt, on_event)
    readings = controller.readings  # packed (`hardware.READINGS_LAYOUT`): the compiled tick's inputs
    angles = controller.packed_readings[: 2 * C.NUM_JOINTS]  # joint, then motor angles
    resolution = count_resolution(robot)
    buffer = controller.sensor_buffer()  # IMU read into `readings` in place
    compiled = controller.compiled_update if fused_update else None
    guarded = compiled.guarded if compiled is not None else {}
    # the command sent: where the compiled update writes it clamped, when there is one
    command = guarded["command"] if compiled is not None else np.zeros(C.NUM_JOINTS)
    zero = np.zeros(C.NUM_JOINTS)
    period = int(round(dt * 1e9))
    spin_ns = int(round(spin_us * 1e3))
    fault_tick = None
    status_every = max(1, int(round(1.0 / dt)))
    gc.collect()
    gc.freeze()
    gc.disable()
    start = time.monotonic_ns()
    previous = start
    try:
        for tick in range(ticks):
            t0 = time.monotonic_ns()
            now_s = tick * dt
            fresh = False
            try:
                fresh = hardware.read(buffer)
            except EndOfLogError:
                result.end = "end of log"
                break
            except HardwareError as e:
                supervisor.trip(tick, now_s, Fault.HARDWARE, str(e))
            t_read = time.monotonic_ns()
            if estop:
                supervisor.trip(tick, now_s, Fault.ESTOP, f"E-stop: {estop[0]}")
            # walking with the compiled update: readings, margin, tick and clamp in one call
            update_current = None if compiled is None or supervisor.tripped else controller.update(tick)
            if update_current is None:
                np.copyto(angles, encoder_angles(buffer.counts, resolution))
            else:
                result.compiled_updates += 1
            if tick == 0:
                if not fresh:
                    supervisor.trip(tick, now_s, Fault.STALE_SENSOR, "no sensor frame at start")
                supervisor.check_start(tick, now_s, readings.joint_angle, readings.motor_angle)
                if not supervisor.tripped:
                    hardware.enable()
            margin = None if update_current is None else guarded["sensor_margin"][0]
            supervisor.check_sensors(tick, now_s, fresh, buffer.estop, controller.packed_readings, margin)
            if supervisor.tripped:
                current = zero
            else:
                current = controller.tick(tick, readings) if update_current is None else update_current
            # the compiled update's peak is max |current| of its own current, not of a tripped zero
            peak = guarded["current_peak"][0] if current is update_current else None
            clamped = supervisor.limit_command(tick, now_s, current, command, peak)
            if supervisor.tripped and fault_tick is None:
                fault_tick = tick
                hardware.disable()
            t_update = time.monotonic_ns()
            try:
                hardware.write(command)
            except HardwareError as e:
                supervisor.trip(tick, now_s, Fault.HARDWARE, str(e))
            t1 = time.monotonic_ns()
            deliver()
            stage = Stage.SAFE if supervisor.tripped else controller.stage
            result.compute_ns[tick] = t_update - t_read
            result.period_ns[tick] = t0 - previous
            result.stages[tick] = stage
            result.base[tick] = buffer.base_truth
            previous = t0
            deadline = start + (tick + 1) * period
            overrun = paced and t1 > deadline
            result.overruns += int(overrun)
            if log is not None:
                _record(log.record, tick, stage, fresh, buffer, clamped, overrun, int(supervisor.faults))
                _record_controller(log.record, controller, current, command)
                log.record["compute_ns"] = result.compute_ns[tick]
                log.record["period_ns"] = result.period_ns[tick]
                log.write()
            result.ticks = tick + 1
            if status is not None and tick % status_every == 0:
                status(tick, result)
            if fault_tick is not None and tick - fault_tick >= after_fault_seconds / dt:
                result.end = "fault"
                break
            if paced:
                wait_until(deadline, spin_ns)
    finally:
        gc.enable()
        gc.unfreeze()
        try:
            hardware.disable()
        finally:
            deliver()  # after the drives are off: a failing log or report cannot keep them on
    if fault_tick is not None:
        result.end = "fault"
    result.faults = int(supervisor.faults)
    return result


def percentile_us(values_ns: np.ndarray, q: float) -> float:
    """The q-th percentile of nanosecond timings in microseconds (NaN for none)."""
    return float(np.percentile(values_ns, q) / 1e3) if len(values_ns) else float("nan")


def summary(result: LoopResult, controller: RuntimeController, paced: bool) -> dict[str, Any]:
    """The end-of-run summary: ticks, overruns, timing p50/p99, distance and speed, safety events.

    Distance and speed (simulator backends only) are measured over the walking stage after the
    command ramp and one gait cycle, as `eval.walk.walk_metrics` skips the first cycle; the lowest
    torso height and the largest true roll and pitch over the walking stage, for a fall criterion.
    """
    n = result.ticks
    compute = result.compute_ns[:n]
    period = result.period_ns[1:n]
    stages = result.stages[:n]
    dt = controller.dt
    bringup = controller.bundle.bringup
    settle = bringup.walk_start() + bringup.command_ramp_seconds + controller.ctrl.gait.cycle_time
    first = int(np.ceil(settle / dt))
    walked = n > first and bool(np.all(stages[first:n] == Stage.WALK))
    base = result.base[:n]
    distance = speed = float("nan")
    if walked and np.all(np.isfinite(base[first:, :2])):
        distance = float(np.linalg.norm(base[-1, :2] - base[first, :2]))
        speed = distance / ((n - 1 - first) * dt)
    walking_base = base[stages == Stage.WALK]
    walking_base = walking_base[np.all(np.isfinite(walking_base), axis=1)]
    tilt = (
        np.abs(sensors.roll_pitch_from_quat(walking_base[:, 3:7])) if len(walking_base) else np.zeros((0, 2))
    )
    return {
        "ticks": n,
        "seconds": n * dt,
        "end": result.end,
        "paced": paced,
        "overruns": result.overruns,
        "compiled_update_ticks": result.compiled_updates,
        "tick_compute_us_p50": percentile_us(compute, 50),
        "tick_compute_us_p99": percentile_us(compute, 99),
        "tick_compute_us_max": float(compute.max() / 1e3) if n else float("nan"),
        "period_us_p50": percentile_us(period, 50),
        "period_us_p99": percentile_us(period, 99),
        "stage_reached": Stage(int(stages[n - 1])).name if n else "none",
        "walk_distance_m": distance,
        "walk_speed_mps": speed,
        "commanded_speed_mps": controller.bundle.controller.command.speed,
        "walk_base_height_min_m": float(walking_base[:, 2].min()) if len(walking_base) else float("nan"),
        "walk_roll_pitch_max_rad": [float(v) for v in tilt.max(axis=0)] if len(tilt) else [],
        "faults": [f.name for f in Fault if f and result.faults & f],
        "safety_events": [e._asdict() for e in result.events],
    }
