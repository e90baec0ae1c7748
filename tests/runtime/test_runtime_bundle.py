"""The runtime bundle: export, load, and refusal of every kind of mismatch with the field named."""

from __future__ import annotations

import json
import pathlib

import pytest

from hexapod_mjx.cli import main
from hexapod_mjx.controllers import config
from hexapod_mjx.export.bundle import export_bundle
from hexapod_mjx.runtime import bundle as B

SHIPPED_POLICY = pathlib.Path(__file__).resolve().parents[2] / "checkpoints" / "residual_policy.onnx"


@pytest.fixture()
def exported(tmp_path: pathlib.Path) -> pathlib.Path:
    return export_bundle(tmp_path / "bundle", config.thesis_controller())


def test_export_load_round_trip(exported):
    loaded = B.load_bundle(exported)
    assert loaded.controller.controller == config.thesis_controller().controller
    assert loaded.controller.command == config.thesis_controller().command
    assert loaded.policy is None and loaded.interface["policy"] is None
    assert loaded.interface["control_dt"] == loaded.controller.controller.robot.sim.ctrl_dt
    assert len(loaded.interface["joint_order"]) == 18
    assert set(loaded.manifest["files"]) == {B.CONTROLLER, B.INTERFACE}
    assert all(len(h) == 64 for h in loaded.manifest["files"].values())


def test_tampered_file_is_refused_naming_it(exported, edit_json):
    edit_json(exported, B.CONTROLLER, lambda d: d["command"].update(speed=0.3))
    with pytest.raises(ValueError, match="controller.json has sha256 .* changed after export"):
        B.load_bundle(exported)


def test_truncated_file_is_refused(exported):
    data = (exported / B.INTERFACE).read_bytes()
    (exported / B.INTERFACE).write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="interface.json has sha256"):
        B.load_bundle(exported)


def test_missing_and_unlisted_files_are_refused(exported):
    (exported / "extra.bin").write_bytes(b"x")
    with pytest.raises(ValueError, match="extra.bin is not listed in the manifest"):
        B.load_bundle(exported)
    (exported / "extra.bin").unlink()
    (exported / B.INTERFACE).unlink()
    with pytest.raises(ValueError, match="interface.json is listed in the manifest but missing"):
        B.load_bundle(exported)


def test_manifest_schema_and_version_are_checked(exported, edit_json):
    edit_json(exported, B.MANIFEST, lambda d: d.update(schema=99))
    with pytest.raises(ValueError, match="'schema' = 99"):
        B.load_bundle(exported)
    edit_json(exported, B.MANIFEST, lambda d: d.update(schema=B.SCHEMA, package_version="0.0.1"))
    with pytest.raises(ValueError, match="'package_version' = '0.0.1'"):
        B.load_bundle(exported)


def test_out_of_range_parameter_is_refused_naming_the_field(exported, edit_json, rehash):
    edit_json(exported, B.CONTROLLER, lambda d: d["controller"]["walking"].update(switching=2.0))
    rehash(exported)
    with pytest.raises(ValueError, match="switching = 2.0.*allowed range"):
        B.load_bundle(exported)


def test_interface_mismatch_is_refused_naming_the_field(exported, edit_json, rehash):
    edit_json(exported, B.INTERFACE, lambda d: d.update(control_dt=0.001))
    rehash(exported)
    with pytest.raises(ValueError, match="'control_dt' = 0.001, but the bundle's parameters give 0.004"):
        B.load_bundle(exported)
    edit_json(
        exported,
        B.INTERFACE,
        lambda d: d.update(control_dt=0.004, joint_order=list(reversed(d["joint_order"]))),
    )
    rehash(exported)
    with pytest.raises(ValueError, match="'joint_order'"):
        B.load_bundle(exported)
    edit_json(exported, B.INTERFACE, lambda d: d.update(joint_order=list(reversed(d["joint_order"]))))
    edit_json(exported, B.INTERFACE, lambda d: d["safety"].update(tilt=-1))
    rehash(exported)
    with pytest.raises(ValueError, match="SafetyLimits.tilt = -1"):
        B.load_bundle(exported)


