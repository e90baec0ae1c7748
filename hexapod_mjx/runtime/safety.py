"""The safety supervisor of the runtime (thesis 6.2.3 "Safety", and common deploy practice).

The thesis's safety component "acts as an emergency button on a software level": it can disable
the actuators and overrule the control signal, checks at initialization that the actuator
encoders do not differ from the joint encoders, and watches for a broken cable and for joints
leaving their safety limits. This module adds what deploy runtimes do besides: a current clamp,
a tilt limit, non-finite values, a watchdog on stale sensor data and the E-stop.

Every fault is latched: the supervisor then commands zero current and the loop disables the
drives (the thesis's "disable actuators"), and every event is reported with its cause. The
current clamp is the one non-fatal check: clamping is flagged per tick in the log and reported as
an event each time it starts.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from hexapod_mjx import constants as C
from hexapod_mjx import kinematics
from hexapod_mjx.params import HexapodParams, Validated, param
from hexapod_mjx.runtime.hardware import READINGS_SIZE, readings_views

# The one-pass check (`Supervisor.check_sensors`) passes a reading only this far inside every
# bound, so that its rounding never passes what the exact per-check path would trip on.
_GUARD = 1e-9


class Fault(enum.IntFlag):
    """Fault bits (the per-tick log stores their OR)."""

    NONE = 0
    NONFINITE_SENSOR = 1
    NONFINITE_COMMAND = 2
    ENCODER_MISMATCH = 4
    JOINT_LIMIT = 8
    CABLE_BREAK = 16
    TILT = 32
    STALE_SENSOR = 64
    ESTOP = 128
    HARDWARE = 256


@dataclass(frozen=True)
class SafetyLimits(Validated):
    """Thresholds of the safety supervisor (carried in the bundle)."""

    encoder_mismatch: float = param(
        0.05,
        unit="rad",
        lo=0.0,
        lo_open=True,
        source="thesis 6.2.3",
        why="at start, with no torque, the motor and joint encoders of each joint must agree to "
        "this (spring deflection); above it an encoder is mis-initialized",
    )
    joint_margin: float = param(
        0.02,
        unit="rad",
        lo=0.0,
        hi=0.5,
        source="thesis 6.2.3",
        why="safety range of each joint: the hard stops less this margin",
    )
    cable_break_deflection: float = param(
        0.35,
        unit="rad",
        lo=0.0,
        lo_open=True,
        source="thesis 6.2.3 / chosen",
        why="2.4x the 0.144 rad the 100 N m/rad springs deflect under the 14.4 N m of the 5 A "
        "current limit: only a broken cable or rod lets motor and joint drift this far apart",
    )
    tilt: float = param(
        0.5, unit="rad", lo=0.0, hi=1.6, lo_open=True, source="chosen", why="largest roll or pitch"
    )
    stale_timeout: float = param(
        0.025,
        unit="s",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="watchdog: longest time without a fresh sensor frame (about 6 ticks at 250 Hz); single "
        "lost frames are bridged by the last reading",
    )


class SafetyEvent(NamedTuple):
    """One safety event: when, which fault (or ``"clamp"``), and why in words."""

    tick: int
    time: float
    kind: str
    cause: str


def deflection_matrix() -> np.ndarray:
    """(18, 18) D with D @ joint_angle = the dynamic angles (eq. 4.3) of kinematic joint angles:
    `kinematics.dynamic_angles` applied to the unit vectors (it is linear), so that the spring
    deflection q_sea - phi (eq. 4.14) is ``D @ joint - motor``."""
    unit = np.eye(C.NUM_JOINTS).reshape(C.NUM_JOINTS, C.NUM_LEGS, 3)
    return kinematics.dynamic_angles(unit).reshape(C.NUM_JOINTS, C.NUM_JOINTS).T


class SensorBounds(NamedTuple):
    """The one-pass sensor check (`sensor_margin`): a linear map of the packed readings
    (`hardware.READINGS_LAYOUT`) to the joint angles, spring deflections, gyro and roll/pitch, and
    the box each must stay in (``center`` +- ``half_width``, less `_GUARD`)."""

    matrix: np.ndarray  # (41, 41)
    center: np.ndarray  # (41,)
    half_width: np.ndarray  # (41,)


def safety_range(limits: SafetyLimits, robot: HexapodParams) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) (18,) safety range of each joint: the hard stops less the margin (6.2.3)."""
    lower = np.tile(robot.joint_lower, C.NUM_LEGS) + limits.joint_margin
    upper = np.tile(robot.joint_upper, C.NUM_LEGS) - limits.joint_margin
    return lower, upper


