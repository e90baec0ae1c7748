"""The `ethercat` backend: the robot's two FB1111 slaves through SOEM (`pysoem`), as on the thesis's robot.

`open` brings the bus up as a master does: ``config_init`` scans the segment and reads each
slave's SII; the identity of every slave (vendor ID, product code, revision) and its process-data
sizes are checked against the layout (`ethercat_layout`, the file whose hash the bundle's
``interface.json`` records); ``config_map`` maps the process data and requests SAFE-OP; then
PRE-OP -> SAFE-OP -> OP, each within `transition_timeout`. A bus that fails there (wrong or
missing slave, a slave stuck in a state) does not reach OP: the refusal is raised by the first
`read`, so the supervisor logs it as a HARDWARE fault with the cause and the run exits 3 with the
drives never enabled (an interface that cannot be opened, or a segment without slaves, is
refused by `open` itself).

Each tick exchanges one frame: `write` puts the currents (int16 mA), the enable bit and a flipped
master toggle into the outputs and sends the process data (one LRW); `read` receives that frame
and decodes the inputs. Checked every tick:

* the working counter equals SOEM's expected one; when it is not, the AL state of each slave is
  read (outside the cycle: the run is over) to name the slave, its state and AL status code;
* a frame not answered within `receive_timeout` is lost: `read` returns False (the last reading
  stays); more than `LOST_FRAMES_TOLERATED` in a row is a fault (and when not a single slave
  answers a state read either, the cause is named as the link: cable pulled or segment down);
* the motion slave's status toggle must flip with each sample: a frame with the old toggle is not
  fresh, and more than `STALE_TOGGLE_TOLERATED` in a row is a fault (its firmware stopped);
* the motion slave's status bit ``master_watchdog_expired``: its firmware saw the control word's
  watchdog toggle stale and switched the drives off, a fault.

Every fault raises `HardwareError` once with its cause; the loop's supervisor then disables the
drives (the control word's enable bit cleared, zero current) and ends the run.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from hexapod_mjx.runtime.ethercat_layout import Layout, load_layout
from hexapod_mjx.runtime.hardware import Hardware, HardwareError, SensorBuffer

SCAN_ATTEMPTS = 3
LOST_FRAMES_TOLERATED = 2  # consecutive unanswered frames bridged by the last reading
STALE_TOGGLE_TOLERATED = 2  # consecutive frames without a new sample
INIT, PREOP, SAFEOP, OP = 1, 2, 4, 8
STATE_NAMES = {0: "NONE", 1: "INIT", 2: "PRE-OP", 3: "BOOT", 4: "SAFE-OP", 8: "OP"}
ENABLE, TOGGLE = 0x0001, 0x8000


def state_name(state: int) -> str:
    """AL state as text, with the error indicator."""
    name = STATE_NAMES.get(state & 0x0F, f"state {state & 0x0F:#x}")
    return name + (" + ERROR" if state & 0x10 else "")


class EthercatHardware(Hardware):
    """SOEM master of the robot's segment on one network interface.

    Args:
      ifname: the network interface the segment is on (raw frames: root or CAP_NET_RAW).
      layout: the expected slaves and process data (default: the shipped layout).
      expected_sha256: the layout hash the bundle's interface records; a different one is refused.
      receive_timeout: longest wait for the returning frame in `read` (s).
      transition_timeout: longest wait for each AL state transition in `open` (s).
    """

    name = "ethercat"

    def __init__(
        self,
        ifname: str,
        layout: Layout | None = None,
        expected_sha256: str | None = None,
        receive_timeout: float = 0.002,
        transition_timeout: float = 2.0,
    ) -> None:
        self.ifname = ifname
        self.layout = layout or load_layout()
        if expected_sha256 is not None and expected_sha256 != self.layout.sha256:
            raise ValueError(
                f"ethercat: the bundle's interface expects process-data layout sha256 "
                f"{expected_sha256[:16]}..., "
                f"this runtime's {self.layout.name} v{self.layout.version} is {self.layout.sha256[:16]}... "
                "(re-export the bundle or use its layout)"
            )
        self.receive_timeout_us = max(1, int(round(receive_timeout * 1e6)))
        self.transition_timeout_us = int(round(transition_timeout * 1e6))
        self.master: Any = None
        self.refused: str | None = None
        self.fault: str | None = None
        self.enabled = False
        self.toggle = 0
        self.pending = False
        self.last_toggle = -1
        self.lost_in_row = self.stale_in_row = 0
        self.received = self.lost = self.stale = 0
        self.round_trip_ns = np.zeros(0, np.int64)  # `record_round_trips` sizes it
        self._sent_ns = 0
        self._sample = -1
        imu, motion = self.layout.slaves
        self._imu, self._motion = imu, motion
        self._out = np.zeros((), motion.outputs.dtype)
        self._current_scale = motion.outputs.entry("current").scale
        self._imu_scale = {e.name: e.scale for e in imu.inputs.entries}
        status_bits = motion.inputs.entry("status").bits
        self._estop_bit = 1 << status_bits["estop"]
        self._watchdog_bit = 1 << status_bits["master_watchdog_expired"]

    def record_round_trips(self, frames: int) -> None:
        """Keeps the send-to-receive time of the next `frames` received frames in `round_trip_ns`."""
        self.round_trip_ns = np.zeros(frames, np.int64)

    # --- bring-up
    def _slave_states(self) -> str:
        self.master.read_state()
        return ", ".join(
            f"slave {k + 1} ({s.name}) {state_name(s.state)}"
            + (f" AL status code {s.al_status:#06x} ({self._al_text(s.al_status)})" if s.al_status else "")
            for k, s in enumerate(self.master.slaves)
        )

    @staticmethod
    def _al_text(code: int) -> str:
        import pysoem

        return pysoem.al_status_code_to_string(code)

    def _check_identity(self) -> str | None:
        found = self.master.slaves
        if len(found) != len(self.layout.slaves):
            return (
                f"ethercat: {len(found)} slaves on {self.ifname}; the layout expects "
                f"{len(self.layout.slaves)} "
                f"({', '.join(s.name for s in self.layout.slaves)})"
            )
        for slave, expected in zip(found, self.layout.slaves, strict=True):
            for field, got, want in (
                ("vendor ID", slave.man, expected.vendor_id),
                ("product code", slave.id, expected.product_code),
                ("revision", slave.rev, expected.revision),
            ):
                if got != want:
                    return (
                        f"ethercat: slave {expected.position} ({slave.name}) {field} {got:#010x}; the layout "
                        f"expects {want:#010x} ({expected.name}): refusing the bus before OP"
                    )
        return None

    def _check_sizes(self) -> str | None:
        for slave, expected in zip(self.master.slaves, self.layout.slaves, strict=True):
            for what, got, pdo in (
                ("inputs", len(slave.input), expected.inputs),
                ("outputs", len(slave.output), expected.outputs),
            ):
                want = pdo.size if pdo else 0
                if got != want:
                    return (
                        f"ethercat: slave {expected.position} ({expected.name}) maps {got} bytes of {what}; "
                        f"the layout has {want}: refusing the bus before OP"
                    )
        return None

    def _go(self, state: int) -> str | None:
        """Requests `state` of all slaves; the cause when they are not there within the timeout."""
        self.master.state = state
        self.master.write_state()
        return self._wait(state)

    def _wait(self, state: int) -> str | None:
        if self.master.state_check(state, self.transition_timeout_us) == state:
            return None
        return (
            f"ethercat: {state_name(state)} not reached within {self.transition_timeout_us / 1e6:g} s: "
            f"{self._slave_states()}"
        )

    def open(self) -> None:
        """Scans, checks and maps the segment and brings it to OP (drives disabled).

        Raises:
          HardwareError: the interface cannot be opened or no slave answers.
        """
        import pysoem

        self.master = pysoem.Master()
        try:
            self.master.open(self.ifname)
        except ConnectionError as e:
            raise HardwareError(
                f"ethercat: cannot open {self.ifname} for raw frames ({e}; needs root or CAP_NET_RAW)"
            ) from None
        for attempt in range(SCAN_ATTEMPTS):  # a link that just came up may drop the first frames
            if self.master.config_init() > 0:
                break
            time.sleep(0.2 * (attempt + 1))
        else:
            raise HardwareError(
                f"ethercat: no slave answers on {self.ifname} (cable, power, or the wrong interface?)"
            )
        self.refused = self._check_identity() or self._wait(PREOP)
        if self.refused:
            return
        self.master.config_map()
        self.refused = self._check_sizes() or self._wait(SAFEOP)
        if self.refused:
            return
        self._out["control"] = 0
        self._exchange_once()  # valid outputs (drives off) before OP, as slaves expect
        self.master.state = OP
        self.master.write_state()
        deadline = time.monotonic() + self.transition_timeout_us / 1e6
        while time.monotonic() < deadline:
            self._exchange_once()
            if self.master.state_check(OP, 1000) == OP:
                break
        self.refused = self._wait(OP)
        if self.refused:
            return
        self._send()  # the first reading: the state at start, nothing stepped (old toggle)

    def _exchange_once(self) -> int:
        self.master.slaves[self._motion.position - 1].output = self._out.tobytes()
        self.master.send_processdata()
        return self.master.receive_processdata(self.receive_timeout_us)

    def _send(self) -> None:
        self.master.slaves[self._motion.position - 1].output = self._out.tobytes()
        self._sent_ns = time.monotonic_ns()
        self.master.send_processdata()
        self.pending = True

    # --- the cycle
    def _raise(self, cause: str) -> None:
        self.fault = cause
        raise HardwareError(cause)

    def read(self, out: SensorBuffer) -> bool:
        """Receives the frame of the last `write` and decodes the inputs; False when it was lost or
        carried no new sample."""
        if self.refused:
            cause, self.refused = self.refused, None
            self._raise(cause)
        if self.fault or not self.pending:
            return False
        self.pending = False
        wkc = self.master.receive_processdata(self.receive_timeout_us)
        if wkc < 0:  # no frame came back
            self.lost += 1
            self.lost_in_row += 1
            if self.lost_in_row > LOST_FRAMES_TOLERATED:
                if self.master.read_state() == 0:
                    self._raise(
                        f"ethercat: no slave answers on {self.ifname} after {self.lost_in_row} lost frames "
                        "(cable pulled or segment powered down)"
                    )
                self._raise(
                    f"ethercat: {self.lost_in_row} consecutive process-data frames lost "
                    f"(tolerated: {LOST_FRAMES_TOLERATED})"
                )
            return False
        if self.received < len(self.round_trip_ns):
            self.round_trip_ns[self.received] = time.monotonic_ns() - self._sent_ns
        self.lost_in_row = 0
        self.received += 1
        expected = self.master.expected_wkc
        if wkc != expected:
            self._raise(f"ethercat: working counter {wkc}, expected {expected}: {self._slave_states()}")
        imu_in = np.frombuffer(self.master.slaves[0].input, self._imu.inputs.dtype)[0]
        motion_in = np.frombuffer(self.master.slaves[1].input, self._motion.inputs.dtype)[0]
        toggle = int(motion_in["status"]) >> 15
        if toggle == self.last_toggle:
            self.stale += 1
            self.stale_in_row += 1
            if self.stale_in_row > STALE_TOGGLE_TOLERATED:
                self._raise(
                    f"ethercat: slave {self._motion.position} ({self._motion.name}) status toggle stale for "
                    f"{self.stale_in_row} frames (tolerated: {STALE_TOGGLE_TOLERATED}): its firmware stopped "
                    "sampling"
                )
            return False
        self.stale_in_row = 0
        self.last_toggle = toggle
        status = int(motion_in["status"])
        if status & self._watchdog_bit:
            self._raise(
                f"ethercat: slave {self._motion.position} ({self._motion.name}) reports its master watchdog "
                "expired (status bit master_watchdog_expired): it saw the control word's watchdog toggle "
                "stale and switched the drives off"
            )
        out.joint_counts[:] = motion_in["joint_counts"]
        out.motor_counts[:] = motion_in["motor_counts"]
        s = self._imu_scale
        out.gyro[:] = imu_in["gyro"] * s["gyro"]
        out.accelerometer[:] = imu_in["accelerometer"] * s["accelerometer"]
        out.roll_pitch[:] = imu_in["roll_pitch"] * s["roll_pitch"]
        out.estop = bool(status & self._estop_bit)
        sample = int(motion_in["sample"])  # 16-bit on the bus, unwrapped
        self._sample = sample if self._sample < 0 else self._sample + ((sample - self._sample) & 0xFFFF)
        out.sequence = self._sample
        return True

    def write(self, current: np.ndarray) -> None:
        """Sends the currents (applied only while enabled) with a new master toggle."""
        if self.master is None or self.fault or self.refused is not None:
            return
        if self.pending:  # the last frame was never read (a loop that writes twice)
            self.master.receive_processdata(self.receive_timeout_us)
        self.toggle ^= 1
        info = np.iinfo(np.int16)
        self._out["current"] = (
            np.clip(np.round(np.asarray(current) / self._current_scale), info.min, info.max)
            if self.enabled
            else 0
        )
        self._out["control"] = (ENABLE if self.enabled else 0) | (TOGGLE * self.toggle)
        self._send()

    def enable(self) -> None:
        """Drives on from the next command."""
        self.enabled = True

    def disable(self) -> None:
        """Drives off: the enable bit and the currents cleared from the next frame on, and one frame at
        once when the bus is up and no frame is in flight."""
        self.enabled = False
        self._out["current"] = 0
        self._out["control"] = TOGGLE * self.toggle
        if self.master is not None and not self.pending and not self.fault and self.refused is None:
            try:
                self._exchange_once()
            except Exception:  # noqa: BLE001 - never let a last frame keep the drives from going off
                pass

    def close(self) -> None:
        """Disables the drives, requests INIT and closes the interface."""
        self.disable()
        if self.master is not None:
            if self.pending:
                self.master.receive_processdata(self.receive_timeout_us)
                self.pending = False
            self.master.state = INIT
            self.master.write_state()
            self.master.close()
            self.master = None
