"""Controller parameter files: a `WalkingController` and its nominal walking command as JSON.

One file format for every consumer: `hexapod tune` writes the parameter sets it finds,
``hexapod walk --params FILE`` walks one, the evaluation battery and the runtime export load
them. The file is self-describing::

    {"format": "hexapod-mjx controller", "schema": 1,
     "controller": {...every field of WalkingController...},
     "command": {"speed": 0.12, "direction": 0.0, "yaw_rate": 0.0},
     "metadata": {...free-form: who made it, objective, seeds...}}

Loading checks the format and schema and rebuilds every parameter object through its range
checks, so a file with an unknown field or an out-of-range value is refused with an error that
names it. The tuned gait that is the toolkit's default ships as package data
(``checkpoints/tuned_gait.json``, installed as ``hexapod_mjx.checkpoints``).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from importlib import resources
from typing import Any, NamedTuple

from hexapod_mjx.controllers.walking import WalkingController
from hexapod_mjx.params import Validated, from_dict, param, to_dict

FORMAT = "hexapod-mjx controller"
SCHEMA = 1
DEFAULT_FILE = "tuned_gait.json"  # in the hexapod_mjx.checkpoints package (checkpoints/)


@dataclass(frozen=True)
class NominalCommand(Validated):
    """The walking command a parameter set was made for (body frame)."""

    speed: float = param(0.12, unit="m/s", lo=0.0, hi=1.0, source="chosen", why="commanded body speed")
    direction: float = param(
        0.0, unit="rad", lo=-math.pi, hi=math.pi, source="chosen", why="heading in the body frame"
    )
    yaw_rate: float = param(0.0, unit="rad/s", lo=-2.0, hi=2.0, source="chosen", why="turn rate")

    @property
    def velocity(self) -> tuple[float, float, float]:
        """(vx, vy, yaw_rate) of the command."""
        return (
            self.speed * math.cos(self.direction),
            self.speed * math.sin(self.direction),
            self.yaw_rate,
        )


class ControllerFile(NamedTuple):
    """What a controller file holds."""

    controller: WalkingController
    command: NominalCommand
    metadata: dict[str, Any]


def controller_document(
    controller: WalkingController, command: NominalCommand, metadata: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The JSON-ready content of a controller file."""
    return {
        "format": FORMAT,
        "schema": SCHEMA,
        "controller": to_dict(controller),
        "command": to_dict(command),
        "metadata": dict(metadata or {}),
    }


def parse_controller_document(doc: Any, source: str = "controller file") -> ControllerFile:
    """Validates and rebuilds a `controller_document`.

    Raises:
      ValueError: naming the file and the field for a wrong format or schema, an unknown field
        or a value outside its range.
    """
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ValueError(f"{source}: 'format' must be {FORMAT!r}; this is not a hexapod-mjx controller file")
    if doc.get("schema") != SCHEMA:
        raise ValueError(f"{source}: 'schema' = {doc.get('schema')!r}; this version reads schema {SCHEMA}")
    unknown = sorted(set(doc) - {"format", "schema", "controller", "command", "metadata"})
    if unknown:
        raise ValueError(f"{source}: unknown top-level key(s) {', '.join(unknown)}")
    try:
        controller = from_dict(WalkingController, doc.get("controller", {}))
        command = from_dict(NominalCommand, doc.get("command", {}))
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None
    metadata = doc.get("metadata", {})
    if not isinstance(metadata, dict):
        raise ValueError(f"{source}: 'metadata' must be a mapping")
    return ControllerFile(controller, command, metadata)


def save_controller(
    path: str | os.PathLike,
    controller: WalkingController,
    command: NominalCommand,
    metadata: dict[str, Any] | None = None,
) -> None:
    """Writes a controller file (pretty-printed JSON)."""
    with open(path, "w", encoding="utf-8") as f:
        json.dump(controller_document(controller, command, metadata), f, indent=2)
        f.write("\n")


def load_controller(path: str | os.PathLike) -> ControllerFile:
    """Reads and validates a controller file (see `parse_controller_document`)."""
    with open(path, encoding="utf-8") as f:
        try:
            doc = json.load(f)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from None
    return parse_controller_document(doc, str(path))


def default_controller() -> ControllerFile:
    """The toolkit's default gait: the tuned parameter set shipped in ``checkpoints/``."""
    text = resources.files("hexapod_mjx.checkpoints").joinpath(DEFAULT_FILE).read_text(encoding="utf-8")
    return parse_controller_document(json.loads(text), f"checkpoints/{DEFAULT_FILE}")


def thesis_controller() -> ControllerFile:
    """The thesis's handcrafted controller with its default parameters, at 0.12 m/s."""
    return ControllerFile(WalkingController(), NominalCommand(), {"name": "thesis defaults"})


def default_controller_or_thesis() -> ControllerFile:
    """The toolkit's default gait (`default_controller`) when it ships, else the thesis controller."""
    try:
        return default_controller()
    except FileNotFoundError:
        return thesis_controller()


# Controller names every command reads (hexapod walk, export, eval); any other name is a file.
NAMED_CONTROLLERS = {"thesis": thesis_controller, "tuned": default_controller}


def named_controller(name: str | os.PathLike) -> ControllerFile:
    """``thesis`` (`thesis_controller`), ``tuned`` (`default_controller`, the shipped tuned gait)
    or the path of a controller file (`load_controller`).

    Raises:
      FileNotFoundError: ``tuned`` before a tuned gait ships, or a missing file.
      ValueError: a file that does not validate (it names the field).
    """
    make = NAMED_CONTROLLERS.get(str(name))
    return make() if make is not None else load_controller(name)