def sensor_bounds(limits: SafetyLimits, robot: HexapodParams) -> SensorBounds:
    """The bounds of `sensor_margin` for these limits: the joint safety ranges (`safety_range`),
    the cable-break deflection (eq. 4.14), a finite gyro, the tilt."""
    n = C.NUM_JOINTS
    lower, upper = safety_range(limits, robot)
    matrix = np.zeros((READINGS_SIZE, READINGS_SIZE))  # rows: joints, deflections, gyro, roll/pitch
    matrix[:n, :n] = np.eye(n)
    matrix[n : 2 * n, :n], matrix[n : 2 * n, n : 2 * n] = deflection_matrix(), -np.eye(n)
    matrix[2 * n :, 2 * n :] = np.eye(READINGS_SIZE - 2 * n)
    center = np.concatenate([0.5 * (lower + upper), np.zeros(READINGS_SIZE - n)])
    half_width = (
        np.concatenate(
            [
                0.5 * (upper - lower),
                np.full(n, limits.cable_break_deflection),
                np.full(3, np.finfo(float).max),  # the gyro: finite only
                np.full(2, limits.tilt),
            ]
        )
        - _GUARD
    )
    return SensorBounds(matrix, center, half_width)


def sensor_margin(bounds: SensorBounds, readings: Any, xp: Any = np) -> Any:
    """max_i (|M r - c|_i - w_i) over the packed readings r: <= 0 when every joint is inside its
    safety range, every spring deflection (eq. 4.14) below the cable-break bound, the gyro
    finite and the tilt below its limit; NaN when a reading is NaN. NumPy or JAX (the native
    tick's compiled update traces this)."""
    return (xp.abs(bounds.matrix @ readings - bounds.center) - bounds.half_width).max()


def limited_current(current: Any, current_limit: float, xp: Any = np) -> tuple[Any, Any]:
    """The current clamp: (`current` clipped to +-`current_limit`, max |current|; NaN when a
    current is NaN). NumPy or JAX (the native tick's compiled update traces this)."""
    return xp.minimum(xp.maximum(current, -current_limit), current_limit), xp.abs(current).max()


