"""The udp backend against ``hexapod hw-sim`` in another process: the frames, lockstep equality with
the in-process mujoco backend, 10 % frame loss, and the hardware process killed mid-walk."""

from __future__ import annotations

import numpy as np
import pytest

from hexapod_mjx.runtime import udp_protocol as P
from hexapod_mjx.runtime.bringup import Stage
from hexapod_mjx.runtime.controller import RuntimeController
from hexapod_mjx.runtime.hardware import SensorBuffer
from hexapod_mjx.runtime.mujoco_backend import MujocoHardware
from hexapod_mjx.runtime.safety import Fault
from hexapod_mjx.runtime.udp_backend import UdpHardware

TICKS = 500  # 2 s: bring-up and half a second of walking


def test_frames_round_trip_and_bad_frames_are_named():
    frame = P.new_frame(P.COMMAND)
    frame["sequence"], frame["current"] = 7, np.linspace(-1, 1, 18)
    data = P.encode(frame)
    back = P.decode(data, P.COMMAND)
    assert int(back["sequence"]) == 7 and np.array_equal(back["current"], np.linspace(-1, 1, 18))
    flipped = bytearray(data)
    flipped[20] ^= 1
    with pytest.raises(P.FrameError, match="checksum"):
        P.decode(bytes(flipped), P.COMMAND)
    with pytest.raises(P.FrameError, match="frame of 10 bytes"):
        P.decode(data[:10], P.COMMAND)
    other = P.new_frame(P.SENSORS)
    other["magic"] = b"XXXX"
    with pytest.raises(P.FrameError, match="magic"):
        P.decode(P.encode(other), P.SENSORS)
    with pytest.raises(P.FrameError, match="frame of"):
        P.decode(data, P.SENSORS)  # a command frame where sensors are expected


def test_udp_lockstep_equals_the_in_process_backend(thesis_bundle, tmp_path, hw_sim, run_logged):
    _, port = hw_sim("--seed", "2")
    udp_hardware = UdpHardware("127.0.0.1", port, receive_timeout=1.0)
    result, udp, _ = run_logged(RuntimeController(thesis_bundle), udp_hardware, TICKS, tmp_path / "u")
    local_hardware = MujocoHardware(thesis_bundle.controller.controller.robot, seed=2)
    local, mj, _ = run_logged(RuntimeController(thesis_bundle), local_hardware, TICKS, tmp_path / "m")
    assert result.faults == 0 and udp["fresh"].all() and udp["stage"][-1] == Stage.WALK
    assert np.array_equal(udp["command"], mj["command"])  # same physics, sensors, noise: bit for bit


def test_ten_percent_frame_loss_is_bridged_and_counted(thesis_bundle, tmp_path, hw_sim, run_logged):
    _, port = hw_sim("--loss", "0.1", "--seed", "4")
    hardware = UdpHardware("127.0.0.1", port, receive_timeout=0.02)
    result, rec, events = run_logged(RuntimeController(thesis_bundle), hardware, TICKS, tmp_path / "loss")
    stale = int((~rec["fresh"]).sum())
    assert 0.12 < stale / len(rec) < 0.27  # 1 - 0.9^2 = 19 % of ticks lose the command or its reply
    assert hardware.lost == stale
    # isolated losses hold the last reading; only a run past the watchdog may stop it
    assert result.faults in (0, Fault.STALE_SENSOR)
    if result.faults:
        assert events[0]["kind"] == "STALE_SENSOR" and np.abs(rec["command"][events[0]["tick"] :]).max() == 0
    else:
        assert result.ticks == TICKS and rec["stage"][-1] == Stage.WALK


class KillsServer(UdpHardware):
    """Kills the hardware process when the loop reaches `kill_tick`."""

    def __init__(self, proc, port, kill_tick):
        super().__init__("127.0.0.1", port, receive_timeout=0.02)
        self.proc, self.kill_tick, self.ticks = proc, kill_tick, 0

    def read(self, out: SensorBuffer) -> bool:
        if self.ticks == self.kill_tick:
            self.proc.kill()
            self.proc.wait()
        self.ticks += 1
        return super().read(out)


def test_killed_hardware_process_trips_the_watchdog(thesis_bundle, tmp_path, hw_sim, run_logged):
    proc, port = hw_sim()
    hardware = KillsServer(proc, port, kill_tick=420)
    result, rec, events = run_logged(RuntimeController(thesis_bundle), hardware, TICKS, tmp_path / "kill")
    assert result.end == "fault" and result.faults == Fault.STALE_SENSOR
    assert [e["kind"] for e in events] == ["STALE_SENSOR"] and "watchdog" in events[0]["cause"]
    trip = events[0]["tick"]
    # the reply to tick 419's command may still arrive: stale from tick 420 or 421, 6 allowed
    assert 420 + 6 <= trip <= 421 + 6 and (rec["stage"][trip:] == Stage.SAFE).all()
    assert np.abs(rec["command"][trip:]).max() == 0 and np.abs(rec["command"][:trip]).max() > 0.5
