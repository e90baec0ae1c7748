"""The residual-policy path: an rsl-rl-layout MLP (normalizer baked in, `random_policy_onnx`)
exported to ONNX, carried by the bundle, evaluated in NumPy equal to onnxruntime to 1e-6, and run
deterministically."""

from __future__ import annotations

import shutil

import jax
import jax.numpy as jnp
import numpy as np
import onnxruntime
import pytest
import torch

from hexapod_mjx.benchmarks.runtime import random_policy_onnx
from hexapod_mjx.controllers import config, residual
from hexapod_mjx.export.bundle import export_bundle
from hexapod_mjx.runtime import bundle as B
from hexapod_mjx.runtime.bringup import Stage
from hexapod_mjx.runtime.controller import RuntimeController
from hexapod_mjx.runtime.mujoco_backend import MujocoHardware
from hexapod_mjx.runtime.policy import MlpPolicy
from hexapod_mjx.runtime.replay_backend import ReplayHardware

OBS, ACT = residual.observation_size(), 36
SCALES = residual.ResidualScales(foot_offset=0.02, current=0.3)


@pytest.fixture(scope="module")
def onnx_policy(tmp_path_factory):
    path = random_policy_onnx(tmp_path_factory.mktemp("policy") / "policy.onnx", hidden=(64, 64))
    return path


@pytest.fixture(scope="module")
def policy_bundle(onnx_policy, tmp_path_factory):
    path = export_bundle(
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
        export_bundle(tmp_path / "a", config.thesis_controller(), policy_onnx=onnx_policy)
    small = torch.nn.Sequential(torch.nn.Linear(10, 36)).eval()
    torch.onnx.export(small, (torch.zeros(1, 10),), str(tmp_path / "small.onnx"), opset_version=18)
    with pytest.raises(ValueError, match="maps 10 -> 36; the residual task needs 118 -> 36"):
        export_bundle(
            tmp_path / "b",
            config.thesis_controller(),
            policy_onnx=tmp_path / "small.onnx",
            policy_scales=SCALES,
        )


def test_policy_is_faded_in_while_walking_and_replays_bit_identically(
    policy_bundle, tmp_path, run_logged, replay_commands
):
    controller = RuntimeController(policy_bundle)
    hardware = MujocoHardware(controller.robot, seed=5)
    result, rec, _ = run_logged(controller, hardware, 560, tmp_path / "run.log")
    assert result.faults == 0
    walking = rec["stage"] == Stage.WALK
    assert not rec["action"][~walking].any() and np.abs(rec["action"][walking]).max() > 0.01
    replayed = replay_commands(RuntimeController(policy_bundle), tmp_path / "run.log")
    assert np.array_equal(replayed, rec["command"])


@pytest.fixture()
def with_policy_edit(tmp_path, edit_json, rehash):
    """`with_policy_edit(bundle, edit)`: a copy of `bundle` whose interface's policy part `edit`
    changed, the manifest's hash updated (so only the value check can refuse it)."""

    def copy(bundle, edit):
        path = tmp_path / "b"
        shutil.copytree(bundle.path, path)
        edit_json(path, B.INTERFACE, lambda doc: edit(doc["policy"]))
        rehash(path)
        return path

    return copy


def test_a_bad_action_scale_is_refused_naming_it(policy_bundle, with_policy_edit):
    path = with_policy_edit(policy_bundle, lambda p: p["action"][1].update(scale=-0.3))
    with pytest.raises(ValueError, match="policy action 'current' scale = -0.3; allowed range: >= 0"):
        B.load_bundle(path)


def random_readings(rng, **fixed):
    """`residual.policy_correction`'s keyword arguments but the policy, gain and gate: random
    encoder readings at `SCALES`, updated with `fixed`."""
    readings = dict(
        joint=rng.normal(size=18),
        motor=rng.normal(size=18),
        gyro=rng.normal(size=3),
        roll_pitch=rng.normal(size=2),
        previous_joint=rng.normal(size=18),
        previous_motor=rng.normal(size=18),
        home_joint=np.zeros(18),
        home_motor=np.zeros(18),
        dt=0.004,
        gait_phase=0.3,
        command=np.array([0.1, 0.0, 0.0]),
        last_action=np.zeros(ACT),
        fade=1.0,
        foot_offset_scale=SCALES.foot_offset,
        current_scale=SCALES.current,
    )
    return {**readings, **fixed}


def test_residual_gain_scales_the_action_applied_and_fed_back():
    """`residual.policy_correction` at gain g: the action (also the next tick's ``last_action``)
    and both residual channels are g times those at gain 1, and a non-finite output stays NaN."""
    rng = np.random.default_rng(4)
    raw = np.r_[rng.uniform(-1.5, 1.5, ACT - 1), np.nan]
    readings = random_readings(rng, gate_tilt=residual.NO_GATE, gate_rate=residual.NO_GATE)
    full, action_1, clipped_1 = residual.policy_correction(lambda obs: raw, residual_gain=1.0, **readings)
    part, action_g, clipped_g = residual.policy_correction(lambda obs: raw, residual_gain=0.6, **readings)
    assert clipped_1 and clipped_g
    assert np.isnan(action_g[-1]) and np.isnan(part.current[-1])
    assert np.array_equal(action_1[:-1], np.clip(raw[:-1], -1, 1))
    np.testing.assert_allclose(action_g[:-1], 0.6 * action_1[:-1], rtol=1e-15)
    np.testing.assert_allclose(part.foot_offset, 0.6 * full.foot_offset, rtol=1e-15)
    np.testing.assert_allclose(part.current[:-1], 0.6 * full.current[:-1], rtol=1e-15)


def _gate_by_hand(gyro, roll_pitch, tilt_band, rate_band):
    """The gate's definition, written out for one robot: max of two clipped ramps."""
    tilt, rate = max(abs(roll_pitch[0]), abs(roll_pitch[1])), max(abs(gyro[0]), abs(gyro[1]))
    return max(
        min(max((tilt - tilt_band[0]) / (tilt_band[1] - tilt_band[0]), 0.0), 1.0),
        min(max((rate - rate_band[0]) / (rate_band[1] - rate_band[0]), 0.0), 1.0),
    )


def test_disturbance_gate_is_the_larger_ramp_and_no_gate_is_one():
    rng = np.random.default_rng(11)
    gyro = rng.normal(0, 1.5, size=(400, 3))
    roll_pitch = rng.normal(0, 0.05, size=(400, 2))
    bands = ((0.03, 0.07), (1.0, 2.0))
    expected = [_gate_by_hand(g, r, *bands) for g, r in zip(gyro, roll_pitch, strict=True)]
    got = residual.disturbance_gate(gyro, roll_pitch, *bands)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-15)
    assert (got == 0).any() and (got == 1).any() and ((got > 0) & (got < 1)).any()
    jitted = jax.jit(lambda g, r: residual.disturbance_gate(g, r, *bands, xp=jnp))
    np.testing.assert_allclose(np.asarray(jitted(gyro, roll_pitch)), expected, atol=1e-6)
    # the yaw rate (commanded) never opens it; no gate: 1 whatever the IMU reads
    assert residual.disturbance_gate(np.array([0.0, 0.0, 50.0]), np.zeros(2), *bands) == 0.0
    ungated = residual.disturbance_gate(gyro, roll_pitch, residual.NO_GATE, residual.NO_GATE)
    assert np.array_equal(ungated, np.ones(400))
    # a band with on == full is a step at on
    assert residual.disturbance_gate(np.zeros(3), np.array([0.05, 0.0]), (0.05, 0.05), (9.0, 9.0)) == 1.0
    assert residual.disturbance_gate(np.zeros(3), np.array([0.049, 0.0]), (0.05, 0.05), (9.0, 9.0)) == 0.0