def test_export_refuses_a_non_empty_directory(exported):
    with pytest.raises(ValueError, match="not empty"):
        export_bundle(exported, config.thesis_controller())


def test_cli_export_and_refusal_to_run_a_tampered_bundle(tmp_path, capsys, edit_json):
    params = tmp_path / "gait.json"
    ctrl = config.thesis_controller()
    config.save_controller(params, ctrl.controller, config.NominalCommand(speed=0.08), {"name": "slow"})
    assert main(["export", "--out", str(tmp_path / "b"), "--params", str(params)]) == 0
    assert B.load_bundle(tmp_path / "b").controller.command.speed == 0.08
    edit_json(tmp_path / "b", B.INTERFACE, lambda d: d.update(current_limit=50.0))
    capsys.readouterr()
    assert main(["run", "--bundle", str(tmp_path / "b"), "--hardware", "mujoco", "--seconds", "0.1"]) == 2
    assert "refusing to run" in capsys.readouterr().err


def test_export_defaults_to_the_tuned_gait_when_it_ships(monkeypatch):
    tuned = config.ControllerFile(config.thesis_controller().controller, config.NominalCommand(speed=0.2), {})
    monkeypatch.setattr(config, "default_controller", lambda: tuned)
    assert config.default_controller_or_thesis() is tuned

    def missing():
        raise FileNotFoundError("checkpoints/tuned_gait.json")

    monkeypatch.setattr(config, "default_controller", missing)
    assert config.default_controller_or_thesis() == config.thesis_controller()


def test_the_shipped_policy_brings_its_training_metadata(tmp_path):
    """``hexapod export --policy checkpoints/residual_policy.onnx`` takes the action scales and
    base controller from ``residual_policy.json`` beside it (as from ``export/policy.json`` of a
    run); an ONNX file without one gets None (the task's default scales)."""
    import shutil

    from hexapod_mjx.runtime.policy import training_metadata

    doc = training_metadata(str(SHIPPED_POLICY))
    assert doc == json.loads(SHIPPED_POLICY.with_suffix(".json").read_text())
    assert doc["format"] == "hexapod-mjx residual policy"
    assert {a["name"] for a in doc["action"]} == {"foot_offset", "current"}
    alone = shutil.copy(SHIPPED_POLICY, tmp_path / "policy.onnx")
    assert training_metadata(str(alone)) is None
    (tmp_path / "policy.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(ValueError, match="not a residual policy metadata file"):
        training_metadata(str(alone))


def test_cli_export_takes_the_policy_gain_from_its_metadata_or_the_option(tmp_path, capsys):
    """The bundle of the shipped policy carries its metadata's scales and ``residual_gain``;
    ``--residual-gain`` overrides the gain, and a gain outside (0, 1] is refused by argparse."""
    trained = B.policy_scales_of(json.loads(SHIPPED_POLICY.with_suffix(".json").read_text()))
    common = ["export", "--policy", str(SHIPPED_POLICY), "--no-native-tick", "--out"]
    assert main([*common, str(tmp_path / "as_shipped")]) == 0
    assert B.load_bundle(tmp_path / "as_shipped").policy_scales == trained
    assert main([*common, str(tmp_path / "third"), "--residual-gain", "0.3"]) == 0
    assert B.load_bundle(tmp_path / "third").policy_scales == trained._replace(gain=0.3)
    capsys.readouterr()
    with pytest.raises(SystemExit) as refused:
        main([*common, str(tmp_path / "bad"), "--residual-gain", "1.5"])
    assert refused.value.code == 2 and "--residual-gain: '1.5': must be a finite number in (0, 1]" in (
        capsys.readouterr().err
    )
    assert main(["export", "--out", str(tmp_path / "none"), "--residual-gain", "0.5"]) == 2
    assert "--residual-gain needs --policy" in capsys.readouterr().err
    assert main([*common, str(tmp_path / "third")]) == 2  # not empty: refused in one line
    assert "hexapod export: export: " in capsys.readouterr().err
