"""Faults end in the safe state (zero current, drives disabled) with the cause logged, no crash."""

from __future__ import annotations

import os

import numpy as np
import pytest

from hexapod_mjx import kinematics
from hexapod_mjx.controllers import config
from hexapod_mjx.runtime.bringup import Stage
from hexapod_mjx.runtime.controller import RuntimeController
from hexapod_mjx.runtime.hardware import SensorBuffer, motor_counts_per_rev
from hexapod_mjx.runtime.loop import run_loop
from hexapod_mjx.runtime.mujoco_backend import MujocoHardware
from hexapod_mjx.runtime.safety import Fault, SafetyLimits, Supervisor, limited_current
from hexapod_mjx.runtime.tick_log import events_path, read_log

FAULT_TICK = 420  # in the walking stage (starts at tick 380)


class Faulty(MujocoHardware):
    """The mujoco backend with one sensor fault injected from `FAULT_TICK` on; records enable state."""

    def __init__(self, robot, fault: str) -> None:
        super().__init__(robot, seed=1)
        self.fault, self.tick, self.enabled_log = fault, 0, []

    def read(self, out: SensorBuffer) -> bool:
        fresh = super().read(out)
        k, self.tick = self.tick, self.tick + 1
        if self.fault == "silent":  # nothing ever arrives
            return False
        if self.fault == "mismatch" and k == 0:
            out.motor_counts[4] += int(0.2 / (2 * np.pi / motor_counts_per_rev(self.robot)))
        if k < FAULT_TICK:
            return fresh
        if self.fault == "nan":
            out.gyro[1] = np.nan
        elif self.fault == "cable":  # leg 2 joint 2's cable broke: its motor runs away from the joint
            out.motor_counts[4] += (k - FAULT_TICK + 1) * 40
        elif self.fault == "stale":
            return False
        elif self.fault == "estop":
            out.estop = True
        return fresh

    def write(self, current: np.ndarray) -> None:
        self.enabled_log.append((self.enabled, np.abs(current).max()))
        super().write(current)


@pytest.fixture(scope="module")
def native_bundle(tmp_path_factory, native_cache, export_thesis):
    """The same bundle with tick.c: its walking ticks run the compiled update (`hexapod_update`),
    whose margin and current peak the supervisor reads instead of checking in NumPy."""
    return export_thesis(tmp_path_factory.mktemp("native"), native_tick=True)


@pytest.fixture()
def faulty_run(tmp_path, run_logged):
    """`faulty_run(bundle, fault, tick_backend="numpy")`: 600 ticks on `Faulty` hardware; the loop's
    result, the hardware, the log's records and its events."""

    def run(bundle, fault: str, tick_backend: str = "numpy"):
        controller = RuntimeController(bundle, tick_backend=tick_backend)
        assert (controller.compiled_update is not None) == (tick_backend == "native")
        hardware = Faulty(controller.robot, fault)
        result, records, events = run_logged(controller, hardware, 600, tmp_path / "run.log")
        return result, hardware, records, events

    return run


@pytest.mark.parametrize(
    ("fault", "bit", "cause", "ticks_to_trip"),
    [
        ("nan", Fault.NONFINITE_SENSOR, "gyro element 1 is nan", 0),
        ("cable", Fault.CABLE_BREAK, "leg2_theta2: spring deflection", None),
        ("stale", Fault.STALE_SENSOR, "watchdog: no fresh sensor frame for 7 ticks", 6),
        ("estop", Fault.ESTOP, "E-stop pressed", 0),
    ],
)
@pytest.mark.parametrize("tick_backend", ["numpy", "native"])
def test_sensor_fault_ends_in_the_safe_state_with_its_cause(
    thesis_bundle, native_bundle, faulty_run, fault, bit, cause, ticks_to_trip, tick_backend
):
    bundle = native_bundle if tick_backend == "native" else thesis_bundle
    result, hardware, rec, events = faulty_run(bundle, fault, tick_backend)
    assert result.end == "fault" and result.faults == bit
    assert [e["kind"] for e in events] == [bit.name] and cause in events[0]["cause"]
    trip = events[0]["tick"]
    if ticks_to_trip is not None:
        assert trip == FAULT_TICK + ticks_to_trip
    assert FAULT_TICK <= trip < FAULT_TICK + 20
    assert (rec["stage"][:trip] == Stage.SAFE).sum() == 0 and (rec["stage"][trip:] == Stage.SAFE).all()
    assert np.abs(rec["command"][trip:]).max() == 0.0 and np.abs(rec["command"][:trip]).max() > 0.5
    assert all(not enabled for enabled, _ in hardware.enabled_log[trip:])  # drives off
    assert (rec["faults"][trip:] == bit).all() and len(rec) == trip + 1 + int(
        0.1 / thesis_bundle.controller.controller.robot.sim.ctrl_dt
    )


