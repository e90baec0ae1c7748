"""The ``hexapod`` console command (info, bench argument handling) and a tiny benchmark run."""

from __future__ import annotations

import argparse
import json
import math
import os
import re

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from jax.experimental.compilation_cache import compilation_cache

from hexapod_mjx import cli
from hexapod_mjx.benchmarks import physics as bench
from hexapod_mjx.commands import bench as bench_command
from hexapod_mjx.commands import startup, walk
from hexapod_mjx.identification import joint_resonances
from hexapod_mjx.model import build_model, hexapod_mjcf
from hexapod_mjx.params import HexapodParams, parameter_document, parameter_table


def _line(text: str, label: str) -> str:
    """The first output line that starts (after indentation) with `label`."""
    for line in text.splitlines():
        if line.strip().startswith(label):
            return line
    raise AssertionError(f"no line starting with {label!r} in:\n{text}")


def _number(line: str, unit: str) -> float:
    """The first number followed by `unit` in a line."""
    match = re.search(r"([-+]?\d+(?:\.\d+)?) " + re.escape(unit), line)
    assert match, f"no number with unit {unit!r} in {line!r}"
    return float(match.group(1))


# --- info ----------------------------------------------------------------------------------------
def test_info_reports_the_thesis_mass_and_heights(capsys):
    assert cli.main(["info"]) == 0
    out = capsys.readouterr().out
    total = _line(out, "total (model)")
    assert "9.48 kg" in total
    assert _number(total, "kg") == pytest.approx(mujoco.mj_getTotalmass(build_model()), abs=0.005)
    assert "0.43 m" in _line(out, "retracted")
    assert "0.60 m" in _line(out, "extended")
    assert "0.90 kg" in _line(out, "leg module")
    standing = _line(out, "standing")
    assert _number(standing, "m,") == pytest.approx(0.515, abs=1e-3)  # robot top, home pose
    assert "hip plane 0.295 m" in standing
    assert "43 / 42 / 18" in _line(out, "nq / nv / nu")
    assert "6" in _line(out, "contact pairs")
    assert "n_substeps 2" in _line(out, "sim_dt / ctrl_dt")


def test_info_resonances_match_the_leg_inertias():
    params = HexapodParams()
    res = joint_resonances(params)
    assert len(res) == 3
    for r in res:
        assert r["rotor_inertia"] == pytest.approx(params.actuator.armature, rel=1e-4)
        assert r["stiffness"] == pytest.approx(100.0)
        assert r["free_rotor_hz"] > r["held_rotor_hz"] > 0
        assert r["held_rotor_hz"] == pytest.approx(
            math.sqrt(r["stiffness"] / r["link_inertia"]) / (2 * math.pi)
        )
    # The knee sees only the tibia: a uniform rod about its end, m L^2 / 3 (plus the thin-rod radius term).
    leg = params.leg
    rod = leg.tibia_mass * (leg.a31**2 + leg.a32**2) / 3
    assert res[2]["link_inertia"] == pytest.approx(rod, rel=0.02)
    # The hip yaw and femur joints carry the femur and tibia too.
    assert res[0]["link_inertia"] > res[2]["link_inertia"]
    assert res[1]["link_inertia"] > res[2]["link_inertia"]


def test_info_params_prints_the_parameter_document(capsys):
    assert cli.main(["info", "--params"]) == 0
    out = capsys.readouterr().out
    assert out == parameter_document()
    assert out.endswith(parameter_table(HexapodParams()))


def test_info_xml_writes_the_generated_mjcf(tmp_path, capsys):
    path = tmp_path / "hexapod.xml"
    assert cli.main(["info", "--xml", str(path)]) == 0
    text = path.read_text(encoding="utf-8")
    assert text == hexapod_mjcf()
    model = mujoco.MjModel.from_xml_path(str(path))
    assert (model.nq, model.nv, model.nu, model.npair) == (43, 42, 18, 6)
    assert str(path) in capsys.readouterr().err


# --- bench arguments -----------------------------------------------------------------------------
@pytest.mark.parametrize("bad", ["0", "abc", "1,-4", "64,,256", "", "1.5"])
def test_bench_rejects_a_bad_batch_list_naming_the_option(bad, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["bench", "--batch-sizes", bad])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "argument --batch-sizes" in err
    assert repr(bad) in err


