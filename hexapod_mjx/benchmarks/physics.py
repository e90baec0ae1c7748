"""Throughput of the hexapod: C MuJoCo, `mujoco.rollout`, batched MJX, `HexapodSim` and the closed loop.

`run_benchmark` measures everything in one process on one model (`build_model(params)`), from
the home keyframe. The physics paths (``native``, ``native_rollout``, ``mjx``, ``sim``) run with
zero control, no controller and no sensor noise (except the `HexapodSim.step` path, which is timed
as users call it, sensors included). Every path simulates the same horizon of `steps_per_call`
physics steps from the home pose and then starts again from it, so all paths see the same contact
and joint-limit workload (with zero motor torque the robot sags and would eventually fall through
the feet-only contacts). The controller paths (``closed_loop``, ``controller_jax``,
``controller_numpy``) run the walking controller (`controllers.walking`, default gains, forward
command vx = `WALK_VX`) for ``steps_per_call // n_substeps`` control ticks from home, then restart.

Paths:

* ``native``: `mujoco.mj_step` on one thread, timed before and after the MJX section (mean).
* ``native_rollout``: `mujoco.rollout` with one MjData per thread on all `os.cpu_count()` cores,
  counted as total physics steps per second.
* ``mjx``: `jax.jit(jax.vmap(step_n))`, step_n running `steps_per_call` `mjx.step` calls in a
  `lax.scan`, for each batch size; env-steps/s = batch * steps_per_call * calls / time after a
  warm-up call.
* ``sim``: `HexapodSim.step` (motor model, delay line, sensors, NaN guard) at the best MJX batch,
  one Python call per control step.
* ``closed_loop``: `eval.walk.closed_loop_scan` (vmapped `walking_step` + `HexapodSim.step` in one
  jitted `lax.scan`, per-tick series out) at the best MJX batch, jitted once and called per
  horizon; physics env-steps/s = batch * ticks * n_substeps * calls / time (comparable with
  ``mjx``), control steps/s = batch * ticks * calls / time.
* ``controller_jax``: the jitted, vmapped `walking_step` alone at the best MJX batch, one blocking
  call per tick (state fed back, measurements and command fixed), microseconds per tick for the
  whole batch and per robot; also per tick inside a jitted `lax.scan` of the ticks (no dispatch).
* ``controller_numpy``: `walking_step(..., xp=np)` for one robot in float64 NumPy, one Python call
  per tick (state fed back), microseconds per tick.
* ``env``: the training env's step (`env_steps_per_s`: `RslRlVecEnv.step` over the residual task,
  what PPO's rollout calls) at the best MJX batch, one Python call per control step; physics
  env-steps/s comparable with ``mjx``.

`compile_s` is the first lower + compile of the batched MJX step, at the first batch size, with
JAX's persistent compilation cache switched off for that measurement so it is a real compile.

Scaling rows (`scaling_rows`), last, over the processes of the run (``hexapod --processes N
bench``, `hexapod_mjx.scaleout`; the other processes wait without using CPU while process 0 runs
everything above): the closed loop and the raw MJX step at ``closed_loop_batch`` robots, timed
in turns, side by side in the same run: one process simulating the whole batch while the
others wait, then every process simulating its 1/N share at once (wall clock from a barrier to
a barrier, so the slowest process counts); ``closed_loop_scaling`` and ``mjx_scaling`` are
all processes / one process. The closed loop runs again on the C MuJoCo engine
(``closed_loop_mujoco``: alone, process 0 on every core's thread; shared, each process on its
share of the cores): ``engine_mujoco_closed_loop_steps_per_s`` and
``engine_mjx_closed_loop_steps_per_s`` are each engine's better configuration on every core and
``engine_ratio_mujoco_to_mjx`` their ratio, same run; the training env's step is timed on both
engines too (``engine_mujoco_env_steps_per_s``, ``engine_env_ratio_mujoco_to_mjx``).
`mujoco.rollout` gives the CPU reference the same way with threads: one thread, then all
`os.cpu_count()` threads (``native_rollout_scaling``).
"""

from __future__ import annotations

import contextlib
import datetime
import math
import os
import platform
import resource
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.experimental.compilation_cache import compilation_cache
from mujoco import rollout as mj_rollout

from hexapod_mjx import constants as C
from hexapod_mjx import scaleout
from hexapod_mjx.controllers import gait, walking
from hexapod_mjx.eval.walk import Segment, closed_loop_scan, command_schedule
from hexapod_mjx.mjx_import import mjx
from hexapod_mjx.model import build_model
from hexapod_mjx.params import HexapodParams
from hexapod_mjx.provenance import cpu_model, installed_versions
from hexapod_mjx.sim import HexapodSim