def test_a_ticks_events_are_logged_and_reported_after_its_command_is_written(
    thesis_bundle, tmp_path, run_logged
):
    """The tick of a fault writes its command (zero) before its event goes to the events file and
    to the report callback, and the next tick's write finds both done: the event I/O never
    delays a command."""
    controller = RuntimeController(thesis_bundle)
    hardware = Faulty(controller.robot, "nan")
    path = tmp_path / "run.log"
    reported, at_write = [], []
    write = hardware.write

    def recording_write(current):  # (events reported, size of the events file) at each write
        at_write.append((len(reported), os.path.getsize(events_path(path))))
        write(current)

    hardware.write = recording_write
    result, _, events = run_logged(controller, hardware, 600, path, report=reported.append)
    trip = result.events[0].tick
    assert result.faults == Fault.NONFINITE_SENSOR and reported == result.events
    assert at_write[trip] == (0, 0) and at_write[trip + 1][0] == 1 and at_write[trip + 1][1] > 0
    assert [e["tick"] for e in events] == [trip]


def test_a_report_that_raises_ends_the_loop_with_the_drives_off(thesis_bundle):
    controller = RuntimeController(thesis_bundle)
    hardware = Faulty(controller.robot, "nan")
    hardware.open()
    reports = []

    def report(event):
        reports.append(event)
        raise OSError("the terminal is gone")

    with pytest.raises(OSError, match="the terminal is gone"):
        run_loop(hardware, controller, 600, paced=False, report=report)
    assert not hardware.enabled and len(reports) == 1 and reports[0].tick >= FAULT_TICK


def test_encoder_mismatch_at_start_never_enables_the_drives(thesis_bundle, faulty_run):
    result, hardware, rec, events = faulty_run(thesis_bundle, "mismatch")
    assert result.faults == Fault.ENCODER_MISMATCH
    assert (
        events[0]["tick"] == 0
        and "leg2_theta2: motor and joint encoders differ by 0.19" in events[0]["cause"]
    )
    assert not any(enabled for enabled, _ in hardware.enabled_log) and not rec["command"].any()


def test_no_sensor_frame_at_start_never_enables_the_drives(thesis_bundle, faulty_run):
    result, hardware, rec, events = faulty_run(thesis_bundle, "silent")
    assert result.faults == Fault.STALE_SENSOR and events[0]["tick"] == 0
    assert events[0]["cause"] == "no sensor frame at start"
    assert not any(enabled for enabled, _ in hardware.enabled_log) and not rec["command"].any()


def _supervisor(events):
    ctrl = config.thesis_controller().controller
    return Supervisor(SafetyLimits(), ctrl.robot, ctrl.robot.sim.ctrl_dt, events.append), ctrl.robot


def _home(robot):
    q = np.tile(robot.home_dynamic_angles(), 6)
    return kinematics.kinematic_angles(q.reshape(6, 3)).reshape(-1), q


