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
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

# The suite runs on two workers, one test file per worker at a time (`--dist loadfile`), in the
# order of collection (`--no-loadscope-reorder`; xdist's default order is by the number of tests
# in a file, which left the single 200-s test of test_float32_suite.py for the end). Files are
# handed out as workers become free, so the wall time is closest to half the total when the
# longest files go first (longest-processing-time-first scheduling).
# The order: the slowest files of the suite on the 2-core CI machine (--durations, 2026-12-14:
# 390, 280, 245, 245, 200, ~150, 130, 105, 85, 80 s).
SLOWEST_FILES_FIRST = (
    "test_envs.py",
    "test_gradients.py",
    "test_tune.py",
    "test_walking.py",
    "test_float32_suite.py",
    "test_gym_env.py",
    "test_cli.py",
    "test_eval_report.py",
    "test_residual_train.py",
    "test_sim.py",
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
