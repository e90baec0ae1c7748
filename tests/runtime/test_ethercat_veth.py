"""`hexapod run --hardware ethercat` (SOEM through pysoem) against `hexapod ecat-sim` on a real
network path: a veth pair made by the test, the slave end in a network namespace of its own (both
removed at the end). The bundle walks the simulated robot as fast as on the `mujoco` backend, a
replay of the tick log repeats its commands bit for bit, and every bus fault ends safe, named.

Needs root (or CAP_NET_ADMIN and CAP_NET_RAW), iproute2 and the veth driver; without them the
tests skip with the reason, and fail instead when HEXAPOD_REQUIRE_ETHERCAT=1 (.ci/run sets it).
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys

import numpy as np
import pytest

from hexapod_mjx.runtime.bringup import Stage
from hexapod_mjx.runtime.controller import RuntimeController
from hexapod_mjx.runtime.ethercat_backend import LOST_FRAMES_TOLERATED, STALE_TOGGLE_TOLERATED
from hexapod_mjx.runtime.ethercat_sim import ETHERTYPE, summary_with_truth
from hexapod_mjx.runtime.tick_log import read_events, read_log

HEXAPOD = (sys.executable, "-m", "hexapod_mjx.cli")
SEED = 3
WALK_SECONDS = 8.0  # bring-up 1.52 s, then 6.5 s of walking
FAULT_SECONDS = 2.0
FAULT_AT = 420  # a sample in the walking stage (it starts at tick 380)


def _ip(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *argv], capture_output=True, text=True, timeout=30)


def _unavailable() -> str | None:
    """Why the veth tests cannot run here, or None."""
    if os.geteuid() != 0:
        return "not root: a veth pair, a network namespace and raw sockets need root"
    if shutil.which("ip") is None:
        return "no `ip` (iproute2) on PATH"
    try:
        import pysoem  # noqa: F401
    except ImportError as e:
        return f"pysoem is not installed ({e})"
    try:
        socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETHERTYPE)).close()
    except OSError as e:
        return f"no raw sockets ({e})"
    return None


@pytest.fixture(scope="module")
def link():
    """(namespace, master interface, slave interface): a veth pair, the slave end in its own
    network namespace; both removed at the end."""
    reason = _unavailable()
    tag = f"{os.getpid() % 100000}"
    ns, master, slave = f"hxec{tag}", f"hxm{tag}", f"hxs{tag}"
    if reason is None:
        made = _ip("netns", "add", ns)
        if made.returncode:
            reason = f"cannot make a network namespace: {made.stderr.strip()}"
        else:
            made = _ip("link", "add", master, "type", "veth", "peer", "name", slave)
            if made.returncode:
                _ip("netns", "del", ns)
                reason = f"no veth pair: {made.stderr.strip()}"
    if reason is not None:
        if os.environ.get("HEXAPOD_REQUIRE_ETHERCAT") == "1":
            pytest.fail(f"HEXAPOD_REQUIRE_ETHERCAT=1 but {reason}")
        pytest.skip(reason)
    try:
        for argv in (
            ("link", "set", slave, "netns", ns),
            ("link", "set", master, "up"),
            ("-n", ns, "link", "set", slave, "up"),
        ):
            done = _ip(*argv)
            assert done.returncode == 0, f"ip {' '.join(argv)}: {done.stderr}"
        yield ns, master, slave
    finally:
        _ip("netns", "del", ns)  # takes the slave end, and with it the pair
        _ip("link", "del", master)  # in case the pair was not moved
    assert master not in _ip("link", "show").stdout


def run_on_segment(link, bundle, tmp_path, sim_args=(), seconds=FAULT_SECONDS, name="run"):
    """`hexapod ecat-sim SIM_ARGS` in the namespace and `hexapod run --hardware ethercat` on the other
    end (free-running, logged); (run process, its summary, the segment's counters, its torso poses)."""
    ns, master, slave = link
    truth = tmp_path / f"{name}.truth.npy"
    sim = subprocess.Popen(
        ["ip", "netns", "exec", ns, *HEXAPOD, "ecat-sim", "--ifname", slave, "--seed", str(SEED)]
        + ["--idle-timeout", "3", "--truth", str(truth), *sim_args],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        line = sim.stdout.readline()
        assert line.startswith(f"ecat-sim on {slave}: 2 slaves"), line
        log = tmp_path / f"{name}.log"
        argv = [*HEXAPOD, "run", "--bundle", str(bundle.path), "--hardware", "ethercat"]
        argv += [
            "--ifname",
            master,
            "--seconds",
            str(seconds),
            "--free-run",
            "--quiet",
            "--ecat-timeout",
            "0.05",
        ]
        done = subprocess.run([*argv, "--log", str(log)], capture_output=True, text=True, timeout=300)
        counters = json.loads(sim.communicate(timeout=60)[0].strip().splitlines()[-1])
    finally:
        sim.kill()
        sim.wait()
    assert done.stdout, done.stderr
    return done, json.loads(done.stdout), counters, np.load(truth), log


def test_walks_like_the_mujoco_backend_and_replays_bit_for_bit(
    link, tmp_path, thesis_bundle, hexapod, replay_commands
):
    from hexapod_mjx.benchmarks.runtime import _fell

    done, out, counters, truth, log = run_on_segment(
        link, thesis_bundle, tmp_path, seconds=WALK_SECONDS, name="walk"
    )
    assert done.returncode == 0, done.stderr
    assert out["hardware"] == "ethercat" and out["faults"] == [] and out["stage_reached"] == "WALK"
    assert out["ethercat_lost"] == 0 and out["ethercat_stale"] == 0
    _, records = read_log(log)
    assert records["fresh"].all() and counters["steps"] == len(records)
    controller = RuntimeController(thesis_bundle)
    bus = summary_with_truth(controller, records, truth)
    local = hexapod(
        "run",
        "--bundle",
        str(thesis_bundle.path),
        "--hardware",
        "mujoco",
        "--seed",
        str(SEED),
        "--seconds",
        str(WALK_SECONDS),
        "--free-run",
        "--quiet",
    )
    mujoco = json.loads(local.stdout)
    assert mujoco["walk_speed_mps"] > 0.05
    assert abs(bus["walk_speed_mps"] - mujoco["walk_speed_mps"]) <= 0.05 * mujoco["walk_speed_mps"], (
        bus,
        mujoco,
    )
    standing = controller.robot.pose.standing_height
    assert not _fell(bus, standing) and not _fell(mujoco, standing)
    commands = replay_commands(RuntimeController(thesis_bundle), log)
    assert np.array_equal(commands, records["command"])  # bit for bit


FAULTS = {  # --fault ARGS: the cause the run must name
    "lost-frames": (
        (f"--fault-count={LOST_FRAMES_TOLERATED + 1}",),
        rf"{LOST_FRAMES_TOLERATED + 1} consecutive process-data frames lost "
        rf"\(tolerated: {LOST_FRAMES_TOLERATED}\)",
    ),
    "wrong-wkc": (
        (),
        r"working counter 3, expected 4: slave 1 \(FB1111 IMU\) OP, slave 2 \(FB1111 Motion\) OP",
    ),
    "safe-op": ((), r"working counter 2, expected 4: .*slave 2 \(FB1111 Motion\) SAFE-OP$"),
    "al-error": ((), r"slave 2 \(FB1111 Motion\) SAFE-OP \+ ERROR AL status code 0x001a"),
    "cable": ((), r"no slave answers on .* \(cable pulled or segment powered down\)"),
    "wrong-product": (
        (),
        r"slave 2 \(FB1111 Motion\) product code 0x48580102; the layout expects 0x48580002 .*before OP",
    ),
    "stale-toggle": (
        (),
        rf"slave 2 \(FB1111 Motion\) status toggle stale for {STALE_TOGGLE_TOLERATED + 1} frames",
    ),
    "stale-watchdog": (
        (),
        r"slave 2 \(FB1111 Motion\) reports its master watchdog expired .*watchdog toggle stale",
    ),
}


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_every_bus_fault_ends_safe_and_named(link, thesis_bundle, tmp_path, fault):
    import re

    extra, cause = FAULTS[fault]
    done, out, counters, _, log = run_on_segment(
        link, thesis_bundle, tmp_path, ("--fault", fault, "--fault-at", str(FAULT_AT), *extra), name=fault
    )
    assert done.returncode == 3, done.stderr
    first = out["safety_events"][0]
    assert first["kind"] == "HARDWARE" and re.search(cause, first["cause"]), first
    assert read_events(log)[0]["cause"] == first["cause"]
    _, records = read_log(log)
    assert (
        out["end"] == "fault" and (records["stage"][first["tick"] :] == Stage.SAFE).all()
    )  # SAFE from the fault on
    assert np.abs(records["command"][first["tick"] :]).max() == 0.0
    if fault == "wrong-product":  # refused before OP: nothing was ever stepped or powered
        assert first["tick"] == 0 and counters["steps"] == 0 and counters["process_frames"] == 0
    else:
        assert FAULT_AT <= first["tick"] <= FAULT_AT + LOST_FRAMES_TOLERATED + STALE_TOGGLE_TOLERATED + 2


def test_tolerated_lost_frames_are_bridged(link, thesis_bundle, tmp_path):
    args = ("--fault", "lost-frames", "--fault-at", str(FAULT_AT), f"--fault-count={LOST_FRAMES_TOLERATED}")
    done, out, counters, _, log = run_on_segment(link, thesis_bundle, tmp_path, args, name="tolerated")
    assert done.returncode == 0, done.stderr
    assert out["faults"] == [] and out["ethercat_lost"] == LOST_FRAMES_TOLERATED == counters["dropped"]
    _, records = read_log(log)
    assert int((~records["fresh"]).sum()) == LOST_FRAMES_TOLERATED


def test_refuses_a_missing_interface_in_one_line(thesis_bundle, hexapod):
    done = hexapod("run", "--bundle", str(thesis_bundle.path), "--hardware", "ethercat")
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [
        "hexapod run: --hardware ethercat needs --ifname IF (the network interface of the segment)"
    ]
