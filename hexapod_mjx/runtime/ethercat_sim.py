"""``hexapod ecat-sim``: a simulated EtherCAT segment of the robot's two slaves on a raw socket.

It answers EtherCAT frames (EtherType 0x88A4) on a network interface as the two FB1111 slave
controllers would, so that a real master (SOEM through `pysoem`, the `ethercat` backend) can scan,
configure and run it. Written from the public descriptions of the EtherCAT data link layer and
the slave controller's registers, not from any EtherCAT implementation:

* ETG.1000.3 / IEC 61158-3-12 (data link layer service definition) and ETG.1000.4 / IEC 61158-4-12
  (protocol specification): the frame (EtherCAT header: 11-bit length, type 1), the datagram
  (command, index, 32-bit address as position/node + offset or logical, 11-bit length with the
  "more datagrams follow" bit 15, interrupt word, data, working counter), the commands NOP 0,
  APRD 1, APWR 2, APRW 3, FPRD 4, FPWR 5, FPRW 6, BRD 7, BWR 8, BRW 9, LRD 10, LWR 11, LRW 12,
  ARMW 13, FRMW 14, their addressing (auto-increment: the slave that sees position 0 is addressed
  and every slave increments it; broadcast reads OR into the data) and the working counter (+1
  for a successful read, +1 for a write, +2 for the write part of a read-write, per slave);
* Beckhoff's "EtherCAT Slave Controller, Section II: register description" (public hardware
  data sheet of the ET1100/ET1200 class): type/revision 0x0000-0x0003, FMMU and SM counts
  0x0004-0x0005, RAM size 0x0006, port descriptor 0x0007, ESC features 0x0008, station address
  0x0010 and alias 0x0012, DL control 0x0100 and DL status 0x0110 (per port: link bit 4+n; loop
  closed bit 8+2n; communication established bit 9+2n), AL control 0x0120, AL status 0x0130 (state
  in bits 0-3, error indicator bit 4), AL status code 0x0134, watchdog 0x0400-0x0443, SII EEPROM
  interface 0x0500-0x050F (control/status 0x0502: command in bits 8-10, 1 = read; bit 6 = 8-byte
  reads; busy bit 15; word address 0x0504; data 0x0508), FMMUs 0x0600 + 16 n (logical start,
  length, start/stop bit, physical start, type: bit 0 read, bit 1 write, activate 0x060C), sync
  managers 0x0800 + 8 n (start, length, control, status, activate bit 0), process RAM from 0x1000;
* ETG.1000.6 (application layer): the AL state machine INIT 1, PRE-OP 2, BOOT 3, SAFE-OP 4, OP 8,
  its allowed transitions and AL status codes (0x0011 invalid requested state change, 0x0012
  unknown requested state, 0x001A synchronization error, 0x001B sync manager watchdog, 0x001D
  invalid output configuration, 0x001E invalid input configuration); ETG.2010 for the SII
  contents (`ethercat_layout.sii_image`).

The process image is backed by the same C MuJoCo robot as ``hexapod hw-sim`` (`MujocoHardware`:
motor model, delay, quantized noisy sensors). Lockstep, as hw-sim: each process-data frame whose
control word carries a new master toggle applies its currents for one control period and the
same frame returns the sensors after it (a frame with the old toggle steps nothing, so the
master's bring-up frames leave the robot at its start). Outputs count (and drive the robot) only
in OP; inputs are readable in SAFE-OP and OP. The motion slave's SM watchdog (100 ms, the ESC's
default) drops it to SAFE-OP with code 0x001B when no new command arrives while its drives are on.

Faults (`FAULTS`, injected from a given sample on) are documented in `Segment`.

The cyclic path (one LRW per control period in OP) does little beyond the robot's step: each ESC
keeps the windows of its FMMUs per logical datagram until its FMMU registers are written again,
and the firmware packs and unpacks the process image through views precompiled from the layout
(`Segment._compile_process_image`); the bytes on the wire are those of the per-entry description.
"""

from __future__ import annotations

import socket
import struct
import sys
import time
from typing import NamedTuple, TextIO

import numpy as np

from hexapod_mjx.params import HexapodParams
from hexapod_mjx.runtime.ethercat_layout import Layout, Slave, load_layout, sii_image
from hexapod_mjx.runtime.hardware import SensorBuffer