def test_joint_limit_and_tilt_trip_with_the_joint_and_axis_named():
    events = []
    sup, robot = _supervisor(events)
    joint, motor = _home(robot)
    sup.check_sensors(0, 0.0, True, False, np.concatenate([joint, motor, np.zeros(5)]))
    assert not sup.tripped
    joint = joint.copy()
    joint[7] = robot.joint_upper[1] + 0.01
    motor = kinematics.dynamic_angles(joint.reshape(6, 3)).reshape(-1)  # springs relaxed
    sup.check_sensors(1, 0.004, True, False, np.concatenate([joint, motor, np.zeros(3), [0.0, -0.6]]))
    assert sup.faults == Fault.JOINT_LIMIT | Fault.TILT
    assert "leg3_theta2" in events[0].cause and "outside its safety range" in events[0].cause
    assert events[1].cause.startswith("pitch 0.600 rad")


def test_current_clamp_is_flagged_and_reported_once_per_onset():
    events = []
    sup, robot = _supervisor(events)
    out = np.zeros(18)
    ask = np.zeros(18)
    ask[5] = 7.0
    assert sup.limit_command(0, 0.0, ask, out) and out[5] == robot.actuator.current_limit
    assert sup.limit_command(1, 0.004, ask, out) and len(events) == 1
    assert not sup.limit_command(2, 0.008, np.zeros(18), out)
    assert sup.limit_command(3, 0.012, -ask, out) and out[5] == -robot.actuator.current_limit
    assert [e.kind for e in events] == ["clamp", "clamp"] and "leg2_motor3 asked 7.000 A" in events[0].cause
    assert not sup.tripped


def test_the_compiled_updates_peak_decides_the_clamp_as_the_full_check_does():
    """`Supervisor.limit_command` given the compiled update's clamp and peak (`limited_current`,
    as the native tick computes them) and given the current alone: the same command, return
    value, events and faults over sequences of currents inside, at and beyond the limit and
    non-finite; and a tick is clamped exactly when the clamp changed a current."""
    rng = np.random.default_rng(5)
    kinds = set()
    for trial in range(60):
        (events, given), supervisors = ([], []), []
        for log in (events, given):
            supervisors.append(_supervisor(log)[0])
        limit = supervisors[0].current_limit
        for tick in range(8):
            current = rng.uniform(-1.3, 1.3, 18) * limit * rng.choice([0.5, 1.0])
            current[rng.integers(18)] = rng.choice([limit, -limit, current[0]])  # at the limit
            if trial % 10 == 9 and tick == 5:
                current[rng.integers(18)] = rng.choice([np.nan, np.inf, -np.inf])
            out_here, out_given = np.full(18, 9.0), np.full(18, 9.0)
            clamp, peak = limited_current(current, limit)
            out_given[:] = clamp
            here = supervisors[0].limit_command(tick, tick * 0.004, current, out_here)
            from_peak = supervisors[1].limit_command(tick, tick * 0.004, current, out_given, peak)
            assert here == from_peak, (trial, tick)
            np.testing.assert_array_equal(out_here, out_given)
            if not supervisors[0].tripped:
                assert here == bool(np.any(out_here != current))
        assert events == given and supervisors[0].faults == supervisors[1].faults
        kinds |= {e.kind for e in events}
    assert kinds == {"clamp", "NONFINITE_COMMAND"}


def test_nonfinite_command_trips_and_sends_zero():
    events = []
    sup, _ = _supervisor(events)
    out = np.ones(18)
    bad = np.zeros(18)
    bad[0] = np.inf
    sup.limit_command(0, 0.0, bad, out)
    assert sup.faults == Fault.NONFINITE_COMMAND and not out.any() and "leg1_motor1" in events[0].cause


