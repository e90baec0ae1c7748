"""Benchmarks of the runtime (they print JSON; not tests): tick compute time and sim-to-sim walking.

    hexapod bench-runtime tick [--seconds S] [--backends numpy,xla,native] [--cpu N]
        [--hardware mujoco,udp,ethercat] [--priority P] [--spin-us US,...] [--policy FILE.onnx]
        [--native-update compiled,python] [--json FILE]
    hexapod bench-runtime sim2sim [--seeds 10] [--seconds 10] [--json FILE]

``tick``: the update of one tick (`loop.LoopResult.compute_ns`: counts to angles, supervisor,
controller, command limit) on the `mujoco` backend, free-running, in the walking stage, for the
bundle as exported and for the same bundle with a residual MLP (118-256-128-36, ELU, normalizer,
the rsl-rl layout, random weights: `random_policy_onnx`), and the same at 1 kHz (``ctrl_dt =
sim_dt = 1 ms``), paced, with its overruns; each with every tick backend (``--backends
numpy,xla,native``), side by side in one process, with its startup time (the xla and native
backends compile then; native's compiled library is cached, so only its first start runs the C
compiler; ``--native-update compiled,python`` times its walking update both as one call of the
generated ``hexapod_update`` and as the Python update around ``hexapod_tick``); ``--cpu N`` pins
the process, every thread, to CPU N first (as ``hexapod run --realtime`` does). ``--hardware udp``
runs the same against ``hexapod hw-sim`` in another process, pinned to another CPU: the robot
across a process boundary, as in deployment, where the physics no longer runs on the control core
between ticks; ``--hardware ethercat`` runs it through SOEM (the `ethercat` backend) against
``hexapod ecat-sim`` on the far end of a veth pair in a network namespace the benchmark makes
(`ecat_segment`, needs root), the sim pinned likewise. Each run reports ``exchange_us_*``: the
walking ticks' `Hardware.read` + `Hardware.write` (free-running, where each read waits for the
answer: the frame's round trip with the simulator's step; paced: what the bus costs the loop).
``--priority P`` runs each loop under SCHED_FIFO at P (the rest of the benchmark
stays on the normal scheduler). With the xla backend the process runs JAX's CPU computations on
the calling thread (`xla_tick.prefer_inline_execution`, as ``hexapod run`` does). After each
native run (normal scheduler), the generated tick alone is timed again on one fixed snapshot of
its inputs and state, paced the same way (``fixed_tick_us_*``): the same work every tick, so its
tail is the machine's, the floor under the loop's. Before the runs, ``machine_gaps`` counts the
machine's own interruptions of a busy loop on the pinned CPU (`machine_gaps`).

``sim2sim``: the bundle walks on the `mujoco` backend in-process and over `udp` against
``hexapod hw-sim`` in another process, one run per seed, against `eval.walk.walk_rollout` in MJX
for the same controller, command and number of robots (speed after the first gait cycle; falls by
`envs.task.fallen`).
"""

from __future__ import annotations

import dataclasses
import gc
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from hexapod_mjx import provenance
from hexapod_mjx.controllers import residual
from hexapod_mjx.export.bundle import export_bundle
from hexapod_mjx.runtime import bundle as B
from hexapod_mjx.runtime.bringup import Stage
from hexapod_mjx.runtime.controller import TICK_BACKENDS, RuntimeController
from hexapod_mjx.runtime.hardware import Hardware, SensorBuffer
from hexapod_mjx.runtime.loop import percentile_us, pin_process, run_loop, summary, wait_until
from hexapod_mjx.runtime.mujoco_backend import MujocoHardware
from hexapod_mjx.runtime.udp_backend import UdpHardware


