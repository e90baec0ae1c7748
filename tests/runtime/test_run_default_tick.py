"""``hexapod run`` without ``--tick-backend``: the bundle's generated C tick (native) where it can be
compiled, else the NumPy tick with a warning that names why; a replay runs the tick backend its
log was recorded with, so it repeats the run bit for bit."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from hexapod_mjx.runtime.tick_log import read_log


@pytest.fixture(scope="module")
def native_bundle(tmp_path_factory, native_cache, export_thesis):
    return export_thesis(tmp_path_factory.mktemp("native"), native_tick=True)


def _run(hexapod, bundle, *argv, env=None):
    done = hexapod("run", "--bundle", str(bundle.path), "--free-run", "--quiet", *argv, env=env)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout), done.stderr.strip().splitlines()


def test_the_default_is_the_native_tick_and_a_replay_repeats_it(native_bundle, hexapod, tmp_path):
    log, again = tmp_path / "run.log", tmp_path / "replay.log"
    out, stderr = _run(hexapod, native_bundle, "--hardware", "mujoco", "--seconds", "2", "--log", str(log))
    assert out["tick_backend"] == "native" and stderr == [] and out["faults"] == []
    header, records = read_log(log)
    assert header["tick_backend"] == "native"
    replay, stderr = _run(
        hexapod, native_bundle, "--hardware", "replay", "--replay", str(log), "--log", str(again)
    )
    assert replay["tick_backend"] == "native" and stderr == []
    assert np.array_equal(read_log(again)[1]["command"], records["command"])  # bit for bit


def test_without_tick_c_or_a_compiler_it_falls_back_to_numpy_naming_why(
    native_bundle, thesis_bundle, hexapod, tmp_path
):
    out, stderr = _run(hexapod, thesis_bundle, "--hardware", "mujoco", "--seconds", "0.1")
    assert out["tick_backend"] == "numpy"
    assert stderr == [
        f"hexapod run: warning: the native tick is not available (RuntimeController.tick_backend = "
        f"'native': bundle {thesis_bundle.path} has no tick.c (the generated C tick); re-export it with "
        "`hexapod export`); running the NumPy tick"
    ]
    env = {**os.environ, "CC": "hx-no-such-cc", "HEXAPOD_NATIVE_CACHE": str(tmp_path / "empty")}
    out, stderr = _run(hexapod, native_bundle, "--hardware", "mujoco", "--seconds", "0.1", env=env)
    assert out["tick_backend"] == "numpy" and len(stderr) == 1
    assert stderr[0].startswith(
        "hexapod run: warning: the native tick is not available (native tick: no C compiler"
    )
    assert stderr[0].endswith("); running the NumPy tick")


def test_an_explicit_native_tick_that_cannot_be_had_is_refused_in_one_line(thesis_bundle, hexapod):
    done = hexapod("run", "--bundle", str(thesis_bundle.path), "--tick-backend", "native", "--seconds", "0.1")
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines() == [
        f"hexapod run: RuntimeController.tick_backend = 'native': bundle {thesis_bundle.path} has no tick.c "
        "(the generated C tick); re-export it with `hexapod export`"
    ]
