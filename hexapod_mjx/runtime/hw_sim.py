"""``hexapod hw-sim``: a hardware process that serves the C MuJoCo model on UDP (`udp_protocol`).

The stand-in for the robot across a process boundary: it answers every command frame with a
sensor frame from the `mujoco` backend, advancing the physics one control period for each
command with the STEP flag (lockstep: the runtime's loop is the clock). ``loss`` drops each
datagram in either direction with that probability (seeded), to exercise the runtime's watchdog.
It exits after ``idle_timeout`` seconds without a command.
"""

from __future__ import annotations

import socket
import sys
from typing import TextIO

import numpy as np

from hexapod_mjx.params import HexapodParams
from hexapod_mjx.runtime import udp_protocol as P
from hexapod_mjx.runtime.hardware import HardwareError, SensorBuffer
from hexapod_mjx.runtime.mujoco_backend import MujocoHardware


def serve(
    robot: HexapodParams,
    host: str = "127.0.0.1",
    port: int = 0,
    loss: float = 0.0,
    seed: int = 0,
    idle_timeout: float = 10.0,
    announce: TextIO = sys.stdout,
) -> dict[str, int]:
    """Serves one simulated robot until no command arrives for `idle_timeout` seconds.

    Prints ``hw-sim listening on HOST:PORT`` (the bound port when `port` is 0) to `announce`.

    Returns:
      Counters: commands received, steps, frames dropped each way, corrupted frames.
    """
    if not 0.0 <= loss < 1.0:
        raise ValueError(f"hw-sim loss = {loss!r}; allowed range: [0, 1)")
    sim = MujocoHardware(robot, seed=seed)
    sim.open()
    rng = np.random.default_rng(seed + 1)
    sensors = SensorBuffer()
    reply = P.new_frame(P.SENSORS)
    counters = {"commands": 0, "steps": 0, "dropped_in": 0, "dropped_out": 0, "corrupted": 0}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((host, port))
        sock.settimeout(idle_timeout)
        print(f"hw-sim listening on {host}:{sock.getsockname()[1]}", file=announce, flush=True)
        sequence = 0
        while True:
            try:
                data, peer = sock.recvfrom(2 * P.COMMAND.itemsize)
            except TimeoutError:
                break
            try:
                command = P.decode(data, P.COMMAND)
            except P.FrameError as e:
                counters["corrupted"] += 1
                print(f"hw-sim: dropped a bad frame: {e}", file=sys.stderr)
                continue
            if rng.random() < loss:
                counters["dropped_in"] += 1
                continue
            counters["commands"] += 1
            flags = int(command["flags"])
            (sim.enable if flags & P.ENABLE else sim.disable)()
            if flags & P.STEP:
                try:
                    sim.write(command["current"])
                except HardwareError as e:
                    print(f"hw-sim: {e}", file=sys.stderr)
                    break
                counters["steps"] += 1
            sim.read(sensors)
            sequence += 1
            reply["sequence"], reply["ack"] = sequence, command["sequence"]
            reply["flags"] = P.ENABLED if sim.enabled else 0
            sensors.store(reply)
            if rng.random() < loss:
                counters["dropped_out"] += 1
                continue
            sock.sendto(P.encode(reply), peer)
    return counters
