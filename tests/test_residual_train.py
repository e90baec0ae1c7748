"""Residual training (`hexapod_mjx.training.residual_*`): the zero-start bounded actor, seeded
reproducibility, exact resume, the budgeted run with its checkpoints, the push curriculum, and
the ONNX export against torch (onnxruntime and the runtime's NumPy evaluator). One batch of 8
robots over the tuned gait, compiled once for the module; tiny networks and 4-step iterations."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import onnxruntime
import pytest
import torch
from tensordict import TensorDict

from hexapod_mjx.controllers import config, residual
from hexapod_mjx.envs.randomize import RandomizationParams
from hexapod_mjx.runtime import bundle
from hexapod_mjx.training import residual_export, residual_train
from hexapod_mjx.training.residual_config import TrainConfig
from hexapod_mjx.training.residual_policy import ResidualActor

CFG = TrainConfig(
    num_envs=8,
    num_steps_per_env=4,
    num_mini_batches=2,
    num_learning_epochs=2,
    save_interval=2,
    actor_hidden=(32, 32),
    critic_hidden=(32, 32),
)


@pytest.fixture(scope="module")
def env():
    return residual_train.make_env(CFG)


def parameters(trainer):
    return {k: v.clone() for k, v in trainer.parameters().items()}


def test_first_policy_is_the_base_and_the_mean_stays_bounded(env, tmp_path):
    trainer = residual_train.Trainer(CFG, tmp_path, env)
    actor = trainer.runner.alg.actor
    assert isinstance(actor, ResidualActor)
    obs = env.get_observations()
    random_obs = TensorDict({"state": 10 * torch.randn(64, obs["state"].shape[1])}, batch_size=[64])
    with torch.inference_mode():
        assert torch.count_nonzero(actor(obs)) == 0 and torch.count_nonzero(actor(random_obs)) == 0
    last = [m for m in actor.mlp if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.fill_(50.0)  # a wildly large head still gives a mean inside (-1, 1)
        out = actor(random_obs)
    assert out.abs().max() <= 1.0 and out.abs().max() > 0.99


def test_same_seed_same_parameters_other_seed_others(env, tmp_path):
    runs = {}
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        trainer = residual_train.Trainer(dataclasses.replace(CFG, seed=seed), tmp_path / name, env)
        trainer.learn(2)
        runs[name] = parameters(trainer)
    assert runs["a"].keys() == runs["b"].keys()
    assert all(torch.equal(runs["a"][k], runs["b"][k]) for k in runs["a"])
    assert not all(torch.equal(runs["a"][k], runs["c"][k]) for k in runs["a"])


def test_resume_continues_the_run_that_did_not_stop(env, tmp_path):
    straight = residual_train.Trainer(CFG, tmp_path / "run", env)
    straight.learn(2)
    straight.save()
    straight.learn(1)
    expected = parameters(straight)
    resumed = residual_train.Trainer(CFG, tmp_path / "run", env)
    resumed.restore()
    assert resumed.iteration == 2 and resumed.curriculum.level == straight.history[1]["push_scale"]
    resumed.learn(1)
    got = parameters(resumed)
    assert all(torch.equal(expected[k], got[k]) for k in expected)


def test_run_stops_at_max_iterations_checkpoints_and_refuses_to_overwrite(env, tmp_path, capsys):
    cfg = dataclasses.replace(CFG, max_iterations=3)
    rows = []
    trainer = residual_train.run(cfg, tmp_path, progress=rows.append, env=env)
    assert trainer.iteration == 3 and [r["iteration"] for r in rows] == [1, 2, 3]
    assert sorted(p.name for p in tmp_path.glob("model_*.pt")) == ["model_3.pt"]  # the latest only
    assert not list((tmp_path / "tensorboard").glob("model_*.pt"))
    assert list((tmp_path / "tensorboard").glob("events.out.tfevents.*"))
    meta = json.loads((tmp_path / residual_train.META).read_text())
    assert meta["config"]["max_iterations"] == 3 and "rsl-rl-lib" in meta["versions"]
    history = json.loads((tmp_path / residual_train.HISTORY).read_text())
    assert [h["env_steps"] for h in history] == [32.0, 64.0, 96.0]
    with pytest.raises(FileExistsError, match="resume"):
        residual_train.run(cfg, tmp_path, env=env)
    longer = dataclasses.replace(cfg, max_iterations=4)
    trained = residual_train.run(longer, tmp_path, resume=True, env=env)
    assert trained.iteration == 4
    # the run keeps its base controller itself, not only the name of a file that may change
    stored = residual_train.stored_run(tmp_path)
    assert stored.config == cfg and stored.base is not None
    assert config.controller_document(*stored.base) == config.controller_document(
        *config.default_controller()
    )
    # the comparison's actor, loaded from the checkpoint over another batch, is the run's actor
    actor, iteration = residual_train.restore_actor(tmp_path, stored.config, env)
    obs = env.get_observations()
    with torch.no_grad():
        head = [m for m in actor.mlp if isinstance(m, torch.nn.Linear)][-1]
        assert iteration == 4 and torch.count_nonzero(head.weight) > 0  # trained, not the zero start
        assert torch.count_nonzero(actor(obs)) > 0
        assert torch.equal(actor(obs), trained.runner.alg.actor.eval()(obs))
    del meta["base_controller_document"]
    (tmp_path / residual_train.META).write_text(json.dumps(meta))
    assert residual_train.stored_run(tmp_path).base is None  # an older run: today's file, with a warning
    assert "names its base only as 'checkpoints/tuned_gait.json'" in capsys.readouterr().err


def test_a_run_gate_reaches_the_task_and_the_policy_interface():
    """`TrainConfig.gate_tilt`/`gate_rate` are the task's gate and the exported interface's,
    read back by the runtime as they were written."""
    cfg = dataclasses.replace(CFG, gate_tilt=(0.03, 0.07), gate_rate=(1.0, 2.0))
    task = residual_train.task_params(cfg)
    assert task.gated and not residual_train.task_params(CFG).gated
    scales = task.residual_scales(0.9)
    assert scales == residual.ResidualScales(
        task.foot_offset_scale, task.current_scale, 0.9, (0.03, 0.07), (1.0, 2.0)
    )
    doc = json.loads(json.dumps(bundle.policy_interface("obs", "actions", scales)))
    assert doc["gate_tilt"] == [0.03, 0.07] and bundle.policy_scales_of(doc) == scales
    with pytest.raises(
        ValueError, match=r"TrainConfig.gate_rate = \(2.0, 1.0\); allowed: \(on, full\) with 0 <= on <= full"
    ):
        dataclasses.replace(CFG, gate_rate=(2.0, 1.0))


def test_export_onnx_equals_torch_on_recorded_observations(env, tmp_path):
    trainer = residual_train.Trainer(CFG, tmp_path / "run", env)
    trainer.learn(3)
    # a policy that is visibly not zero any more: perturb the head as training would
    head = [m for m in trainer.runner.alg.actor.mlp if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        head.weight.add_(0.05 * torch.randn_like(head.weight))
    onnx_path = residual_export.export_policy(trainer, tmp_path / "export", residual_gain=0.8)
    recorded = np.load(tmp_path / "export" / residual_export.RECORDED)
    obs, torch_actions = recorded["observations"], recorded["actions"]
    assert obs.shape == (CFG.num_envs, 118) and np.abs(torch_actions).max() > 1e-3
    session = onnxruntime.InferenceSession(str(onnx_path))
    name = session.get_inputs()[0].name  # rsl-rl exports one observation per call (batch 1)
    onnx_actions = np.concatenate([session.run(None, {name: o[None]})[0] for o in obs])
    np.testing.assert_allclose(onnx_actions, torch_actions, atol=1e-6)
    # torch writes each node's Python stack trace (this machine's file paths) into the ONNX file:
    # the export leaves them out, and with them every path of the exporting machine
    text = onnx_path.read_bytes()
    assert b"site-packages" not in text and str(Path(__file__).parent.parent).encode() not in text
    doc = json.loads((tmp_path / "export" / residual_export.METADATA).read_text())
    task = residual_train.task_params(CFG)
    assert doc["observation_size"] == 118 and doc["action_size"] == 36
    assert [a["scale"] for a in doc["action"]] == [task.foot_offset_scale, task.current_scale]
    ungated = (residual.NO_GATE, residual.NO_GATE)
    assert bundle.policy_scales_of(doc) == (task.foot_offset_scale, task.current_scale, 0.8, *ungated)
    assert doc["control_dt"] == 0.004 and len(doc["joint_order"]) == len(doc["motor_order"]) == 18
    assert doc["export_check"]["max_abs_error"] <= residual_export.EXPORT_TOLERANCE
    assert config.parse_controller_document(doc["base_controller"]).controller == trainer.base.controller


class _FakeEnv:
    """Stands in for RslRlVecEnv: the robots in ``falling`` fall every step; those in
    ``timing_out`` reach the episode's end (done, but not a fall)."""

    def __init__(self, n=10):
        self.num_envs, self.num_actions, self.max_episode_length = n, 36, 100
        self.device, self.cfg, self.push_scale = torch.device("cpu"), {}, 1.0
        self.env = SimpleNamespace(dt=0.004)
        self.episode_length_buf = torch.zeros(n, dtype=torch.long)
        self.falling, self.timing_out = [], []

    def step(self, actions):
        dones = torch.zeros(self.num_envs, dtype=torch.long)
        time_outs = torch.zeros(self.num_envs, dtype=torch.bool)
        dones[self.falling + self.timing_out] = 1
        time_outs[self.timing_out] = True
        return None, None, dones, {"log": {}, "time_outs": time_outs}