@pytest.mark.parametrize("bad", ["0", "-1", "nan", "inf", "fast"])
def test_bench_rejects_bad_seconds(bad, capsys):
    with pytest.raises(SystemExit):
        cli.main(["bench", "--seconds", bad])
    assert "argument --seconds" in capsys.readouterr().err


@pytest.mark.parametrize(
    "bad, says",
    [
        ("1", "in [0, 1)"),
        ("1.5", "in [0, 1)"),
        ("-0.1", "in [0, 1)"),
        ("nan", "in [0, 1)"),
        ("lossy", "not a number"),
    ],
)
def test_hw_sim_rejects_a_loss_outside_0_to_1(bad, says, capsys):
    with pytest.raises(SystemExit):
        cli.main(["hw-sim", "--loss", bad])
    err = capsys.readouterr().err
    assert "argument --loss" in err and repr(bad) in err and says in err


def test_hw_sim_parses_a_loss_below_1():
    assert cli.build_parser().parse_args(["hw-sim", "--loss", "0.1"]).loss == 0.1
    assert cli.build_parser().parse_args(["hw-sim", "--loss", "0"]).loss == 0.0


def test_bench_rejects_an_unknown_solver(capsys):
    with pytest.raises(SystemExit):
        cli.main(["bench", "--solver", "pgs"])
    assert "--solver" in capsys.readouterr().err


def test_bench_parses_good_arguments():
    args = cli.build_parser().parse_args(["bench", "--batch-sizes", "1, 64,256", "--seconds", "0.5"])
    assert args.batch_sizes == (1, 64, 256)
    assert args.seconds == 0.5
    defaults = cli.build_parser().parse_args(["bench"])
    assert defaults.batch_sizes is None and defaults.seconds is None and defaults.json is None


def test_engine_choices_are_the_simulators():
    from hexapod_mjx import sim
    from hexapod_mjx.commands.args import add_engine_argument

    parser = argparse.ArgumentParser()
    add_engine_argument(parser)
    (action,) = [a for a in parser._actions if a.dest == "engine"]
    assert tuple(action.choices) == sim.ENGINE_CHOICES and action.default == "auto"
    assert sim.resolve_engine("auto") == ("mujoco" if jax.default_backend() == "cpu" else "mjx")
    assert sim.resolve_engine("auto", gradients=True) == "mjx"
    with pytest.raises(ValueError, match="no gradients"):
        sim.resolve_engine("mujoco", gradients=True)


def test_bench_help_defaults_are_the_benchmark_defaults():
    assert bench_command.BENCH_DEFAULT_BATCH_SIZES == ",".join(str(b) for b in bench.DEFAULT_BATCH_SIZES)
    assert bench_command.BENCH_DEFAULT_SECONDS == bench.DEFAULT_SECONDS


def test_bench_prints_and_writes_the_results(monkeypatch, tmp_path, capsys):
    calls = []

    def fake_run_benchmark(**kwargs):
        calls.append(kwargs)
        print("Failed to import warp")  # what mujoco.mjx prints on import: must not reach stdout
        return {"native_steps_per_s": 1.5, "mjx_steps_per_s_by_batch": {"2": 3.0}}

    def fake_gradient(robots, seconds, timing_seconds, log, backward):
        calls.append((robots, seconds, timing_seconds, backward))
        return {"grad_compile_s": 7.0, "grad_to_forward_ratio": 0.25}

    from hexapod_mjx.benchmarks import gradient

    monkeypatch.setattr(bench, "run_benchmark", fake_run_benchmark)
    monkeypatch.setattr(gradient, "run_gradient_benchmark", fake_gradient)
    path = tmp_path / "bench.json"
    argv = ["bench", "--json", str(path), "--batch-sizes", "2,3", "--seconds", "0.25", "--solver", "cg"]
    grad_argv = ["--grad-robots", "4", "--grad-seconds", "1.5", "--grad-backward", "smoothed"]
    assert cli.main(argv + grad_argv) == 0
    kwargs, grad_args = calls
    assert kwargs["batch_sizes"] == (2, 3)
    assert kwargs["seconds"] == 0.25
    assert kwargs["params"].sim.solver == "cg"
    assert grad_args == (4, 1.5, 0.25, "smoothed")  # the gradient timed over the benchmark's window too
    captured = capsys.readouterr()
    physics = {"native_steps_per_s": 1.5, "mjx_steps_per_s_by_batch": {"2": 3.0}}
    assert json.loads(captured.out) == json.loads(path.read_text())
    assert json.loads(captured.out) == {**physics, "grad_compile_s": 7.0, "grad_to_forward_ratio": 0.25}
    assert "warp" in captured.err
    calls.clear()
    assert cli.main([*argv, "--no-grad"]) == 0 and len(calls) == 1  # the physics alone
    assert json.loads(capsys.readouterr().out) == physics


