"""The bundle writer: `export_bundle` writes the directory that `runtime.bundle.load_bundle` reads.

It derives the interface with the reader's own functions (`runtime.bundle.interface_document`,
`policy_interface`, `tick_parameters_sha256`), so a freshly written bundle always loads; the
layout of the files is described in `hexapod_mjx.runtime.bundle`. The optional tick.c is
generated here from the files just written (`tick_c_source`: JAX, `export.tick_source`).
"""

from __future__ import annotations

import datetime
import json
import os
import pathlib
from typing import Any

import numpy as np

from hexapod_mjx.controllers import residual
from hexapod_mjx.controllers.config import ControllerFile, controller_document, parse_controller_document
from hexapod_mjx.export import tick_source, xla_tick
from hexapod_mjx.params import from_dict
from hexapod_mjx.provenance import source_commit
from hexapod_mjx.runtime import policy as policy_ops
from hexapod_mjx.runtime.bringup import BringUp
from hexapod_mjx.runtime.bundle import (
    CONTROLLER,
    FORMAT,
    INTERFACE,
    MANIFEST,
    POLICY_ONNX,
    POLICY_OPS,
    SCHEMA,
    TICK_C,
    check_policy_scales,
    interface_document,
    package_version,
    policy_interface,
    policy_scales_of,
    read_json,
    sha256,
    tick_parameters_sha256,
)
from hexapod_mjx.runtime.safety import SafetyLimits


def tick_c_source(path: pathlib.Path) -> str:
    """The C source of the walking tick and the loop's walking update for the bundle files
    written in `path` (`tick_source.tick_c_source`).

    It is generated from what `load_bundle` and `controller.RuntimeController` read back from
    those files, so it closes over exactly the numbers the NumPy tick uses."""
    controller = parse_controller_document(read_json(path / CONTROLLER), f"export: {CONTROLLER}")
    interface = read_json(path / INTERFACE)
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
    return tick_source.tick_c_source(params, tick_parameters_sha256(path), safety)


def _write_json(path: pathlib.Path, doc: Any) -> None:
    path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")


def export_bundle(
    out_dir: str | os.PathLike,
    controller: ControllerFile,
    safety: SafetyLimits | None = None,
    bringup: BringUp | None = None,
    policy_onnx: str | os.PathLike | None = None,
    policy_scales: residual.ResidualScales | None = None,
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
      native_tick: also write tick.c, the tick as generated C (`tick_c_source`; takes a few
        seconds), for ``tick_backend="native"``.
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
        (out / TICK_C).write_text(tick_c_source(out), encoding="utf-8")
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