DEFAULT_BATCH_SIZES = (1, 64, 256, 1024)
DEFAULT_SECONDS = 2.0
DEFAULT_STEPS_PER_CALL = 100
# Initial states per `mujoco.rollout` call, per thread: enough chunks to balance the threads.
ROLLOUT_STATES_PER_THREAD = 32
WALK_VX = 0.12  # m/s forward command of the controller paths
SCALING_REPEATS = 3  # one-process / all-process pairs of the scaling rows, alternated


def _as_float32(tree: Any) -> Any:
    """Casts every floating-point leaf of a pytree to float32 (MJX promotes under x64)."""
    return jax.tree_util.tree_map(
        lambda x: x.astype(jnp.float32) if jnp.issubdtype(x.dtype, jnp.floating) else x, tree
    )


def ratio(numerator: float, denominator: float) -> float:
    """numerator / denominator to 4 significant digits (a ratio of 0.02 keeps its precision;
    rounding to 4 decimals would leave it 3 digits)."""
    return float(f"{numerator / denominator:.4g}")


def time_calls(fn: Callable[[], object], seconds: float) -> tuple[int, float]:
    """Calls `fn` until `seconds` have passed (at least once); returns (calls, elapsed seconds)."""
    calls = 0
    start = time.perf_counter()
    while True:
        fn()
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return calls, elapsed


@contextlib.contextmanager
def persistent_cache_disabled() -> Iterator[None]:
    """Switches JAX's persistent compilation cache off inside the block, then restores it.

    The cache memoizes whether it is in use, so it is reset on the way in and out.
    """
    previous = jax.config.jax_enable_compilation_cache
    compilation_cache.reset_cache()
    jax.config.update("jax_enable_compilation_cache", False)
    try:
        yield
    finally:
        jax.config.update("jax_enable_compilation_cache", previous)
        compilation_cache.reset_cache()


def _home_data(m: mujoco.MjModel) -> mujoco.MjData:
    """An MjData at the home keyframe with derived quantities computed (zero control)."""
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key(C.HOME_KEY).id)
    mujoco.mj_forward(m, d)
    return d


def native_steps_per_s(m: mujoco.MjModel, seconds: float, horizon: int) -> float:
    """Single-thread `mj_step` physics steps per second, restarting from home every `horizon` steps.

    Args:
      m: the compiled model (must have the home keyframe).
      seconds: wall-clock timing window.
      horizon: physics steps between restarts from the keyframe.

    Returns:
      Physics steps per second.
    """
    d = mujoco.MjData(m)
    key = m.key(C.HOME_KEY).id

    def episode() -> None:
        mujoco.mj_resetDataKeyframe(m, d, key)
        mujoco.mj_step(m, d, nstep=horizon)

    episode()  # warm-up
    calls, elapsed = time_calls(episode, seconds)
    return calls * horizon / elapsed


def native_rollout_steps_per_s(
    m: mujoco.MjModel, seconds: float, horizon: int, nthread: int, nbatch: int
) -> float:
    """Total physics steps per second of `mujoco.rollout` from `nbatch` home states on `nthread` threads.

    Args:
      m: the compiled model.
      seconds: wall-clock timing window.
      horizon: physics steps per rollout.
      nthread: threads (one MjData each).
      nbatch: initial states per rollout call.

    Returns:
      Physics steps (all rollouts together) per second.
    """
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(m, spec)
    home = np.empty(nstate)
    mujoco.mj_getState(m, _home_data(m), home, spec)
    initial = np.tile(home, (nbatch, 1))
    control = np.zeros((nbatch, horizon, m.nu))
    state = np.empty((nbatch, horizon, nstate))
    sensordata = np.empty((nbatch, horizon, m.nsensordata))
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    with mj_rollout.Rollout(nthread=nthread) as pool:

        def call() -> None:
            pool.rollout(m, datas, initial, control, state=state, sensordata=sensordata)

        call()  # warm-up
        calls, elapsed = time_calls(call, seconds)
    if not np.all(np.isfinite(state)):
        raise FloatingPointError("mujoco.rollout produced non-finite states")
    return calls * nbatch * horizon / elapsed


def _mjx_batched_step(m: mujoco.MjModel, horizon: int) -> tuple[Callable, mjx.Data]:
    """The jitted, vmapped `horizon`-step MJX rollout and the unbatched home state (float32)."""
    mx = _as_float32(mjx.put_model(m))
    home = _as_float32(mjx.put_data(m, _home_data(m)))

    def step_n(data: mjx.Data) -> mjx.Data:
        def body(carry: mjx.Data, _: None) -> tuple[mjx.Data, None]:
            # Keep the carry's dtypes: under jax_enable_x64 MJX promotes some arrays to 64 bits.
            new = mjx.step(mx, carry)
            return jax.tree_util.tree_map(lambda n, o: n.astype(o.dtype), new, carry), None

        return jax.lax.scan(body, data, None, length=horizon)[0]

    return jax.jit(jax.vmap(step_n)), home


