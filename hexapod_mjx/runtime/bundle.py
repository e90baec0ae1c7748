"""The exported runtime bundle: one self-describing directory, validated completely on load.

Layout::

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
                     update with the safety limits (`runtime.tick_source`), for
                     ``tick_backend="native"``; it carries the sha256 of the controller.json,
                     interface.json and policy.npz it was generated from (`tick_parameters_sha256`)

`load_bundle` refuses a bundle whose manifest, file set, hashes, parameters or interface do not
match what this runtime derives from the same parameters, or whose tick.c was generated for other
files, with an error that names the field. A bundle without tick.c (schema 1 as before) loads as
it did; only the native tick backend needs the file.
"""

from __future__ import annotations

import datetime
import hashlib
import importlib.metadata
import json
import math
import os
import pathlib
import subprocess
from typing import Any, NamedTuple

import numpy as np

from hexapod_mjx import constants as C
from hexapod_mjx import kinematics
from hexapod_mjx.controllers import residual
from hexapod_mjx.controllers.config import ControllerFile, controller_document, parse_controller_document
from hexapod_mjx.controllers.walking import WalkingController
from hexapod_mjx.params import from_dict, to_dict
from hexapod_mjx.runtime import policy as policy_ops
from hexapod_mjx.runtime.bringup import BringUp
from hexapod_mjx.runtime.hardware import motor_counts_per_rev
from hexapod_mjx.runtime.native_tick import parameters_sha256
from hexapod_mjx.runtime.safety import SafetyLimits

FORMAT = "hexapod-mjx runtime bundle"
SCHEMA = 2  # 2: the policy's residual_gain
MANIFEST = "manifest.json"
CONTROLLER = "controller.json"
INTERFACE = "interface.json"
POLICY_ONNX = "policy.onnx"
POLICY_OPS = "policy.npz"
TICK_C = "tick.c"
PACKAGE = "hexapod-mjx"


class PolicyScales(NamedTuple):
    """How a residual action in [-1, 1] maps to the controller (`envs.task.TaskParams` values)."""

    foot_offset: float  # m per unit action
    current: float  # A per unit action
    # the share of the trained residual applied, in (0, 1] (`residual.policy_action`): 1 as
    # trained; less to trade the policy's robustness gain for the base's economy (docs/TRAINING.md)
    gain: float = 1.0


def policy_scales_of(doc: dict[str, Any]) -> PolicyScales:
    """The `PolicyScales` of a policy description (`policy_interface`'s keys: the bundle's
    interface or a policy's training metadata); a missing ``residual_gain`` is 1 (metadata
    written before it existed). Values are returned as found; `check_policy_scales` checks them."""
    scale_of = {a.get("name"): a.get("scale") for a in doc.get("action", []) if isinstance(a, dict)}
    return PolicyScales(scale_of.get("foot_offset"), scale_of.get("current"), doc.get("residual_gain", 1.0))


def check_policy_scales(scales: PolicyScales, where: str) -> None:
    """Raises ValueError naming the field unless the scales are finite numbers >= 0 and the gain
    is in (0, 1]."""
    for name, value in scales._asdict().items():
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
    policy_scales: PolicyScales | None
    tick_c: str | None = None  # the generated C tick (`TICK_C`), or None when the bundle has none


def package_version() -> str:
    """The installed hexapod-mjx version."""
    return importlib.metadata.version(PACKAGE)


def source_commit() -> dict[str, Any]:
    """The git commit of the package source and whether its tree had changes ("unknown" outside git)."""
    here = pathlib.Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain"], cwd=here, capture_output=True, text=True, check=True, timeout=10
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return {"commit": "unknown", "dirty": None}
    return {"commit": commit, "dirty": bool(status.strip())}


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
    }


def policy_interface(input_name: str, output_name: str, scales: PolicyScales) -> dict[str, Any]:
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
    }


def tick_parameters_sha256(path: pathlib.Path) -> str:
    """The sha256 of the files a generated tick is made from (controller, interface, policy
    operations), names and contents: what tick.c must carry."""
    digest = hashlib.sha256()
    for name in (CONTROLLER, INTERFACE, POLICY_OPS):
        if (path / name).is_file():
            digest.update(f"{name}\0{sha256(path / name)}\0".encode())
    return digest.hexdigest()