def test_push_curriculum_promotes_demotes_and_stays_in_range():
    cfg = TrainConfig(
        num_steps_per_env=10,
        curriculum_start=0.5,
        curriculum_step=0.25,
        curriculum_window=2,
        unpushed_fraction=0.3,
    )
    fake = _FakeEnv()
    cur = residual_train.PushCurriculum(fake, cfg)
    # the first 3 of 10 robots are never pushed; the others at the level
    np.testing.assert_array_equal(fake.push_scale, [0.0] * 3 + [0.5] * 7)
    # no falls (unpushed robots falling and pushed ones timing out do not count): promoted
    # after every 2-iteration window, never above 1
    fake.falling, fake.timing_out = [0, 1], [5, 9]
    for k in range(10 * 2 * 5):
        cur.step(None)
        assert cur.level == min(1.0, 0.5 + 0.25 * ((k + 1) // 20))
    assert cur.fall_rate == 0.0
    np.testing.assert_array_equal(fake.push_scale, [0.0] * 3 + [1.0] * 7)
    # one pushed robot of seven falls every step: 1 fall / (7 robots x 4 ms) per robot-minute
    fake.falling = [6]
    for k in range(20):
        _, _, _, extras = cur.step(None)
        assert cur.level == (1.0 if k < 19 else 0.75)
    assert cur.fall_rate == pytest.approx(60.0 / (7 * 0.004))
    assert float(extras["log"]["Curriculum/push_scale"]) == 0.75
    # half a window of falls, half without: half that rate, still a demotion
    for k in range(20):
        fake.falling = [6] if k < 10 else []
        cur.step(None)
    assert cur.level == 0.5 and cur.fall_rate == pytest.approx(30.0 / (7 * 0.004))
    fake.falling = [6]
    for _ in range(10 * 2 * 3):
        cur.step(None)
    assert cur.level == cfg.curriculum_start  # never below the start
    state = cur.state_dict()
    again = residual_train.PushCurriculum(_FakeEnv(), cfg)
    again.load_state_dict(state)
    assert again.state_dict() == state
    cur.episode_length_buf = torch.ones(10, dtype=torch.long)  # the runner's assignment reaches the env
    assert fake.episode_length_buf.sum() == 10


@pytest.mark.parametrize(
    "changes, field",
    [
        (dict(num_envs=0), "num_envs"),
        (dict(num_mini_batches=5), "num_mini_batches"),
        (dict(promote_fall_rate=3.0), "promote_fall_rate"),
        (dict(actor_hidden=()), "actor_hidden"),
        (dict(push_force=600.0), "push_force"),
        (dict(activation="gelu"), "activation"),
        (dict(unpushed_fraction=1.5), "unpushed_fraction"),
        (dict(curriculum_window=0), "curriculum_window"),
    ],
)
def test_config_errors_name_the_field(changes, field):
    with pytest.raises(ValueError, match=f"TrainConfig.{field}"):
        TrainConfig(**changes)


def test_config_round_trips_and_its_reward_scales_reach_the_task():
    from hexapod_mjx.params import from_dict, to_dict

    cfg = dataclasses.replace(CFG, rewards=dataclasses.replace(CFG.rewards, action_magnitude=-0.5))
    assert from_dict(TrainConfig, json.loads(json.dumps(to_dict(cfg)))) == cfg
    assert residual_train.task_params(cfg).rewards.action_magnitude == -0.5
    with pytest.raises(ValueError, match="TrainConfig.rewards: unknown field"):
        from_dict(TrainConfig, {"rewards": {"power": -1.0}})


def test_command_line_overrides_reach_the_config_and_name_bad_fields():
    import argparse

    from hexapod_mjx.commands import train as train_cli

    parser = argparse.ArgumentParser()
    train_cli.add_arguments(parser)

    def config(*argv):
        return train_cli.config_from_args(parser.parse_args(list(argv)))

    default = TrainConfig()
    assert config() == default
    got = config(
        "--reward", "electrical_power=-0.05", "--set", "rewards.alive=0.8", "--set", "entropy_coef=0",
        "--set", "actor_hidden=[64,32]", "--set", "activation=relu", "--num-envs", "64",
        "--set", "randomization.slope=[0,10]", "--set", "randomization.friction=[0.3,1.0]",
    )  # fmt: skip
    rewards = dataclasses.replace(default.rewards, electrical_power=-0.05, alive=0.8)
    ranges = dataclasses.replace(default.randomization, slope=(0.0, 10.0), friction=(0.3, 1.0))
    assert got == dataclasses.replace(
        default,
        rewards=rewards,
        entropy_coef=0.0,
        actor_hidden=(64, 32),
        activation="relu",
        num_envs=64,
        randomization=ranges,
    )
    for argv, message in (
        (("--reward", "power=-1"), r"TrainConfig.rewards: unknown field\(s\) power; allowed: tracking_v"),
        (("--set", "entropy=0"), r"TrainConfig: unknown field\(s\) entropy"),
        (("--set", "num_envs=1.5"), "TrainConfig.num_envs = 1.5; expected an integer"),
        (("--set", "num_mini_batches=5"), "TrainConfig.num_mini_batches"),  # 256 x 24 not divisible
        (("--set", "activation=gelu"), "TrainConfig.activation"),
        (
            ("--set", "randomization.slope=[0,40]"),
            r"RandomizationParams.slope = \(0.0, 40.0\) deg; allowed range: >= 0 and <= 30",
        ),
        (("--reward", "alive"), "'rewards.alive': expected FIELD=VALUE"),
        (("--reward", "alive=NaN"), "'rewards.alive=NaN': VALUE must be finite"),
        (("--reward", "alive=x"), "TrainConfig.rewards.alive = 'x'; expected a number"),
    ):
        with pytest.raises(ValueError, match=message):
            config(*argv)


def test_push_scale_is_checked(env):
    with pytest.raises(ValueError, match=r"push_scale = 1.5; allowed range: \[0, 1\]"):
        env.push_scale = 1.5
    with pytest.raises(ValueError, match="push_scale"):
        env.push_scale = float("nan")
    with pytest.raises(ValueError, match=r"push_scale = -0.5; allowed range"):
        env.push_scale = np.r_[np.ones(env.num_envs - 1), -0.5]
    with pytest.raises(ValueError, match=r"push_scale has shape \(3,\)"):
        env.push_scale = np.ones(3)
    env.push_scale = np.linspace(0.0, 1.0, env.num_envs)  # one per robot, read back as given
    np.testing.assert_array_equal(env.push_scale, np.linspace(0.0, 1.0, env.num_envs))
    env.push_scale = 1.0


def test_the_heldout_comparison_applies_the_actor_as_the_runtime_does():
    """`residual_compare.deployed` (torch) gives the runtime's `residual.sanitize_action` (NumPy,
    ``deploy``) of the same outputs: clipped, times the gain, NaN kept."""
    from hexapod_mjx.controllers import residual
    from hexapod_mjx.eval import residual_compare

    raw = torch.tensor([[-2.0, -0.5, 0.0, 0.25, 1.0, 3.0, float("nan"), float("inf")]], dtype=torch.float64)
    actions = residual_compare.deployed(lambda obs: obs["state"], 0.5)(
        TensorDict({"state": raw}, batch_size=[1])
    )
    expected = residual.sanitize_action(raw.numpy(), "deploy", 0.5).action
    np.testing.assert_array_equal(actions.numpy(), expected)
    assert expected[0, 0] == -0.5 and expected[0, 3] == 0.125 and np.isnan(expected[0, -2:]).all()


def test_a_run_of_an_older_version_is_not_resumed_on_todays_defaults(tmp_path, capsys):
    """Run 1's meta.json predates ``rewards``, ``current_scale``... : resuming it would fill them
    with today's defaults, so `stored_run` refuses, naming them, and ``hexapod train --resume``
    exits with status 2 before building anything. A complete stored config comes back equal."""
    from hexapod_mjx.cli import main
    from hexapod_mjx.params import to_dict

    shipped = json.loads(
        (Path(__file__).parent.parent / "checkpoints" / "residual-s0" / residual_train.META).read_text()
    )
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / residual_train.META).write_text(json.dumps(shipped))
    missing = "has no current_scale, curriculum_window, rewards, unpushed_fraction"
    with pytest.raises(ValueError, match=missing):
        residual_train.stored_run(tmp_path / "old")
    assert main(["train", "--resume", str(tmp_path / "old"), "--jax-cache", ""]) == 2
    assert "resuming would train on today's defaults" in capsys.readouterr().err
    assert main(["train", "--resume", str(tmp_path / "nowhere"), "--jax-cache", ""]) == 2
    assert f"--resume {tmp_path / 'nowhere'}: " in capsys.readouterr().err
    sloped = RandomizationParams(slope=(1.0, 5.0), sloped_fraction=0.5)
    current = dataclasses.replace(CFG, entropy_coef=0.0, randomization=sloped)
    (tmp_path / "new").mkdir()
    (tmp_path / "new" / residual_train.META).write_text(json.dumps({"config": to_dict(current)}))
    assert residual_train.stored_run(tmp_path / "new").config == current
    before_slopes = {  # trained on the level plane
        k: v for k, v in to_dict(current).items() if k not in ("randomization", "terrain")
    }
    (tmp_path / "new" / residual_train.META).write_text(json.dumps({"config": before_slopes}))
    level = dataclasses.replace(current, randomization=RandomizationParams())
    assert residual_train.stored_run(tmp_path / "new").config == level
    # runs of 2026-12-24 held the two slope settings beside the config's others
    (tmp_path / "new" / residual_train.META).write_text(
        json.dumps({"config": {**before_slopes, "slope": [1.0, 5.0], "sloped_fraction": 0.5}})
    )
    assert residual_train.stored_run(tmp_path / "new").config == current


def test_the_training_floor_and_slopes_reach_the_env_and_the_comparison_stays_level():
    """`TrainConfig.terrain` builds the batch on that floor (a height field in the model),
    `randomization` (slopes here) reaches the env, and `comparison_env` steps the same task with
    the same ranges on the level plane."""
    import mujoco

    from hexapod_mjx.params import TerrainParams

    cfg = dataclasses.replace(
        CFG,
        terrain=TerrainParams(kind="heightfield", roughness=0.05),
        randomization=RandomizationParams(slope=(0.0, 8.0), sloped_fraction=0.5),
    )
    rough = residual_train.make_env(cfg, num_envs=2)
    level = residual_train.comparison_env(cfg, config.default_controller())

    def floor_type(vec_env):
        m = vec_env.env.sim.mj_model
        return m.geom_type[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")]

    assert [floor_type(rough), floor_type(level)] == [
        mujoco.mjtGeom.mjGEOM_HFIELD,
        mujoco.mjtGeom.mjGEOM_PLANE,
    ]
    assert rough.env.ctrl.robot.terrain.roughness == 0.05
    assert (rough.env.randomization.slope, rough.env.randomization.sloped_fraction) == ((0.0, 8.0), 0.5)
    assert level.env.randomization == dataclasses.replace(cfg.randomization, slope=(0.0, 0.0))
    assert level.num_envs == cfg.num_envs


def test_the_comparison_command_names_what_a_run_lacks(tmp_path, capsys):
    """``hexapod residual-eval RUN`` refuses a directory without the
    checkpoint (the committed run directories hold no model) and a gain outside (0, 1]."""
    import shutil

    from hexapod_mjx.cli import main

    committed = Path(__file__).parent.parent / "checkpoints" / "residual-r4-s0"
    run = shutil.copytree(committed, tmp_path / "r4", ignore=lambda d, f: ["state.pt"])
    assert main(["residual-eval", str(run)]) == 2
    assert "has no state.pt" in capsys.readouterr().err
    assert main(["residual-eval", str(tmp_path / "none")]) == 2
    assert "has no meta.json, state.pt" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["residual-eval", str(run), "--residual-gain", "0"])
    assert "must be a finite number in (0, 1]" in capsys.readouterr().err
    for gains, why in (("1,1.5", "must be a finite number in (0, 1]"), ("0.5,0.5", "names a value twice")):
        with pytest.raises(SystemExit):
            main(["residual-eval", str(run), "--residual-gain", gains])
        assert why in capsys.readouterr().err


def test_the_comparison_runs_an_exported_policy_as_onnxruntime_does():
    """``residual_eval --policy``'s actor (the exported operations in the runtime's float64
    NumPy) gives the shipped ONNX file's actions under onnxruntime on the same observations."""
    from hexapod_mjx.eval import residual_compare
    from hexapod_mjx.runtime.policy import load_ops

    shipped = Path(__file__).parent.parent / "checkpoints" / "residual_policy"
    actor = residual_compare.exported_actor(load_ops(shipped.with_suffix(".npz")))
    obs = np.random.default_rng(0).normal(size=(64, 118)).astype(np.float32)
    actions = actor(TensorDict({"state": torch.from_numpy(obs)}, batch_size=[64]))
    session = onnxruntime.InferenceSession(str(shipped.with_suffix(".onnx")))
    reference = np.concatenate([session.run(None, {"obs": row[None]})[0] for row in obs])  # batch 1
    assert actions.dtype == torch.float32 and actions.shape == (64, 36)
    np.testing.assert_allclose(actions.numpy(), reference, atol=1e-5)
    assert np.abs(reference).max() > 0.05  # the trained policy, not the zero start


def test_the_comparison_command_refuses_a_bad_exported_policy(tmp_path, capsys):
    """``--policy`` names a missing file or a bad gain; ``--robots`` belongs to ``--policy``."""
    import shutil

    from hexapod_mjx.cli import main

    shipped = Path(__file__).parent.parent / "checkpoints" / "residual_policy.json"
    assert main(["residual-eval", "--policy", str(tmp_path / "p.json")]) == 2
    assert f"no {tmp_path / 'p.json'}, {tmp_path / 'p.npz'}" in capsys.readouterr().err
    doc = json.loads(shipped.read_text())
    (tmp_path / "p.json").write_text(json.dumps({**doc, "residual_gain": 0.0}))
    shutil.copy(shipped.with_suffix(".npz"), tmp_path / "p.npz")
    assert main(["residual-eval", "--policy", str(tmp_path / "p.json")]) == 2
    assert "residual_gain" in capsys.readouterr().err
    (tmp_path / "p.json").write_text(json.dumps({**doc, "task": {**doc["task"], "push_force": -1.0}}))
    assert main(["residual-eval", "--policy", str(tmp_path / "p.json")]) == 2  # checked before building
    assert "push_force" in capsys.readouterr().err
    assert main(["residual-eval", str(tmp_path), "--robots", "4"]) == 2
    assert "--robots goes with --policy" in capsys.readouterr().err


def test_the_heldout_comparison_of_zero_actions_is_the_base_exactly(env):
    """`residual_compare.compare` with an actor of zero actions: the "residual" rollouts are the base
    rollouts bit for bit (the same reset stream, the zero residual is the base controller), so
    every change is 0; all robots are scored after the settle, no episode times out, and the
    metrics are finite and physical."""
    from hexapod_mjx.eval import residual_compare

    lines = []
    out = residual_compare.compare(
        env, lambda obs: torch.zeros(env.num_envs, env.num_actions), seconds=1.2, log=lines.append
    )
    steps = int(round(1.2 / env.env.dt)) - int(round(1.0 / env.env.dt))
    for scenario in ("push", "flat"):
        row = out[scenario]
        assert row["residual"] == row["base"]
        assert all(v == 0.0 for v in row["change"].values()), row["change"]
        base = row["base"]
        assert base["time_outs"] == 0 and base["robots"] == env.num_envs
        assert 0.0 < base["cost_of_transport"] < 10.0 and 0.0 < base["velocity_tracking_rms"] < 0.5
    flat = out["flat"]["base"]
    assert flat["survival"] == 1.0 and flat["scored_robot_steps"] == env.num_envs * steps
    assert not any("WARNING" in line for line in lines)


def test_comparisons_at_several_gains_share_the_base_and_equal_single_ones(env):
    """`residual_compare.compare_gains` runs the base once per scenario: a gain's comparison
    equals `compare` at that gain alone (the same robots, the same metrics bit for bit), and a
    constant action of 0.5 applied at gains 1 and 0.5 gives two different walks."""
    from hexapod_mjx.eval import residual_compare

    def actor(obs):
        return torch.full((env.num_envs, env.num_actions), 0.5)

    both = residual_compare.compare_gains(env, actor, (1.0, 0.5), seconds=1.2)
    assert [row["residual_gain"] for row in both] == [1.0, 0.5]
    assert residual_compare.compare(env, actor, seconds=1.2, residual_gain=0.5) == both[1]
    assert both[0]["flat"]["base"] == both[1]["flat"]["base"]
    assert both[0]["flat"]["residual"] != both[1]["flat"]["residual"]