ETHERTYPE = 0x88A4
NOP, APRD, APWR, APRW, FPRD, FPWR, FPRW, BRD, BWR, BRW, LRD, LWR, LRW, ARMW, FRMW = range(15)
READS = {APRD, APRW, FPRD, FPRW, BRD, BRW, LRD, LRW, ARMW, FRMW}
WRITES = {APWR, APRW, FPWR, FPRW, BWR, BRW, LWR, LRW, ARMW, FRMW}
LOGICAL = {LRD, LWR, LRW}
INIT, PREOP, BOOT, SAFEOP, OP = 1, 2, 3, 4, 8
ERROR_FLAG = 0x10
REG_STATION, REG_DL_STATUS, REG_AL_CONTROL, REG_AL_STATUS, REG_AL_CODE = (
    0x0010,
    0x0110,
    0x0120,
    0x0130,
    0x0134,
)
REG_EEPROM_CONTROL, REG_EEPROM_ADDRESS, REG_EEPROM_DATA = 0x0502, 0x0504, 0x0508
REG_FMMU, REG_SM = 0x0600, 0x0800
MEMORY = 0x2000  # registers 0x0000-0x0FFF, process RAM 0x1000-0x1FFF (8 KiB of an ET1100)
# Writable register ranges (others are read-only; a write to them still counts, as on an ESC).
WRITABLE = (
    (0x0010, 0x0014),
    (0x0100, 0x0104),
    (0x0120, 0x0122),
    (0x0200, 0x0204),
    (0x0300, 0x0314),
    (0x0400, 0x0444),
    (0x0500, 0x0510),
    (0x0600, 0x0700),
    (0x0800, 0x0880),
    (0x0900, 0x0A00),
    (0x0981, 0x0982),
    (0x1000, MEMORY),
)
AL_INVALID_CHANGE, AL_UNKNOWN_STATE, AL_SYNC_ERROR, AL_SM_WATCHDOG = 0x0011, 0x0012, 0x001A, 0x001B
AL_INVALID_OUTPUTS, AL_INVALID_INPUTS = 0x001D, 0x001E
SM_WATCHDOG_S = 0.1
WATCHDOG_SAMPLES = 3  # the motion firmware's master watchdog: samples without a new master toggle
WATCHDOG_EXPIRED = 0x0004  # the motion slave's status bit `master_watchdog_expired`
# The int16 inputs that the firmware saturates, (slave, entry = SensorBuffer field, scaled): the
# IMU's values in units of the layout's scale, the joint encoders' counts as they are.
SATURATED = (
    ("imu", "gyro", True),
    ("imu", "accelerometer", True),
    ("imu", "roll_pitch", True),
    ("motion", "joint_counts", False),
)
INT16_MIN, INT16_MAX = -32768, 32767
FAULTS = (
    "none",
    "lost-frames",
    "wrong-wkc",
    "safe-op",
    "al-error",
    "cable",
    "wrong-product",
    "stale-toggle",
    "stale-watchdog",
)
_WRITABLE = np.zeros(MEMORY, bool)
for _lo, _hi in WRITABLE:
    _WRITABLE[_lo:_hi] = True
_ALLOWED = {  # (from, to) AL transitions a slave accepts (ETG.1000.6 state machine), besides -> INIT
    (INIT, PREOP),
    (PREOP, SAFEOP),
    (SAFEOP, OP),
    (OP, SAFEOP),
    (OP, PREOP),
    (SAFEOP, PREOP),
    (INIT, INIT),
    (PREOP, PREOP),
    (SAFEOP, SAFEOP),
    (OP, OP),
}
# Precompiled layouts (ETG.1000.4; EtherCAT is little-endian, the Ethernet header big-endian): the
# EtherType; an FMMU's registers (logical start, length, start bit, stop bit, physical start,
# physical start bit, type, activate); a datagram header's command byte and its length word (at +0
# and +6); a word (working counter, header) and a double word (logical address).
_ETHERTYPE = struct.Struct(">H")
_FMMU = struct.Struct("<IHBBHBBB")
_U16, _U32 = struct.Struct("<H"), struct.Struct("<I")
_COMMAND_LENGTH = struct.Struct("<B5xH")