def _sim_control_steps_per_s(
    params: HexapodParams, batch: int, seconds: float, horizon: int
) -> dict[str, float]:
    """Control steps per second of `HexapodSim.step` (zero current), one Python call per step."""
    sim = HexapodSim(params)
    n_ctrl = max(1, horizon // sim.n_substeps)  # about the same physics horizon as the MJX loop
    start = sim.reset(jax.random.PRNGKey(0), batch)
    current = jnp.zeros((batch, C.NUM_JOINTS), sim.dtype)
    last: list[Any] = []

    def episode() -> None:
        state = start
        for _ in range(n_ctrl):
            state = sim.step(state, current)
        jax.block_until_ready(state)
        last[:] = [state]

    t0 = time.perf_counter()
    episode()  # warm-up, includes the compile
    first_call_s = time.perf_counter() - t0
    calls, elapsed = time_calls(episode, seconds)
    control = calls * n_ctrl * batch / elapsed
    return {
        "sim_control_steps_per_s": control,
        "sim_physics_steps_per_s": control * sim.n_substeps,
        "sim_first_call_s": first_call_s,
        "sim_diverged": int(np.sum(np.asarray(last[0].diverged))),
    }


def _walking_inputs(
    ctrl: walking.WalkingController, sim: HexapodSim, batch: int, ticks: int
) -> tuple[Any, walking.WalkingState, gait.GaitCommand]:
    """Home sim state (batch), batched controller states and the forward command (ticks, batch)."""
    state = sim.reset(jax.random.PRNGKey(0), batch)
    cstate = jax.vmap(lambda _: walking.init_walking(ctrl, jnp))(jnp.arange(batch))
    one = command_schedule(ctrl, [Segment(0.0, vx=WALK_VX)], ticks)
    commands = jax.tree_util.tree_map(lambda x: jnp.asarray(np.repeat(x[:, None], batch, axis=1)), one)
    return state, cstate, commands


def _closed_loop_steps_per_s(
    ctrl: walking.WalkingController, sim: HexapodSim, batch: int, seconds: float, ticks: int
) -> dict[str, float]:
    """Env-steps/s of `closed_loop_scan` (controller + `HexapodSim.step`), `ticks` ticks per call."""
    state, cstate, commands = _walking_inputs(ctrl, sim, batch, ticks)
    # closed_loop_scan jits a fresh closure on each call; jitting a wrapper once compiles it once.
    run = jax.jit(lambda s, c, cmd: closed_loop_scan(sim, ctrl, s, c, cmd))
    t0 = time.perf_counter()
    series = jax.block_until_ready(run(state, cstate, commands))  # warm-up, includes the compile
    first_call_s = time.perf_counter() - t0
    if not np.all(np.isfinite(np.asarray(series.base))):
        raise FloatingPointError(f"the closed loop produced non-finite states at batch {batch}")
    call = lambda: jax.block_until_ready(run(state, cstate, commands))  # noqa: E731
    calls, elapsed = time_calls(call, seconds)
    control = calls * ticks * batch / elapsed
    return {
        "control_steps_per_s": control,
        "physics_steps_per_s": control * sim.n_substeps,
        "first_call_s": first_call_s,
        "call": call,
    }


def env_steps_per_s(batch: int, seconds: float, engine: str = "mjx") -> dict[str, float]:
    """Throughput of the training env's step: `RslRlVecEnv.step` over the residual task on the
    tuned gait (`residual_train.make_env`: observations, rewards, randomization, pushes,
    autoreset, the tensors to torch), zero residual actions, one Python call per control step
    as rsl-rl's rollout makes them. Physics env-steps/s = batch * n_substeps * steps / time
    (comparable with ``mjx_steps_per_s``), control steps/s = batch * steps / time."""
    import torch

    from hexapod_mjx.training import residual_train
    from hexapod_mjx.training.residual_config import TrainConfig

    env = residual_train.make_env(TrainConfig(engine=engine), num_envs=batch)
    actions = torch.zeros(batch, env.num_actions)
    t0 = time.perf_counter()
    env.step(actions)  # warm-up, includes the compile
    first_call_s = time.perf_counter() - t0
    calls, elapsed = time_calls(lambda: env.step(actions), seconds)
    if not np.all(np.isfinite(env.get_observations()["state"].numpy())):
        raise FloatingPointError(f"the training env produced non-finite observations at batch {batch}")
    control = calls * batch / elapsed
    return {
        "control_steps_per_s": control,
        "physics_steps_per_s": control * env.env.sim.n_substeps,
        "first_call_s": first_call_s,
    }


def _closed_loop_call(ctrl: walking.WalkingController, sim: HexapodSim, batch: int, ticks: int) -> Callable:
    """A blocking call of the jitted closed loop (`closed_loop_scan`) at `batch`, compiled and warm."""
    state, cstate, commands = _walking_inputs(ctrl, sim, batch, ticks)
    run = jax.jit(lambda s, c, cmd: closed_loop_scan(sim, ctrl, s, c, cmd))
    jax.block_until_ready(run(state, cstate, commands))
    return lambda: jax.block_until_ready(run(state, cstate, commands))


def _mjx_call(m: mujoco.MjModel, batch: int, horizon: int) -> Callable:
    """A blocking call of the jitted, vmapped `horizon`-step MJX rollout at `batch`, warm."""
    batched, home = _mjx_batched_step(m, horizon)
    data = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch, *x.shape)), home)
    jax.block_until_ready(batched(data))
    return lambda: jax.block_until_ready(batched(data))