def machine_gaps(
    seconds: float = 2.0, bins_us: tuple[float, ...] = (10.0, 20.0, 50.0, 100.0)
) -> dict[str, Any]:
    """The machine's own interruptions of a busy loop on this CPU: a loop that only reads
    `time.monotonic_ns` for `seconds` (about 0.1 us an iteration) and counts the steps longer
    than each of `bins_us` (interrupts, the hypervisor, other tasks), per second, with the
    fraction of the time they took. A tick of W us is hit by one of rate x W x 1e-6 on average:
    the part of a p99 that no code can remove."""
    threshold = int(bins_us[0] * 1e3)
    gaps: list[int] = []
    now = time.monotonic_ns
    gc.collect()
    gc.disable()
    try:
        previous = start = now()
        end = start + int(seconds * 1e9)
        while previous < end:
            t = now()
            if t - previous > threshold:
                gaps.append(t - previous)
            previous = t
    finally:
        gc.enable()
    elapsed, taken = (previous - start) / 1e9, np.asarray(gaps, np.int64)
    edges = [*bins_us, float("inf")]
    counts = {
        f"{lo:g}-{hi:g}us" if hi != float("inf") else f"over_{lo:g}us": int(
            ((taken >= lo * 1e3) & (taken < hi * 1e3)).sum()
        )
        for lo, hi in zip(edges[:-1], edges[1:], strict=True)
    }
    return {
        "seconds": round(elapsed, 3),
        "gaps_per_s": {k: round(v / elapsed, 1) for k, v in counts.items()},
        "time_lost": round(float(taken.sum()) / 1e9 / elapsed, 5),
        "max_gap_us": float(taken.max() / 1e3) if len(taken) else 0.0,
    }


def random_policy_onnx(path: Path, hidden: tuple[int, ...] = (256, 128), seed: int = 0) -> Path:
    """An actor in the layout rsl-rl exports (its empirical normalizer ``(x - mean) / (std + eps)``
    baked in, then Linear + ELU layers, 118 -> 36) with random weights, the normalizer's mean and
    std random too, and a small output layer, written as ONNX (needs torch; export side only)."""
    import torch

    class Normalizer(torch.nn.Module):
        def __init__(self, mean: torch.Tensor, std: torch.Tensor, eps: float = 1e-2) -> None:
            super().__init__()
            self.register_buffer("mean", mean)
            self.register_buffer("std", std)
            self.eps = eps

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return (x - self.mean) / (self.std + self.eps)

    torch.manual_seed(seed)
    n_obs = residual.observation_size()
    layers: list[torch.nn.Module] = [Normalizer(0.1 * torch.randn(n_obs), 0.5 + torch.rand(n_obs))]
    size = n_obs
    for h in hidden:
        layers += [torch.nn.Linear(size, h), torch.nn.ELU()]
        size = h
    layers.append(torch.nn.Linear(size, 36))
    model = torch.nn.Sequential(*layers).eval()
    with torch.no_grad():
        layers[-1].weight.mul_(0.05)  # a small residual, as a fresh actor's
    torch.onnx.export(
        model,
        (torch.zeros(1, n_obs),),
        str(path),
        opset_version=18,
        input_names=["obs"],
        output_names=["actions"],
    )
    return path


def _hw_sim(bundle_path: Path | None, cpu: int | None = None, seed: int = 0) -> tuple[subprocess.Popen, int]:
    """``hexapod hw-sim`` in another process (a bundle's robot, or the nominal one for None;
    pinned to `cpu` if given) and its port."""

    def pin() -> None:  # in the child, before it starts
        if cpu is not None:
            os.sched_setaffinity(0, {cpu})

    cmd = [sys.executable, "-m", "hexapod_mjx.cli", "hw-sim", "--port", "0", "--seed", str(seed)]
    if bundle_path is not None:
        cmd += ["--bundle", str(bundle_path)]
    server = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, preexec_fn=pin)
    line = server.stdout.readline()
    if "listening on" not in line:
        server.kill()
        raise RuntimeError(f"hexapod hw-sim did not start: {line!r}")
    return server, int(line.rsplit(":", 1)[1])


@contextmanager
def ecat_segment(bundle_path: Path | None, cpu: int | None = None, seed: int = 0) -> Iterator[str]:
    """``hexapod ecat-sim`` on the far end of a veth pair made for it, in a network namespace of its
    own (pinned to `cpu` if given); the near end's interface name. Both are removed at the end.
    Needs root (or CAP_NET_ADMIN and CAP_NET_RAW) and iproute2.

    Raises:
      RuntimeError: naming the step that failed.
    """
    tag = f"{os.getpid() % 100000}"
    ns, master, slave = f"hxb{tag}", f"hxbm{tag}", f"hxbs{tag}"

    def ip(*argv: str) -> None:
        done = subprocess.run(["ip", *argv], capture_output=True, text=True, timeout=30)
        if done.returncode:
            raise RuntimeError(f"ip {' '.join(argv)}: {done.stderr.strip()} (needs root and iproute2)")

    def pin() -> None:  # in the child, before it starts
        if cpu is not None:
            os.sched_setaffinity(0, {cpu})

    server = None
    ip("netns", "add", ns)
    try:
        ip("link", "add", master, "type", "veth", "peer", "name", slave)
        ip("link", "set", slave, "netns", ns)
        ip("link", "set", master, "up")
        ip("-n", ns, "link", "set", slave, "up")
        cmd = ["ip", "netns", "exec", ns, sys.executable, "-m", "hexapod_mjx.cli", "ecat-sim"]
        cmd += ["--ifname", slave, "--seed", str(seed), "--idle-timeout", "5"]
        if bundle_path is not None:
            cmd += ["--bundle", str(bundle_path)]
        server = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, preexec_fn=pin)
        line = server.stdout.readline()
        if "ecat-sim on" not in line:
            raise RuntimeError(f"hexapod ecat-sim did not start: {line!r}")
        yield master
    finally:
        if server is not None:
            server.kill()
            server.wait()
        subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=30)
        subprocess.run(["ip", "link", "del", master], capture_output=True, timeout=30)