class Esc:
    """One slave controller: its register and RAM space, SII EEPROM and AL state machine."""

    def __init__(self, slave: Slave, product_code: int | None = None, ports: int = 1) -> None:
        self.slave = slave
        self.mem = bytearray(MEMORY)
        self.eeprom = sii_image(slave, product_code)
        m = self.mem
        m[0x0000], m[0x0001], m[0x0004], m[0x0005], m[0x0006], m[0x0007] = 0x11, 0x00, 8, 8, 8, 0x0F
        struct.pack_into("<H", m, 0x0002, 0x0002)  # build
        struct.pack_into("<H", m, 0x0008, 0x0000)  # ESC features: no distributed clocks
        # DL status: port 0 (to the master) link and communication; port 1 too if a slave follows;
        # the loops of the unused ports closed
        status = 0x0010 | 0x0200
        status |= 0x0020 | 0x0800 if ports > 1 else 0x0400
        struct.pack_into("<H", m, REG_DL_STATUS, status | 0x1000 | 0x4000)
        struct.pack_into("<H", m, REG_AL_STATUS, INIT)
        struct.pack_into("<H", m, REG_EEPROM_CONTROL, 0x0040)  # 8-byte reads
        struct.pack_into("<H", m, 0x0400, 2498)  # watchdog divider: 100 us
        struct.pack_into("<H", m, 0x0420, 1000)  # SM watchdog: 100 ms
        self.outputs_valid = False
        self._fmmus: list[tuple[int, int, int, int]] | None = None  # the active FMMUs, parsed once
        # per (logical address, length) of a datagram: the FMMU windows it hits (`_windows`)
        self._windows_of: dict[tuple[int, int], tuple[tuple[int, int, int, int, int], ...]] = {}

    # --- registers
    def u16(self, address: int) -> int:
        return struct.unpack_from("<H", self.mem, address)[0]

    @property
    def station(self) -> int:
        return self.u16(REG_STATION)

    @property
    def state(self) -> int:
        return self.mem[REG_AL_STATUS] & 0x0F

    def set_state(self, state: int, code: int = 0) -> None:
        """Sets AL status (with the error indicator and status code when `code` is not 0)."""
        struct.pack_into("<H", self.mem, REG_AL_STATUS, state | (ERROR_FLAG if code else 0))
        struct.pack_into("<H", self.mem, REG_AL_CODE, code)

    def read(self, address: int, n: int) -> bytes | None:
        """`n` bytes from `address`, None outside the ESC's memory (no working counter)."""
        if address + n > MEMORY:
            return None
        return bytes(self.mem[address : address + n])

    def write(self, address: int, data: bytes) -> bool:
        """Writes the writable bytes of `data` at `address` and runs the side effects."""
        n = len(data)
        if address + n > MEMORY:
            return False
        mask = _WRITABLE[address : address + n]
        if mask.all():
            self.mem[address : address + n] = data
        else:
            for k in np.flatnonzero(mask):
                self.mem[address + k] = data[k]
        if address < REG_FMMU + 0x100 and address + n > REG_FMMU:
            self._fmmus = None  # reconfigured: parsed again by the next logical datagram
            self._windows_of.clear()
        if address < REG_AL_CONTROL + 2 and address + n > REG_AL_CONTROL:
            self._al_control(self.u16(REG_AL_CONTROL))
        if address < REG_EEPROM_CONTROL + 2 and address + n > REG_EEPROM_CONTROL:
            self._eeprom_command()
        return True

    def _eeprom_command(self) -> None:
        control = self.u16(REG_EEPROM_CONTROL)
        command = (control >> 8) & 0x07
        status = 0x0040  # idle, 8-byte reads, no error
        if command == 1:  # read 8 bytes from the word address
            word = struct.unpack_from("<I", self.mem, REG_EEPROM_ADDRESS)[0]
            chunk = self.eeprom[2 * word : 2 * word + 8]
            self.mem[REG_EEPROM_DATA : REG_EEPROM_DATA + 8] = chunk + b"\xff" * (8 - len(chunk))
        elif command not in (0,):  # write and reload: the SII is read-only here
            status |= 0x2000  # error acknowledge / command (NACK)
        struct.pack_into("<H", self.mem, REG_EEPROM_CONTROL, status)

    def _sm(self, n: int) -> tuple[int, int, int]:
        start, length, _control, _status, activate = struct.unpack_from("<HHBBB", self.mem, REG_SM + 8 * n)
        return start, length, activate & 1

    def _pd_config_error(self) -> int:
        for pdo, code in ((self.slave.outputs, AL_INVALID_OUTPUTS), (self.slave.inputs, AL_INVALID_INPUTS)):
            if pdo and self._sm(pdo.sm) != (pdo.sm_address, pdo.size, 1):
                return code
        return 0

    def _al_control(self, control: int) -> None:
        requested, ack = control & 0x0F, bool(control & ERROR_FLAG)
        current = self.state
        if self.mem[REG_AL_STATUS] & ERROR_FLAG and not ack and requested != INIT:
            return  # an error stays until the master acknowledges it
        if requested not in (INIT, PREOP, BOOT, SAFEOP, OP):
            self.set_state(current, AL_UNKNOWN_STATE)
        elif requested == INIT:
            self.set_state(INIT)
        elif (current, requested) not in _ALLOWED:
            self.set_state(current, AL_INVALID_CHANGE)
        elif requested in (SAFEOP, OP) and self._pd_config_error():
            self.set_state(PREOP if current == PREOP else current, self._pd_config_error())
        else:
            self.set_state(requested)
        if self.state != OP:
            self.outputs_valid = False

    # --- process data through the FMMUs
    def _active_fmmus(self) -> list[tuple[int, int, int, int]]:
        """(logical start, length, physical start, type) of each activated FMMU (registers 0x0600 +
        16 n, activate bit 0 of 0x060C), parsed from the registers once per configuration."""
        if self._fmmus is None:
            self._fmmus = []
            for k in range(self.mem[0x0004]):
                fmmu = _FMMU.unpack_from(self.mem, REG_FMMU + 16 * k)
                start, length, _sb, _eb, phys, _pb, kind, active = fmmu
                if active & 1 and length:
                    self._fmmus.append((start, length, phys, kind))
        return self._fmmus

    def _windows(self, address: int, n: int) -> tuple[tuple[int, int, int, int, int], ...]:
        """The FMMU windows that a logical datagram of `n` bytes at `address` hits, in FMMU order:
        (first, last + 1 byte in the datagram's data, physical first, last + 1, FMMU type). Cached
        per (address, length) while the FMMU configuration stands (a master sends the same cyclic
        datagram each period): `write` to the FMMU registers drops the cache."""
        key = (address, n)
        windows = self._windows_of.get(key)
        if windows is None:
            found = []
            for start, length, phys, kind in self._active_fmmus():
                lo, hi = max(address, start), min(address + n, start + length)
                if lo < hi:
                    p = phys + lo - start
                    found.append((lo - address, hi - address, p, p + hi - lo, kind))
            windows = tuple(found)
            if len(self._windows_of) >= 64:  # a master probing many windows: keep the cache small
                self._windows_of.clear()
            self._windows_of[key] = windows
        return windows

    def logical(self, command: int, address: int, data: bytearray) -> int:
        """Applies the active FMMUs to a logical datagram (LRD, LWR, LRW); the working-counter
        increment: +1 when any window was read, +1 (LWR) or +2 (LRW) when any was written.

        FMMU type bit 0 maps a read (inputs, in SAFE-OP and OP), bit 1 a write (outputs, in OP
        only); in a window of both the write carries what the read put there."""
        state = self.mem[REG_AL_STATUS] & 0x0F
        may_read = command in (LRD, LRW) and state in (SAFEOP, OP)
        may_write = command in (LWR, LRW) and state == OP
        read = write = False
        mem = self.mem
        for lo, hi, p, q, kind in self._windows(address, len(data)):
            if kind & 1 and may_read:
                data[lo:hi] = mem[p:q]
                read = True
            if kind & 2 and may_write:
                mem[p:q] = data[lo:hi]
                write = True
        return int(read) + (2 if command == LRW else 1) * int(write)

    def write_outputs(self, address: int, frame: bytes | bytearray, at: int, n: int) -> None:
        """The write part alone of a logical datagram (LWR, LRW) of `n` bytes at `address`, its data
        at `at` in `frame`: the outputs that reach the firmware before it samples (in OP only, as
        `logical` writes them); the frame stays as it is."""
        if self.mem[REG_AL_STATUS] & 0x0F != OP:
            return
        mem = self.mem
        for lo, hi, p, q, kind in self._windows(address, n):
            if kind & 2:
                mem[p:q] = frame[at + lo : at + hi]


