"""Shared test setup: 64-bit JAX available (the simulator still defaults to float32) and JAX's
persistent compilation cache, so each MJX program compiles once per machine.

tests/float32/ runs in its own process with 64-bit JAX off (`test_float32_suite.py` starts it
with HEXAPOD_FLOAT32_TESTS=1): Brax's training wrappers need JAX's default float to be the env's
float32, and switching x64 off and on inside one process is not safe (JAX's internal caches keep
traces of index arithmetic from one mode and reuse them in the other: "lax.add requires
arguments to have the same dtypes, got int32, int64").
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

from hexapod_mjx.commands import startup  # imports no JAX

# XLA's CPU backend without its MLIR fusion emitters, as the commands run it
# (`startup.xla_flags`), before JAX starts its backend, for the library calls that bypass the
# CLI; the suite's subprocesses inherit it (tests/float32's process among them). The suite is
# compile-bound and the fusion emitters are most of a compile (openxla/xla#41173 is a report of
# their cost): measured on the 2-core CI machine (2026-12-25, one core, cold, the residual env's
# reset and step at batch 2): 40 + 49 s -> 17 + 28 s at the suite's level below, 57 + 89 s ->
# 31 + 40 s at the full level.
os.environ["XLA_FLAGS"] = startup.xla_flags(os.environ.get("XLA_FLAGS", ""))

import jax  # noqa: E402
import pytest  # noqa: E402

FLOAT32_RUN = os.environ.get("HEXAPOD_FLOAT32_TESTS") == "1"
collect_ignore = [] if FLOAT32_RUN else ["float32"]

if not FLOAT32_RUN:
    jax.config.update("jax_enable_x64", True)
_CACHE = pathlib.Path(
    os.environ.get("HEXAPOD_JAX_CACHE", pathlib.Path(__file__).parent.parent / ".jax_cache")
)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
# The commands the suite runs (`hexapod_mjx.cli.main` in-process and in subprocesses) point JAX's
# cache at HEXAPOD_JAX_CACHE (`commands.startup`): the same directory.
os.environ["HEXAPOD_JAX_CACHE"] = str(_CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
# The commands run in one process (`hexapod --processes` defaults to one per core);
# tests/test_scaleout.py starts its multi-process runs itself.
os.environ["HEXAPOD_PROCESSES"] = "1"

# XLA's cheapest optimization level (`jax_disable_most_optimizations`) for the suite's programs,
# which are compiled once and run briefly: the clean-clone suite is compile-bound. Measured on the
# 2-core CI machine (2026-12-18, cold cache, --durations): test_envs' fixture 225 -> 105 s,
# test_gradients' 227 / 216 -> 173 / 146 s, the float32 suite 305 -> 212 s. Files that run long
# rollouts lose with it (the README's `hexapod walk`, 64 robots x 20 s: 207 -> 478 s): they keep
# the full level. The environment variable carries the level to the suite's subprocesses.
FULLY_OPTIMIZED_FILES = ("test_walking.py", "test_eval_report.py")
_LEVEL = "JAX_DISABLE_MOST_OPTIMIZATIONS"
os.environ[_LEVEL] = "1"
jax.config.update("jax_disable_most_optimizations", True)


@pytest.fixture(autouse=True, scope="module")
def xla_optimization_level(request):
    """The full XLA optimization level for the modules of `FULLY_OPTIMIZED_FILES` (each test file
    runs whole on one worker: `--dist loadfile`)."""
    if request.path.name not in FULLY_OPTIMIZED_FILES:
        yield
        return
    jax.config.update("jax_disable_most_optimizations", False)
    os.environ[_LEVEL] = "0"
    try:
        yield
    finally:
        jax.config.update("jax_disable_most_optimizations", True)
        os.environ[_LEVEL] = "1"


# The suite runs on two workers, one test file per worker at a time (`--dist loadfile`), in the
# order of collection (`--no-loadscope-reorder`; xdist's default order is by the number of tests
# in a file, which left the single 200-s test of test_float32_suite.py for the end). Files are
# handed out as workers become free, so the wall time is closest to half the total when the
# longest files go first (longest-processing-time-first scheduling).
# The order: the slowest files of the suite on the 2-core CI machine (--durations, 2026-12-25,
# at the optimization levels and the XLA flag above; seconds of one worker).
SLOWEST_FILES_FIRST = (
    "test_envs.py",  # 324
    "test_gradients.py",  # 253
    "test_eval_report.py",  # 250
    "test_cli.py",  # 205
    "test_walking.py",  # 165
    "test_float32_suite.py",  # 136
    "test_scaleout.py",  # 107
    "test_gym_env.py",  # 104
    "test_sim.py",  # 92
    "test_tune.py",  # 87
    "test_smoothed_backward.py",  # 83
    "test_rsl_rl_env.py",  # 71
    "test_residual_train.py",  # 64
    "test_engine_mujoco.py",  # 62
)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(SLOWEST_FILES_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: files stay whole


@pytest.fixture(scope="module")
def native_cache(tmp_path_factory) -> pathlib.Path:
    """A compiled-library cache of the module's own for the native tick (`native_tick.cache_dir`):
    each module's generated ticks compile once, and never into the user's cache."""
    path = tmp_path_factory.mktemp("native_cache")
    previous = os.environ.get("HEXAPOD_NATIVE_CACHE")
    os.environ["HEXAPOD_NATIVE_CACHE"] = str(path)
    yield path
    if previous is None:
        del os.environ["HEXAPOD_NATIVE_CACHE"]
    else:
        os.environ["HEXAPOD_NATIVE_CACHE"] = previous


# --- Shared by the runtime, export and command tests (tests/runtime, tests/export, tests/commands).
# The package is imported inside the fixtures, so that importing this file leaves JAX's settings
# above as they are (tests/float32 imports it too).
HEXAPOD = (sys.executable, "-m", "hexapod_mjx.cli")


@pytest.fixture(scope="session")
def hexapod():
    """Runs ``hexapod ARGV...`` in a fresh interpreter to its end: `hexapod(*argv, timeout=300,
    env=None)`, the completed process (text; stdout and stderr captured)."""

    def run(*argv: str, timeout: float = 300, env: dict | None = None) -> subprocess.CompletedProcess:
        return subprocess.run([*HEXAPOD, *argv], capture_output=True, text=True, timeout=timeout, env=env)

    return run


@pytest.fixture()
def hexapod_process():
    """Starts ``hexapod ARGV...`` in another process: `hexapod_process(*argv, **popen_options)`, the
    process (text mode); any that still runs at the end of the test is killed."""
    started = []

    def start(*argv: str, **options) -> subprocess.Popen:
        started.append(subprocess.Popen([*HEXAPOD, *argv], text=True, **options))
        return started[-1]

    yield start
    for proc in started:
        proc.kill()
        proc.wait()


GATE = ((0.002, 0.01), (0.05, 0.3))  # export_thesis's gate bands: tilt (rad), tilt rate (rad/s)


@pytest.fixture(scope="session")
def export_thesis():
    """Exports the thesis controller's bundle to `root`/bundle and loads it: `export_thesis(root,
    policy_hidden=None, native_tick=False)`. With `policy_hidden`, a random residual MLP of those
    hidden sizes (`random_policy_onnx`, written to `root`/policy.onnx) rides along at action scales
    0.02 m and 0.3 A, residual gain 0.7 and a disturbance gate narrow enough (`GATE`) to be
    partly open on most walking ticks; with `native_tick`, tick.c."""
    from hexapod_mjx.controllers import config
    from hexapod_mjx.controllers.residual import ResidualScales
    from hexapod_mjx.export.bundle import export_bundle
    from hexapod_mjx.runtime import bundle as B

    def export(root: pathlib.Path, policy_hidden: tuple[int, ...] | None = None, native_tick: bool = False):
        policy = {}
        if policy_hidden is not None:
            from hexapod_mjx.benchmarks.runtime import random_policy_onnx

            policy = dict(
                policy_onnx=random_policy_onnx(root / "policy.onnx", hidden=policy_hidden),
                policy_scales=ResidualScales(0.02, 0.3, gain=0.7, gate_tilt=GATE[0], gate_rate=GATE[1]),
            )
        path = export_bundle(root / "bundle", config.thesis_controller(), native_tick=native_tick, **policy)
        return B.load_bundle(path)

    return export


@pytest.fixture(scope="module")
def thesis_bundle(tmp_path_factory, export_thesis):
    """The thesis controller's bundle (no policy, no tick.c), exported once for the module; the
    tests only read it."""
    return export_thesis(tmp_path_factory.mktemp("b"))


@pytest.fixture(scope="session")
def run_logged():
    """The runtime loop, unpaced, with every tick logged: `run_logged(controller, hardware, ticks,
    log_path, header=None, **run_loop_options)` opens `hardware`, runs `ticks` ticks, closes the log
    and the hardware; the loop's result, the log's records and its safety events."""
    from hexapod_mjx.runtime.loop import run_loop
    from hexapod_mjx.runtime.tick_log import TickLog, read_events, read_log

    def run(controller, hardware, ticks: int, log_path: pathlib.Path, header: dict | None = None, **options):
        hardware.open()
        log = TickLog(log_path, header or {})
        try:
            result = run_loop(hardware, controller, ticks, paced=False, log=log, **options)
        finally:
            log.close()
            hardware.close()
        return result, read_log(log_path)[1], read_events(log_path)

    return run


class TickParity:
    """A compiled tick backend (`xla`: tests/export/test_runtime_xla_tick.py; `native`:
    tests/runtime/test_runtime_native_tick.py) against the NumPy one on the same readings: the
    NumPy run of a bundle on mujoco is logged, and the compiled backend replays its readings."""

    TICKS = 700  # bring-up 1.52 s (380 ticks at 250 Hz), then 320 walking ticks (1.28 s)
    TOLERANCE_A = 1e-9
    COMPARED = ("controller_current", "command", "action", "height", "contact", "stance_weight", "gait_phase")

    def __init__(self, export_thesis, run_logged) -> None:
        self.export_thesis, self.run_logged = export_thesis, run_logged

    def run(self, bundle, hardware, log_path: pathlib.Path, tick_backend: str, fused_update: bool = True):
        """Runs a controller of `tick_backend` on `hardware` for `TICKS`, logging every tick; the records."""
        from hexapod_mjx.runtime.controller import RuntimeController

        controller = RuntimeController(bundle, tick_backend=tick_backend)
        result, records, _ = self.run_logged(
            controller, hardware, self.TICKS, log_path, fused_update=fused_update
        )
        assert result.faults == 0
        return records

    def both(self, tmp_path_factory, tick_backend: str) -> dict[bool, tuple]:
        """`record_and_replay` without and with a policy (False, True), each in a folder of its own."""
        return {
            p: self.record_and_replay(tmp_path_factory.mktemp(f"{tick_backend}_{p}"), p, tick_backend)
            for p in (False, True)
        }

    def record_and_replay(self, root: pathlib.Path, with_policy: bool, tick_backend: str) -> tuple:
        """The thesis controller's bundle (with a random 118-64-64-36 policy if asked, with tick.c
        for the native backend), its NumPy run on mujoco (log path and records) and the replay of
        that log on `tick_backend`."""
        from hexapod_mjx.runtime.mujoco_backend import MujocoHardware
        from hexapod_mjx.runtime.replay_backend import ReplayHardware

        native = tick_backend == "native"
        bundle = self.export_thesis(root, (64, 64) if with_policy else None, native_tick=native)
        numpy_log = root / "numpy.log"
        hardware = MujocoHardware(bundle.controller.controller.robot, seed=3)
        recorded = self.run(bundle, hardware, numpy_log, "numpy")
        replayed = self.run(bundle, ReplayHardware(numpy_log), root / f"{tick_backend}.log", tick_backend)
        return bundle, numpy_log, recorded, replayed

    def assert_walk_equals_numpy(self, runs: tuple) -> None:
        """The compiled backend's replay (`runs`, of `record_and_replay`) walked the same 320 ticks
        with the same currents, actions and diagnostics (to `TOLERANCE_A`), and the bring-up
        stages, which stay NumPy with every backend, are bit-identical."""
        import numpy as np

        from hexapod_mjx.runtime.bringup import Stage

        bundle, _, recorded, replayed = runs
        walking = recorded["stage"] == Stage.WALK
        assert walking.sum() == self.TICKS - 380 and np.array_equal(replayed["stage"], recorded["stage"])
        assert np.abs(recorded["controller_current"][walking]).max() > 0.5  # a walk, not zeros
        if bundle.policy is not None:  # the policy acted, faded in, through a gate partly open
            from hexapod_mjx.controllers.residual import disturbance_gate

            assert np.abs(recorded["action"][walking]).max() > 0.01
            gate = disturbance_gate(recorded["gyro"][walking], recorded["roll_pitch"][walking], *GATE)
            assert ((gate > 0) & (gate < 1)).mean() > 0.2, np.percentile(gate, [10, 50, 90])
        for field in self.COMPARED:
            difference = np.abs(replayed[field] - recorded[field]).max()
            assert difference < self.TOLERANCE_A, (field, difference)
        assert np.array_equal(replayed["action_clipped"], recorded["action_clipped"])
        assert np.array_equal(replayed["command"][~walking], recorded["command"][~walking])

    def assert_repeats(self, runs: tuple, log_path: pathlib.Path, tick_backend: str) -> None:
        """The backend's replay of the same log once more (its compiled program or library reused)
        gives the commands and currents of `runs` bit for bit."""
        import numpy as np

        from hexapod_mjx.runtime.replay_backend import ReplayHardware

        bundle, numpy_log, _, replayed = runs
        again = self.run(bundle, ReplayHardware(numpy_log), log_path, tick_backend)
        assert np.array_equal(again["command"], replayed["command"])
        assert np.array_equal(again["controller_current"], replayed["controller_current"])


@pytest.fixture(scope="session")
def tick_parity(export_thesis, run_logged) -> TickParity:
    return TickParity(export_thesis, run_logged)


@pytest.fixture(params=[False, True], ids=["controller", "with_policy"])
def tick_runs(request, parity_runs) -> tuple:
    """Without and with a policy, one of `parity_runs`: the test file's module fixture of
    `TickParity.both` for its backend."""
    return parity_runs[request.param]