class _TimedHardware(Hardware):
    """A backend whose `read` and `write` are timed (`read_ns`, `write_ns`, one per tick)."""

    def __init__(self, inner: Hardware, ticks: int) -> None:
        self.inner, self.name = inner, inner.name
        self.read_ns, self.write_ns = np.zeros(ticks, np.int64), np.zeros(ticks, np.int64)
        self.reads = self.writes = 0

    def open(self) -> None:
        self.inner.open()

    def read(self, out: SensorBuffer) -> bool:
        t0 = time.monotonic_ns()
        try:
            return self.inner.read(out)
        finally:
            if self.reads < len(self.read_ns):
                self.read_ns[self.reads] = time.monotonic_ns() - t0
            self.reads += 1

    def write(self, current: np.ndarray) -> None:
        t0 = time.monotonic_ns()
        try:
            self.inner.write(current)
        finally:
            if self.writes < len(self.write_ns):
                self.write_ns[self.writes] = time.monotonic_ns() - t0
            self.writes += 1

    def enable(self) -> None:
        self.inner.enable()

    def disable(self) -> None:
        self.inner.disable()

    def close(self) -> None:
        self.inner.close()


def _fixed_tick_times(
    controller: RuntimeController, ticks: int, paced: bool, spin_us: float
) -> dict[str, float]:
    """The compiled tick alone (`compiled_tick.step`, no Python around it, no physics), run
    `ticks` times on one fixed snapshot of its inputs and state (the run's last tick), paced as
    the loop was (absolute deadlines, `loop.wait_until`). The work is the same every tick, so
    its spread is the machine's (caches, interrupts, the hypervisor), not the controller's."""
    tick = controller.compiled_tick
    carry, inputs = tick.carry.copy(), tick.inputs.copy()
    times = np.zeros(ticks, np.int64)
    period, spin_ns = int(round(controller.dt * 1e9)), int(round(spin_us * 1e3))
    gc.collect()
    gc.disable()
    try:
        start = time.monotonic_ns()
        for k in range(ticks):
            tick.carry[:], tick.inputs[:] = carry, inputs
            t0 = time.monotonic_ns()
            tick.step()
            times[k] = time.monotonic_ns() - t0
            if paced:
                wait_until(start + (k + 1) * period, spin_ns)
    finally:
        gc.enable()
    return {
        "fixed_tick_us_p50": percentile_us(times, 50),
        "fixed_tick_us_p99": percentile_us(times, 99),
        "fixed_tick_us_max": float(times.max() / 1e3),
    }