class Datagram(NamedTuple):
    offset: int  # of the command byte in the frame
    command: int
    length: int


def parse(frame: bytes | bytearray) -> list[Datagram]:
    """The datagrams of an EtherCAT frame (empty when it is none)."""
    if len(frame) < 16 or _ETHERTYPE.unpack_from(frame, 12)[0] != ETHERTYPE:
        return []
    header = _U16.unpack_from(frame, 14)[0]
    if header >> 12 != 1:
        return []
    limit = min(16 + (header & 0x07FF), len(frame))
    out, offset = [], 16
    while offset + 12 <= limit:
        command, length_word = _COMMAND_LENGTH.unpack_from(frame, offset)
        length = length_word & 0x07FF
        if offset + 10 + length + 2 > len(frame):
            break
        out.append(Datagram(offset, command, length))
        offset += 10 + length + 2
        if not length_word & 0x8000:
            break
    return out


class Segment:
    """The two slaves in bus order, their firmware, and the robot behind them.

    Faults (`fault`, from sample `fault_at` on; samples are the robot's control periods):

    * ``lost-frames``: `fault_count` consecutive process-data frames go unanswered, then the
      segment answers again;
    * ``wrong-wkc``: the IMU slave stops counting its process-data read (working counter one low)
      while its AL state stays OP;
    * ``safe-op``: the motion slave drops to SAFE-OP (no error);
    * ``al-error``: the motion slave drops to SAFE-OP with the error indicator and AL status code
      0x001A (synchronization error);
    * ``cable``: no frame is answered any more (the cable to the first slave pulled);
    * ``wrong-product``: the motion slave's SII carries another product code from the start;
    * ``stale-toggle``: the motion slave's firmware stops sampling: its inputs and status toggle
      freeze while the slave controller answers frames as before;
    * ``stale-watchdog``: the motion slave's firmware sees the master's watchdog toggle (control
      word bit 15) frozen, as a stuck control word would show it, while it goes on sampling; after
      `WATCHDOG_SAMPLES` samples without a new toggle its master watchdog expires: drives off for
      good, status bit 2 (``master_watchdog_expired``) set.
    """

    def __init__(
        self,
        robot: HexapodParams,
        layout: Layout | None = None,
        seed: int = 0,
        fault: str = "none",
        fault_at: int = 0,
        fault_count: int = 1,
    ) -> None:
        if fault not in FAULTS:
            raise ValueError(f"ecat-sim fault {fault!r}; allowed: {', '.join(FAULTS)}")
        self.layout = layout or load_layout()
        self.fault, self.fault_at, self.fault_count = fault, fault_at, fault_count
        imu, motion = self.layout.slaves
        self.imu = Esc(imu, ports=2)
        wrong = motion.product_code + 0x100 if fault == "wrong-product" else None
        self.motion = Esc(motion, product_code=wrong)
        self.escs = (self.imu, self.motion)
        # here, not at the top: `FAULTS` and the frame handling import without mujoco (the parser
        # of ``hexapod ecat-sim`` reads FAULTS, and mujoco must load after MUJOCO_GL is set)
        from hexapod_mjx.runtime.mujoco_backend import MujocoHardware

        self.sim = MujocoHardware(robot, seed=seed)
        self.sim.open()
        self.sensors = SensorBuffer()
        self.imu_in = np.zeros((), imu.inputs.dtype)
        self.motion_in = np.zeros((), motion.inputs.dtype)
        self.scale = {e.name: e.scale for s in (imu, motion) for e in s.inputs.entries}
        self.current_scale = motion.outputs.entry("current").scale
        self._compile_process_image()
        self.sample = 0
        self.toggle = 0
        self.master_toggle: int | None = None
        self.last_command = time.monotonic()
        self.truth = [self.sim.data.qpos[:7].copy()]
        self.counters = {"frames": 0, "process_frames": 0, "dropped": 0, "steps": 0}
        self.dropped_pd = 0
        self.injected = False
        self.watchdog_expired = False
        self.watchdog_seen: int | None = None  # the master toggle the firmware's watchdog last saw
        self.watchdog_stale = 0
        self._sample_inputs()

    def _compile_process_image(self) -> None:
        """Precompiles the layout's process image once (ETG.1000.6 PDO mapping; the PDOs are fixed),
        so that a cycle packs and unpacks it without per-entry lookups:

        * views of each input image's fields, filled in place each sample and copied into the
          slave's input RAM in one piece (`_input_images`);
        * the int16 entries the firmware saturates (`SATURATED`) as one vector: their sensor
          values, the scale of each element, the int16 bounds and the slice of each entry;
        * the RAM addresses of the motion outputs' control word and currents."""
        self._imu_fields = {name: self.imu_in[name] for name in self.imu_in.dtype.names}
        self._motion_fields = {name: self.motion_in[name] for name in self.motion_in.dtype.names}
        self._input_images = tuple(
            (esc, esc.slave.inputs.sm_address, np.frombuffer(image, np.uint8).data)
            for esc, image in ((self.imu, self.imu_in), (self.motion, self.motion_in))
        )
        self._imu_fields["battery_voltage"][...] = 29600  # 8 cells x 3.7 V, nominal: set once, never changes
        fields = {"imu": self._imu_fields, "motion": self._motion_fields}
        entries = [
            (fields[slave][name], self.scale[name] if scaled else 1.0) for slave, name, scaled in SATURATED
        ]
        sizes = [field.size for field, _ in entries]
        n = sum(sizes)
        self._raw = np.zeros(n)
        self._raw_scale = np.repeat([scale for _, scale in entries], sizes)
        self._raw_bounds = np.full(n, float(INT16_MIN)), np.full(n, float(INT16_MAX))
        ends = np.cumsum(sizes)
        self._raw_parts = tuple(
            (field, self._raw[end - size : end])
            for (field, _), size, end in zip(entries, sizes, ends, strict=True)
        )
        # the SensorBuffer's arrays (`MujocoHardware.read` fills them in place), in `SATURATED` order
        self._raw_sources = tuple(getattr(self.sensors, name) for _, name, _ in SATURATED)
        outputs = self.motion.slave.outputs
        current, current_offset = outputs.dtype.fields["current"][:2]
        control, control_offset = outputs.dtype.fields["control"][:2]
        self._current_at, self._current_raw = outputs.sm_address + current_offset, current.base
        self._current = np.zeros(current.shape)  # the commanded currents (A)
        self._control_at = outputs.sm_address + control_offset
        self._control = struct.Struct("<" + control.char)  # the control word's type, little-endian

    # --- firmware
    def _faulted(self, kind: str) -> bool:
        return self.fault == kind and self.sample >= self.fault_at

    def _sample_inputs(self) -> None:
        """Reads the robot's sensors into both slaves' input RAM, toggling their status bit."""
        if self._faulted("stale-toggle"):
            return
        s = self.sensors
        self.sim.read(s)
        self.toggle ^= 1
        t = self.toggle << 15
        raw = self._raw  # raw = round(value / scale) (NumPy's round: half to even), saturated to int16
        np.concatenate(self._raw_sources, out=raw)
        np.divide(raw, self._raw_scale, out=raw)
        np.rint(raw, out=raw)
        raw.clip(*self._raw_bounds, out=raw)
        for field, values in self._raw_parts:
            field[...] = values
        self._imu_fields["status"][...] = 0x0001 | t
        m = self._motion_fields
        m["motor_counts"][...] = s.motor_counts
        enabled = int(self.sim.enabled)
        m["drive_status"][...] = enabled
        m["status"][...] = (enabled << 1) | (WATCHDOG_EXPIRED if self.watchdog_expired else 0) | t
        m["sample"][...] = self.sample & 0xFFFF
        for esc, address, image in self._input_images:
            esc.mem[address : address + len(image)] = image

    def firmware(self) -> None:
        """The motion slave's application after the outputs of a frame arrived."""
        esc = self.motion
        if self._faulted("safe-op") and not self.injected:
            esc.set_state(SAFEOP)
            self.injected = True
        if self._faulted("al-error") and not self.injected:
            esc.set_state(SAFEOP, AL_SYNC_ERROR)
            self.injected = True
        if esc.state != OP:
            self.sim.disable()
            self.master_toggle = None
            return
        control = self._control.unpack_from(esc.mem, self._control_at)[0]
        toggle, enable = control >> 15, bool(control & 1)
        now = time.monotonic()
        if toggle == self.master_toggle or self.master_toggle is None:
            if not enable:
                self.sim.disable()
            if self.master_toggle is None:
                self.master_toggle, self.last_command = toggle, now
            elif self.sim.enabled and now - self.last_command > SM_WATCHDOG_S:
                self.sim.disable()
                esc.set_state(SAFEOP, AL_SM_WATCHDOG)
            return
        self.master_toggle, self.last_command = toggle, now
        if self._watchdog(toggle):
            enable = False
        (self.sim.enable if enable else self.sim.disable)()
        currents = np.frombuffer(esc.mem, self._current_raw, self._current.size, self._current_at)
        self.sim.write(np.multiply(currents, self.current_scale, out=self._current))
        self.sample += 1
        self.counters["steps"] += 1
        self.truth.append(self.sim.data.qpos[:7].copy())
        self._sample_inputs()

    def _watchdog(self, toggle: int) -> bool:
        """The firmware's master watchdog on the toggle of a new command (frozen from the fault on,
        for ``stale-watchdog``); whether it has expired (the drives stay off)."""
        if self._faulted("stale-watchdog") and self.watchdog_seen is not None:
            toggle = self.watchdog_seen
        self.watchdog_stale = self.watchdog_stale + 1 if toggle == self.watchdog_seen else 0
        self.watchdog_seen = toggle
        self.watchdog_expired |= self.watchdog_stale >= WATCHDOG_SAMPLES
        return self.watchdog_expired

    # --- frames
    def _datagram(self, frame: bytearray, d: Datagram) -> None:
        """Answers one datagram in place: its data and working counter (and ADP, for position and
        broadcast addressing) as the frame leaves the last slave."""
        if d.command in LOGICAL:
            self._logical_datagram(frame, d)
        else:
            self._register_datagram(frame, d)

    def _logical_datagram(self, frame: bytearray, d: Datagram) -> None:
        """LRD, LWR, LRW: the 32-bit logical address through each slave's FMMUs, in bus order (the
        second slave sees the data as the first left it)."""
        data_at, n = d.offset + 10, d.length
        address = _U32.unpack_from(frame, d.offset + 2)[0]
        data = bytearray(frame[data_at : data_at + n])
        wkc = _U16.unpack_from(frame, data_at + n)[0]
        wrong_wkc = self._faulted("wrong-wkc")
        for esc in self.escs:
            inc = esc.logical(d.command, address, data)
            if not (wrong_wkc and esc is self.imu):
                wkc += inc
        frame[data_at : data_at + n] = data
        _U16.pack_into(frame, data_at + n, wkc & 0xFFFF)

    def _register_datagram(self, frame: bytearray, d: Datagram) -> None:
        """The physical-memory commands: position (auto-increment), node (configured station
        address) and broadcast addressing, read-multiple-write; NOP and unknown commands pass."""
        o = d.offset
        adp, ado = struct.unpack_from("<HH", frame, o + 2)
        data_at = o + 10
        data = bytearray(frame[data_at : data_at + d.length])
        wkc = struct.unpack_from("<H", frame, data_at + d.length)[0]
        c = d.command
        if c in (APRD, APWR, APRW, ARMW, BRD, BWR, BRW, FPRD, FPWR, FPRW, FRMW):
            auto = c in (APRD, APWR, APRW, ARMW)
            for esc in self.escs:
                if c in (BRD, BWR, BRW):  # every slave, and each increments the position
                    addressed = True
                    adp = (adp + 1) & 0xFFFF
                elif auto:
                    addressed = adp == 0
                    adp = (adp + 1) & 0xFFFF
                else:
                    addressed = adp == esc.station
                if c in (ARMW, FRMW) and not addressed:  # the others write what the addressed one read
                    if esc.write(ado, bytes(data)):
                        wkc += 1
                    continue
                if not addressed:
                    continue
                inc = 0
                if c in READS:
                    got = esc.read(ado, d.length)
                    if got is not None:
                        if c in (BRD, BRW):
                            data[:] = bytes(a | b for a, b in zip(data, got, strict=True))
                        else:
                            data[:] = got
                        inc += 1
                if (
                    c in WRITES
                    and c not in (ARMW, FRMW)
                    and esc.write(
                        ado,
                        bytes(data)
                        if c not in (APRW, FPRW, BRW)
                        else bytes(frame[data_at : data_at + d.length]),
                    )
                ):
                    inc += 2 if c in (APRW, FPRW, BRW) else 1
                wkc += inc
            struct.pack_into("<H", frame, o + 2, adp)
        frame[data_at : data_at + d.length] = data
        struct.pack_into("<H", frame, data_at + d.length, wkc & 0xFFFF)

    def process(self, received: bytes) -> bytes | None:
        """The frame as it returns to the master (None: not answered)."""
        datagrams = parse(received)
        if not datagrams:
            return None
        self.counters["frames"] += 1
        if self._faulted("cable"):
            self.counters["dropped"] += 1
            return None
        frame = bytearray(received)
        logical = [d for d in datagrams if d.command in LOGICAL]
        if logical:  # process data
            self.counters["process_frames"] += 1
            if self._faulted("lost-frames") and self.dropped_pd < self.fault_count:
                self.dropped_pd += 1
                self.counters["dropped"] += 1
                return None
            for d in logical:  # the outputs first: the robot steps, then the inputs go back
                if d.command in (LWR, LRW):
                    address = _U32.unpack_from(received, d.offset + 2)[0]
                    for esc in self.escs:
                        esc.write_outputs(address, received, d.offset + 10, d.length)
            self.firmware()
        for d in datagrams:
            self._datagram(frame, d)
        frame[6] |= 0x02  # the first slave's port 0 marks the returning frame (locally administered)
        return bytes(frame)