def _one_and_all(
    one: Callable | None, share: Callable, steps_one: float, steps_share: float, seconds: float, repeats: int
) -> dict[str, Any]:
    """Physics steps/s of `one` (process 0 alone, the whole batch, `steps_one` physics steps per
    call) and of `share` (every process at once, its share: `steps_share` steps per call per
    process), alternated `repeats` times."""
    n = scaleout.place().world_size
    rows_one, rows_all = [], []
    for _ in range(repeats):
        scaleout.barrier()
        calls = 0
        if scaleout.is_main():
            calls, elapsed = time_calls(one, seconds)
            rows_one.append(steps_one * calls / elapsed)
        if n == 1:
            continue
        calls = scaleout.broadcast(calls) * n  # about `seconds` long at perfect scaling
        scaleout.barrier()
        t0 = time.perf_counter()
        for _ in range(calls):
            share()
        scaleout.barrier()
        rows_all.append(steps_share * n * calls / (time.perf_counter() - t0))
    rows_all = rows_all or rows_one  # one process: all processes are the one process
    if not scaleout.is_main():
        return {}
    return {
        "one_process_steps_per_s": [round(v, 1) for v in rows_one],
        "all_processes_steps_per_s": [round(v, 1) for v in rows_all],
        "scaling": ratio(float(np.mean(rows_all)), float(np.mean(rows_one))),
    }