def test_policy_correction_applies_the_gate_and_feeds_the_gated_action_back():
    """At a gate g of this tick's IMU readings the applied action, the next tick's last action and
    both residual channels are g times the ungated ones; a shut gate keeps a NaN output NaN (a
    broken policy still reaches the safety supervisor)."""
    rng = np.random.default_rng(5)
    raw = np.r_[rng.uniform(-1.5, 1.5, ACT - 1), np.nan]
    readings = random_readings(
        rng,
        gyro=np.array([0.3, -1.2, 4.0]),  # tilt rate 1.2 rad/s: 0.2 of the way up a 1-2 rad/s ramp
        roll_pitch=np.array([0.01, -0.02]),
        residual_gain=0.9,
    )
    full, action_1, _ = residual.policy_correction(
        lambda obs: raw, gate_tilt=residual.NO_GATE, gate_rate=residual.NO_GATE, **readings
    )
    bands = ((0.03, 0.07), (1.0, 2.0))
    g = _gate_by_hand(readings["gyro"], readings["roll_pitch"], *bands)
    assert abs(g - 0.2) < 1e-12
    part, action_g, _ = residual.policy_correction(
        lambda obs: raw, gate_tilt=bands[0], gate_rate=bands[1], **readings
    )
    np.testing.assert_allclose(action_g[:-1], g * action_1[:-1], rtol=1e-15)
    np.testing.assert_allclose(part.foot_offset, g * full.foot_offset, rtol=1e-15)
    np.testing.assert_allclose(part.current[:-1], g * full.current[:-1], rtol=1e-15)
    shut, action_0, _ = residual.policy_correction(
        lambda obs: raw, gate_tilt=(0.5, 0.6), gate_rate=(10.0, 11.0), **readings
    )
    assert not action_0[:-1].any() and not shut.foot_offset.any()
    assert np.isnan(action_0[-1]) and np.isnan(shut.current[-1])


