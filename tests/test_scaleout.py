"""Scale-out (`hexapod_mjx.scaleout`): the launcher's refusals, the split of a batch, and a
two-process tuning run (started through torchrun's API) that ends with the tuned parameters of
the one-process run, float64, with the optimizer state compared across processes every
generation, checkpointed once and resumed exactly.

The runs are tiny (4 candidates x 1 robot, 0.3 s rollouts, 2 generations): the cost is the MJX
compile of the rollout, in the two workers and the one-process reference at the same time (they
share JAX's persistent compilation cache).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest
import torch

from hexapod_mjx import cli, scaleout
from hexapod_mjx.training import tune
from hexapod_mjx.training.objective import RolloutConfig

TINY = RolloutConfig(seconds=0.3, settle_seconds=0.1, window_seconds=0.1)
# (population + 1) * seeds = 5 robots: 3 on each process, the last one padded.
RUN = tune.TuneConfig(method="cmaes", generations=2, population=4, seeds=1, dtype="float64", rollout=TINY)


def test_place_reads_torchrun_variables_and_names_a_bad_one():
    env = {"WORLD_SIZE": "4", "RANK": "3", "LOCAL_RANK": "1", "LOCAL_WORLD_SIZE": "2"}
    env |= {"MASTER_ADDR": "node0", "MASTER_PORT": "29500"}
    where = scaleout.Place.from_environ(env)
    assert (where.rank, where.world_size, where.local_rank, where.master_addr) == (3, 4, 1, "node0")
    assert where.jax_port == 29501  # MASTER_PORT itself is torch.distributed's
    assert scaleout.Place.from_environ({**env, scaleout.JAX_PORT_ENV: "4000"}).jax_port == 4000
    assert scaleout.Place.from_environ({}) == scaleout.Place()
    with pytest.raises(ValueError, match="RANK=4; allowed range 0 to 3"):
        scaleout.Place.from_environ({**env, "RANK": "4"})
    with pytest.raises(ValueError, match="WORLD_SIZE='two' is not an integer"):
        scaleout.Place.from_environ({"WORLD_SIZE": "two"})


def test_shares_cover_the_batch_once_with_equal_shapes():
    for n, count in ((5, 2), (52, 16), (3, 4), (64, 2)):
        shares = [scaleout.share(n, r, count) for r in range(count)]
        assert len({len(s) for s in shares}) == 1
        assert np.array_equal(np.unique(np.concatenate(shares)), np.arange(n))
        flat = np.concatenate(shares)[:n]  # gather_share's cut: the batch in order
        assert np.array_equal(flat, np.arange(n))


def test_processes_refusals_exit_2(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--processes", "0", "tune"])
    assert e.value.code == 2
    assert "argument --processes: '0': allowed range 1 to 4096" in capsys.readouterr().err
    assert cli.main(["--processes", "2", "info"]) == 2
    assert "--processes 2; allowed: 1 (info runs in one process)" in capsys.readouterr().err


_WORKER = textwrap.dedent(
    """
    import json, sys
    from pathlib import Path
    from hexapod_mjx import scaleout
    scaleout.join()
    import jax
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_compilation_cache_dir", sys.argv[2])
    import numpy as np
    from hexapod_mjx.params import from_dict
    from hexapod_mjx.training import tune
    out = Path(sys.argv[1])
    config = from_dict(tune.TuneConfig, json.loads((out / "config.json").read_text()))
    # the check can fail: a state that differs between the processes is refused
    try:
        scaleout.check_identical(np.full(3, scaleout.place().rank), "the rank")
        refused = False
    except RuntimeError as e:
        refused = "processes [1]" in str(e)
    n = jax.process_count()
    states = []
    whole = tune.run(config, out / f"whole-{n}", tensorboard=False,
                     progress=lambda r: states.append(r["generation"]))

    class Killed(Exception):
        pass

    def kill_after_first(record):
        if record["generation"] == 1:
            raise Killed

    try:  # only process 0 gets progress records: it stops, the others wait in the gather
        tune.run(config, out / f"killed-{n}", tensorboard=False, progress=kill_after_first,
                 tuner=whole["tuner"])
    except Killed:
        scaleout.broadcast(True)  # the others wait for the next stop decision: stop
    resumed = tune.run(config, out / f"killed-{n}", resume=True, tensorboard=False,
                       tuner=whole["tuner"])
    if scaleout.is_main():
        json.dump({"refused": refused, "processes": n, "u": whole["u"],
                   "resumed_u": resumed["u"], "history": whole["history"], "records": states},
                  open(out / f"result-{n}.json", "w"))
    """
)


def test_two_processes_tune_to_the_one_process_parameters(tmp_path):
    """The same seed gives the same tuned parameters with 1 and 2 processes (float64: a
    process's share of the rollouts is the one-process batch's rows up to round-off). The
    one-process run (the fused generation) runs beside the two-process one, so the three
    processes compile at the same time."""
    from hexapod_mjx.params import to_dict

    (tmp_path / "config.json").write_text(json.dumps(to_dict(RUN)))
    worker = tmp_path / "worker.py"
    worker.write_text(_WORKER)
    cache = str(jax.config.jax_compilation_cache_dir)
    alone = {k: v for k, v in os.environ.items() if k not in ("WORLD_SIZE", "RANK")}
    one_process = subprocess.Popen(
        [sys.executable, str(worker), str(tmp_path), cache], env=alone, stderr=subprocess.PIPE, text=True
    )
    env_before = dict(os.environ)
    try:
        status = scaleout.launch([str(tmp_path), cache], 2, program=[str(worker)])
    finally:
        os.environ.clear()
        os.environ.update(env_before)
        _, err = one_process.communicate(timeout=900)
    assert status == 0
    assert one_process.returncode == 0, err[-4000:]
    two = json.loads((tmp_path / "result-2.json").read_text())
    one = json.loads((tmp_path / "result-1.json").read_text())
    assert two["processes"] == 2 and two["refused"] and one["processes"] == 1
    assert two["records"] == [1, 2]  # progress on process 0, once per generation
    meta = json.loads((tmp_path / "whole-2" / "meta.json").read_text())
    assert meta["processes"] == 2 and meta["generation"] == 2

    np.testing.assert_allclose(two["u"], one["u"], rtol=1e-9, atol=1e-12)
    for two_rec, one_rec in zip(two["history"], one["history"], strict=True):
        for k, v in one_rec.items():
            if k != "elapsed_seconds":
                assert two_rec[k] == pytest.approx(v, rel=1e-9, abs=1e-12), k

    # killed after generation 1 (process 0 wrote that checkpoint) and resumed with two processes:
    # the uninterrupted run's state, bit for bit
    assert two["resumed_u"] == two["u"]
    assert json.loads((tmp_path / "killed-2" / "meta.json").read_text())["generation"] == 2


TRAIN_SETTINGS = ("num_steps_per_env=4", "num_mini_batches=2", "num_learning_epochs=2", "save_interval=2")
TRAIN_SETTINGS += ("actor_hidden=[32,32]", "critic_hidden=[32,32]")


def _hexapod(*argv: str) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "hexapod_mjx.cli", *argv]
    return subprocess.run(command, capture_output=True, text=True, timeout=1200)


def test_two_processes_train_one_policy_over_gloo_and_write_it_once(tmp_path):
    """``hexapod --processes 2 train`` on CPU: rsl-rl's distributed PPO over gloo
    (`ProcessGroupRunner`; rsl-rl-lib's own method demands nccl and CUDA), 4 robots on each
    process. Every checkpoint checks that the policy is bit for bit the same on both processes
    (their robots differ, so only the all-reduced gradients keep them equal); process 0 alone
    writes the checkpoint, the ONNX export and the JSON; resuming with another process count is
    refused in one line."""
    run_dir = tmp_path / "run"
    settings = [a for s in TRAIN_SETTINGS for a in ("--set", s)]
    common = ["--num-envs", "8", "--no-eval", "--run-dir", str(run_dir), *settings]
    done = _hexapod("--processes", "2", "train", "--max-iterations", "2", *common)
    assert done.returncode == 0, done.stderr[-4000:]
    summary = json.loads(done.stdout)  # one JSON document: process 0's
    assert summary["iterations"] == 2 and summary["env_steps"] == 64.0  # 4 steps x 8 robots x 2
    assert sorted(p.name for p in run_dir.glob("model_*.pt")) == ["model_2.pt"]
    assert not list((run_dir / "tensorboard").glob("model_*.pt"))
    assert (run_dir / "export" / "policy.onnx").is_file()
    history = json.loads((run_dir / "history.json").read_text())
    assert [h["env_steps"] for h in history] == [32.0, 64.0]
    state = torch.load(run_dir / "state.pt", weights_only=False)
    assert len(state["processes"]) == 2  # both processes' env states, to resume each share
    assert [tuple(p["episode_length_buf"].shape) for p in state["processes"]] == [(4,), (4,)]

    alone = _hexapod("--processes", "1", "train", "--resume", str(run_dir), "--max-iterations", "3")
    assert alone.returncode == 2 and not alone.stdout
    assert (
        alone.stderr.strip().splitlines()[-1].endswith("a run of 2 processes; allowed: --processes 2 (not 1)")
    )


def test_train_refuses_a_batch_the_processes_do_not_divide(tmp_path):
    done = _hexapod("--processes", "2", "train", "--num-envs", "7", "--run-dir", str(tmp_path / "r"))
    assert done.returncode == 2 and not done.stdout
    lines = [line for line in done.stderr.splitlines() if line.startswith("hexapod train:")]
    assert lines == ["hexapod train: TrainConfig.num_envs = 7; allowed: a multiple of the 2 processes"]


def test_two_processes_walk_the_one_process_robots_and_report_once(tmp_path):
    """``hexapod --processes 2 walk --batch 3``: process 0 walks robots 0 and 1, process 1 robot
    2 (and robot 2 again: the padding that gives both one shape); the robots differ (each its own
    start heading and joint angles, `eval.walk.initial_poses`), the series is gathered and
    process 0 alone prints and writes the JSON: the one-process run's metrics. A split that gave
    both processes the same robots, or kept the padding, would change the means. The one-process
    run runs beside the two-process one (the three processes compile at the same time)."""
    walk = ["walk", "--params", "thesis", "--batch", "3", "--seconds", "1.5", "--seed", "5"]
    command = [sys.executable, "-m", "hexapod_mjx.cli", "--processes", "1", *walk]
    one = subprocess.Popen(
        [*command, "--json", str(tmp_path / "one.json")], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    two = _hexapod("--processes", "2", *walk, "--json", str(tmp_path / "two.json"))
    _, err = one.communicate(timeout=900)
    assert one.returncode == 0, err.decode()[-4000:]
    assert two.returncode == 0, two.stderr[-4000:]
    assert len(re.findall(r"compiled in", two.stderr)) == 1  # progress from process 0 only
    result = json.loads(two.stdout)  # one JSON document: process 0's
    assert result == json.loads((tmp_path / "two.json").read_text())
    reference = json.loads((tmp_path / "one.json").read_text())
    assert result["batch"] == reference["batch"] == 3 and result["falls"] == reference["falls"] == 0
    assert reference["speed_min_mps"] < reference["speed_mps"]  # the robots walk differently
    # Bit for bit on the development machine; XLA may round a 2-robot program other than a
    # 3-robot one on another CPU, so the floats are compared to 1e-5 relative: far below what a
    # wrong split changes (the three robots' speeds differ by about 0.7 %).
    assert result.keys() == reference.keys()
    for key, value in reference.items():
        if isinstance(value, float) or (isinstance(value, list) and value and isinstance(value[0], float)):
            assert np.allclose(result[key], value, rtol=1e-5, atol=1e-9), key
        else:
            assert result[key] == value, key