PACKET_OUTGOING = 4


def serve(
    ifname: str,
    robot: HexapodParams,
    seed: int = 0,
    fault: str = "none",
    fault_at: int = 0,
    fault_count: int = 1,
    idle_timeout: float = 10.0,
    truth: str | None = None,
    announce: TextIO = sys.stdout,
) -> dict[str, int]:
    """Answers EtherCAT frames on `ifname` until none arrived for `idle_timeout` seconds.

    Prints ``ecat-sim on IFNAME: 2 slaves`` when it listens. `truth`: a .npy file that receives
    the simulated torso pose (x, y, z, qw, qx, qy, qz) of every sample (row = the motion slave's
    sample number), for measuring the walk from outside.

    Raises:
      OSError: the interface cannot be opened for raw frames (needs CAP_NET_RAW).
    """
    segment = Segment(robot, seed=seed, fault=fault, fault_at=fault_at, fault_count=fault_count)
    with socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETHERTYPE)) as sock:
        sock.bind((ifname, ETHERTYPE))
        sock.settimeout(idle_timeout)
        print(f"ecat-sim on {ifname}: {len(segment.escs)} slaves", file=announce, flush=True)
        while True:
            try:
                data, address = sock.recvfrom(2048)
            except TimeoutError:
                break
            if address[2] == PACKET_OUTGOING:
                continue
            reply = segment.process(data)
            if reply is not None:
                sock.send(reply)
    if truth:
        np.save(truth, np.array(segment.truth))
    return segment.counters


def summary_with_truth(controller, records: np.ndarray, truth: np.ndarray, paced: bool = False) -> dict:
    """`loop.summary` of a run on the simulated segment, its walk measured from the segment's
    torso poses (`serve`'s `truth`, row = sample) at each tick's sample (the log's ``sequence``):
    on the bus the runtime sees no simulator truth."""
    from hexapod_mjx.runtime import loop

    n = len(records)
    result = loop.LoopResult(
        ticks=n,
        overruns=int(records["overrun"].sum()),
        compute_ns=records["compute_ns"].copy(),
        period_ns=records["period_ns"].copy(),
        stages=records["stage"].copy(),
        base=truth[np.minimum(records["sequence"], len(truth) - 1)],
        faults=int(np.bitwise_or.reduce(records["faults"])) if n else 0,
    )
    return loop.summary(result, controller, paced)