def tick_source(path: pathlib.Path) -> str:
    """The C source of the walking tick and the loop's walking update for the bundle files
    written in `path` (needs JAX; `tick_source.tick_c_source`).

    It is generated from what `load_bundle` and `controller.RuntimeController` read back from
    those files, so it closes over exactly the numbers the NumPy tick uses."""
    from hexapod_mjx.runtime import xla_tick  # export side only: JAX
    from hexapod_mjx.runtime.tick_source import tick_c_source

    controller = parse_controller_document(_read_json(path / CONTROLLER), f"export: {CONTROLLER}")
    interface = _read_json(path / INTERFACE)
    ops = policy_ops.load_ops(path / POLICY_OPS) if (path / POLICY_OPS).is_file() else None
    scales = None if interface["policy"] is None else policy_scales_of(interface["policy"])
    params = xla_tick.TickParameters.of(
        controller.controller,
        np.asarray(controller.command.velocity, dtype=float),
        np.asarray(interface["home_joint_angle"], dtype=float),
        np.asarray(interface["home_motor_angle"], dtype=float),
        ops,
        scales,
    )
    safety = from_dict(SafetyLimits, interface.get("safety", {}))
    return tick_c_source(params, tick_parameters_sha256(path), safety)


def _write_json(path: pathlib.Path, doc: Any) -> None:
    path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")


def export_bundle(
    out_dir: str | os.PathLike,
    controller: ControllerFile,
    safety: SafetyLimits | None = None,
    bringup: BringUp | None = None,
    policy_onnx: str | os.PathLike | None = None,
    policy_scales: PolicyScales | None = None,
    native_tick: bool = False,
) -> pathlib.Path:
    """Writes a bundle directory (refuses an existing non-empty one).

    Args:
      out_dir: the bundle directory to create.
      controller: the controller parameters and nominal command (`controllers.config`).
      safety, bringup: supervisor limits and bring-up stages (defaults when None).
      policy_onnx: an rsl-rl-style ONNX residual policy (observation `residual.OBSERVATION_LAYOUT`,
        118 in; action `residual.ACTION_LAYOUT`, 36 out), or None for the controller alone.
      policy_scales: the action scales the policy was trained with (required with a policy).
      native_tick: also write tick.c, the tick as generated C (`tick_source`; needs JAX, takes a
        few seconds), for ``tick_backend="native"``.
    """
    out = pathlib.Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"export: {out} exists and is not empty; choose a new bundle directory")
    safety, bringup = safety or SafetyLimits(), bringup or BringUp()
    policy_doc = None
    ops = None
    if policy_onnx is not None:
        if policy_scales is None:
            raise ValueError("export: policy_scales are required with a policy")
        check_policy_scales(policy_scales, "export")
        ops, input_name, output_name, n_in, n_out = policy_ops.ops_from_onnx(policy_onnx)
        policy_doc = policy_interface(input_name, output_name, policy_scales)
        if (n_in, n_out) != (policy_doc["observation_size"], policy_doc["action_size"]):
            raise ValueError(
                f"export: policy {policy_onnx} maps {n_in} -> {n_out}; the residual task needs "
                f"{policy_doc['observation_size']} -> {policy_doc['action_size']}"
            )
        policy_ops.MlpPolicy(ops, n_in, n_out)  # checks the chain's shapes
    out.mkdir(parents=True, exist_ok=True)
    _write_json(out / CONTROLLER, controller_document(*controller))
    _write_json(out / INTERFACE, interface_document(controller.controller, safety, bringup, policy_doc))
    if ops is not None:
        policy_ops.save_self_contained(policy_onnx, out / POLICY_ONNX)
        policy_ops.save_ops(out / POLICY_OPS, ops)
    if native_tick:
        (out / TICK_C).write_text(tick_source(out), encoding="utf-8")
    files = sorted(p.name for p in out.iterdir())
    manifest = {
        "format": FORMAT,
        "schema": SCHEMA,
        "package_version": package_version(),
        **source_commit(),
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "files": {name: sha256(out / name) for name in files},
    }
    _write_json(out / MANIFEST, manifest)
    return out


def _read_json(path: pathlib.Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"bundle {path.parent}: {path.name} is not readable JSON ({e})") from None


def _check_manifest(path: pathlib.Path) -> dict[str, Any]:
    if not (path / MANIFEST).is_file():
        raise ValueError(f"bundle {path}: no {MANIFEST}; not a runtime bundle")
    manifest = _read_json(path / MANIFEST)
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


def _check_interface(where: str, interface: Any, expected: dict[str, Any]) -> None:
    if not isinstance(interface, dict):
        raise ValueError(f"{where}: must be a JSON object")
    for key in sorted(set(interface) ^ set(expected)):
        state = "unknown" if key in interface else "missing"
        raise ValueError(f"{where}: {state} field {key!r}")
    for key, value in expected.items():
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
    controller = parse_controller_document(_read_json(path / CONTROLLER), f"bundle {path}: {CONTROLLER}")
    interface = _read_json(path / INTERFACE)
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
