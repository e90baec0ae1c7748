"""The per-tick binary log: sensors, commands, internal state and timing of every tick.

File layout: the magic ``HXTICKLG``, a little-endian uint32 header length, a JSON header (schema,
the record's NumPy dtype, control dt, backend, bundle manifest hash), then one fixed-size record
per tick (`RECORD`, packed little-endian). `read_log` returns the header and all records as a
NumPy structured array; the `replay` backend feeds its sensor fields back to the controller.
Safety events go, one JSON object a line, to the companion ``<log>.events.jsonl`` as they happen.
"""

from __future__ import annotations

import json
import os
import struct
from typing import Any

import numpy as np

from hexapod_mjx import constants as C

MAGIC = b"HXTICKLG"
SCHEMA = 1
N = C.NUM_JOINTS
RECORD = np.dtype(
    [
        ("tick", "<u8"),
        ("stage", "u1"),
        ("fresh", "?"),
        ("estop", "?"),
        ("clamped", "?"),
        ("action_clipped", "?"),
        ("overrun", "?"),
        ("faults", "<u4"),
        ("sequence", "<u8"),
        ("joint_counts", "<i4", (N,)),
        ("motor_counts", "<i4", (N,)),
        ("gyro", "<f8", (3,)),
        ("accelerometer", "<f8", (3,)),
        ("roll_pitch", "<f8", (2,)),
        ("base_truth", "<f8", (7,)),
        ("controller_current", "<f8", (N,)),
        ("command", "<f8", (N,)),
        ("action", "<f8", (2 * N,)),
        ("height", "<f8"),
        ("contact", "<f8", (C.NUM_LEGS,)),
        ("stance_weight", "<f8", (C.NUM_LEGS,)),
        ("gait_phase", "<f8"),
        ("compute_ns", "<i8"),
        ("period_ns", "<i8"),
    ]
)


def events_path(path: str | os.PathLike) -> str:
    """The companion file of a log that holds its safety events."""
    return f"{os.fspath(path)}.events.jsonl"


class TickLog:
    """Writes the log; fill `record` each tick, then call `write`.

    Args:
      path: the log file (its events file is `events_path(path)`).
      header: JSON-ready metadata (the dtype and schema are added).
    """

    def __init__(self, path: str | os.PathLike, header: dict[str, Any]) -> None:
        self.record = np.zeros((), RECORD)
        meta = {**header, "schema": SCHEMA, "record": RECORD.descr}
        text = json.dumps(meta).encode("utf-8")
        self.file = open(path, "wb")  # noqa: SIM115 (closed by close())
        self.file.write(MAGIC + struct.pack("<I", len(text)) + text)
        self.events = open(events_path(path), "w", encoding="utf-8")  # noqa: SIM115

    def write(self) -> None:
        """Appends the current `record` (buffered)."""
        self.file.write(self.record.tobytes())

    def event(self, doc: dict[str, Any]) -> None:
        """Appends a safety event to the events file, flushed at once."""
        self.events.write(json.dumps(doc) + "\n")
        self.events.flush()

    def close(self) -> None:
        """Flushes and closes both files."""
        self.file.close()
        self.events.close()


def read_log(path: str | os.PathLike) -> tuple[dict[str, Any], np.ndarray]:
    """Reads a log: (header, records); refuses a file that is not one or has a partial record."""
    data = open(path, "rb").read() if os.path.exists(path) else b""
    if data[: len(MAGIC)] != MAGIC:
        raise ValueError(f"{path}: not a hexapod-mjx tick log (magic {MAGIC!r} missing)")
    try:
        (length,) = struct.unpack_from("<I", data, len(MAGIC))
        start = len(MAGIC) + 4 + length
        header = json.loads(data[len(MAGIC) + 4 : start].decode("utf-8"))
        schema = header.get("schema")
    except (struct.error, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
        raise ValueError(f"{path}: not a hexapod-mjx tick log (its header does not read)") from None
    if schema != SCHEMA:
        raise ValueError(f"{path}: log schema {schema!r}; this version reads {SCHEMA}")
    try:
        dtype = np.dtype([tuple(f) if len(f) == 2 else (f[0], f[1], tuple(f[2])) for f in header["record"]])
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"{path}: the header's record layout does not read") from None
    if dtype != RECORD:
        raise ValueError(f"{path}: the record layout differs from this version's")
    body = len(data) - start
    if body % RECORD.itemsize:
        raise ValueError(f"{path}: {body % RECORD.itemsize} trailing bytes (a partial record)")
    return header, np.frombuffer(data, RECORD, offset=start)


def read_events(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The safety events of a log."""
    with open(events_path(path), encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]
