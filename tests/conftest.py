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

import jax
import pytest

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
# The order: the slowest files of the suite on the 2-core CI machine (--durations, 2026-12-18,
# at the optimization levels above).
SLOWEST_FILES_FIRST = (
    "test_envs.py",
    "test_walking.py",
    "test_gradients.py",
    "test_tune.py",
    "test_float32_suite.py",
    "test_eval_report.py",
    "test_cli.py",
    "test_sim.py",
    "test_residual_train.py",
    "test_gym_env.py",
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
