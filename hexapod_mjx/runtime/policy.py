"""The residual policy in NumPy: a sequential ONNX graph (normalizer, affine layers, activations).

rsl-rl exports its actor as ONNX with the observation normalizer baked in: ``(obs - mean) /
(std + eps)`` (Sub, Div), then per layer ``Gemm`` (x W^T + b) and an activation (ELU by default).
`ops_from_onnx` (export time; needs the ``onnx`` package) turns such a graph into a list of plain
operations with their constants, saved as ``policy.npz`` next to the ONNX file in the bundle;
`MlpPolicy` (runtime; NumPy only) evaluates that list in float64 with preallocated buffers;
`apply_ops` is the same chain as a pure function of any array namespace ``xp`` (batched; the
evaluation runs the policy inside its jitted JAX rollouts with it). Graphs with anything but a
chain of the operations in `OPS` are refused with the node that is not supported.
"""

from __future__ import annotations

import os
from typing import Any, NamedTuple

import numpy as np

# ``hexapod train``'s policy metadata (``policy.json`` beside the ONNX file and its ``policy.npz``)
METADATA_FORMAT = "hexapod-mjx residual policy"
BINARY_OPS = ("Sub", "Div", "Add", "Mul", "MatMul")
UNARY_OPS = ("Elu", "Relu", "Tanh", "Identity")
OPS = (*BINARY_OPS, "Gemm", *UNARY_OPS)


class PolicyOp(NamedTuple):
    """One operation on the running vector: kind (an ONNX op type), constant (or None), alpha (Elu)."""

    kind: str
    constant: np.ndarray | None
    alpha: float


def ops_from_onnx(path: str | os.PathLike) -> tuple[list[PolicyOp], str, str, int, int]:
    """Reads an ONNX policy as a chain of `PolicyOp` (Gemm becomes MatMul + Add).

    Returns:
      (ops, input name, output name, input size, output size).

    Raises:
      ValueError: naming the node for an unsupported operation, attribute or graph shape.
    """
    import onnx
    from onnx import numpy_helper

    graph = onnx.load(str(path)).graph
    constants = {t.name: numpy_helper.to_array(t).astype(np.float64) for t in graph.initializer}
    inputs = [i for i in graph.input if i.name not in constants]
    if len(inputs) != 1 or len(graph.output) != 1:
        raise ValueError(f"{path}: a policy graph has one input and one output")
    running = inputs[0].name
    ops: list[PolicyOp] = []
    for node in graph.node:
        attrs = {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}
        where = f"{path}: node {node.name or node.op_type!r} ({node.op_type})"
        if node.op_type == "Constant":
            constants[node.output[0]] = numpy_helper.to_array(attrs["value"]).astype(np.float64)
            continue
        if node.op_type not in OPS:
            raise ValueError(f"{where}: operation not supported; allowed: {', '.join(OPS)}")
        if node.input[0] != running:
            raise ValueError(f"{where}: not a chain (its first input is not the previous output)")
        if node.op_type in UNARY_OPS:
            ops.append(PolicyOp(node.op_type, None, float(attrs.get("alpha", 1.0))))
        elif node.op_type == "Gemm":
            if attrs.get("transA", 0) or attrs.get("alpha", 1.0) != 1.0 or attrs.get("beta", 1.0) != 1.0:
                raise ValueError(f"{where}: only Gemm with transA = 0, alpha = beta = 1 is supported")
            weight = constants[node.input[1]]
            ops.append(PolicyOp("MatMul", weight.T if attrs.get("transB", 0) else weight, 1.0))
            if len(node.input) > 2:
                ops.append(PolicyOp("Add", constants[node.input[2]], 1.0))
        else:
            if node.input[1] not in constants:
                raise ValueError(f"{where}: its second input must be a constant")
            constant = constants[node.input[1]]
            if node.op_type != "MatMul":  # elementwise on the running vector: (1, n) -> (n,)
                constant = constant.reshape(-1) if constant.size > 1 else constant.reshape(())
            ops.append(PolicyOp(node.op_type, constant, 1.0))
        running = node.output[0]
    if running != graph.output[0].name:
        raise ValueError(f"{path}: the chain does not end at the graph output {graph.output[0].name!r}")
    dims = [d.dim_value for d in inputs[0].type.tensor_type.shape.dim]
    out_dims = [d.dim_value for d in graph.output[0].type.tensor_type.shape.dim]
    return ops, inputs[0].name, graph.output[0].name, int(dims[-1]), int(out_dims[-1])


TRACE_KEY = "pkg.torch.onnx.stack_trace"  # torch's exporter: the exporting machine's source paths


def save_self_contained(source: str | os.PathLike, target: str | os.PathLike) -> None:
    """Copies an ONNX model into one file (weights that torch wrote as external data inlined),
    without the Python stack traces torch's exporter writes into each node's metadata
    (`TRACE_KEY`: file paths of the machine that exported it; nothing the graph computes)."""
    import onnx

    model = onnx.load(str(source))
    for node in model.graph.node:
        kept = [p for p in node.metadata_props if p.key != TRACE_KEY]
        del node.metadata_props[:]
        node.metadata_props.extend(kept)
    onnx.save_model(model, str(target), save_as_external_data=False)


