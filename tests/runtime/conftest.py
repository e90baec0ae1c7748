"""Shared by the runtime's tests: edits of a bundle's files, the replay of a tick log, and
``hexapod hw-sim`` in another process (tests/conftest.py has the bundle export and the loop
runner, which tests/export and tests/commands share)."""

from __future__ import annotations

import json
import pathlib
import subprocess

import pytest

from hexapod_mjx.runtime import bundle as B
from hexapod_mjx.runtime.loop import run_loop
from hexapod_mjx.runtime.replay_backend import ReplayHardware


@pytest.fixture(scope="session")
def rehash():
    """`rehash(path)` rewrites the manifest's hashes of the bundle at `path`: a consistent but
    edited bundle (tests the content checks)."""

    def rewrite(path: pathlib.Path) -> None:
        manifest = json.loads((path / B.MANIFEST).read_text())
        manifest["files"] = {name: B.sha256(path / name) for name in manifest["files"]}
        (path / B.MANIFEST).write_text(json.dumps(manifest))

    return rewrite


@pytest.fixture(scope="session")
def edit_json():
    """`edit_json(path, name, change)` applies `change` to the parsed JSON file `name` of the bundle
    at `path` (its hash left as it was)."""

    def edit(path: pathlib.Path, name: str, change) -> None:
        doc = json.loads((path / name).read_text())
        change(doc)
        (path / name).write_text(json.dumps(doc))

    return edit


@pytest.fixture(scope="session")
def replay_commands():
    """`replay_commands(controller, log_path)` runs `controller`, unpaced, on the readings of the
    tick log at `log_path` to its end; the commands it wrote."""

    def replay(controller, log_path: pathlib.Path):
        hardware = ReplayHardware(log_path)
        hardware.open()
        run_loop(hardware, controller, len(hardware.records) + 1, paced=False)
        return hardware.commands[: hardware.written]

    return replay


@pytest.fixture()
def hw_sim(hexapod_process):
    """`hw_sim(*options)` starts ``hexapod hw-sim`` on a free UDP port of 127.0.0.1 (it exits after
    5 s without a frame); the process and its port. Killed at the end of the test."""

    def start(*options: str) -> tuple[subprocess.Popen, int]:
        argv = ("hw-sim", "--port", "0", "--idle-timeout", "5", *options)
        proc = hexapod_process(*argv, stdout=subprocess.PIPE)
        line = proc.stdout.readline()
        assert line.startswith("hw-sim listening on 127.0.0.1:"), line
        return proc, int(line.rsplit(":", 1)[1])

    return start