def scaling_rows(
    params: HexapodParams,
    batch: int,
    seconds: float,
    horizon: int,
    repeats: int = SCALING_REPEATS,
    log: Callable[[str], None] | None = None,
    warm: dict[str, Callable] | None = None,
) -> dict[str, Any]:
    """The scaling rows (module docstring), called by every process of the run; the result on
    process 0 ({} on the others).

    Args:
      params: the robot. batch: robots of the whole batch (split into equal shares, rounded up).
      seconds: timing window of each one-process row. horizon: physics steps per MJX call.
      repeats: one-process / all-process pairs. log: progress lines (process 0).
      warm: process 0's blocking calls already compiled at `batch` (``"closed_loop"``: the MJX
        closed loop of `ticks`, ``"mjx"``: the `horizon`-step MJX rollout), used instead of
        compiling them again.
    """
    warm = warm or {}
    say = (log or (lambda _msg: None)) if scaleout.is_main() else (lambda _msg: None)
    n = scaleout.place().world_size
    share = -(-batch // n)
    m = build_model(params)
    ctrl = walking.WalkingController(robot=params)
    sim = HexapodSim(params)
    ticks = max(1, horizon // sim.n_substeps)
    main = scaleout.is_main()
    say(f"scaling: compiling the closed loop and MJX at batch {batch} and at {n} x {share}")
    loop_one = (warm.get("closed_loop") or _closed_loop_call(ctrl, sim, batch, ticks)) if main else None
    loop_share = _closed_loop_call(ctrl, sim, share, ticks) if n > 1 else loop_one
    # the C engine: alone, process 0 steps on every core; shared, each process on its share
    cores = scaleout.usable_cores()
    c_one = (
        _closed_loop_call(ctrl, HexapodSim(params, engine="mujoco", threads=cores), batch, ticks)
        if main
        else None
    )
    c_share = (
        _closed_loop_call(ctrl, HexapodSim(params, engine="mujoco", threads=max(1, cores // n)), share, ticks)
        if n > 1
        else c_one
    )
    mjx_one = (warm.get("mjx") or _mjx_call(m, batch, horizon)) if main else None
    mjx_share = _mjx_call(m, share, horizon) if n > 1 else mjx_one
    per_robot = ticks * sim.n_substeps
    say(f"scaling: closed loop, 1 process vs {n}, {repeats} times")
    loop = _one_and_all(loop_one, loop_share, batch * per_robot, share * per_robot, seconds, repeats)
    say(f"scaling: closed loop on the C MuJoCo engine, 1 process vs {n}, {repeats} times")
    c_loop = _one_and_all(c_one, c_share, batch * per_robot, share * per_robot, seconds, repeats)
    say(f"scaling: MJX step, 1 process vs {n}, {repeats} times")
    raw = _one_and_all(mjx_one, mjx_share, batch * horizon, share * horizon, seconds, repeats)
    if not main:
        return {}
    threads = os.cpu_count() or 1
    say(f"scaling: mujoco.rollout, 1 thread vs {threads}")
    native = [
        native_rollout_steps_per_s(m, seconds, horizon, t, ROLLOUT_STATES_PER_THREAD * t)
        for _ in range(repeats)
        for t in (1, threads)
    ]
    one_thread, all_threads = native[0::2], native[1::2]
    return {
        "processes": n,
        "batch": share * n,
        "batch_per_process": share,
        "repeats": repeats,
        "closed_loop": loop,
        "closed_loop_mujoco": {
            **c_loop,
            "threads_one_process": cores,
            "threads_per_process": max(1, cores // n),
        },
        "mjx": raw,
        "native_rollout": {
            "threads": threads,
            "one_thread_steps_per_s": [round(v, 1) for v in one_thread],
            "all_threads_steps_per_s": [round(v, 1) for v in all_threads],
            "scaling": ratio(float(np.mean(all_threads)), float(np.mean(one_thread))),
        },
    }


def engine_rows(scaling: dict[str, Any], env: dict[str, float], env_c: dict[str, float]) -> dict[str, Any]:
    """The two engines side by side, same run: each one's closed loop on every core (its better
    configuration of the scaling rows: one process, or every process on its share; physics
    env-steps/s), ``engine_ratio_mujoco_to_mjx`` (C over MJX) and the training env's step on
    each (one process)."""
    best = {
        name: max(
            float(np.mean(scaling[row]["one_process_steps_per_s"])),
            float(np.mean(scaling[row]["all_processes_steps_per_s"])),
        )
        for name, row in (("mjx", "closed_loop"), ("mujoco", "closed_loop_mujoco"))
    }
    return {
        "engine_mujoco_closed_loop_steps_per_s": round(best["mujoco"], 1),
        "engine_mjx_closed_loop_steps_per_s": round(best["mjx"], 1),
        "engine_ratio_mujoco_to_mjx": ratio(best["mujoco"], best["mjx"]),
        "engine_mujoco_env_steps_per_s": round(env_c["physics_steps_per_s"], 1),
        "engine_env_ratio_mujoco_to_mjx": ratio(env_c["physics_steps_per_s"], env["physics_steps_per_s"]),
    }


def _controller_tick_us_jax(
    ctrl: walking.WalkingController, sim: HexapodSim, batch: int, seconds: float, ticks: int
) -> dict[str, float]:
    """Microseconds per control tick of the jitted, vmapped `walking_step` for the whole batch.

    ``call``: one blocking jitted call per tick from Python (dispatch included), `ticks` ticks
    from the initial state per episode, the state fed back. ``scan``: the same ticks inside one
    jitted `lax.scan` (no per-tick dispatch), currents stacked as the output.
    """
    state, cstate0, commands = _walking_inputs(ctrl, sim, batch, ticks)
    r = state.readings
    meas = walking.Measurements(r.joint_angle, r.motor_angle, r.gyro, r.roll_pitch)
    command = jax.tree_util.tree_map(lambda x: x[0], commands)
    tick = jax.jit(jax.vmap(lambda s, m, c: walking.walking_step(s, m, c, ctrl, jnp)))

    def episode() -> None:
        cstate = cstate0
        for _ in range(ticks):
            cstate, current, _info = jax.block_until_ready(tick(cstate, meas, command))
        if not np.all(np.isfinite(np.asarray(current))):
            raise FloatingPointError("the JAX controller produced non-finite currents")

    def scan_body(cstate: walking.WalkingState, _: None) -> tuple[walking.WalkingState, Any]:
        cstate, current, _info = tick(cstate, meas, command)
        return cstate, current

    scanned = jax.jit(lambda c: jax.lax.scan(scan_body, c, None, length=ticks))
    episode()  # warm-up, includes the compile
    calls, elapsed = time_calls(episode, seconds)
    jax.block_until_ready(scanned(cstate0))
    scan_calls, scan_elapsed = time_calls(lambda: jax.block_until_ready(scanned(cstate0)), seconds)
    return {
        "call_us": elapsed / (calls * ticks) * 1e6,
        "scan_us": scan_elapsed / (scan_calls * ticks) * 1e6,
    }


def _controller_tick_us_numpy(
    ctrl: walking.WalkingController, sim: HexapodSim, seconds: float, ticks: int
) -> float:
    """Microseconds per control tick of `walking_step(..., xp=np)`, one robot, float64 NumPy.

    The measurements are the home readings of the simulator (robot 0), fixed; the state is fed
    back and restarts from `init_walking` every `ticks` ticks.
    """
    r = sim.reset(jax.random.PRNGKey(0), 1).readings
    meas = walking.Measurements(
        *(np.asarray(x[0], np.float64) for x in (r.joint_angle, r.motor_angle, r.gyro, r.roll_pitch))
    )
    command = gait.GaitCommand(
        *(np.asarray(x[0], np.float64) for x in command_schedule(ctrl, [Segment(0.0, vx=WALK_VX)], 1))
    )
    start = walking.init_walking(ctrl, np)
    last: list[Any] = []

    def episode() -> None:
        cstate = start
        for _ in range(ticks):
            cstate, current, _info = walking.walking_step(cstate, meas, command, ctrl, np)
        last[:] = [current]

    episode()  # warm-up
    if not np.all(np.isfinite(last[0])):
        raise FloatingPointError("the NumPy controller produced non-finite currents")
    calls, elapsed = time_calls(episode, seconds)
    return elapsed / (calls * ticks) * 1e6


def _enum_name(value: Any, prefix: str) -> str:
    """`mjSOL_NEWTON` -> `newton`."""
    return value.name.removeprefix(prefix).lower()


def _peak_rss_mb() -> float:
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 2**20 if sys.platform == "darwin" else rss / 1024  # bytes on macOS, KB on Linux


def _check_arguments(batch_sizes: Sequence[int], seconds: float, steps_per_call: int) -> tuple[int, ...]:
    sizes = tuple(batch_sizes)
    if not sizes or any(isinstance(b, bool) or not isinstance(b, (int, np.integer)) or b < 1 for b in sizes):
        raise ValueError(f"batch_sizes = {batch_sizes!r}; allowed: a non-empty sequence of integers >= 1")
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not seconds > 0:
        raise ValueError(f"seconds = {seconds!r}; allowed range: > 0 s")
    if not math.isfinite(seconds):
        raise ValueError(f"seconds = {seconds!r}; allowed range: finite, > 0 s")
    if (
        isinstance(steps_per_call, bool)
        or not isinstance(steps_per_call, (int, np.integer))
        or steps_per_call < 1
    ):
        raise ValueError(f"steps_per_call = {steps_per_call!r}; allowed range: integer >= 1")
    return tuple(int(b) for b in sizes)


def run_benchmark(
    batch_sizes: Sequence[int] = DEFAULT_BATCH_SIZES,
    seconds: float = DEFAULT_SECONDS,
    params: HexapodParams | None = None,
    *,
    steps_per_call: int = DEFAULT_STEPS_PER_CALL,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Measures C MuJoCo, `mujoco.rollout`, MJX, `HexapodSim`, the closed loop and the controller in one run.

    Args:
      batch_sizes: MJX batch sizes to time, in order; the first one gives `compile_s`.
      seconds: wall-clock timing window of each measurement (s); ~2 s or more for stable numbers.
      params: the robot; defaults to `HexapodParams()`.
      steps_per_call: physics steps per MJX call (the `lax.scan` length) and the horizon after
        which every path restarts from the home keyframe.
      log: called with a progress line before each measurement (e.g. print to stderr).

    Returns:
      A JSON-serialisable dict: `native_steps_per_s`, `native_rollout_steps_per_s`,
      `mjx_steps_per_s_by_batch` (batch size as a string key), `mjx_steps_per_s`, `mjx_best_batch`,
      `ratio_mjx_to_native`, `ratio_mjx_to_native_rollout`, `compile_s`, `sim_control_steps_per_s`,
      `sim_physics_steps_per_s`, `mjx_closed_loop_steps_per_s` (physics env-steps/s, comparable
      with `mjx_steps_per_s`), `mjx_closed_loop_control_steps_per_s`, `closed_loop_batch`,
      `closed_loop_to_physics_ratio` (closed loop / physics-only MJX at the same batch),
      `controller_tick_us_jax` (whole batch), `controller_tick_us_jax_per_robot`,
      `controller_tick_us_jax_scan`, `controller_tick_us_numpy` (one robot), `env_steps_per_s`
      (the training env's step, `env_steps_per_s`: physics env-steps/s, comparable with
      `mjx_steps_per_s`), `env_control_steps_per_s`, `env_to_physics_ratio`, `processes`,
      `engine_mujoco_closed_loop_steps_per_s`, `engine_mjx_closed_loop_steps_per_s`,
      `engine_ratio_mujoco_to_mjx`, `engine_mujoco_env_steps_per_s`,
      `engine_env_ratio_mujoco_to_mjx` (`engine_rows`),
      `closed_loop_scaling`, `mjx_scaling`, `native_rollout_scaling` and their rows in `scaling`
      (`scaling_rows`; {} on the run's processes other than 0), `peak_rss_mb`,
      `machine`, `versions`, `date`, `model`, `settings` and a few diagnostics.

    Raises:
      ValueError: an argument out of range.
      FloatingPointError: a physics or controller path produced non-finite states or currents.
    """
    sizes = _check_arguments(batch_sizes, seconds, steps_per_call)
    say = log or (lambda _msg: None)
    params = params or HexapodParams()
    if not scaleout.is_main():  # the other processes of the run take part in the scaling rows only
        scaleout.barrier()
        scaling_rows(params, scaleout.broadcast(None), seconds, int(steps_per_call))
        return {}
    m = build_model(params)
    horizon = int(steps_per_call)
    nthread = os.cpu_count() or 1
    rollout_batch = ROLLOUT_STATES_PER_THREAD * nthread
    started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    t_start = time.perf_counter()

    # C MuJoCo is timed before and after the MJX section and averaged, so slow drift of a shared
    # machine does not bias the MJX / native ratio.
    say("C MuJoCo: mj_step, one thread (1 of 2)")
    native_runs = [native_steps_per_s(m, seconds, horizon)]

    say(f"MJX: compiling the batched step at batch {sizes[0]} (persistent cache off)")
    batched, home = _mjx_batched_step(m, horizon)
    by_batch: dict[str, float] = {}
    warm_mjx: dict[int, Callable] = {}  # each batch's compiled rollout, for the scaling rows
    compile_s = lower_s = float("nan")
    for i, batch in enumerate(sizes):
        data = jax.tree_util.tree_map(lambda x, b=batch: jnp.broadcast_to(x, (b, *x.shape)), home)
        t0 = time.perf_counter()
        if i == 0:
            with persistent_cache_disabled():
                lowered = batched.lower(data)
                lower_s = time.perf_counter() - t0
                compiled = lowered.compile()
            compile_s = time.perf_counter() - t0
        else:
            say(f"MJX: compiling batch {batch}")
            compiled = batched.lower(data).compile()
        out = jax.block_until_ready(compiled(data))  # warm-up
        if not (np.all(np.isfinite(out.qpos)) and np.all(np.isfinite(out.qvel))):
            raise FloatingPointError(f"MJX produced non-finite states at batch {batch}")
        say(f"MJX: timing batch {batch}")
        warm_mjx[batch] = lambda c=compiled, d=data: jax.block_until_ready(c(d))
        calls, elapsed = time_calls(warm_mjx[batch], seconds)
        by_batch[str(batch)] = batch * horizon * calls / elapsed
        del compiled, out, data
    best_batch = int(max(by_batch, key=by_batch.get))
    best_mjx = warm_mjx.pop(best_batch)
    warm_mjx.clear()  # the other batches' programs and data
    mjx_best = by_batch[str(best_batch)]

    say("C MuJoCo: mj_step, one thread (2 of 2)")
    native_runs.append(native_steps_per_s(m, seconds, horizon))
    native = sum(native_runs) / len(native_runs)
    say(f"C MuJoCo: mujoco.rollout, {nthread} threads x {rollout_batch} states")
    native_rollout = native_rollout_steps_per_s(m, seconds, horizon, nthread, rollout_batch)

    say(f"HexapodSim.step at batch {best_batch}")
    sim = _sim_control_steps_per_s(params, best_batch, seconds, horizon)

    ctrl = walking.WalkingController(robot=params)
    walk_sim = HexapodSim(params)
    ticks = max(1, horizon // walk_sim.n_substeps)  # the same physics horizon as the other paths
    say(f"closed loop (walking controller + HexapodSim.step): compiling and timing batch {best_batch}")
    loop = _closed_loop_steps_per_s(ctrl, walk_sim, best_batch, seconds, ticks)
    say(f"walking controller alone, JAX, batch {best_batch}")
    tick_jax = _controller_tick_us_jax(ctrl, walk_sim, best_batch, seconds, ticks)
    say("walking controller alone, NumPy float64, one robot")
    tick_numpy = _controller_tick_us_numpy(ctrl, walk_sim, seconds, ticks)
    say(f"training env step (rsl-rl VecEnv, residual task), batch {best_batch}")
    env = env_steps_per_s(best_batch, seconds)
    say(f"training env step on the C MuJoCo engine, batch {best_batch}")
    env_c = env_steps_per_s(best_batch, seconds, engine="mujoco")
    scaleout.barrier()  # the other processes join here
    warm = {"closed_loop": loop.pop("call"), "mjx": best_mjx}
    scaling = scaling_rows(params, scaleout.broadcast(best_batch), seconds, horizon, log=say, warm=warm)

    return {
        "native_steps_per_s": round(native, 1),
        "native_steps_per_s_runs": [round(v, 1) for v in native_runs],
        "native_rollout_steps_per_s": round(native_rollout, 1),
        "mjx_steps_per_s_by_batch": {k: round(v, 1) for k, v in by_batch.items()},
        "mjx_steps_per_s": round(mjx_best, 1),
        "mjx_best_batch": best_batch,
        "ratio_mjx_to_native": ratio(mjx_best, native),
        "ratio_mjx_to_native_rollout": ratio(mjx_best, native_rollout),
        "compile_s": round(compile_s, 2),
        "compile_lower_s": round(lower_s, 2),
        "compile_batch": sizes[0],
        "sim_control_steps_per_s": round(sim["sim_control_steps_per_s"], 1),
        "sim_physics_steps_per_s": round(sim["sim_physics_steps_per_s"], 1),
        "sim_physics_fraction_of_mjx": ratio(sim["sim_physics_steps_per_s"], mjx_best),
        "sim_first_call_s": round(sim["sim_first_call_s"], 2),
        "sim_batch": best_batch,
        "sim_diverged": sim["sim_diverged"],
        "mjx_closed_loop_steps_per_s": round(loop["physics_steps_per_s"], 1),
        "mjx_closed_loop_control_steps_per_s": round(loop["control_steps_per_s"], 1),
        "closed_loop_batch": best_batch,
        "closed_loop_to_physics_ratio": ratio(loop["physics_steps_per_s"], mjx_best),
        "closed_loop_first_call_s": round(loop["first_call_s"], 2),
        "controller_tick_us_jax": round(tick_jax["call_us"], 2),
        "controller_tick_us_jax_per_robot": round(tick_jax["call_us"] / best_batch, 3),
        "controller_tick_us_jax_scan": round(tick_jax["scan_us"], 2),
        "controller_tick_us_numpy": round(tick_numpy, 2),
        "env_steps_per_s": round(env["physics_steps_per_s"], 1),
        "env_control_steps_per_s": round(env["control_steps_per_s"], 1),
        "env_to_physics_ratio": ratio(env["physics_steps_per_s"], mjx_best),
        "env_first_call_s": round(env["first_call_s"], 2),
        **engine_rows(scaling, env, env_c),
        "processes": scaling["processes"],
        "closed_loop_scaling": scaling["closed_loop"]["scaling"],
        "mjx_scaling": scaling["mjx"]["scaling"],
        "native_rollout_scaling": scaling["native_rollout"]["scaling"],
        "scaling": scaling,
        "peak_rss_mb": round(_peak_rss_mb(), 1),
        "total_s": round(time.perf_counter() - t_start, 1),
        "date": started,  # start of the run, UTC
        "machine": {
            "platform": platform.platform(),
            "machine": platform.machine(),
            "cpu_model": cpu_model(),
            "cpu_count": nthread,
            "python": platform.python_version(),
            "jax_backend": jax.default_backend(),
            "jax_devices": [str(d) for d in jax.devices()],
        },
        "versions": installed_versions(),
        "model": {
            "nq": m.nq,
            "nv": m.nv,
            "nu": m.nu,
            "contact_pairs": m.npair,
            "timestep": float(m.opt.timestep),
            "iterations": int(m.opt.iterations),
            "ls_iterations": int(m.opt.ls_iterations),
            "solver": _enum_name(mujoco.mjtSolver(m.opt.solver), "mjSOL_"),
            "cone": _enum_name(mujoco.mjtCone(m.opt.cone), "mjCONE_"),
            "integrator": _enum_name(mujoco.mjtIntegrator(m.opt.integrator), "mjINT_"),
            "n_substeps": params.sim.n_substeps,
        },
        "settings": {
            "batch_sizes": list(sizes),
            "seconds": float(seconds),
            "steps_per_call": horizon,
            "rollout_threads": nthread,
            "rollout_states": rollout_batch,
            "dtype": "float32",
            "ctrl": "zero",
            "closed_loop_ticks": ticks,
            "walk_command_vx": WALK_VX,
        },
    }
