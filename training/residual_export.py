"""The deployable artifact of residual training: rsl-rl's ONNX actor plus a metadata file.

`export_policy(trainer, out_dir)` writes

    policy.onnx              rsl-rl's exporter: observation normalizer baked in, deterministic
                             mean (no sampling), the bounded tanh head of `residual_policy`
    policy.json              observation layout (names, sizes, units), action layout with scales
                             and bounds, the residual gain deployments apply, control dt, joint
                             and motor order, the base controller (a full controller document),
                             the task's scales, training summary, versions, sha256 of policy.onnx
    policy.npz               the same graph as plain operations and weights (`runtime.policy`,
                             NumPy only: what the evaluation and the runtime read)
    recorded_observations.npz  observations from the training batch and the torch policy's
                             actions on them (the equality check's data)

and checks, before returning, that the ONNX graph evaluated by the runtime's NumPy evaluator
(`hexapod_mjx.runtime.policy`) equals the torch policy on those recorded observations. The
runtime bundle (`hexapod export --policy policy.onnx`) takes the ONNX file as it is.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hexapod_mjx import constants as C
from hexapod_mjx.controllers import residual
from hexapod_mjx.controllers.config import controller_document
from hexapod_mjx.params import to_dict
from hexapod_mjx.provenance import source_commit
from hexapod_mjx.runtime import bundle
from hexapod_mjx.runtime import policy as policy_ops
from hexapod_mjx.training.residual_train import Trainer, task_params

SCHEMA = 1
ONNX = "policy.onnx"
OPS = "policy.npz"
METADATA = "policy.json"
RECORDED = "recorded_observations.npz"
# float32 torch against float64 NumPy on the same weights
EXPORT_TOLERANCE = 1e-5
RECORDED_COUNT = 64  # observations kept for the check (default: the first robots of the batch)


def torch_actions(trainer: Trainer, observations: np.ndarray) -> np.ndarray:
    """The trained actor's deterministic actions (mean, normalizer applied) on (n, 118) observations."""
    from tensordict import TensorDict

    actor = trainer.runner.alg.actor
    actor.eval()
    obs = TensorDict(
        {"state": torch.as_tensor(observations, dtype=torch.float32)}, batch_size=[len(observations)]
    )
    with torch.inference_mode():
        return actor(obs).numpy().astype(np.float64)


def metadata(
    trainer: Trainer, onnx_path: Path, input_name: str, output_name: str, residual_gain: float = 1.0
) -> dict[str, Any]:
    """The policy's metadata document (see the module docstring); `residual_gain`: the share of
    the residual a deployment applies (`residual.sanitize_action`, ``deploy`` mode)."""
    task = task_params(trainer.cfg)
    base = trainer.base
    history = trainer.history[-1] if trainer.history else {}
    return {
        "format": policy_ops.METADATA_FORMAT,
        "schema": SCHEMA,
        **bundle.policy_interface(
            input_name,
            output_name,
            task.residual_scales(residual_gain),
        ),
        "observation_units": dict(residual.OBSERVATION_UNITS),
        "observation_normalization": "baked into the ONNX graph (rsl-rl EmpiricalNormalization)",
        "action_bounds": [-1.0, 1.0],
        "action_output": "tanh mean of the Gaussian policy (deterministic)",
        "control_dt": base.controller.robot.sim.ctrl_dt,
        "joint_order": list(C.LINK_JOINTS),
        "motor_order": list(C.ROTOR_JOINTS),
        "base_controller": controller_document(*base),
        "base_controller_name": trainer.base_name,
        "task": to_dict(task),
        "training": {
            "config": to_dict(trainer.cfg),
            "iterations": trainer.iteration,
            "env_steps": history.get("env_steps", 0.0),
            "wall_s": trainer.wall_seconds,
        },
        "onnx_sha256": bundle.sha256(onnx_path),
        "package_version": bundle.package_version(),
        **source_commit(),
    }


def export_policy(
    trainer: Trainer,
    out_dir: str | Path,
    observations: np.ndarray | None = None,
    residual_gain: float = 1.0,
) -> Path:
    """Writes the artifact into `out_dir` (created) and checks ONNX against torch; returns the
    ONNX path.

    Args:
      trainer: a trained (or restored) `residual_train.Trainer`.
      out_dir: target directory.
      observations: (n, 118) recorded observations for the check (default: the training batch's
        current observations).
      residual_gain: the metadata's ``residual_gain`` in (0, 1] (the recorded actions and the
        check are the policy's own, before the gain).

    Raises:
      ValueError: when the exported graph's actions differ from torch's by more than
        `EXPORT_TOLERANCE` (the export is then not trusted; the files stay for inspection).
    """
    bundle.check_policy_scales(residual.ResidualScales(0.0, 0.0, residual_gain), "export")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if observations is None:
        observations = trainer.env.get_observations()["state"].numpy()[:RECORDED_COUNT]
    observations = np.asarray(observations, dtype=np.float32)
    trainer.runner.export_policy_to_onnx(str(out), ONNX)
    onnx_path = out / ONNX
    policy_ops.save_self_contained(onnx_path, onnx_path)  # one file: weights inlined
    onnx_path.with_name(ONNX + ".data").unlink(missing_ok=True)  # torch's external weights
    ops, input_name, output_name, n_in, n_out = policy_ops.ops_from_onnx(onnx_path)
    numpy_policy = policy_ops.MlpPolicy(ops, n_in, n_out)
    policy_ops.save_ops(out / OPS, ops)
    expected = torch_actions(trainer, observations)
    exported = np.stack([numpy_policy(o.astype(np.float64)).copy() for o in observations])
    error = float(np.max(np.abs(exported - expected)))
    np.savez(out / RECORDED, observations=observations, actions=expected.astype(np.float32))
    doc = metadata(trainer, onnx_path, input_name, output_name, residual_gain)
    doc["export_check"] = {"observations": len(observations), "max_abs_error": error}
    (out / METADATA).write_text(json.dumps(doc, indent=2) + "\n")
    if not error <= EXPORT_TOLERANCE:
        raise ValueError(
            f"export: the ONNX policy differs from torch by {error:.3g} on recorded observations; "
            f"allowed: <= {EXPORT_TOLERANCE:g}"
        )
    return onnx_path