class Supervisor:
    """Per-tick safety checks with latched faults.

    Every tick first checks all sensor bounds at once (`check_sensors`, `sensor_margin`: one
    matrix product maps the packed readings to the joint angles, spring deflections, gyro and
    roll/pitch, each compared with its bound); only a tick outside them (or non-finite) takes the
    per-check path that finds and names the fault. With the native tick's compiled update the
    margin and the clamp (`limited_current`) come computed, from the same functions traced.

    Args:
      limits: the thresholds.
      robot: the robot (hard stops, current limit).
      control_dt: tick period (s), for the watchdog.
      report: called with each `SafetyEvent` as it happens.
    """

    def __init__(self, limits: SafetyLimits, robot: HexapodParams, control_dt: float, report: Any) -> None:
        self.limits = limits
        self.report = report
        self.lower, self.upper = safety_range(limits, robot)
        self.current_limit = float(robot.actuator.current_limit)
        self.stale_ticks_allowed = int(np.floor(limits.stale_timeout / control_dt + 1e-9))
        self.faults = Fault.NONE
        self.stale_ticks = 0
        self.clamping = False
        self.deflection = np.zeros(C.NUM_JOINTS)
        self.bounds = sensor_bounds(limits, robot)

    @property
    def tripped(self) -> bool:
        """True once any fault has latched."""
        return self.faults != Fault.NONE

    def trip(self, tick: int, time: float, fault: Fault, cause: str) -> None:
        """Latches a fault (first cause of each kind reported)."""
        if fault & self.faults:
            return
        self.faults |= fault
        self.report(SafetyEvent(tick, time, fault.name or "NONE", cause))

    def _spring_deflection(self, joint_angle: Any, motor_angle: Any) -> Any:
        """q_sea - phi per joint (eq. 4.14), joint angles kinematic, motor angles dynamic (eq. 4.3)."""
        q = kinematics.dynamic_angles(joint_angle.reshape(C.NUM_LEGS, 3)).reshape(-1)
        np.subtract(q, motor_angle, out=self.deflection)
        return self.deflection

    def check_start(self, tick: int, time: float, joint_angle: Any, motor_angle: Any) -> None:
        """Encoder initialization check (6.2.3): with no torque, motor and joint encoders agree."""
        deflection = np.abs(self._spring_deflection(joint_angle, motor_angle))
        worst = int(np.argmax(deflection))
        if deflection[worst] > self.limits.encoder_mismatch:
            self.trip(
                tick,
                time,
                Fault.ENCODER_MISMATCH,
                f"{C.LINK_JOINTS[worst]}: motor and joint encoders differ by {deflection[worst]:.4f} rad "
                f"at start (allowed {self.limits.encoder_mismatch} rad)",
            )

    def check_sensors(
        self,
        tick: int,
        time: float,
        fresh: bool,
        estop: bool,
        readings: np.ndarray,
        margin: float | None = None,
    ) -> None:
        """The checks on one tick's readings, packed (`hardware.READINGS_LAYOUT`); latches faults
        (see `Fault`). `margin`: their `sensor_margin` when the native tick's compiled update has
        computed it already (None: computed here)."""
        if estop:
            self.trip(tick, time, Fault.ESTOP, "E-stop pressed (hardware input)")
        self.stale_ticks = 0 if fresh else self.stale_ticks + 1
        if self.stale_ticks > self.stale_ticks_allowed:
            self.trip(
                tick,
                time,
                Fault.STALE_SENSOR,
                f"watchdog: no fresh sensor frame for {self.stale_ticks} ticks "
                f"(allowed {self.stale_ticks_allowed}, {self.limits.stale_timeout} s)",
            )
        if margin is None:
            margin = sensor_margin(self.bounds, readings)
        if margin <= 0.0:  # False for NaN
            return
        self._check_each(tick, time, *readings_views(readings))

    def _check_each(
        self, tick: int, time: float, joint_angle: Any, motor_angle: Any, gyro: Any, roll_pitch: Any
    ) -> None:
        """The sensor checks one by one: finds and reports the fault (`check_sensors`)."""
        for name, values in (
            ("joint encoder", joint_angle),
            ("motor encoder", motor_angle),
            ("gyro", gyro),
            ("roll/pitch", roll_pitch),
        ):
            if not np.all(np.isfinite(values)):
                bad = int(np.flatnonzero(~np.isfinite(values))[0])
                self.trip(
                    tick, time, Fault.NONFINITE_SENSOR, f"{name} element {bad} is {values[bad]} (non-finite)"
                )
                return
        below, above = joint_angle < self.lower, joint_angle > self.upper
        if below.any() or above.any():
            j = int(np.flatnonzero(below | above)[0])
            self.trip(
                tick,
                time,
                Fault.JOINT_LIMIT,
                f"{C.LINK_JOINTS[j]} at {joint_angle[j]:.4f} rad, outside its safety range "
                f"[{self.lower[j]:.4f}, {self.upper[j]:.4f}] rad",
            )
        deflection = np.abs(self._spring_deflection(joint_angle, motor_angle))
        worst = int(np.argmax(deflection))
        if deflection[worst] > self.limits.cable_break_deflection:
            self.trip(
                tick,
                time,
                Fault.CABLE_BREAK,
                f"{C.LINK_JOINTS[worst]}: spring deflection {deflection[worst]:.4f} rad exceeds the possible "
                f"{self.limits.cable_break_deflection} rad (broken cable or spring)",
            )
        tilt = np.abs(roll_pitch)
        if tilt.max() > self.limits.tilt:
            axis = ("roll", "pitch")[int(np.argmax(tilt))]
            self.trip(tick, time, Fault.TILT, f"{axis} {tilt.max():.3f} rad beyond {self.limits.tilt} rad")

    def limit_command(
        self, tick: int, time: float, current: Any, out: Any, peak: float | None = None
    ) -> bool:
        """Writes the command to send into `out`: zero once tripped, else `current` clamped to the
        amplifier limit (`limited_current`). A non-finite command trips the supervisor. Returns
        True when it clamped.

        `peak`: max |current| of this `current` from the native tick's compiled update, which
        has then written `current` clamped into `out` already (None: both are done here).

        The peak decides alone: it is finite exactly when every current is, and above the limit
        exactly when the clamp changed a current. So a clamped tick costs no array pass here;
        only the tick where clamping starts looks for the largest current, to name it (in
        Python: on a cold cache NumPy's reductions cost several times more, docs/BENCHMARKS.md)."""
        limited = out  # the compiled update's clamp, or computed here:
        if peak is None:
            limited, peak = limited_current(current, self.current_limit)
        peak = float(peak)
        if not peak <= self.current_limit and not math.isfinite(peak):  # a current is NaN or infinite
            bad = int(np.flatnonzero(~np.isfinite(current))[0])
            self.trip(
                tick,
                time,
                Fault.NONFINITE_COMMAND,
                f"controller current {C.MOTOR_ACTUATORS[bad]} is non-finite",
            )
        if self.tripped:
            out[:] = 0.0
            return False
        if limited is not out:
            out[:] = limited
        clamped = peak > self.current_limit  # at least one current was clamped
        if clamped and not self.clamping:
            values = current.tolist()  # the first of the largest, without array temporaries
            j = min(values.index(v) for v in (peak, -peak) if v in values)
            self.report(
                SafetyEvent(
                    tick,
                    time,
                    "clamp",
                    f"{C.MOTOR_ACTUATORS[j]} asked {current[j]:.3f} A; clamped to +-{self.current_limit} A",
                )
            )
        self.clamping = clamped
        return clamped
