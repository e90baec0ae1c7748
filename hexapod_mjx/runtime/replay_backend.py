"""The `replay` backend: a recorded tick log played back as the hardware.

Each `read` returns the next logged sensor frame with its recorded freshness; `write` records the
command so a replay can be compared with the original bit for bit (the determinism check).
"""

from __future__ import annotations

import os

import numpy as np

from hexapod_mjx.runtime.hardware import Hardware, HardwareError, SensorBuffer
from hexapod_mjx.runtime.tick_log import read_log


class EndOfLogError(HardwareError):
    """The replayed log has no more ticks (the normal end of a replay)."""


class ReplayHardware(Hardware):
    """Plays back the sensor frames of a tick log.

    Args:
      path: the log (`hexapod run --log FILE` wrote it).
    """

    name = "replay"

    def __init__(self, path: str | os.PathLike) -> None:
        self.header, self.records = read_log(path)
        self.index = 0
        self.commands = np.zeros((len(self.records), self.records.dtype["command"].shape[0]))
        self.written = 0

    def open(self) -> None:
        """Starts at the first logged tick."""
        self.index = 0
        self.written = 0

    def read(self, out: SensorBuffer) -> bool:
        """The next logged frame."""
        if self.index >= len(self.records):
            raise EndOfLogError(f"replay: the log ends after {len(self.records)} ticks")
        r = self.records[self.index]
        out.load(r)
        out.estop = bool(r["estop"])
        out.sequence = int(r["sequence"])
        self.index += 1
        return bool(r["fresh"])

    def write(self, current: np.ndarray) -> None:
        """Keeps the command of this tick."""
        self.commands[self.written] = current
        self.written += 1

    def enable(self) -> None:
        """Nothing to power."""

    def disable(self) -> None:
        """Nothing to power."""