def save_ops(path: str | os.PathLike, ops: list[PolicyOp]) -> None:
    """Writes the operations as ``.npz``: ``kinds``, ``alphas`` and ``constant_<i>`` arrays."""
    arrays: dict[str, Any] = {
        "kinds": np.array([op.kind for op in ops]),
        "alphas": np.array([op.alpha for op in ops]),
    }
    for i, op in enumerate(ops):
        if op.constant is not None:
            arrays[f"constant_{i}"] = op.constant
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def load_ops(path: str | os.PathLike) -> list[PolicyOp]:
    """Reads `save_ops` output (no pickles), checking every operation kind."""
    with np.load(path, allow_pickle=False) as z:
        kinds, alphas = [str(k) for k in z["kinds"]], z["alphas"]
        ops = []
        for i, kind in enumerate(kinds):
            if kind not in (*BINARY_OPS, *UNARY_OPS):
                raise ValueError(f"{path}: operation {i} is {kind!r}; allowed: {BINARY_OPS + UNARY_OPS}")
            constant = z[f"constant_{i}"] if kind in BINARY_OPS else None
            ops.append(PolicyOp(kind, constant, float(alphas[i])))
    return ops


def apply_ops(ops: list[PolicyOp], x: Any, xp: Any = np) -> Any:
    """The chain on observations (..., input_size) -> actions (..., output_size), in namespace
    `xp` (NumPy or jax.numpy; jit- and vmap-safe). Same operations as `MlpPolicy`."""
    for op in ops:
        kind, c = op.kind, op.constant
        if kind == "MatMul":
            x = x @ xp.asarray(c, x.dtype)
        elif kind == "Add":
            x = x + xp.asarray(c, x.dtype)
        elif kind == "Sub":
            x = x - xp.asarray(c, x.dtype)
        elif kind == "Mul":
            x = x * xp.asarray(c, x.dtype)
        elif kind == "Div":
            x = x / xp.asarray(c, x.dtype)
        elif kind == "Elu":
            x = xp.where(x > 0, x, op.alpha * xp.expm1(xp.minimum(x, 0.0)))
        elif kind == "Relu":
            x = xp.maximum(x, 0.0)
        elif kind == "Tanh":
            x = xp.tanh(x)
        elif kind != "Identity":
            raise ValueError(f"policy operation {kind!r}; allowed: {', '.join(OPS)}")
    return x


class MlpPolicy:
    """Evaluates a chain of `PolicyOp` on one observation in float64 (buffers preallocated per layer).

    Args:
      ops: the operations. input_size, output_size: checked against the chain's shapes.
    """

    def __init__(self, ops: list[PolicyOp], input_size: int, output_size: int) -> None:
        self.ops = ops
        size = input_size
        self.buffers = []
        for i, op in enumerate(ops):
            if op.kind == "MatMul":
                if op.constant.ndim != 2 or op.constant.shape[0] != size:
                    raise ValueError(
                        f"policy operation {i} (MatMul) has weights {op.constant.shape}; input {size}"
                    )
                size = op.constant.shape[1]
            elif op.constant is not None and op.constant.size not in (1, size):
                raise ValueError(
                    f"policy operation {i} ({op.kind}) has {op.constant.size} constants; input {size}"
                )
            self.buffers.append(np.zeros(size))
        if size != output_size:
            raise ValueError(f"policy output size {size}; the action layout has {output_size}")
        self.input_size, self.output_size = input_size, output_size

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        """The action for one observation (input_size,) -> (output_size,) (a view: copy to keep)."""
        x = observation
        for op, out in zip(self.ops, self.buffers, strict=True):
            kind = op.kind
            if kind == "MatMul":
                np.matmul(x, op.constant, out=out)
            elif kind == "Add":
                np.add(x, op.constant, out=out)
            elif kind == "Sub":
                np.subtract(x, op.constant, out=out)
            elif kind == "Div":
                np.divide(x, op.constant, out=out)
            elif kind == "Mul":
                np.multiply(x, op.constant, out=out)
            elif kind == "Elu":
                np.minimum(x, 0.0, out=out)
                np.expm1(out, out=out)
                out *= op.alpha
                np.copyto(out, x, where=x > 0)  # ELU: alpha (e^x - 1) for x <= 0, x above
            elif kind == "Relu":
                np.maximum(x, 0.0, out=out)
            elif kind == "Tanh":
                np.tanh(x, out=out)
            else:  # Identity
                np.copyto(out, x)
            x = out
        return x


def training_metadata(policy_onnx: str | os.PathLike) -> dict[str, Any] | None:
    """The metadata that ``hexapod train`` writes beside its ONNX file, under the same name with
    ``.json`` (``export/policy.json``, or ``checkpoints/residual_policy.json`` for the shipped
    copy), or None when there is none.

    Raises:
      ValueError: the ``.json`` beside it is not a residual policy metadata file.
    """
    import json
    import pathlib

    path = pathlib.Path(policy_onnx).with_suffix(".json")
    if not path.is_file():
        return None
    doc = json.loads(path.read_text(encoding="utf-8"))
    if not isinstance(doc, dict) or doc.get("format") != METADATA_FORMAT:
        raise ValueError(f"{path} is not a residual policy metadata file")
    return doc
