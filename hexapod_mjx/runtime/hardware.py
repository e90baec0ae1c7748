"""The hardware interface of the runtime: what every backend reads and writes.

Sensors in: joint encoder counts (absolute, 4096 per revolution, kinematic angles
[theta1, theta2, theta3]), motor encoder counts (Hall, counted at the joint side, dynamic angles
[theta1, theta2, vartheta3], eq. 4.3), the IMU (gyro, accelerometer, roll/pitch) and the E-stop
input. Commands out: 18 motor currents (A) and drive enable/disable. The "hardware interfaces" of
thesis 6.2.3 turn counts into angles: `encoder_angles`.

A backend implements `Hardware`: `open`, `read` (fills a preallocated `SensorBuffer`, returns
whether the frame is fresh), `write`, `enable`, `disable`, `close`. Backends here: `mujoco`
(`mujoco_backend`), `udp` (`udp_backend`), `ethercat` (`ethercat_backend`: SOEM, as on the
thesis's robot with its two Beckhoff FB1111 boards; `read` after ``receive_processdata``, `write`
then ``send_processdata``, enable/disable through the drives' control word; the process data
laid out by `ethercat_layout`), `replay` (`replay_backend`).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from hexapod_mjx import constants as C
from hexapod_mjx import sensors
from hexapod_mjx.layout import layout_size, layout_slices
from hexapod_mjx.params import HexapodParams

SENSOR_ARRAYS = ("joint_counts", "motor_counts", "gyro", "accelerometer", "roll_pitch", "base_truth")

# (name, size) of each part of the packed readings vector (`Readings`), in order: the first part
# of the compiled ticks' input vector (`native_tick.INPUT_LAYOUT`) and what `safety.Supervisor`
# checks in one pass.
READINGS_LAYOUT: tuple[tuple[str, int], ...] = (
    ("joint_angle", C.NUM_JOINTS),
    ("motor_angle", C.NUM_JOINTS),
    ("gyro", 3),
    ("roll_pitch", 2),
)
READINGS_SIZE = layout_size(READINGS_LAYOUT)
READINGS_SLICES = tuple(layout_slices(READINGS_LAYOUT).values())  # in `Readings`' order


class Readings(NamedTuple):
    """Sensor values in SI units, one robot: views of one packed (`READINGS_SIZE`,) vector in
    the loop (`readings_views`)."""

    joint_angle: np.ndarray  # (18,) kinematic [theta1, theta2, theta3]
    motor_angle: np.ndarray  # (18,) dynamic [theta1, theta2, vartheta3], joint side
    gyro: np.ndarray  # (3,) rad/s
    roll_pitch: np.ndarray  # (2,) rad


def readings_views(packed: np.ndarray) -> Readings:
    """`Readings` whose arrays are views of `packed` (`READINGS_LAYOUT`, float64, contiguous)."""
    if packed.shape != (READINGS_SIZE,) or packed.dtype != np.float64 or not packed.flags.c_contiguous:
        raise ValueError(
            f"packed readings: shape {packed.shape}, dtype {packed.dtype}; allowed: a contiguous "
            f"float64 vector of {READINGS_SIZE}"
        )
    return Readings(*(packed[part] for part in READINGS_SLICES))


@dataclass
class SensorBuffer:
    """One sensor frame, preallocated and filled in place by `Hardware.read`.

    ``counts`` packs the joint encoder counts, then the motor encoder counts (int32, (36,));
    ``joint_counts`` and ``motor_counts`` are views of its halves, so one conversion
    (`encoder_angles`, or the native tick's compiled update) turns both into angles.
    ``base_truth`` is the simulated torso pose (x, y, z, qw, qx, qy, qz) from simulator backends
    (for the sim-to-sim distance), NaN on hardware; the controller never reads it.
    """

    counts: np.ndarray = field(default_factory=lambda: np.zeros(2 * C.NUM_JOINTS, np.int32))
    gyro: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accelerometer: np.ndarray = field(default_factory=lambda: np.zeros(3))
    roll_pitch: np.ndarray = field(default_factory=lambda: np.zeros(2))
    base_truth: np.ndarray = field(default_factory=lambda: np.full(7, np.nan))
    estop: bool = False
    sequence: int = 0

    def __post_init__(self) -> None:
        c = self.counts
        if c.shape != (2 * C.NUM_JOINTS,) or c.dtype != np.int32 or not c.flags.c_contiguous:
            raise ValueError(
                f"SensorBuffer.counts: shape {c.shape}, dtype {c.dtype}; allowed: a contiguous int32 "
                f"vector of {2 * C.NUM_JOINTS} (joint encoders, then motor encoders)"
            )

    @property
    def joint_counts(self) -> np.ndarray:
        """Joint encoder counts (18,): a view of ``counts``."""
        return self.counts[: C.NUM_JOINTS]

    @property
    def motor_counts(self) -> np.ndarray:
        """Motor encoder counts (18,): a view of ``counts``."""
        return self.counts[C.NUM_JOINTS :]

    def load(self, record: Any) -> None:
        """Copies the `SENSOR_ARRAYS` from a record with those fields (a log record, a UDP frame)."""
        for name in SENSOR_ARRAYS:
            getattr(self, name)[:] = record[name]

    def store(self, record: Any) -> None:
        """Copies the `SENSOR_ARRAYS` into a record with those fields."""
        for name in SENSOR_ARRAYS:
            record[name] = getattr(self, name)

    def copy_from(self, other: SensorBuffer) -> None:
        """Makes this buffer equal to another."""
        self.load({name: getattr(other, name) for name in SENSOR_ARRAYS})
        self.estop, self.sequence = other.estop, other.sequence


class HardwareError(RuntimeError):
    """A backend cannot go on (lost connection, simulator diverged, log exhausted)."""


class Hardware(abc.ABC):
    """A robot (or a stand-in) behind the runtime loop."""

    name: str = "hardware"

    @abc.abstractmethod
    def open(self) -> None:
        """Connects; afterwards `read` returns frames. Drives stay disabled."""

    @abc.abstractmethod
    def read(self, out: SensorBuffer) -> bool:
        """Fills `out` with the newest sensor frame; False when no new frame arrived (then `out`
        keeps the last one)."""

    @abc.abstractmethod
    def write(self, current: np.ndarray) -> None:
        """Sends 18 motor currents (A, leg-major); a disabled drive applies none."""

    @abc.abstractmethod
    def enable(self) -> None:
        """Powers the drives."""

    @abc.abstractmethod
    def disable(self) -> None:
        """Switches the drives off (no current flows)."""

    def close(self) -> None:
        """Releases the connection (disables the drives first)."""
        self.disable()


def motor_counts_per_rev(robot: HexapodParams) -> float:
    """Motor encoder counts per joint-side revolution: Hall counts per motor turn times the gear."""
    return robot.sensor.motor_encoder_counts * robot.actuator.gear_ratio


def count_resolution(robot: HexapodParams) -> np.ndarray:
    """Radians per count (36,) of the packed counts (`SensorBuffer.counts`): the joint encoders',
    then the motor encoders' at the joint side."""
    joint = sensors.encoder_resolution(robot.sensor.joint_encoder_counts)
    motor = sensors.encoder_resolution(motor_counts_per_rev(robot))
    return np.repeat(np.array([joint, motor], dtype=np.float64), C.NUM_JOINTS)


def encoder_angles(counts: Any, resolution: Any) -> Any:
    """Packed encoder counts (`SensorBuffer.counts`) to the packed angles of `Readings`: joint
    angles (kinematic), then motor angles (dynamic, joint side), in rad; `resolution` from
    `count_resolution`. NumPy or JAX arrays (the native tick's compiled update traces this)."""
    return counts * resolution
