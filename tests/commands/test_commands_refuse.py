"""Every ``hexapod`` command refuses bad arguments and files the same way: exit status 2 and one
line that names what is wrong on stderr (argparse adds its usage lines above its own), never a
traceback. Each case is refused before any compilation or simulation, so the file is quick.

The cases run `hexapod_mjx.cli.main` in this process (what the console script calls: a fresh
interpreter per case imported JAX, MuJoCo and torch again, 5-25 s each on the 2-core CI machine);
two cases run the console script in its own process, for the process's exit status."""

from __future__ import annotations

import json
import os

import jax
import pytest

from hexapod_mjx import cli
from hexapod_mjx.cli import COMMANDS


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Files that are not what a command expects: text, a broken JSON, a controller file with a
    value out of range."""
    d = tmp_path_factory.mktemp("bad")
    (d / "text.bin").write_text("hello, not a log")
    (d / "broken.json").write_text("{")
    doc = {"format": "hexapod-mjx controller", "schema": 1, "controller": {"gait": {"cycle_time": -1.0}}}
    (d / "range.json").write_text(json.dumps(doc))
    (d / "bundle").mkdir()
    (d / "report").mkdir()
    (d / "report" / "metrics.json").write_text("{}")  # a report saved earlier
    return d


# (argv, text the last line of stderr must contain); {d} is the fixture's folder
CASES = [
    (["walk", "--seconds", "-1"], "--seconds: '-1': must be a finite number > 0"),
    (["walk", "--batch", "0"], "batch sizes must be integers >= 1"),
    (["walk", "--speed", "nan"], "NominalCommand.speed = nan"),
    (["walk", "--params", "{d}/missing.json"], "No such file"),
    (["walk", "--params", "{d}/broken.json"], "not valid JSON"),
    (["walk", "--params", "{d}/range.json"], "cycle_time"),
    (["walk", "--gait", "wave"], "use them with --params thesis"),
    (["bench", "--batch-sizes", "0"], "batch sizes must be integers >= 1"),
    (["bench", "--seconds", "x"], "'x' is not a number"),
    (
        ["bench", "--grad-seconds", "0.5"],
        "--grad-seconds: RolloutConfig.settle_seconds = 1.0 s; allowed: < seconds",
    ),
    (["bench", "--grad-seconds", "90"], "--grad-seconds: RolloutConfig.seconds = 90.0"),
    (["bench", "--grad-robots", "0"], "must be an integer >= 1"),
    (["bench", "--no-grad", "--grad-robots", "4"], "--no-grad goes without --grad-robots"),
    (["bench", "--no-grad", "--grad-backward", "smoothed"], "--no-grad goes without"),
    (["bench-gradients", "--seconds", "0.5"], "--seconds: RolloutConfig.settle_seconds = 1.0 s"),
    (["bench-gradients", "--pairs", "1"], "--pairs: 1: allowed range 2 to 4096"),
    (["bench-gradients", "--from-json", "{d}/missing.json"], "--from-json only redraws"),
    (
        ["bench-gradients", "--from-json", "{d}/broken.json", "--plot", "{d}/q.png"],
        "not a bench-gradients result",
    ),
    (["tune", "--backward", "smoothed"], "TuneConfig.backward = 'smoothed' shapes gradients"),
    (["tune", "--method", "guided", "--guide-alpha", "2"], "TuneConfig.guide_alpha = 2.0"),
    (["tune-table", "{d}/missing"], "no meta.json there; not a tuning run"),
    (["tune-table", "{d}", "--minutes", "0"], "must be a finite number > 0"),
    (["tune", "--budget-minutes", "0"], "must be a finite number > 0"),
    (["tune", "--resume", "{d}/missing"], "not a tuning checkpoint"),
    (["tune", "--method", "grad", "--engine", "mujoco"], "TuneConfig.engine = 'mujoco' has no gradients"),
    (["tune", "--heldout-seconds", "2"], "must be > 2 s (the first 2 s of each held-out walk"),
    (["tune", "--heldout-robots", "0"], "--heldout-robots"),
    (["tune", "--weight", "speed_target"], "expected NAME=VALUE"),
    (["tune", "--weight", "pace=1"], "unknown field(s) pace; allowed: speed,"),
    (["tune", "--weight", "speed_target=5"], "speed_target = 5.0 m/s; allowed range: >= 0 and <= 2"),
    (["walk", "--engine", "warp"], "argument --engine: invalid choice: 'warp'"),
    (["train", "--resume", "{d}/missing"], "--resume"),
    (["train", "--residual-gain", "2"], "in (0, 1]"),
    (["residual-eval", "--policy", "{d}/missing.json"], "no "),
    (["residual-eval", "{d}", "--robots", "4"], "--robots goes with --policy"),
    (["eval", "--controllers", "nobody"], "unknown controller 'nobody'"),
    (["eval", "--controllers", "{d}/missing.json"], "No such file"),
    (["eval", "--dpi", "10"], "allowed range 30 to 300"),
    (["eval", "--out", "{d}/report"], "exists and is not an empty folder; choose a new report folder"),
    (["export", "--out", "{d}/out", "--params", "{d}/range.json"], "cycle_time"),
    (["export", "--out", "{d}/out", "--residual-gain", "0.5"], "--residual-gain needs --policy"),
    (["run", "--bundle", "{d}/missing"], "not a directory"),
    (["run", "--bundle", "{d}/bundle"], "refusing to run"),
    (["run", "--bundle", "{d}/bundle", "--seconds", "-2"], "must be a finite number > 0"),
    (["hw-sim", "--bundle", "{d}/missing"], "not a directory"),
    (["hw-sim", "--loss", "1"], "in [0, 1)"),
    (["ecat-sim"], "--ifname IF is required"),
    (["bench-runtime", "tick", "--backends", "foo"], "allowed: a comma-separated list of numpy"),
    (["bench-runtime", "tick", "--spin-us", "-1"], "comma-separated microseconds"),
    (["bench-scaling", "tune", "--many", "1"], "argument --many: 1: allowed range 2 to 4096"),
    (["bench-scaling", "train", "--iterations", "1"], "argument --iterations: 1: allowed range 2 to 100000"),
    (["info", "--xml"], "expected one argument"),
]


def test_every_command_has_a_refusal_case():
    assert {c.name for c in COMMANDS} == {argv[0] for argv, _ in CASES}


JAX_SETTINGS = ("jax_enable_compilation_cache", "jax_compilation_cache_dir")


@pytest.fixture()
def main_in_process(capfd):
    """`cli.main(argv)` here: (exit status, stderr) with the file descriptors captured (what a C
    library writes too); the environment variables and JAX settings a command sets before its
    work (`environment`, `startup.start_jax`) are put back afterwards, for the tests that follow
    in this worker."""
    environ = dict(os.environ)
    settings = {name: getattr(jax.config, name) for name in JAX_SETTINGS}

    def run(argv: list[str]) -> tuple[int, str]:
        capfd.readouterr()
        try:
            status = cli.main(argv)
        except SystemExit as e:  # argparse's refusals
            status = e.code
        return status, capfd.readouterr().err

    yield run
    os.environ.clear()
    os.environ.update(environ)
    for name, value in settings.items():
        jax.config.update(name, value)


def assert_refused(status: int, stderr: str, argv: list[str], message: str) -> None:
    assert status == 2, (status, stderr[-2000:])
    assert "Traceback" not in stderr, stderr[-2000:]
    last = stderr.strip().splitlines()[-1]
    assert message in last, stderr
    assert last.startswith(f"hexapod {argv[0]}"), last


@pytest.mark.parametrize(("argv", "message"), CASES, ids=[" ".join(a) for a, _ in CASES])
def test_bad_input_is_one_line_and_exit_status_2(files, argv, message, main_in_process):
    argv = [a.format(d=files) for a in argv]
    assert_refused(*main_in_process(argv), argv, message.format(d=files))


@pytest.mark.parametrize("command", ["walk --speed nan", "tune --resume {d}/missing"])  # a value, a file
def test_the_console_script_exits_with_the_refusals_status(files, command, hexapod):
    argv, message = next((a, m) for a, m in CASES if " ".join(a) == command)
    argv = [a.format(d=files) for a in argv]
    done = hexapod(*argv, timeout=120)
    assert_refused(done.returncode, done.stderr, argv, message.format(d=files))


def test_a_file_that_is_not_a_tick_log_is_refused_by_replay(files, tmp_path, thesis_bundle, hexapod):
    """``hexapod run --hardware replay`` with a file that is not a tick log (a traceback on
    f985752): one line naming the file, before the loop starts."""
    bundle = thesis_bundle.path
    for log in (files / "text.bin", files / "missing.log"):
        argv = ["run", "--bundle", str(bundle), "--hardware", "replay", "--replay", str(log)]
        done = hexapod(*argv, timeout=120)
        assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr[-2000:]
        assert done.stderr.strip().splitlines() == [
            f"hexapod run: {log}: not a hexapod-mjx tick log (magic b'HXTICKLG' missing)"
        ]
    truncated = tmp_path / "truncated.log"
    truncated.write_bytes(b"HXTICKLG\xff\xff")
    argv = ["run", "--bundle", str(bundle), "--hardware", "replay", "--replay", str(truncated)]
    done = hexapod(*argv, timeout=120)
    assert done.returncode == 2 and "its header does not read" in done.stderr, done.stderr[-2000:]
