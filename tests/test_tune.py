"""Gait tuning: the objective against an independent measurement, kill-and-resume, sharding.

All runs are tiny (0.3 s rollouts, a handful of robots): each distinct rollout is one MJX
compile (~20-60 s on 2 cores), shared through JAX's persistent compilation cache.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexapod_mjx.controllers import config as controller_config
from hexapod_mjx.controllers import gait, walking
from hexapod_mjx.eval.walk import closed_loop_scan
from hexapod_mjx.training import tune
from hexapod_mjx.training.objective import Objective, RolloutConfig, initial_states
from hexapod_mjx.training.tunable import TuningSpace

TINY = RolloutConfig(seconds=0.3, settle_seconds=0.1, window_seconds=0.1)
TINY_RUN = tune.TuneConfig(method="cmaes", generations=3, population=4, seeds=2, rollout=TINY)


def test_objective_speed_tilt_and_saturation_equal_an_independent_measurement():
    """The rollout's integrated body-frame velocity, attitude and current-limit terms equal what
    `eval.walk.closed_loop_scan` (a separately written loop) records for the same robots: forward
    distance from torso position differences rotated into the yawing frame, and the fraction of
    ticks with any current limit binding. The candidate walks fast on stiff joints (0.45 m/s,
    joint gains x2), so the current limit binds on a good share of the ticks."""
    sim_space = TuningSpace()
    cfg = RolloutConfig(seconds=1.2, settle_seconds=0.4, window_seconds=0.4, randomize=False)
    from hexapod_mjx.sim import HexapodSim

    sim = HexapodSim(dtype=jnp.float64)  # float64: both loops follow the same trajectory
    objective = Objective(sim, sim_space, config=cfg)
    starts = initial_states(sim, jax.random.PRNGKey(5), 3, randomize=False)
    values = sim_space.initial_values().replace(
        stroke=0.135, cycle_time=0.6, joint_gain_scale=np.full(3, 2.0)
    )
    u0 = sim_space.to_unconstrained(values)
    terms = jax.jit(objective.robot_terms)(jnp.broadcast_to(u0, (3, u0.shape[0])), starts)

    ctrl = sim_space.controller(values)
    ticks = int(round(cfg.seconds / sim.params.sim.ctrl_dt))
    command = gait.gait_command(ctrl.gait, float(sim_space.speed(values)), 0.0, 0.0, xp=jnp)
    commands = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (ticks, 3, *x.shape)), command)
    cstate = jax.vmap(lambda _: walking.init_walking(ctrl, jnp))(jnp.arange(3))
    series = closed_loop_scan(sim, ctrl, starts, cstate, commands)
    base = np.asarray(series.base, float)
    settle = int(round(cfg.settle_seconds / sim.params.sim.ctrl_dt))
    w, x, y, z = (base[..., i] for i in range(3, 7))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y**2 + z**2))
    step = np.diff(base[settle - 1 :, :, :2], axis=0)  # displacement during each scored tick
    heading = yaw[settle:]
    forward = np.cos(heading) * step[..., 0] + np.sin(heading) * step[..., 1]
    speed = forward.sum(axis=0) / (cfg.seconds - cfg.settle_seconds)
    np.testing.assert_allclose(np.asarray(terms["speed"]), speed, rtol=0.02, atol=1e-3)
    assert np.all(speed > 0.05)  # the thesis controller walks forward whatever its heading
    quat = base[settle:, :, 3:7]
    roll = np.arctan2(
        2 * (quat[..., 0] * quat[..., 1] + quat[..., 2] * quat[..., 3]),
        1 - 2 * (quat[..., 1] ** 2 + quat[..., 2] ** 2),
    )
    np.testing.assert_allclose(np.asarray(terms["roll_rms"]), np.sqrt(np.mean(roll**2, axis=0)), rtol=1e-3)
    assert np.all(np.asarray(terms["fallen"]) == 0)
    saturated = np.asarray(series.saturated[settle:]).any(axis=-1).mean(axis=0)
    assert np.all(saturated > 0.02)  # the limit binds, so the comparison can fail
    np.testing.assert_allclose(np.asarray(terms["saturated_fraction"]), saturated, atol=0.02)
    # CoT = E / (m g d): positive and of the order of legged robots' (1-10)
    cot = np.asarray(terms["cost_of_transport"])
    assert np.all((cot > 0.5) & (cot < 20))


def test_speed_shortfall_and_saturation_terms_are_hinges_off_by_default():
    """The loss with the speed-target and current-limit terms equals the module docstring's
    formula computed here; with the default weights it is the loss without them."""
    from hexapod_mjx.training.objective import ObjectiveWeights, loss

    terms = {
        "speed": jnp.array([0.20, 0.40]),
        "cost_of_transport": jnp.array([1.0, 1.2]),
        "roll_rms": jnp.array([0.01, 0.02]),
        "pitch_rms": jnp.array([0.01, 0.01]),
        "tilt_max": jnp.array([0.02, 0.05]),
        "saturated_fraction": jnp.array([0.005, 0.10]),
        "fallen": jnp.array([0.0, 1.0]),
        "tracking": jnp.array([0.01, 0.03]),
    }
    base = ObjectiveWeights()
    plain = np.asarray(loss(terms, base))
    by_hand = (
        -10 * np.array([0.2, 0.4])
        + 0.2 * np.array([1.0, 1.2])
        + 20 * np.array([0.02, 0.03])
        + 1000 * np.array([0.0, 0.02])
        + 5 * np.array([0.0, 1.0])
        + 5 * np.array([0.01, 0.03])
    )
    np.testing.assert_allclose(plain, by_hand, rtol=1e-6)
    import dataclasses

    weights = dataclasses.replace(base, speed_shortfall=100.0, speed_target=0.33, saturation=50.0)
    shifted = np.asarray(loss(terms, weights))
    # robot 0: 0.13 m/s short, under the 1 % limit; robot 1: above the target, 9 % over the limit
    np.testing.assert_allclose(shifted - plain, [100 * 0.13, 50 * 0.09], rtol=1e-5)


def test_killed_run_resumes_to_the_same_result(tmp_path):
    """A run interrupted after generation 1 (its checkpoint on disk) and resumed ends in the same
    optimizer state, bit for bit, as an uninterrupted run with the same seed."""
    whole = tune.run(TINY_RUN, tmp_path / "whole", tensorboard=True)

    class KilledError(Exception):
        pass

    def kill_after_first(record):
        if record["generation"] == 1:
            raise KilledError

    tuner = whole["tuner"]  # its compiled generation; the state comes from disk
    with pytest.raises(KilledError):
        tune.run(TINY_RUN, tmp_path / "killed", progress=kill_after_first, tuner=tuner)
    assert json.loads((tmp_path / "killed" / "meta.json").read_text())["generation"] == 1
    resumed = tune.run(TINY_RUN, tmp_path / "killed", resume=True, tuner=tuner)
    assert resumed["generations"] == whole["generations"] == 3
    with np.load(tmp_path / "whole" / "state.npz") as a, np.load(tmp_path / "killed" / "state.npz") as b:
        assert a.files == b.files
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k])
    strip = lambda h: [{k: v for k, v in r.items() if k != "elapsed_seconds"} for r in h]  # noqa: E731
    assert strip(resumed["history"]) == strip(whole["history"])
    # the solution after each generation is kept across the resume, the last one is the result
    kept = tune.load_solutions(tmp_path / "killed")
    assert len(kept) == 3
    np.testing.assert_array_equal(np.stack(kept), np.stack(tune.load_solutions(tmp_path / "whole")))
    np.testing.assert_array_equal(kept[-1], np.asarray(whole["u"]))
    first, record = tune.solution_at(tmp_path / "whole", whole["history"][0]["elapsed_seconds"] / 60.0)
    assert record["generation"] == 1 and np.array_equal(first, kept[0])
    assert tune.solution_at(tmp_path / "whole", 1e-9) == (None, None)  # no generation that early
    # the equal-wall-clock table: before the first generation a run's result is the thesis start;
    # at the end the interrupted and the whole run recommend the same u, so score the same
    from hexapod_mjx.benchmarks.tuning_table import tuning_table

    table = tuning_table([tmp_path / "whole", tmp_path / "killed"], (1e-9, 1e6), 2, 0.3, 0.1)
    early, late = table["rows"][0::2], table["rows"][1::2]
    assert all("candidate" not in r and r["heldout_loss"] == table["thesis"]["loss"] for r in early)
    assert late[0]["heldout_loss"] == late[1]["heldout_loss"] != table["thesis"]["loss"]
    assert [r["generations"] for r in late] == [3, 3] and table["winner"]["1e+06"] == "cmaes"
    meta = json.loads((tmp_path / "whole" / "meta.json").read_text())
    assert meta["config"]["seed"] == 0 and meta["versions"]["jax"] == jax.__version__
    assert any((tmp_path / "whole" / "tensorboard").iterdir())
    # the loss of the solution went down from the thesis defaults over 3 generations
    assert whole["history"][-1]["best_candidate_loss"] < whole["history"][0]["loss"]
    # the solution is a controller file that loads through the range checks
    tune.save_solution(tmp_path / "set.json", whole["tuner"], np.asarray(whole["u"]), {"test": True})
    loaded = controller_config.load_controller(tmp_path / "set.json")
    assert loaded.command.speed == pytest.approx(whole["values"]["speed_command_mps"], rel=1e-6)
    assert loaded.controller.gait.cycle_time == pytest.approx(whole["values"]["cycle_time"], rel=1e-6)


def test_resume_refuses_a_directory_without_a_checkpoint(tmp_path):
    with pytest.raises(ValueError, match="not a tuning checkpoint"):
        tune.run(TINY_RUN, tmp_path, resume=True)


def test_a_new_run_never_overwrites_a_checkpoint(tmp_path):
    """`hexapod tune` on its defaults writes checkpoints/tune-cmaes-s0, where the default gait's
    run ships: starting afresh there is refused, before anything is written."""
    from hexapod_mjx import cli

    shipped = tmp_path / "tune-cmaes-s0"
    shipped.mkdir()
    (shipped / "meta.json").write_text("{}")
    with pytest.raises(ValueError, match="already holds a tuning run"):
        tune.run(TINY_RUN, shipped)
    assert cli.main(["tune", "--run-dir", str(shipped), "--no-tensorboard"]) == 2
    assert (shipped / "meta.json").read_text() == "{}"


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="TuneConfig.method"):
        tune.TuneConfig(method="pso")
    with pytest.raises(ValueError, match="even population"):
        tune.TuneConfig(method="es", population=5)
    with pytest.raises(ValueError, match="guided needs an even population"):
        tune.TuneConfig(method="guided", population=5)
    with pytest.raises(ValueError, match="TuneConfig.guide_alpha"):
        tune.TuneConfig(method="guided", guide_alpha=1.5)
    assert tune.TuneConfig(method="guided", backward="smoothed").backward == "smoothed"
    assert (
        tune.robots_per_generation(tune.TuneConfig(method="guided", population=4, seeds=2, grad_seeds=8))
        == 18
    )
    with pytest.raises(ValueError, match="RolloutConfig.settle_seconds"):
        RolloutConfig(seconds=1.0, settle_seconds=1.0)


_SHARDED = textwrap.dedent(
    """
    import json, os, sys
    import jax
    jax.config.update("jax_compilation_cache_dir", sys.argv[1])
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from hexapod_mjx.training import tune
    from hexapod_mjx.training.objective import RolloutConfig
    cfg = tune.TuneConfig(method="cmaes", population=3, seeds=2, dtype="float64",
                          rollout=RolloutConfig(seconds=0.3, settle_seconds=0.1, window_seconds=0.1))
    out = {"devices": len(jax.devices())}
    for name, devices in (("one", jax.devices()[:1]), ("all", jax.devices())):
        tuner = tune.Tuner(cfg, devices=devices)
        state, stats = tuner.generation(tuner.init_state(), 0)
        out[name] = {"stats": stats, "mean": np.asarray(state.mean).tolist(),
                     "shards": len(tuner.robot_sharding.device_set)}
    print(json.dumps(out))
    """
)


def test_robots_sharded_over_two_devices_give_the_one_device_result():
    """XLA_FLAGS=--xla_force_host_platform_device_count=2: the generation with the robots split
    over both CPU devices equals the one-device generation (float64: in float32 the partitioned
    program's different fusion leaves 1e-4 relative round-off after 0.3 s of contact dynamics)."""
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2"  # conftest's too
    env = {**os.environ, "XLA_FLAGS": flags.strip()}
    cache = str(jax.config.jax_compilation_cache_dir)
    out = subprocess.run(
        [sys.executable, "-c", _SHARDED, cache], env=env, capture_output=True, text=True, timeout=900
    )
    assert out.returncode == 0, out.stderr[-4000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["devices"] == 2 and result["all"]["shards"] == 2 and result["one"]["shards"] == 1
    for k, v in result["one"]["stats"].items():
        assert result["all"]["stats"][k] == pytest.approx(v, rel=1e-8, abs=1e-10), k
    np.testing.assert_allclose(result["all"]["mean"], result["one"]["mean"], rtol=1e-8, atol=1e-10)
    with pytest.raises(ValueError, match="multiple of the 3 devices"):
        tune.Tuner(tune.TuneConfig(population=4, seeds=2, rollout=TINY), devices=jax.devices() * 3)
