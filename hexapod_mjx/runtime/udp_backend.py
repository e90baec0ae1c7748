"""The `udp` backend: the robot behind binary UDP frames (`udp_protocol`), e.g. ``hexapod hw-sim``.

Each `write` sends a command frame with the next sequence number; each `read` waits up to
``receive_timeout`` for a sensor frame acknowledging the last command (lockstep, e.g. a simulator;
for free-running hardware any newer frame) and keeps the newest valid one. A lost, late,
corrupted or out-of-order frame leaves the buffer at the last reading and `read` returns False;
the supervisor's watchdog decides when that has lasted too long. Counters (``received``,
``lost``, ``corrupted``) say what happened on the link.
"""

from __future__ import annotations

import select
import socket
import time

import numpy as np

from hexapod_mjx.runtime import udp_protocol as P
from hexapod_mjx.runtime.hardware import Hardware, HardwareError, SensorBuffer


class UdpHardware(Hardware):
    """Client of a hardware process on UDP.

    Args:
      host, port: the hardware process.
      receive_timeout: longest wait for a sensor frame in `read` (s).
      connect_timeout: longest wait for the first sensor frame in `open` (s).
      lockstep: set the STEP flag (a simulator advances one control period per command).
    """

    name = "udp"

    def __init__(
        self,
        host: str,
        port: int,
        receive_timeout: float = 0.004,
        connect_timeout: float = 5.0,
        lockstep: bool = True,
    ) -> None:
        self.address = (host, port)
        self.receive_timeout = receive_timeout
        self.connect_timeout = connect_timeout
        self.lockstep = lockstep
        self.socket: socket.socket | None = None
        self.command = P.new_frame(P.COMMAND)
        self.sequence = 0
        self.last_sensor_sequence = -1
        self.enabled = False
        self.received = self.lost = self.corrupted = 0
        self.first_frame = SensorBuffer()
        self.primed = False

    def _send(self, flags: int) -> None:
        self.sequence += 1
        self.command["sequence"] = self.sequence
        self.command["flags"] = flags
        try:
            self.socket.send(P.encode(self.command))
        except OSError:  # ICMP port unreachable from an earlier datagram: the peer is gone
            pass

    def _receive(self, out: SensorBuffer, deadline: float) -> bool:
        """Drains the socket until a frame acknowledges the last command or the deadline passes."""
        got = False
        while True:
            wait = max(0.0, deadline - time.monotonic())
            readable, _, _ = select.select([self.socket], [], [], wait if not got else 0.0)
            if not readable:
                return got
            try:
                data = self.socket.recv(2 * P.SENSORS.itemsize)
            except OSError:  # connection refused: nothing is listening any more
                if not got:
                    time.sleep(wait)
                return got
            try:
                frame = P.decode(data, P.SENSORS)
            except P.FrameError:
                self.corrupted += 1
                continue
            if int(frame["sequence"]) <= self.last_sensor_sequence:
                continue  # stale or duplicated
            self.last_sensor_sequence = int(frame["sequence"])
            out.load(frame)
            out.estop = bool(int(frame["flags"]) & P.ESTOP)
            out.sequence = int(frame["sequence"])
            self.received += 1
            # lockstep: fresh = the state after the last command; free-running hardware: any newer frame
            got = got or not self.lockstep or int(frame["ack"]) == self.sequence

    def open(self) -> None:
        """Connects and waits for the first sensor frame (drives disabled)."""
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.connect(self.address)
        self.socket.setblocking(False)
        deadline = time.monotonic() + self.connect_timeout
        while time.monotonic() < deadline:
            self._send(0)
            if self._receive(self.first_frame, min(deadline, time.monotonic() + 0.1)):
                self.primed = True
                return
        raise HardwareError(
            f"udp: no sensor frame from {self.address[0]}:{self.address[1]} "
            f"within {self.connect_timeout} s (is the hardware process running?)"
        )

    def read(self, out: SensorBuffer) -> bool:
        """The newest sensor frame that acknowledges the last command; False if none came in time."""
        if self.primed:  # the frame that answered `open`: the first reading of the loop
            self.primed = False
            out.copy_from(self.first_frame)
            return True
        fresh = self._receive(out, time.monotonic() + self.receive_timeout)
        if not fresh:
            self.lost += 1
        return fresh

    def write(self, current: np.ndarray) -> None:
        """Sends the currents (the drives apply them only while enabled)."""
        self.command["current"] = current
        self._send((P.ENABLE if self.enabled else 0) | (P.STEP if self.lockstep else 0))

    def enable(self) -> None:
        """Drives on from the next command."""
        self.enabled = True

    def disable(self) -> None:
        """Drives off: sends a disable frame at once (no step)."""
        self.enabled = False
        if self.socket is not None:
            self.command["current"] = 0.0
            self._send(0)

    def close(self) -> None:
        """Disables the drives and closes the socket."""
        self.disable()
        if self.socket is not None:
            self.socket.close()
            self.socket = None
