"""Controller files: the round trip is exact and bad files are refused naming the field."""

import json

import pytest

from hexapod_mjx.controllers import config
from hexapod_mjx.controllers.gait import GaitParams
from hexapod_mjx.controllers.walking import WalkingController


def test_round_trip_is_exact(tmp_path):
    robot = WalkingController().robot.replace(pose=dict(standing_height=0.28))
    ctrl = WalkingController(robot=robot, gait=GaitParams(cycle_time=0.8, step_height=0.041))
    command = config.NominalCommand(speed=0.2, direction=0.3)
    path = tmp_path / "set.json"
    config.save_controller(path, ctrl, command, {"seed": 3})
    loaded = config.load_controller(path)
    assert loaded.controller == ctrl
    assert loaded.command == command
    assert loaded.metadata == {"seed": 3}
    assert loaded.controller != WalkingController()


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d["controller"]["gait"].update(cycle_time=50.0), "GaitParams.cycle_time"),
        (lambda d: d["controller"]["gait"].update(cadence=1.0), "gait: unknown field"),
        (lambda d: d["controller"]["joint"].update(gain=3.0), "joint.gain"),
        (lambda d: d["command"].update(speed=-1.0), "NominalCommand.speed"),
        (lambda d: d.update(schema=99), "schema"),
        (lambda d: d.update(format="other"), "format"),
    ],
)
def test_bad_files_are_refused_naming_the_field(tmp_path, edit, message):
    doc = config.controller_document(WalkingController(), config.NominalCommand())
    edit(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=message):
        config.load_controller(path)


def test_the_shipped_tuned_gait_loads_and_is_the_walk_default(tmp_path):
    from hexapod_mjx import cli
    from hexapod_mjx.commands.walk import walk_controller

    tuned = config.default_controller()
    assert tuned.controller.gait.pattern == "tripod" and tuned.controller != WalkingController()
    # held-out randomized robots (issue 5): CoT >= 25 % lower than the thesis defaults', faster
    assert tuned.metadata["comparison"]["cost_of_transport_ratio"] <= 0.75
    assert tuned.metadata["comparison"]["speed_ratio"] >= 1.0
    assert tuned.metadata["heldout"]["tuned"]["falls"] == 0
    parser = cli.build_parser()
    chosen = walk_controller(parser.parse_args(["walk"]))
    assert chosen.controller == tuned.controller and chosen.command == tuned.command
    thesis = walk_controller(parser.parse_args(["walk", "--params", "thesis", "--gait", "wave"]))
    assert thesis.controller.gait.pattern == "wave"
    assert thesis.controller.gait.cycle_time == pytest.approx(1.5)
    assert thesis.command == config.NominalCommand()
    with pytest.raises(ValueError, match="--params thesis"):
        walk_controller(parser.parse_args(["walk", "--gait", "wave"]))
    path = tmp_path / "mine.json"
    config.save_controller(path, tuned.controller, tuned.command)
    mine = walk_controller(parser.parse_args(["walk", "--params", str(path), "--speed", "0.05"]))
    assert mine.controller == tuned.controller and mine.command.speed == 0.05
    assert cli.main(["walk", "--params", str(tmp_path / "missing.json")]) == 2