def test_sigint_is_an_e_stop_with_a_summary(thesis_bundle, tmp_path, hexapod_process):
    """``hexapod run`` (paced, real time) stopped by SIGINT: E-stop fault, drives off, summary, exit 3."""
    import json
    import signal
    import subprocess
    import time

    argv = ["run", "--bundle", str(thesis_bundle.path), "--seconds", "60", "--log", str(tmp_path / "run.log")]
    proc = hexapod_process(*argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while "stage TO_HOME" not in (line := proc.stderr.readline()) and time.monotonic() < deadline:
        assert line, "hexapod run ended early"
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 3
    summary = json.loads(out)
    assert summary["faults"] == ["ESTOP"] and summary["safety_events"][0]["cause"] == "E-stop: signal SIGINT"
    assert "safety ESTOP" in err and summary["end"] == "fault"
    _, rec = read_log(tmp_path / "run.log")
    trip = summary["safety_events"][0]["tick"]
    assert (rec["stage"][trip:] == Stage.SAFE).all() and not rec["command"][trip:].any()


def test_one_pass_sensor_check_trips_exactly_when_the_checks_one_by_one_do():
    """`check_sensors` (one matrix product over the packed readings, then the per-check path
    only outside the bounds) latches the same faults as the per-check path alone, on readings
    drawn around every bound: joint stops, spring deflection at the cable-break limit, tilt,
    non-finite values."""
    rng = np.random.default_rng(0)
    _, robot = _supervisor([])
    joint_home, _ = _home(robot)
    lower = np.tile(robot.joint_lower, 6) + SafetyLimits().joint_margin
    upper = np.tile(robot.joint_upper, 6) - SafetyLimits().joint_margin
    cable, tilt = SafetyLimits().cable_break_deflection, SafetyLimits().tilt
    seen = Fault.NONE
    for trial in range(3000):
        joint = joint_home + rng.normal(0.0, 0.05, 18)
        k = rng.integers(18)
        joint[k] = rng.choice([lower[k], upper[k]]) + rng.choice([-1, 1]) * 10.0 ** rng.uniform(-12, -2)
        deflection = rng.uniform(-0.9, 0.9, 18) * cable
        deflection[rng.integers(18)] = rng.choice([-1, 1]) * (cable + rng.normal(0.0, 1e-3))
        motor = kinematics.dynamic_angles(joint.reshape(6, 3)).reshape(-1) - deflection
        roll_pitch = rng.uniform(-0.9, 0.9, 2) * tilt
        roll_pitch[rng.integers(2)] = (
            rng.choice([-1, 1]) * tilt * (1.0 + 10.0 ** rng.uniform(-15, -3) * rng.normal())
        )
        packed = np.concatenate([joint, motor, rng.normal(0.0, 1.0, 3), roll_pitch])
        if trial % 10 == 0:
            packed[rng.integers(packed.size)] = rng.choice([np.nan, np.inf, -np.inf])
        one_pass, each = _supervisor([])[0], _supervisor([])[0]
        one_pass.check_sensors(trial, 0.0, True, False, packed)
        each._check_each(trial, 0.0, packed[:18], packed[18:36], packed[36:39], packed[39:])
        assert one_pass.faults == each.faults, (trial, one_pass.faults, each.faults)
        seen |= each.faults
    assert seen == Fault.NONFINITE_SENSOR | Fault.JOINT_LIMIT | Fault.CABLE_BREAK | Fault.TILT


def test_one_pass_sensor_check_accepts_readings_inside_the_bounds_without_the_slow_path():
    rng = np.random.default_rng(1)
    sup, robot = _supervisor([])
    sup._check_each = lambda *args: pytest.fail("readings inside every bound took the per-check path")
    joint, _ = _home(robot)
    cable, tilt = SafetyLimits().cable_break_deflection, SafetyLimits().tilt
    for tick in range(200):
        deflection = rng.uniform(-0.99, 0.99, 18) * cable
        motor = kinematics.dynamic_angles(joint.reshape(6, 3)).reshape(-1) - deflection
        gyro, roll_pitch = rng.normal(0.0, 100.0, 3), rng.uniform(-0.99, 0.99, 2) * tilt
        sup.check_sensors(tick, 0.0, True, False, np.concatenate([joint, motor, gyro, roll_pitch]))
    assert not sup.tripped