def test_bench_reports_a_diverged_simulation_in_one_line(monkeypatch, tmp_path, capsys):
    def diverging(**_kwargs):
        raise FloatingPointError("MJX produced non-finite states at batch 256")

    monkeypatch.setattr(bench, "run_benchmark", diverging)
    path = tmp_path / "bench.json"
    assert cli.main(["bench", "--no-grad", "--json", str(path)]) == 1
    captured = capsys.readouterr()
    assert captured.out == "" and not path.exists()
    assert captured.err.strip().splitlines()[-1] == (
        "hexapod bench: MJX produced non-finite states at batch 256; no results written"
    )


def test_run_benchmark_rejects_bad_arguments():
    with pytest.raises(ValueError, match="batch_sizes"):
        bench.run_benchmark(batch_sizes=(0,))
    with pytest.raises(ValueError, match="batch_sizes"):
        bench.run_benchmark(batch_sizes=())
    with pytest.raises(ValueError, match="seconds"):
        bench.run_benchmark(seconds=0)
    with pytest.raises(ValueError, match="steps_per_call"):
        bench.run_benchmark(steps_per_call=0)


# --- benchmark internals -------------------------------------------------------------------------
def test_xla_flags_turn_the_cpu_fusion_emitters_off_unless_the_user_chose():
    off = "--xla_cpu_use_fusion_emitters=false"
    assert startup.xla_flags("") == off
    assert startup.xla_flags("--xla_dump_to=d") == f"--xla_dump_to=d {off}"
    assert startup.xla_flags(startup.xla_flags("--xla_dump_to=d")) == f"--xla_dump_to=d {off}"
    assert startup.xla_flags("--xla_cpu_use_fusion_emitters=true") == "--xla_cpu_use_fusion_emitters=true"


def test_a_jax_command_starts_with_the_commands_xla_flags(monkeypatch):
    # cli.main sets XLA_FLAGS before the command's JAX starts (start_jax) and before any launch
    seen = []
    monkeypatch.setenv("XLA_FLAGS", "--xla_dump_to=d")
    monkeypatch.setattr(startup, "start_jax", lambda option: seen.append(os.environ["XLA_FLAGS"]))
    monkeypatch.setattr(walk, "run", lambda args: seen.append(os.environ["XLA_FLAGS"]) or 0)
    assert cli.main(["walk"]) == 0
    assert seen == ["--xla_dump_to=d --xla_cpu_use_fusion_emitters=false"] * 2


