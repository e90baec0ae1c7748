"""The runtime bundle: one self-describing directory, validated completely on load.

`hexapod_mjx.export.bundle` writes it (at export, on the workstation); this module is what the
runtime reads it with (NumPy only). Layout::

    manifest.json    format, schema, package version, commit, creation time, sha256 of every file
    controller.json  the controller parameter file (`hexapod_mjx.controllers.config`): every
                     `WalkingController` field and the nominal walking command
    interface.json   control dt, joint and motor order, encoder resolutions and angle conventions,
                     current limit, joint limits, home pose, safety limits, bring-up stages, and
                     the policy's observation and action layout with scales (null without one)
    policy.onnx      the residual policy as exported by rsl-rl (normalizer baked in), when given
    policy.npz       the same policy as plain operations and weights (`runtime.policy`)
    tick.c           optional (``hexapod export`` writes it): the walking tick as C generated from
                     the jaxpr of the same controller and policy, and the loop's whole walking
                     update with the safety limits (`export.tick_source`), for
                     ``tick_backend="native"``; it carries the sha256 of the controller.json,
                     interface.json and policy.npz it was generated from (`tick_parameters_sha256`)

`load_bundle` refuses a bundle whose manifest, file set, hashes, parameters or interface do not
match what this runtime derives from the same parameters, or whose tick.c was generated for other
files, with an error that names the field. A bundle without tick.c (schema 1 as before) loads as
it did; only the native tick backend needs the file. The interface and hash derivations here
(`interface_document`, `policy_interface`, `tick_parameters_sha256`) are the ones the writer
writes with, so what is checked is what was written.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import math
import os
import pathlib
from typing import Any, NamedTuple

import numpy as np

from hexapod_mjx import constants as C
from hexapod_mjx import kinematics
from hexapod_mjx.controllers import residual
from hexapod_mjx.controllers.config import ControllerFile, parse_controller_document
from hexapod_mjx.controllers.walking import WalkingController
from hexapod_mjx.params import from_dict, to_dict
from hexapod_mjx.runtime import policy as policy_ops
from hexapod_mjx.runtime.bringup import BringUp
from hexapod_mjx.runtime.ethercat_layout import interface_record, load_layout
from hexapod_mjx.runtime.hardware import motor_counts_per_rev
from hexapod_mjx.runtime.native_tick import parameters_sha256
from hexapod_mjx.runtime.safety import SafetyLimits

FORMAT = "hexapod-mjx runtime bundle"
SCHEMA = 3  # 2: the policy's residual_gain; 3: its disturbance gate (gate_tilt, gate_rate)
MANIFEST = "manifest.json"
CONTROLLER = "controller.json"
INTERFACE = "interface.json"
POLICY_ONNX = "policy.onnx"
POLICY_OPS = "policy.npz"
TICK_C = "tick.c"
PACKAGE = "hexapod-mjx"


def policy_scales_of(doc: dict[str, Any]) -> residual.ResidualScales:
    """The `residual.ResidualScales` of a policy description (`policy_interface`'s keys: the bundle's
    interface or a policy's training metadata); a missing ``residual_gain`` is 1 and a missing
    ``gate_tilt`` or ``gate_rate`` is `residual.NO_GATE` (metadata written before they existed).
    Values are returned as found (a gate band as a tuple when it is a list); `check_policy_scales`
    checks them."""
    scale_of = {a.get("name"): a.get("scale") for a in doc.get("action", []) if isinstance(a, dict)}
    gate = {}
    for name in ("gate_tilt", "gate_rate"):
        band = doc.get(name, residual.NO_GATE)
        gate[name] = tuple(band) if isinstance(band, list) else band
    return residual.ResidualScales(
        scale_of.get("foot_offset"), scale_of.get("current"), doc.get("residual_gain", 1.0), **gate
    )


def check_policy_scales(scales: residual.ResidualScales, where: str) -> None:
    """Raises ValueError naming the field unless the scales are finite numbers >= 0, the gain
    is in (0, 1] and each gate band is two finite numbers 0 <= on <= full."""
    for name, value in scales._asdict().items():
        if name in residual.GATE_BANDS:
            residual.check_gate_band(f"{where}: policy {name!r}", value)
            continue
        number = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
        if name == "gain":
            if not number or not 0.0 < value <= 1.0:
                raise ValueError(f"{where}: policy 'residual_gain' = {value!r}; allowed range: (0, 1]")
        elif not number or value < 0:
            raise ValueError(f"{where}: policy action {name!r} scale = {value!r}; allowed range: >= 0")


class Bundle(NamedTuple):
    """A loaded, validated bundle."""

    path: pathlib.Path
    manifest: dict[str, Any]
    controller: ControllerFile
    interface: dict[str, Any]
    safety: SafetyLimits
    bringup: BringUp
    policy: list[policy_ops.PolicyOp] | None
    policy_scales: residual.ResidualScales | None
    tick_c: str | None = None  # the generated C tick (`TICK_C`), or None when the bundle has none


def package_version() -> str:
    """The installed hexapod-mjx version."""
    return importlib.metadata.version(PACKAGE)


def sha256(path: str | os.PathLike) -> str:
    """Hex sha256 of a file."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 16), b""):
            digest.update(chunk)
    return digest.hexdigest()


def interface_document(
    controller: WalkingController,
    safety: SafetyLimits,
    bringup: BringUp,
    policy: dict[str, Any] | None,
) -> dict[str, Any]:
    """The interface description derived from the parameters (what `load_bundle` checks against)."""
    robot = controller.robot
    home_dynamic = np.tile(robot.home_dynamic_angles(), C.NUM_LEGS)
    home_kinematic = kinematics.kinematic_angles(home_dynamic.reshape(C.NUM_LEGS, 3)).reshape(-1)
    return {
        "control_dt": robot.sim.ctrl_dt,
        "joint_order": list(C.LINK_JOINTS),
        "motor_order": list(C.ROTOR_JOINTS),
        "joint_angle_convention": "kinematic [theta1, theta2, theta3] per leg, leg-major",
        "motor_angle_convention": "dynamic [theta1, theta2, vartheta3] per leg (eq. 4.3), joint side",
        "joint_encoder_counts_per_rev": robot.sensor.joint_encoder_counts,
        "motor_encoder_counts_per_joint_rev": motor_counts_per_rev(robot),
        "current_limit": robot.actuator.current_limit,
        "current_unit": "A",
        "joint_lower": [float(v) for v in np.tile(robot.joint_lower, C.NUM_LEGS)],
        "joint_upper": [float(v) for v in np.tile(robot.joint_upper, C.NUM_LEGS)],
        "home_joint_angle": [float(v) for v in home_kinematic],
        "home_motor_angle": [float(v) for v in home_dynamic],
        "safety": to_dict(safety),
        "bringup": to_dict(bringup),
        "policy": policy,
        # the fieldbus: the EtherCAT process-data layout (slaves, identities, sizes) and its hash
        "ethercat": interface_record(load_layout()),
    }


def policy_interface(input_name: str, output_name: str, scales: residual.ResidualScales) -> dict[str, Any]:
    """The policy part of the interface: ONNX names, observation and action layouts with scales."""
    scale_of = {"foot_offset": scales.foot_offset, "current": scales.current}
    return {
        "onnx_input": input_name,
        "onnx_output": output_name,
        "observation": [{"name": n, "size": s} for n, s in residual.OBSERVATION_LAYOUT],
        "observation_size": residual.observation_size(),
        "action": [
            {"name": n, "size": s, "unit": u, "scale": scale_of[n]} for n, s, u in residual.ACTION_LAYOUT
        ],
        "action_size": sum(s for _, s, _ in residual.ACTION_LAYOUT),
        "residual_gain": scales.gain,
        "gate_tilt": list(scales.gate_tilt),
        "gate_rate": list(scales.gate_rate),
    }


def tick_parameters_sha256(path: pathlib.Path) -> str:
    """The sha256 of the files a generated tick is made from (controller, interface, policy
    operations), names and contents: what tick.c must carry."""
    digest = hashlib.sha256()
    for name in (CONTROLLER, INTERFACE, POLICY_OPS):
        if (path / name).is_file():
            digest.update(f"{name}\0{sha256(path / name)}\0".encode())
    return digest.hexdigest()


def read_json(path: pathlib.Path) -> Any:
    """A bundle file's JSON (ValueError naming the file when it is not readable)."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"bundle {path.parent}: {path.name} is not readable JSON ({e})") from None


def _check_manifest(path: pathlib.Path) -> dict[str, Any]:
    if not (path / MANIFEST).is_file():
        raise ValueError(f"bundle {path}: no {MANIFEST}; not a runtime bundle")
    manifest = read_json(path / MANIFEST)
    where = f"bundle {path}: {MANIFEST}"
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise ValueError(f"{where}: 'format' must be {FORMAT!r}")
    if manifest.get("schema") != SCHEMA:
        raise ValueError(
            f"{where}: 'schema' = {manifest.get('schema')!r}; this runtime reads schema {SCHEMA}"
        )
    if manifest.get("package_version") != package_version():
        raise ValueError(
            f"{where}: 'package_version' = {manifest.get('package_version')!r}; this runtime is "
            f"{package_version()!r} (re-export the bundle with this version)"
        )
    files = manifest.get("files")
    if not isinstance(files, dict):
        raise ValueError(f"{where}: 'files' must map file names to sha256 hashes")
    present = {p.name for p in path.iterdir()} - {MANIFEST}
    for name in sorted(set(files) - present):
        raise ValueError(f"bundle {path}: {name} is listed in the manifest but missing")
    for name in sorted(present - set(files)):
        raise ValueError(f"bundle {path}: {name} is not listed in the manifest (unexpected file)")
    for name in sorted(files):
        actual = sha256(path / name)
        if actual != files[name]:
            raise ValueError(
                f"bundle {path}: {name} has sha256 {actual[:16]}..., the manifest says "
                f"{str(files[name])[:16]}...: the file is corrupted or was changed after export"
            )
    return manifest


def _bus_difference(recorded: Any, expected: dict[str, Any]) -> str:
    """Which slave and field of a bundle's recorded EtherCAT layout differs from this runtime's."""
    where = f"this runtime's process-data layout ({expected['name']} v{expected['version']}) has"
    if not isinstance(recorded, dict) or set(recorded) != set(expected):
        return f"= {recorded!r}: not a layout record; {where} {sorted(expected)}"
    slaves, wanted = recorded["slaves"], expected["slaves"]
    if not isinstance(slaves, list) or len(slaves) != len(wanted):
        count = len(slaves) if isinstance(slaves, list) else slaves
        return f"slaves: {count!r} recorded, {where} {len(wanted)}: the bundle was exported for another bus"
    for got, want in zip(slaves, wanted, strict=True):
        for field in want:
            if not isinstance(got, dict) or got.get(field) != want[field]:
                value = got.get(field) if isinstance(got, dict) else got
                return (
                    f"slave {want['position']} ({want['name']}) {field} = {value!r}, {where} "
                    f"{want[field]!r}: the bundle was exported for another bus"
                )
    field = next(k for k in expected if recorded[k] != expected[k])
    return (
        f"{field} = {recorded[field]!r}, {where} {expected[field]!r}: the bundle was exported for another bus"
    )


def _check_interface(where: str, interface: Any, expected: dict[str, Any]) -> None:
    if not isinstance(interface, dict):
        raise ValueError(f"{where}: must be a JSON object")
    for key in sorted(set(interface) ^ set(expected)):
        state = "unknown" if key in interface else "missing"
        raise ValueError(f"{where}: {state} field {key!r}")
    for key, value in expected.items():
        if key == "ethercat" and interface[key] != value:
            raise ValueError(f"{where}: 'ethercat' {_bus_difference(interface[key], value)}")
        if interface[key] != value:
            raise ValueError(
                f"{where}: {key!r} = {interface[key]!r}, but the bundle's parameters give {value!r} "
                "(the interface does not match the controller)"
            )


def load_bundle(path: str | os.PathLike) -> Bundle:
    """Reads and validates a bundle (see the module docstring).

    Raises:
      ValueError: naming the file and field of the first mismatch.
    """
    path = pathlib.Path(path)
    if not path.is_dir():
        raise ValueError(f"bundle {path}: not a directory")
    manifest = _check_manifest(path)
    controller = parse_controller_document(read_json(path / CONTROLLER), f"bundle {path}: {CONTROLLER}")
    interface = read_json(path / INTERFACE)
    where = f"bundle {path}: {INTERFACE}"
    if not isinstance(interface, dict):
        raise ValueError(f"{where}: must be a JSON object")
    try:
        safety = from_dict(SafetyLimits, interface.get("safety", {}))
        bringup = from_dict(BringUp, interface.get("bringup", {}))
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None
    policy_doc = interface.get("policy")
    ops = scales = None
    if policy_doc is not None:
        if not isinstance(policy_doc, dict) or not isinstance(policy_doc.get("action"), list):
            raise ValueError(f"{where}: 'policy' must be null or a policy description")
        scales = policy_scales_of(policy_doc)
        check_policy_scales(scales, where)
        expected_policy = policy_interface(
            str(policy_doc.get("onnx_input")), str(policy_doc.get("onnx_output")), scales
        )
        _check_interface(f"{where}: 'policy'", policy_doc, expected_policy)
        for name in (POLICY_ONNX, POLICY_OPS):
            if name not in manifest["files"]:
                raise ValueError(f"bundle {path}: the interface describes a policy but {name} is missing")
        ops = policy_ops.load_ops(path / POLICY_OPS)
        policy_ops.MlpPolicy(ops, policy_doc["observation_size"], policy_doc["action_size"])
    elif {POLICY_ONNX, POLICY_OPS} & set(manifest["files"]):
        raise ValueError(f"bundle {path}: policy files present but the interface's 'policy' is null")
    _check_interface(where, interface, interface_document(controller.controller, safety, bringup, policy_doc))
    tick_c = None
    if TICK_C in manifest["files"]:
        tick_c = (path / TICK_C).read_text(encoding="utf-8")
        carried, expected = parameters_sha256(tick_c), tick_parameters_sha256(path)
        if carried != expected:
            raise ValueError(
                f"bundle {path}: {TICK_C} was generated for other parameters (its "
                f"hexapod_parameters_sha256 is {str(carried)[:16]}..., this bundle's files give "
                f"{expected[:16]}...): re-export the bundle"
            )
    return Bundle(path, manifest, controller, interface, safety, bringup, ops, scales, tick_c)