def test_the_bundle_carries_the_gate_to_the_runtime(onnx_policy, policy_bundle, tmp_path, run_logged):
    """A bundle exported with gate bands set so that the readings of the first walking tick of an
    ungated run (replayed) sit halfway up the tilt ramp applies half that tick's action; the bands
    are read back from the interface."""
    controller = RuntimeController(policy_bundle)
    _, rec, _ = run_logged(controller, MujocoHardware(controller.robot, seed=6), 520, tmp_path / "run.log")
    first = int(np.argmax(np.abs(rec["action"]).max(axis=1) > 0))
    tilt = float(np.abs(rec["roll_pitch"][first]).max())
    rate = float(np.abs(rec["gyro"][first][:2]).max())
    assert tilt > 0
    bands = ((0.0, 2 * tilt), (2 * rate + 1.0, 2 * rate + 2.0))  # tilt: half open; rate: shut
    gated = B.load_bundle(
        export_bundle(
            tmp_path / "g",
            config.thesis_controller(),
            policy_onnx=onnx_policy,
            policy_scales=SCALES._replace(gate_tilt=bands[0], gate_rate=bands[1]),
        )
    )
    assert (gated.policy_scales.gate_tilt, gated.policy_scales.gate_rate) == bands
    assert gated.interface["policy"]["gate_tilt"] == list(bands[0])
    assert policy_bundle.policy_scales.gate_tilt == residual.NO_GATE
    _, again, _ = run_logged(
        RuntimeController(gated), ReplayHardware(tmp_path / "run.log"), first + 1, tmp_path / "gated.log"
    )
    np.testing.assert_allclose(again["action"][first], 0.5 * rec["action"][first], rtol=1e-12, atol=0)


def test_the_bundle_carries_the_residual_gain_to_the_runtime(
    onnx_policy, policy_bundle, tmp_path, run_logged
):
    """A bundle exported at gain 0.6, on the readings of a gain-1 run (replayed), applies 0.6
    times its first walking action; the gain is read back from the interface."""
    gained = B.load_bundle(
        export_bundle(
            tmp_path / "g",
            config.thesis_controller(),
            policy_onnx=onnx_policy,
            policy_scales=SCALES._replace(gain=0.6),
        )
    )
    assert gained.policy_scales.gain == 0.6 and gained.interface["policy"]["residual_gain"] == 0.6
    assert policy_bundle.policy_scales.gain == 1.0
    controller = RuntimeController(policy_bundle)
    _, rec, _ = run_logged(controller, MujocoHardware(controller.robot, seed=6), 520, tmp_path / "run.log")
    first = int(np.argmax(np.abs(rec["action"]).max(axis=1) > 0))
    assert first > 0 and rec["stage"][first] == Stage.WALK
    replay = ReplayHardware(tmp_path / "run.log")
    _, again, _ = run_logged(RuntimeController(gained), replay, first + 1, tmp_path / "gained.log")
    assert not again["action"][first - 1].any()
    np.testing.assert_allclose(again["action"][first], 0.6 * rec["action"][first], rtol=1e-12, atol=0)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("residual_gain", 0.0, r"'residual_gain' = 0.0; allowed range: \(0, 1\]"),
        ("residual_gain", 1.5, r"'residual_gain' = 1.5; allowed range: \(0, 1\]"),
        ("residual_gain", "half", r"'residual_gain' = 'half'; allowed range"),
        ("residual_gain", None, "missing field 'residual_gain'"),
        (
            "gate_tilt",
            [0.07, 0.03],
            r"'gate_tilt' = \(0.07, 0.03\); allowed: \(on, full\) with 0 <= on <= full",
        ),
        ("gate_tilt", [-0.01, 0.03], r"'gate_tilt' = \(-0.01, 0.03\); allowed"),
        ("gate_rate", [0.03], r"'gate_rate' = \(0.03,\); allowed"),
        ("gate_tilt", "wide", r"'gate_tilt' = 'wide'; allowed"),
        ("gate_rate", None, "missing field 'gate_rate'"),
    ],
)
def test_a_bad_gain_or_gate_band_is_refused_naming_it(policy_bundle, with_policy_edit, field, value, message):
    def edit(policy):
        if value is None:
            del policy[field]
        else:
            policy[field] = value

    with pytest.raises(ValueError, match=message):
        B.load_bundle(with_policy_edit(policy_bundle, edit))