def test_persistent_cache_disabled_really_bypasses_the_cache(tmp_path):
    names = (
        "jax_compilation_cache_dir",
        "jax_persistent_cache_min_compile_time_secs",
        "jax_persistent_cache_min_entry_size_bytes",
        "jax_enable_compilation_cache",
    )
    saved = {n: getattr(jax.config, n) for n in names}
    compilation_cache.reset_cache()
    jax.config.update("jax_compilation_cache_dir", str(tmp_path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_enable_compilation_cache", True)
    x = np.arange(3.0, dtype=np.float32)  # numpy: creating it compiles nothing
    try:
        with bench.persistent_cache_disabled():
            jax.jit(lambda v: jnp.sin(v) * 3.25 + 0.125).lower(x).compile()
        assert not list(tmp_path.iterdir())
        assert jax.config.jax_enable_compilation_cache is True
        jax.jit(lambda v: jnp.cos(v) * 2.75 - 0.375).lower(x).compile()
        assert list(tmp_path.iterdir())
    finally:
        for n, v in saved.items():
            jax.config.update(n, v)
        compilation_cache.reset_cache()


def test_ratios_keep_four_significant_digits_at_any_magnitude():
    # the report's ratios are checked to 1e-3 (the tiny run's MJX / native ratio is about 0.02)
    rng = np.random.default_rng(0)
    for value in 10.0 ** rng.uniform(-4, 3, 200):
        assert bench.ratio(value, 1.0) == pytest.approx(value, rel=5e-4)
    assert bench.ratio(2.0722, 100.0) == 0.02072


def test_native_rollout_counts_all_threads_steps():
    m = build_model()
    single = bench.native_steps_per_s(m, seconds=0.2, horizon=20)
    pooled = bench.native_rollout_steps_per_s(m, seconds=0.2, horizon=20, nthread=1, nbatch=4)
    assert single > 0 and pooled > 0
    # Same physics on one thread: within a factor of 3 of each other.
    assert 1 / 3 < pooled / single < 3


@pytest.mark.filterwarnings("ignore:scatter inputs have incompatible types:FutureWarning")  # MJX under x64
def test_run_benchmark_tiny_returns_every_number():
    r = bench.run_benchmark(batch_sizes=(1, 2), seconds=0.1, steps_per_call=10)
    positive = [
        "native_steps_per_s",
        "native_rollout_steps_per_s",
        "mjx_steps_per_s",
        "ratio_mjx_to_native",
        "ratio_mjx_to_native_rollout",
        "compile_s",
        "sim_control_steps_per_s",
        "sim_physics_steps_per_s",
        "mjx_closed_loop_steps_per_s",
        "mjx_closed_loop_control_steps_per_s",
        "closed_loop_to_physics_ratio",
        "closed_loop_first_call_s",
        "controller_tick_us_jax",
        "controller_tick_us_jax_per_robot",
        "controller_tick_us_jax_scan",
        "controller_tick_us_numpy",
        "env_steps_per_s",
        "env_control_steps_per_s",
        "env_to_physics_ratio",
        "native_rollout_scaling",
        "engine_mujoco_closed_loop_steps_per_s",
        "engine_mjx_closed_loop_steps_per_s",
        "engine_ratio_mujoco_to_mjx",
        "engine_mujoco_env_steps_per_s",
        "engine_env_ratio_mujoco_to_mjx",
        "peak_rss_mb",
    ]
    for key in positive:
        assert math.isfinite(r[key]) and r[key] > 0, (key, r[key])
    runs = r["native_steps_per_s_runs"]
    assert len(runs) == 2 and all(v > 0 for v in runs)
    assert r["native_steps_per_s"] == pytest.approx(sum(runs) / 2, rel=1e-4)
    assert set(r["mjx_steps_per_s_by_batch"]) == {"1", "2"}
    assert all(v > 0 for v in r["mjx_steps_per_s_by_batch"].values())
    assert r["mjx_steps_per_s"] == max(r["mjx_steps_per_s_by_batch"].values())
    assert r["mjx_steps_per_s_by_batch"][str(r["mjx_best_batch"])] == r["mjx_steps_per_s"]
    assert r["ratio_mjx_to_native"] == pytest.approx(r["mjx_steps_per_s"] / r["native_steps_per_s"], rel=1e-3)
    assert r["ratio_mjx_to_native_rollout"] == pytest.approx(
        r["mjx_steps_per_s"] / r["native_rollout_steps_per_s"], rel=1e-3
    )
    assert r["sim_physics_steps_per_s"] == pytest.approx(2 * r["sim_control_steps_per_s"], rel=1e-3)
    assert r["sim_batch"] == r["mjx_best_batch"] and r["sim_diverged"] == 0
    # Closed loop at the physics-only best batch; physics steps = control steps x n_substeps (2).
    assert r["closed_loop_batch"] == r["mjx_best_batch"]
    assert r["mjx_closed_loop_steps_per_s"] == pytest.approx(
        2 * r["mjx_closed_loop_control_steps_per_s"], rel=1e-3
    )
    assert r["closed_loop_to_physics_ratio"] == pytest.approx(
        r["mjx_closed_loop_steps_per_s"] / r["mjx_steps_per_s"], rel=1e-3
    )
    assert r["controller_tick_us_jax_per_robot"] == pytest.approx(
        r["controller_tick_us_jax"] / r["closed_loop_batch"], rel=1e-2
    )
    # the engines side by side: each engine's better configuration of its scaling rows, same run
    rows = r["scaling"]
    for key, row in (
        ("engine_mujoco_closed_loop_steps_per_s", "closed_loop_mujoco"),
        ("engine_mjx_closed_loop_steps_per_s", "closed_loop"),
    ):
        best = max(
            np.mean(rows[row]["one_process_steps_per_s"]), np.mean(rows[row]["all_processes_steps_per_s"])
        )
        assert r[key] == pytest.approx(best, rel=1e-3)
    assert r["engine_ratio_mujoco_to_mjx"] == pytest.approx(
        r["engine_mujoco_closed_loop_steps_per_s"] / r["engine_mjx_closed_loop_steps_per_s"], rel=1e-3
    )
    assert r["engine_env_ratio_mujoco_to_mjx"] == pytest.approx(
        r["engine_mujoco_env_steps_per_s"] / r["env_steps_per_s"], rel=1e-3
    )
    # the training env's step: physics steps = control steps x n_substeps (2), against raw MJX
    assert r["env_steps_per_s"] == pytest.approx(2 * r["env_control_steps_per_s"], rel=1e-3)
    assert r["env_to_physics_ratio"] == pytest.approx(r["env_steps_per_s"] / r["mjx_steps_per_s"], rel=1e-3)
    # one process: the scaling rows' "all processes" are that process, timed once per repeat
    scaling = r["scaling"]
    assert r["processes"] == scaling["processes"] == 1 and r["closed_loop_scaling"] == 1.0
    assert scaling["batch"] == scaling["batch_per_process"] == r["closed_loop_batch"]
    for row in (scaling["closed_loop"], scaling["mjx"]):
        assert len(row["one_process_steps_per_s"]) == bench.SCALING_REPEATS
        assert all(v > 0 for v in row["one_process_steps_per_s"])
    rollout = scaling["native_rollout"]
    assert rollout["threads"] == r["machine"]["cpu_count"]
    assert (
        len(rollout["one_thread_steps_per_s"])
        == len(rollout["all_threads_steps_per_s"])
        == bench.SCALING_REPEATS
    )
    assert r["settings"]["closed_loop_ticks"] == 5 and r["settings"]["walk_command_vx"] == bench.WALK_VX
    assert r["compile_s"] >= r["compile_lower_s"] > 0
    assert set(r["versions"]) >= {"jax", "jaxlib", "mujoco", "mujoco-mjx"}
    assert all(v != "not installed" for k, v in r["versions"].items() if k != "hexapod-mjx")
    assert r["machine"]["cpu_count"] >= 1
    model = r["model"]
    assert (model["nq"], model["nv"], model["solver"]) == (43, 42, "newton")
    sim = HexapodParams().sim
    assert (model["iterations"], model["ls_iterations"], model["timestep"]) == (
        sim.iterations,
        sim.ls_iterations,
        sim.sim_dt,
    )
    assert np.datetime64(r["date"].replace("+00:00", ""))  # ISO 8601
    json.dumps(r)  # serialisable


def test_bench_runtime_stdout_is_its_json_alone(capsys, monkeypatch):
    """What the benchmark's work prints (torch.onnx's export of the random policy prints its
    progress) goes to stderr: stdout is the JSON, parseable as a whole."""
    from hexapod_mjx.benchmarks import runtime

    def noisy(*_args):
        print("[torch.onnx] Obtain model graph ...")
        return {"runs": []}

    monkeypatch.setattr(runtime, "tick_benchmark", noisy)
    assert cli.main(["bench-runtime", "tick", "--seconds", "1"]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out) == {"runs": []} and "[torch.onnx]" in out.err


def test_the_parser_loads_no_mujoco_jax_or_torch():
    """``hexapod --help`` stays fast, and ``hexapod eval`` can set MUJOCO_GL before mujoco loads
    (MuJoCo reads it once, at import): building the parser imports none of them."""
    import subprocess
    import sys

    code = (
        "import sys; from hexapod_mjx import cli; cli.build_parser(); "
        "print([m for m in ('mujoco', 'jax', 'torch') if m in sys.modules])"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip() == "[]"
