"""The residual-policy path: an rsl-rl-layout MLP (normalizer baked in, `random_policy_onnx`)
exported to ONNX, carried by the bundle, evaluated in NumPy equal to onnxruntime to 1e-6, and run
deterministically."""

from __future__ import annotations

import numpy as np
import onnxruntime
import pytest
import torch

from hexapod_mjx.controllers import config, residual
from hexapod_mjx.runtime import bundle as B
from hexapod_mjx.runtime.benchmarks import random_policy_onnx
from hexapod_mjx.runtime.bringup import Stage
from hexapod_mjx.runtime.controller import RuntimeController
from hexapod_mjx.runtime.loop import run_loop
from hexapod_mjx.runtime.mujoco_backend import MujocoHardware
from hexapod_mjx.runtime.policy import MlpPolicy
from hexapod_mjx.runtime.replay_backend import ReplayHardware
from hexapod_mjx.runtime.tick_log import TickLog, read_log

OBS, ACT = residual.observation_size(), 36
SCALES = B.PolicyScales(foot_offset=0.02, current=0.3)


@pytest.fixture(scope="module")
def onnx_policy(tmp_path_factory):
    path = random_policy_onnx(tmp_path_factory.mktemp("policy") / "policy.onnx", hidden=(64, 64))
    return path


@pytest.fixture(scope="module")
def policy_bundle(onnx_policy, tmp_path_factory):
    path = B.export_bundle(
        tmp_path_factory.mktemp("b") / "bundle",
        config.thesis_controller(),
        policy_onnx=onnx_policy,
        policy_scales=SCALES,
    )
    return B.load_bundle(path)


def test_bundle_carries_the_policy_and_its_layout(policy_bundle):
    assert {B.POLICY_ONNX, B.POLICY_OPS} <= set(policy_bundle.manifest["files"])
    layout = policy_bundle.interface["policy"]
    assert layout["observation_size"] == 118 and layout["action_size"] == 36
    assert [a["scale"] for a in layout["action"]] == [0.02, 0.3]
    assert [op.kind for op in policy_bundle.policy] == ["Sub", "Div"] + ["MatMul", "Add", "Elu"] * 2 + [
        "MatMul",
        "Add",
    ]


def test_numpy_policy_equals_onnxruntime(policy_bundle):
    mean, std_eps = (op.constant for op in policy_bundle.policy[:2])  # the baked-in normalizer
    std = std_eps - 1e-2
    rng = np.random.default_rng(0)
    obs = mean + 3 * std * rng.standard_normal((256, OBS))  # well into the ELU's negative side too
    session = onnxruntime.InferenceSession(str(policy_bundle.path / B.POLICY_ONNX))
    expected = np.concatenate([session.run(["actions"], {"obs": o[None].astype(np.float32)})[0] for o in obs])
    policy = MlpPolicy(policy_bundle.policy, OBS, ACT)
    actual = np.stack([policy(o).copy() for o in obs.astype(np.float32).astype(np.float64)])
    assert np.abs(expected).max() > 0.05
    assert np.abs(actual - expected).max() < 1e-6


def test_policy_without_scales_or_wrong_size_is_refused(onnx_policy, tmp_path):
    with pytest.raises(ValueError, match="policy_scales are required"):
        B.export_bundle(tmp_path / "a", config.thesis_controller(), policy_onnx=onnx_policy)
    small = torch.nn.Sequential(torch.nn.Linear(10, 36)).eval()
    torch.onnx.export(small, (torch.zeros(1, 10),), str(tmp_path / "small.onnx"), opset_version=18)
    with pytest.raises(ValueError, match="maps 10 -> 36; the residual task needs 118 -> 36"):
        B.export_bundle(
            tmp_path / "b",
            config.thesis_controller(),
            policy_onnx=tmp_path / "small.onnx",
            policy_scales=SCALES,
        )


def test_policy_is_faded_in_while_walking_and_replays_bit_identically(policy_bundle, tmp_path):
    controller = RuntimeController(policy_bundle)
    hardware = MujocoHardware(controller.robot, seed=5)
    hardware.open()
    log = TickLog(tmp_path / "run.log", {})
    result = run_loop(hardware, controller, 560, paced=False, log=log)
    log.close()
    _, rec = read_log(tmp_path / "run.log")
    assert result.faults == 0
    walking = rec["stage"] == Stage.WALK
    assert not rec["action"][~walking].any() and np.abs(rec["action"][walking]).max() > 0.01
    replay = ReplayHardware(tmp_path / "run.log")
    replay.open()
    run_loop(replay, RuntimeController(policy_bundle), len(rec) + 1, paced=False)
    assert np.array_equal(replay.commands[: replay.written], rec["command"])


def test_a_bad_action_scale_is_refused_naming_it(policy_bundle, tmp_path):
    import json
    import shutil

    path = tmp_path / "b"
    shutil.copytree(policy_bundle.path, path)
    doc = json.loads((path / B.INTERFACE).read_text())
    doc["policy"]["action"][1]["scale"] = -0.3
    (path / B.INTERFACE).write_text(json.dumps(doc))
    manifest = json.loads((path / B.MANIFEST).read_text())
    manifest["files"][B.INTERFACE] = B.sha256(path / B.INTERFACE)
    (path / B.MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="policy action 'current' scale = -0.3; allowed range: >= 0"):
        B.load_bundle(path)
