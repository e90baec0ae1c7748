"""Binary UDP frames between the runtime and a hardware process (`udp_backend`, `hw_sim`).

Two fixed-size little-endian frames, each: 4-byte magic, uint16 protocol version, uint16 flags,
uint32 sequence number, the payload, and a CRC-32 (zlib) of everything before it.

* command (runtime -> hardware, ``HXCM``): flags ENABLE (drives on) and STEP (lockstep: advance a
  simulator by one control period), the 18 motor currents (A, float64);
* sensors (hardware -> runtime, ``HXSN``): flags ESTOP, ENABLED; ``ack`` = the sequence of the
  last command applied; joint and motor encoder counts (int32), gyro, accelerometer, roll/pitch
  and the simulated torso pose (NaN on hardware).

`decode` refuses a frame of the wrong size, magic, version or checksum with `FrameError`.
"""

from __future__ import annotations

import zlib

import numpy as np

from hexapod_mjx import constants as C

VERSION = 1
COMMAND_MAGIC = b"HXCM"
SENSOR_MAGIC = b"HXSN"
ENABLE, STEP = 1, 2  # command flags
ESTOP, ENABLED = 1, 2  # sensor flags
_HEADER = [("magic", "S4"), ("version", "<u2"), ("flags", "<u2"), ("sequence", "<u4")]
COMMAND = np.dtype([*_HEADER, ("current", "<f8", (C.NUM_JOINTS,)), ("crc", "<u4")])
SENSORS = np.dtype(
    [
        *_HEADER,
        ("ack", "<u4"),
        ("joint_counts", "<i4", (C.NUM_JOINTS,)),
        ("motor_counts", "<i4", (C.NUM_JOINTS,)),
        ("gyro", "<f8", (3,)),
        ("accelerometer", "<f8", (3,)),
        ("roll_pitch", "<f8", (2,)),
        ("base_truth", "<f8", (7,)),
        ("crc", "<u4"),
    ]
)


class FrameError(ValueError):
    """A received datagram is not a valid frame."""


def new_frame(dtype: np.dtype) -> np.ndarray:
    """A zeroed frame record with its magic and version set."""
    frame = np.zeros((), dtype)
    frame["magic"] = COMMAND_MAGIC if dtype == COMMAND else SENSOR_MAGIC
    frame["version"] = VERSION
    return frame


def encode(frame: np.ndarray) -> bytes:
    """The datagram of a frame, CRC-32 filled in."""
    body = frame.tobytes()[:-4]
    frame["crc"] = zlib.crc32(body)
    return frame.tobytes()


def decode(data: bytes, dtype: np.dtype) -> np.ndarray:
    """A received datagram as a frame record (a copy).

    Raises:
      FrameError: naming what is wrong (size, magic, version, checksum).
    """
    magic = COMMAND_MAGIC if dtype == COMMAND else SENSOR_MAGIC
    if len(data) != dtype.itemsize:
        raise FrameError(f"frame of {len(data)} bytes; a {magic.decode()} frame has {dtype.itemsize}")
    frame = np.frombuffer(data, dtype)[0].copy()
    if frame["magic"] != magic:
        raise FrameError(f"magic {bytes(frame['magic'])!r}; expected {magic!r}")
    if frame["version"] != VERSION:
        raise FrameError(f"protocol version {int(frame['version'])}; this runtime speaks {VERSION}")
    crc = zlib.crc32(data[:-4])
    if crc != int(frame["crc"]):
        raise FrameError(f"checksum {int(frame['crc']):#010x} != computed {crc:#010x} (corrupted frame)")
    return frame