def _tick_times(
    bundle: B.Bundle,
    seconds: float,
    paced: bool,
    tick_backend: str,
    hardware_name: str,
    sim_cpu: int | None,
    priority: int | None,
    spin_us: float,
    fused_update: bool = True,
) -> dict[str, Any]:
    started = time.perf_counter()
    controller = RuntimeController(bundle, tick_backend=tick_backend)
    startup = time.perf_counter() - started
    server = None
    segment = ExitStack()
    ticks = int(round(seconds / controller.dt))
    if hardware_name == "udp":
        server, port = _hw_sim(bundle.path, sim_cpu)
        hardware = UdpHardware("127.0.0.1", port, receive_timeout=0.5)
    elif hardware_name == "ethercat":
        from hexapod_mjx.runtime.ethercat_backend import EthercatHardware

        ifname = segment.enter_context(ecat_segment(bundle.path, sim_cpu))
        hardware = EthercatHardware(
            ifname, expected_sha256=bundle.interface["ethercat"]["sha256"], receive_timeout=0.5
        )
    else:
        hardware = MujocoHardware(controller.robot, seed=0)
    hardware = _TimedHardware(hardware, ticks)
    try:
        hardware.open()
        if priority is not None:  # this thread only, for the loop only
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        result = run_loop(
            hardware,
            controller,
            ticks,
            paced=paced,
            spin_us=spin_us if paced else 0.0,
            fused_update=fused_update,
        )
    finally:
        if priority is not None:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        hardware.close()
        if server is not None:
            server.kill()
            server.wait()
        segment.close()
    walk = result.stages[: result.ticks] == Stage.WALK
    compute = result.compute_ns[: result.ticks][walk]
    # the exchange with the hardware per walking tick: `read` (receive, decode) + `write` (encode,
    # send); free-running (lockstep: `read` waits for the answer) it is the frame's round trip
    # with the simulator's step, paced the answer is in by the next tick and it is the bus's cost
    # to the loop
    exchange = (hardware.read_ns[: result.ticks] + hardware.write_ns[: result.ticks])[walk]
    out = summary(result, controller, paced)
    fixed = {}
    if tick_backend == "native" and priority is None and walk.any():
        fixed = _fixed_tick_times(controller, int(walk.sum()), paced, spin_us if paced else 0.0)
    return {
        "tick_backend": tick_backend,
        "update": "compiled" if fused_update and controller.compiled_update is not None else "python",
        "hardware": hardware_name,
        "spin_us": spin_us if paced else 0.0,
        "control_hz": round(1.0 / controller.dt),
        "paced": paced,
        "startup_s": round(startup, 2),
        "walking_ticks": int(walk.sum()),
        "tick_compute_us_p50": percentile_us(compute, 50),
        "tick_compute_us_p99": percentile_us(compute, 99),
        "tick_compute_us_max": float(compute.max() / 1e3) if len(compute) else float("nan"),
        "exchange_us_p50": percentile_us(exchange, 50),
        "exchange_us_p99": percentile_us(exchange, 99),
        "overruns": out["overruns"],
        "faults": out["faults"],
        **fixed,
    }


def tick_benchmark(
    seconds: float,
    backends: tuple[str, ...] = TICK_BACKENDS,
    cpu: int | None = None,
    hardware: tuple[str, ...] = ("mujoco",),
    priority: int | None = None,
    spin_us: tuple[float, ...] = (0.0,),
    policy: Path | None = None,
    native_updates: tuple[str, ...] = ("compiled",),
) -> dict[str, Any]:
    """Tick compute p50/p99/max with and without the policy, at the bundle's rate and at 1 kHz, for
    each tick backend (run one after the other on the same bundle) and each hardware backend
    (``mujoco`` in-process, or ``udp`` against ``hexapod hw-sim`` in another process, pinned to
    another CPU than `cpu` when there is one), the loop pinned to `cpu` if given and run under
    SCHED_FIFO at `priority` if given (as ``hexapod run --realtime``; raises where refused), the
    paced loops run once for each of `spin_us`, busy-waiting that long before each deadline
    (`loop.run_loop`; the free-running ones do not wait), the native backend once for each of
    `native_updates` (``compiled``: each walking tick's whole update as one call of the generated
    ``hexapod_update``; ``python``: the Python update around ``hexapod_tick``). The policy: the
    ONNX file `policy` from ``hexapod train`` (its scales from the metadata beside it; e.g. the
    shipped ``checkpoints/residual_policy.onnx``), or None for `random_policy_onnx`."""
    from hexapod_mjx.controllers import config
    from hexapod_mjx.runtime.policy import training_metadata

    sim_cpu = None
    if cpu is not None:
        others = sorted(os.sched_getaffinity(0) - {cpu})
        sim_cpu = others[0] if others else None
        pin_process(cpu)
    if "xla" in backends:
        from hexapod_mjx.export import xla_tick

        xla_tick.prefer_inline_execution()

    base = config.default_controller_or_thesis()
    fast_robot = base.controller.robot.replace(sim=dict(sim_dt=0.001, ctrl_dt=0.001))
    fast = base._replace(controller=dataclasses.replace(base.controller, robot=fast_robot))
    results: dict[str, Any] = {
        "machine": provenance.machine(),
        "pinned_cpu": cpu,
        "fifo_priority": priority,
        "machine_gaps": machine_gaps(),
        "runs": [],
    }
    with tempfile.TemporaryDirectory() as tmp:
        if policy is None:
            onnx = random_policy_onnx(Path(tmp) / "policy.onnx")
            scales = residual.ResidualScales(0.02, 0.3)
        else:
            trained = training_metadata(str(policy))
            if trained is None:
                raise ValueError(f"tick benchmark: {policy} has no hexapod train metadata beside it")
            onnx = policy
            scales = B.policy_scales_of(trained)
        results["policy"] = str(policy) if policy is not None else "random (random_policy_onnx)"
        for name, cf in (("bundle rate", base), ("1 kHz", fast)):
            for with_policy in (False, True):
                path = export_bundle(
                    Path(tmp) / f"{name}-{with_policy}".replace(" ", "_"),
                    cf,
                    policy_onnx=onnx if with_policy else None,
                    policy_scales=scales if with_policy else None,
                    native_tick="native" in backends,
                )
                paced = name == "1 kHz"
                for hw, backend, spin in itertools.product(hardware, backends, spin_us if paced else (0.0,)):
                    for update in native_updates if backend == "native" else ("python",):
                        run = _tick_times(
                            B.load_bundle(path),
                            seconds,
                            paced,
                            backend,
                            hw,
                            sim_cpu,
                            priority,
                            spin,
                            fused_update=update == "compiled",
                        )
                        results["runs"].append({"name": name, "policy": with_policy, **run})
    return results


def _mjx_speed(ctrl: Any, command: Any, seeds: int, seconds: float) -> dict[str, Any]:
    from hexapod_mjx.eval.walk import Segment, walk_rollout

    vx, vy, yaw = command.velocity
    metrics, _ = walk_rollout(ctrl, [Segment(0.0, vx=vx, vy=vy, yaw_rate=yaw)], seconds, seeds, seed=0)
    return {"speed_mps": metrics["speed_mps"], "falls": metrics["falls"], "robots": metrics["batch"]}


def _fell(run: dict[str, Any], standing_height: float) -> bool:
    """The environments' and evaluation's fall criterion (`envs.task.fallen`) on a run's summary."""
    from hexapod_mjx.envs.task import TaskParams, fallen

    roll_pitch = np.asarray(run["walk_roll_pitch_max_rad"] or [np.inf, np.inf])
    return bool(
        fallen(np.asarray(run["walk_base_height_min_m"]), roll_pitch, standing_height, TaskParams(), xp=np)
    )


def _runtime_runs(
    bundle_path: Path, hardware: str, seeds: int, seconds: float, standing_height: float
) -> list[dict[str, Any]]:
    runs = []
    for seed in range(seeds):
        server = None
        cmd = [
            sys.executable,
            "-m",
            "hexapod_mjx.cli",
            "run",
            "--bundle",
            str(bundle_path),
            "--hardware",
            hardware,
        ]
        cmd += ["--seconds", str(seconds), "--free-run", "--quiet", "--seed", str(seed)]
        if hardware == "udp":
            server, port = _hw_sim(None, seed=seed)
            cmd += ["--port", str(port), "--udp-timeout", "0.5"]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        if server is not None:
            server.kill()
            server.wait()
        out = json.loads(done.stdout)
        runs.append(
            {
                "seed": seed,
                "speed_mps": out["walk_speed_mps"],
                "fell": _fell(out, standing_height),
                "faults": out["faults"],
                "tick_compute_us_p99": out["tick_compute_us_p99"],
            }
        )
    return runs


def sim_to_sim(seeds: int, seconds: float) -> dict[str, Any]:
    """The default bundle on mujoco and udp (one run per seed) against MJX (`seeds` robots)."""
    from hexapod_mjx.controllers import config

    cf = config.default_controller_or_thesis()
    with tempfile.TemporaryDirectory() as tmp:
        path = export_bundle(Path(tmp) / "bundle", cf)
        bundle = B.load_bundle(path)
        walk_seconds = seconds - bundle.bringup.walk_start() - bundle.bringup.command_ramp_seconds
        mjx = _mjx_speed(cf.controller, cf.command, seeds, walk_seconds)
        out: dict[str, Any] = {"machine": provenance.machine(), "controller": cf.metadata, "mjx": mjx}
        for hardware in ("mujoco", "udp"):
            runs = _runtime_runs(path, hardware, seeds, seconds, cf.controller.robot.pose.standing_height)
            speeds = np.array([r["speed_mps"] for r in runs])
            out[hardware] = {
                "runs": runs,
                "speed_mps_mean": float(np.nanmean(speeds)),
                "speed_ratio_to_mjx": float(np.nanmean(speeds) / mjx["speed_mps"]),
                "runs_with_faults": sum(bool(r["faults"]) for r in runs),
                "falls": sum(r["fell"] for r in runs),
            }
    return out
