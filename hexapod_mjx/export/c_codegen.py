"""C99 source generated mechanically from a jaxpr: the native tick backend's code, from the one source.

`export.tick_source` traces exactly the function the xla backend compiles
(`xla_tick.tick_function`: the walking controller and, with a policy, its observation and
operations, every parameter and weight closed over) with `jax.make_jaxpr` in float64, and this
module translates its equations one by one into one self-contained C translation unit
(`runtime.native_tick` compiles and calls it; it needs no JAX). Nothing of the control law is
written here: this module only knows the semantics of XLA's primitives, for the static shapes of
the trace.

Translation (`jaxpr_c_source` for any jaxpr; `c_function` for one function of a `Unit`):

- every jaxpr variable becomes a fixed-size local array (``double``, ``int32_t``, ``int64_t`` or
  ``bool``, row-major); reshapes, squeezes, contiguous slices and same-type conversions alias
  their operand instead of copying it; arrays that are never live at once share storage
  (`c_storage`: a few KB of stack instead of tens);
- constants (the parameters' arrays, the policy's weights, iotas) become ``static const`` arrays,
  floating-point values written as exact hexadecimal literals;
- ``jit``, ``custom_jvp_call``, ``custom_vjp_call``, ``custom_linear_solve`` (its ``solve``) and
  other calls are inlined; ``stop_gradient`` and ``optimization_barrier`` are identities;
- data movement (broadcast, transpose, slice, concatenate, stack, split, tile, rev) becomes copies
  through index tables computed here; elementwise operations become loops; ``dot_general``,
  ``gather``, the reductions, ``sort`` (stable, XLA's total order for floats), ``lu`` (partial
  pivoting, LAPACK ``getf2``), ``triangular_solve`` and ``qr`` (Householder, LAPACK ``geqr2`` /
  ``org2r``, so R's diagonal has LAPACK's signs) follow XLA's semantics for the shapes that occur;
  the functions they call (``hx_max``, ``hx_lu``, ``hx_qr``, ...) are plain C in `HELPERS_FILE`
  (package data, read with `importlib.resources`), copied into a unit only when it uses them.

A primitive this module does not know raises `NotImplementedError` naming it: there is no
fallback. The generated code is deterministic (no clocks, no threads, no allocation) and is meant
to be compiled without ``-ffast-math`` and with ``-ffp-contract=off`` so that NaNs propagate and
every operation is rounded as written.
"""

from __future__ import annotations

import importlib.resources
import math
import re
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np
from jax.extend import core as jcore

from hexapod_mjx.export import c_storage

UNROLL = 8  # copies of at most this many elements are written out, larger ones loop over a table
DOT_BLOCK = 8  # a matrix product with contiguous right-hand rows sums this many outputs at once
NARROW_MIN = 1024  # constant matrices of at least this many elements are read as float32 where exact

_C_TYPES = {
    np.dtype(np.float64): "double",
    np.dtype(np.int32): "int32_t",
    np.dtype(np.int64): "int64_t",
    np.dtype(np.uint32): "uint32_t",
    np.dtype(np.uint8): "uint8_t",
    np.dtype(np.int8): "int8_t",
    np.dtype(np.bool_): "bool",
}

HELPERS_FILE = "c_helpers.c"  # the C helpers of generated code, shipped with this package
_HELPER_MARK = re.compile(r"^// helper: (\w+)(?: \(needs: ([\w ]+)\))?$", re.MULTILINE)


def read_helpers() -> tuple[str, dict[str, str], dict[str, tuple[str, ...]]]:
    """`HELPERS_FILE` split as c_codegen uses it: the ``#include`` lines every unit starts with,
    each helper's definition by name, and the helpers each one calls."""
    text = importlib.resources.files(__package__).joinpath(HELPERS_FILE).read_text(encoding="utf-8")
    marks = list(_HELPER_MARK.finditer(text))
    if not marks:
        raise ValueError(f"c_codegen: {HELPERS_FILE} has no '// helper: NAME' line")
    prelude = text[: marks[0].start()].splitlines()
    includes = "\n".join(line for line in prelude if line.startswith("#include"))
    helpers, needs = {}, {}
    for mark, end in zip(marks, [m.start() for m in marks[1:]] + [len(text)], strict=True):
        helpers[mark[1]] = text[mark.end() : end].strip()
        needs[mark[1]] = tuple((mark[2] or "").split())
    return includes, helpers, needs


# C helpers, emitted only when used: name -> definition, name -> the helpers it calls.
_INCLUDES, _HELPERS, _HELPER_NEEDS = read_helpers()


class Ref(NamedTuple):
    """A value in the generated C: an array expression (or a scalar literal), its shape and dtype."""

    expr: str
    shape: tuple[int, ...]
    dtype: np.dtype
    literal: bool = False

    @property
    def size(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    def at(self, index: str | int) -> str:
        """The C expression of one element (a literal is the same everywhere)."""
        return self.expr if self.literal else f"{self.expr}[{index}]"


def c_type(dtype: Any, where: str = "") -> str:
    """The C type of a dtype (float32 and other types are not supported)."""
    dtype = np.dtype(dtype)
    if dtype not in _C_TYPES:
        raise NotImplementedError(f"c_codegen: dtype {dtype} {where}is not supported (float64 traces only)")
    return _C_TYPES[dtype]


def c_literal(value: Any, dtype: Any) -> str:
    """An exact C literal of one value (hexadecimal for floating point)."""
    dtype = np.dtype(dtype)
    if dtype == np.bool_:
        return "1" if bool(value) else "0"
    if np.issubdtype(dtype, np.floating):
        v = float(value)
        if math.isnan(v):
            return "NAN"
        if math.isinf(v):
            return "INFINITY" if v > 0 else "(-INFINITY)"
        return f"({v.hex()})" if v < 0 or (v == 0 and math.copysign(1.0, v) < 0) else v.hex()
    v = int(value)
    if dtype == np.int64:
        return f"INT64_C({v})" if v != -(2**63) else "INT64_MIN"
    if dtype == np.int32 and v == -(2**31):
        return "INT32_MIN"
    return str(v) if v >= 0 else f"({v})"


def _is_arange(table: np.ndarray) -> int | None:
    """The start of a table that is ``start + arange(n)``, else None."""
    if table.size == 0:
        return 0
    start = int(table[0])
    return start if np.array_equal(table, np.arange(start, start + table.size)) else None


class Unit:
    """One translation unit being generated: tables, constants, helpers and statements."""

    def __init__(self) -> None:
        self.globals: list[str] = []  # static const tables and constants
        self.tables: dict[tuple, str] = {}
        self.constants: dict[int, Ref] = {}
        self.helpers: list[str] = []
        self.body: list[str] = []
        self.count = 0
        self.values: dict[str, np.ndarray] = {}  # static array name -> its values
        self.narrowed: dict[str, str] = {}  # float64 table -> its float32 copy

    # --- names -----------------------------------------------------------------------------------
    def fresh(self, prefix: str = "v") -> str:
        self.count += 1
        return f"{prefix}{self.count}"

    def helper(self, name: str) -> str:
        for need in _HELPER_NEEDS.get(name, ()):
            self.helper(need)
        if name not in self.helpers:
            self.helpers.append(name)
        return name

    def emit(self, line: str) -> None:
        self.body.append("  " + line)

    def array(self, shape: Sequence[int], dtype: Any) -> Ref:
        """A new local array."""
        shape = tuple(int(s) for s in shape)
        ref = Ref(self.fresh(), shape, np.dtype(dtype))
        self.emit(f"{c_type(dtype)} {ref.expr}[{max(ref.size, 1)}];")
        return ref

    def static_array(self, values: np.ndarray, prefix: str, ctype: str | None = None) -> str:
        """A static const array of these values (tables and constants, shared by content), of
        `ctype` (default: the values' own type; another one must hold every value exactly)."""
        values = np.asarray(values)
        ctype = ctype or c_type(values.dtype)
        key = (ctype, values.shape, values.tobytes())
        if key not in self.tables:
            name = self.fresh(prefix)
            items = [c_literal(v, values.dtype) for v in values.ravel()] or ["0"]
            rows = [", ".join(items[i : i + 6]) for i in range(0, len(items), 6)]
            init = ",\n  ".join(rows)
            self.globals.append(f"static const {ctype} {name}[{max(values.size, 1)}] = {{\n  {init}}};")
            self.tables[key] = name
            self.values[name] = values
        return self.tables[key]

    def narrow(self, ref: Ref) -> str | None:
        """A float32 copy of a float64 constant table whose every value is a float32 (the policy's
        weights, exported from float32): read through it, each element converts back to the same
        double exactly, and the table takes half the memory. None for anything else."""
        values = self.values.get(ref.expr)
        if values is None or values.dtype != np.float64 or values.size < NARROW_MIN:
            return None
        if ref.expr not in self.narrowed:
            if not np.array_equal(values.astype(np.float32).astype(np.float64), values):
                return None
            self.narrowed[ref.expr] = self.static_array(values, "f", ctype="float")
        return self.narrowed[ref.expr]

    def table(self, values: np.ndarray) -> str:
        values = np.asarray(values).ravel()
        if values.size and (values.min() < -(2**31) or values.max() >= 2**31):
            raise NotImplementedError("c_codegen: an index table beyond int32")
        return self.static_array(values.astype(np.int32), "t")

    def constant(self, value: Any) -> Ref:
        """A constant of the trace as a static array (an exact copy)."""
        array = np.asarray(value)
        if array.dtype == np.float32:
            raise NotImplementedError("c_codegen: a float32 constant in a float64 trace")
        key = id(value)
        if key not in self.constants:
            name = self.static_array(array, "c")
            self.constants[key] = Ref(name, tuple(array.shape), array.dtype)
        return self.constants[key]

    def loop(self, n: int, body: Callable[[str], str]) -> None:
        """``body(i)`` for every i in [0, n) (written out for a single element)."""
        if n == 1:
            self.emit(body("0") + ";")
        elif n > 1:
            self.emit(f"for (int i = 0; i < {n}; i++) {body('i')};")

    # --- data movement --------------------------------------------------------------------------
    def gather_static(self, src: Ref, table: np.ndarray, shape: tuple[int, ...], dtype: Any = None) -> Ref:
        """out[i] = src[table[i]] for a table known here (an alias where it is a contiguous run)."""
        table = np.asarray(table, np.int64).ravel()
        dtype = src.dtype if dtype is None else np.dtype(dtype)
        if src.literal:
            out = self.array(shape, dtype)
            self.loop(table.size, lambda i: f"{out.expr}[{i}] = {src.expr}")
            return out
        start = _is_arange(table)
        if start is not None:
            return Ref(src.expr if start == 0 else f"({src.expr} + {start})", shape, dtype)
        out = self.array(shape, dtype)
        self.copy_into(out, np.arange(table.size), src, table)
        return out

    def copy_into(self, out: Ref, positions: np.ndarray, src: Ref, table: np.ndarray) -> None:
        """out[positions[i]] = src[table[i]] for every i."""
        positions, table = np.asarray(positions).ravel(), np.asarray(table).ravel()
        n = positions.size
        if n == 0:
            return
        if n <= UNROLL:
            for p, t in zip(positions, table, strict=True):
                self.emit(f"{out.expr}[{p}] = {src.at(int(t))};")
            return
        p0, t0 = _is_arange(positions), _is_arange(table)
        dst = f"{out.expr}[{p0} + i]" if p0 is not None else f"{out.expr}[{self.table(positions)}[i]]"
        if src.literal:
            value = src.expr
        elif t0 is not None:
            value = f"{src.expr}[{t0} + i]"
        else:
            value = f"{src.expr}[{self.table(table)}[i]]"
        self.emit(f"for (int i = 0; i < {n}; i++) {dst} = {value};")

    def operand_index(self, ref: Ref, shape: tuple[int, ...]) -> Callable[[str], str]:
        """Element i of `ref` broadcast (NumPy rules) to `shape`."""
        if ref.literal or ref.size == 1:
            return lambda i: ref.at(0)
        if ref.shape == shape:
            return lambda i: ref.at(i)
        table = np.broadcast_to(np.arange(ref.size).reshape(ref.shape), shape).ravel()
        name = self.table(table)
        return lambda i: f"{ref.expr}[{name}[{i}]]"

    def elementwise(self, shape: tuple[int, ...], dtype: Any, args: Sequence[Ref], fn) -> Ref:
        """out[i] = fn(arg0[i], arg1[i], ...) (scalars broadcast)."""
        out = self.array(shape, dtype)
        index = [self.operand_index(a, shape) for a in args]
        self.loop(out.size, lambda i: f"{out.expr}[{i}] = {fn(*(ix(i) for ix in index))}")
        return out

    # --- the translation unit --------------------------------------------------------------------
    def source(self, header: str, functions: str) -> str:
        helpers = "\n\n".join(_HELPERS[h] for h in self.helpers)
        parts = [
            header,
            _INCLUDES,
            helpers,
            "\n".join(self.globals),
            functions,
        ]
        return "\n\n".join(p for p in parts if p) + "\n"


def _index_grid(shape: Sequence[int]) -> np.ndarray:
    return np.arange(int(np.prod(shape, dtype=np.int64))).reshape(tuple(shape))


def _strides(shape: Sequence[int]) -> list[int]:
    strides, acc = [], 1
    for size in reversed(shape):
        strides.append(acc)
        acc *= int(size)
    return list(reversed(strides))


# --- elementwise primitives ---------------------------------------------------------------------------
def _float_or_int(float_fn: Callable[..., str], int_fn: Callable[..., str] | None = None):
    def rule(unit: Unit, dtype: np.dtype) -> Callable[..., str]:
        if np.issubdtype(dtype, np.floating):
            return float_fn
        if int_fn is None:
            raise NotImplementedError(f"c_codegen: this operation on {dtype}")
        return int_fn

    return rule


def _c_max(unit: Unit, dtype: np.dtype):
    if np.issubdtype(dtype, np.floating):
        return lambda a, b: f"{unit.helper('hx_max')}({a}, {b})"
    return lambda a, b: f"({a} > {b} ? {a} : {b})"


def _c_min(unit: Unit, dtype: np.dtype):
    if np.issubdtype(dtype, np.floating):
        return lambda a, b: f"{unit.helper('hx_min')}({a}, {b})"
    return lambda a, b: f"({a} < {b} ? {a} : {b})"


def _libm(name: str):
    return _float_or_int(lambda *a: f"{name}({', '.join(a)})")


def _logical(bool_op: str, int_op: str):
    def rule(unit: Unit, dtype: np.dtype):
        op = bool_op if dtype == np.bool_ else int_op
        return lambda a, b: f"({a} {op} {b})"

    return rule


def _int_div(a: str, b: str) -> str:
    return f"({b} == 0 ? -1 : {a} / {b})"


def _int_rem(a: str, b: str) -> str:
    return f"({b} == 0 ? {a} : {a} % {b})"


_ELEMENTWISE: dict[str, Callable[[Unit, np.dtype], Callable[..., str]]] = {
    "add": lambda u, d: lambda a, b: f"({a} + {b})",
    "sub": lambda u, d: lambda a, b: f"({a} - {b})",
    "mul": lambda u, d: lambda a, b: f"({a} * {b})",
    "div": _float_or_int(lambda a, b: f"({a} / {b})", _int_div),
    "rem": _float_or_int(lambda a, b: f"fmod({a}, {b})", _int_rem),
    "pow": _libm("pow"),
    "atan2": _libm("atan2"),
    "nextafter": _libm("nextafter"),
    "max": _c_max,
    "min": _c_min,
    "neg": lambda u, d: lambda a: f"(-{a})",
    "sin": _libm("sin"),
    "cos": _libm("cos"),
    "tan": _libm("tan"),
    "asin": _libm("asin"),
    "acos": _libm("acos"),
    "atan": _libm("atan"),
    "sinh": _libm("sinh"),
    "cosh": _libm("cosh"),
    "tanh": _libm("tanh"),
    "asinh": _libm("asinh"),
    "acosh": _libm("acosh"),
    "atanh": _libm("atanh"),
    "exp": _libm("exp"),
    "exp2": _libm("exp2"),
    "expm1": _libm("expm1"),
    "log": _libm("log"),
    "log1p": _libm("log1p"),
    "sqrt": _libm("sqrt"),
    "cbrt": _libm("cbrt"),
    "erf": _libm("erf"),
    "erfc": _libm("erfc"),
    "floor": _libm("floor"),
    "ceil": _libm("ceil"),
    "rsqrt": _float_or_int(lambda a: f"(1.0 / sqrt({a}))"),
    "logistic": _float_or_int(lambda a: f"(1.0 / (1.0 + exp(-{a})))"),
    "square": lambda u, d: lambda a: f"({a} * {a})",
    "abs": _float_or_int(lambda a: f"fabs({a})", lambda a: f"({a} < 0 ? -{a} : {a})"),
    "sign": lambda u, d: (
        (lambda a: f"{u.helper('hx_sign')}({a})")
        if np.issubdtype(d, np.floating)
        else (lambda a: f"(({a} > 0) - ({a} < 0))")
    ),
    "is_finite": lambda u, d: lambda a: f"(isfinite({a}) != 0)",
    "not": lambda u, d: (lambda a: f"(!{a})") if d == np.bool_ else (lambda a: f"(~{a})"),
    "and": _logical("&&", "&"),
    "or": _logical("||", "|"),
    "xor": _logical("!=", "^"),
    "eq": lambda u, d: lambda a, b: f"({a} == {b})",
    "ne": lambda u, d: lambda a, b: f"({a} != {b})",
    "lt": lambda u, d: lambda a, b: f"({a} < {b})",
    "le": lambda u, d: lambda a, b: f"({a} <= {b})",
    "gt": lambda u, d: lambda a, b: f"({a} > {b})",
    "ge": lambda u, d: lambda a, b: f"({a} >= {b})",
}
_ALIASES = ("stop_gradient", "copy", "copy_p", "optimization_barrier", "reshape", "squeeze", "expand_dims")


def _integer_pow(x: str, y: int, one: str) -> str:
    """x ** y by repeated multiplication in JAX's order (binary exponentiation)."""
    if y == 0:
        return one
    acc, base, n = None, x, abs(y)
    while n > 0:
        if n & 1:
            acc = base if acc is None else f"({acc} * {base})"
        n >>= 1
        if n > 0:
            base = f"({base} * {base})"
    return acc if y > 0 else f"({one} / {acc})"


def _convert(unit: Unit, x: Ref, dtype: np.dtype) -> Ref:
    if x.dtype == dtype:
        return x
    c_type(dtype)
    if dtype == np.bool_:
        zero = "0.0" if np.issubdtype(x.dtype, np.floating) else "0"
        fn = lambda a: f"({a} != {zero})"  # noqa: E731
    elif np.issubdtype(x.dtype, np.floating) and np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)  # XLA: NaN -> 0, saturating, towards zero
        lo, hi = c_literal(float(info.min), np.float64), c_literal(float(info.max), np.float64)
        if dtype == np.int64:  # 2^63 - 1 is not a double: saturate below it
            hi = c_literal(float(np.nextafter(2.0**63, 0)), np.float64)
        fn = lambda a: f"({c_type(dtype)}){unit.helper('hx_to_i64')}({a}, {lo}, {hi})"  # noqa: E731
    else:
        fn = lambda a: f"({c_type(dtype)})({a})"  # noqa: E731
    return unit.elementwise(x.shape, dtype, [x], fn)


# --- structured primitives --------------------------------------------------------------------------
def _dot_general(unit: Unit, lhs: Ref, rhs: Ref, params: dict, out_shape, out_dtype) -> Ref:
    (lc, rc), (lb, rb) = params["dimension_numbers"]
    lc, rc, lb, rb = (tuple(int(d) for d in ds) for ds in (lc, rc, lb, rb))
    lf = [d for d in range(len(lhs.shape)) if d not in lc and d not in lb]
    rf = [d for d in range(len(rhs.shape)) if d not in rc and d not in rb]
    li, ri = _index_grid(lhs.shape), _index_grid(rhs.shape)
    # lhs as (batch, free, contract), rhs as (batch, contract, free), both flattened per group
    lt = np.transpose(li, (*lb, *lf, *lc))
    rt = np.transpose(ri, (*rb, *rc, *rf))
    nb = int(np.prod([lhs.shape[d] for d in lb], dtype=np.int64))
    nl = int(np.prod([lhs.shape[d] for d in lf], dtype=np.int64))
    nr = int(np.prod([rhs.shape[d] for d in rf], dtype=np.int64))
    nk = int(np.prod([lhs.shape[d] for d in lc], dtype=np.int64))
    lt, rt = lt.reshape(nb, nl, nk), rt.reshape(nb, nk, nr)
    out = unit.array(out_shape, out_dtype)
    if out.size == 0:
        return out
    lbase = np.broadcast_to(lt[:, :, None, 0] if nk else np.zeros((nb, nl, 1), int), (nb, nl, nr)).ravel()
    rbase = np.broadcast_to(rt[:, None, 0, :] if nk else np.zeros((nb, 1, nr), int), (nb, nl, nr)).ravel()
    acc = c_type(out_dtype)
    if nk == 0:
        unit.loop(out.size, lambda i: f"{out.expr}[{i}] = 0")
        return out
    lk = (lt - lt[:, :, :1]).reshape(-1, nk)
    rk = (rt - rt[:, :1, :]).transpose(0, 2, 1).reshape(-1, nk)
    if not (np.all(lk == lk[:1]) and np.all(rk == rk[:1])):
        raise NotImplementedError("c_codegen: dot_general with contraction offsets that vary")
    lk, rk = lk[0], rk[0]
    ls, rs = (int(k[1] - k[0]) if nk > 1 else 0 for k in (lk, rk))
    lterm = f"{lhs.expr}[lb + k * {ls}]" if nk == 1 or np.array_equal(lk, ls * np.arange(nk)) else None
    rterm = f"{rhs.expr}[rb + k * {rs}]" if nk == 1 or np.array_equal(rk, rs * np.arange(nk)) else None
    if lterm is None:
        lterm = f"{lhs.expr}[lb + {unit.table(lk)}[k]]"
    if rterm is None:
        rterm = f"{rhs.expr}[rb + {unit.table(rk)}[k]]"
    rows = rt - rt[:, :, :1]  # rhs offsets along its free dimensions
    if nr >= DOT_BLOCK and np.array_equal(rows, np.broadcast_to(np.arange(nr), rows.shape)):
        # the rhs's free part is contiguous: outputs in blocks of DOT_BLOCK, each block's sums kept in
        # registers over k, their weights read contiguously (vectorizable); each output element
        # still sums its products in the order of k, so the result is the same as the plain loop's
        groups = nb * nl
        lgt = unit.table(lt[:, :, 0].ravel())
        rgt = unit.table(np.repeat(rt[:, 0, 0], nl))
        narrow = unit.narrow(rhs)  # a weight matrix in float32 (exact): half the memory to stream
        weights, offsets = f"{narrow or rhs.expr} + rb", unit.table(rk)
        element = "float" if narrow else acc
        unit.emit(f"for (int g = 0; g < {groups}; g++) {{")
        unit.emit(f"  {acc} *o = {out.expr} + g * {nr};")
        unit.emit(f"  int lb = {lgt}[g], rb = {rgt}[g];")
        for start in range(0, nr, DOT_BLOCK):
            block = min(DOT_BLOCK, nr - start)
            sums = [f"s{j}" for j in range(block)]
            unit.emit(f"  {{ {acc} {', '.join(f'{s} = 0' for s in sums)};")
            unit.emit(f"    for (int k = 0; k < {nk}; k++) {{")
            unit.emit(f"      {acc} l = {lterm};")
            unit.emit(f"      const {element} *row = {weights} + {offsets}[k] + {start};")
            unit.emit("      " + " ".join(f"{s} += l * row[{j}];" for j, s in enumerate(sums)))
            unit.emit("    }")
            unit.emit("    " + " ".join(f"o[{start + j}] = {s};" for j, s in enumerate(sums)) + " }")
        unit.emit("}")
        return out
    lbt, rbt = unit.table(lbase), unit.table(rbase)
    unit.emit(f"for (int o = 0; o < {out.size}; o++) {{")
    unit.emit(f"  int lb = {lbt}[o], rb = {rbt}[o];")
    unit.emit(f"  {acc} s = 0;")
    unit.emit(f"  for (int k = 0; k < {nk}; k++) s += {lterm} * {rterm};")
    unit.emit(f"  {out.expr}[o] = s;")
    unit.emit("}")
    return out


def _reduce(unit: Unit, x: Ref, axes: Sequence[int], out_shape, dtype, name: str) -> Ref:
    axes = tuple(int(a) for a in axes)
    if not axes and x.dtype == np.dtype(dtype):  # over no axes: the operand itself
        return x._replace(shape=tuple(out_shape))
    keep = [d for d in range(len(x.shape)) if d not in axes]
    grid = np.transpose(_index_grid(x.shape), (*keep, *axes)).reshape(
        int(np.prod([x.shape[d] for d in keep], dtype=np.int64)), -1
    )
    out = unit.array(out_shape, dtype)
    floating = np.issubdtype(dtype, np.floating)
    if name == "reduce_sum":
        init, combine = "0", lambda a, b: f"{a} + {b}"
    elif name == "reduce_prod":
        init, combine = "1", lambda a, b: f"{a} * {b}"
    elif name == "reduce_max":
        init = "(-INFINITY)" if floating else c_literal(np.iinfo(dtype).min, dtype)
        combine = _c_max(unit, dtype)
    elif name == "reduce_min":
        init = "INFINITY" if floating else c_literal(np.iinfo(dtype).max, dtype)
        combine = _c_min(unit, dtype)
    elif name == "reduce_or":
        init, combine = "0", _logical("||", "|")(unit, dtype)
    elif name == "reduce_and":
        init, combine = ("1" if dtype == np.bool_ else "-1"), _logical("&&", "&")(unit, dtype)
    else:
        raise NotImplementedError(f"c_codegen: primitive {name!r}")
    n = grid.shape[1]
    for o in range(grid.shape[0]):
        row = grid[o]
        if n <= UNROLL:
            value = init
            for t in row:
                value = combine(value, x.at(int(t)))
            unit.emit(f"{out.expr}[{o}] = {value};")
        else:
            start = _is_arange(row)
            element = f"{x.expr}[{start} + i]" if start is not None else f"{x.expr}[{unit.table(row)}[i]]"
            unit.emit(f"{out.expr}[{o}] = {init};")
            unit.emit(
                f"for (int i = 0; i < {n}; i++) {out.expr}[{o}] = {combine(f'{out.expr}[{o}]', element)};"
            )
    return out


def _gather(unit: Unit, operand: Ref, indices: Ref, params: dict, out_shape) -> Ref:
    dn = params["dimension_numbers"]
    fill = "FILL" in str(params.get("mode")).upper()  # else clamped (CLIP, PROMISE_IN_BOUNDS)
    offset_dims = tuple(int(d) for d in dn.offset_dims)
    collapsed = tuple(int(d) for d in dn.collapsed_slice_dims)
    start_map = tuple(int(d) for d in dn.start_index_map)
    op_batch = tuple(int(d) for d in getattr(dn, "operand_batching_dims", ()))
    idx_batch = tuple(int(d) for d in getattr(dn, "start_indices_batching_dims", ()))
    sizes = tuple(int(s) for s in params["slice_sizes"])
    out_shape = tuple(int(s) for s in out_shape)
    batch_pos = [d for d in range(len(out_shape)) if d not in offset_dims]
    offset_operand = [d for d in range(len(operand.shape)) if d not in collapsed and d not in op_batch]
    istrides, ostrides = _strides(indices.shape), _strides(operand.shape)
    nvec = indices.shape[-1]
    if nvec != len(start_map):
        raise NotImplementedError("c_codegen: gather whose index vector is not the last dimension")
    base, positions = [], [[] for _ in range(nvec)]
    for out_index in np.ndindex(*out_shape):
        g = [out_index[d] for d in batch_pos]
        start = [0] * len(operand.shape)
        for od, ib in zip(op_batch, idx_batch, strict=True):
            start[od] = g[ib]
        full = list(start)
        for j, d in enumerate(offset_operand):
            full[d] += out_index[offset_dims[j]]
        base.append(sum(f * s for f, s in zip(full, ostrides, strict=True)))
        for k in range(nvec):
            positions[k].append(sum(a * s for a, s in zip([*g, k], istrides, strict=True)))
    out = unit.array(out_shape, operand.dtype)
    if out.size == 0:
        return out
    terms, inside = [], []
    for k, d in enumerate(start_map):
        high = operand.shape[d] - sizes[d]
        value = f"(int64_t){indices.at(f'{unit.table(positions[k])}[o]')}"
        terms.append(f"({value} < 0 ? 0 : {value} > {high} ? {high} : {value}) * {ostrides[d]}")
        inside.append(f"({value} >= 0 && {value} <= {high})")
    unit.emit(f"for (int o = 0; o < {out.size}; o++)")
    offset = " + ".join([f"{unit.table(base)}[o]", *terms])
    value = f"{operand.expr}[{offset}]"
    if fill:  # the whole slice must be in bounds, else the fill value (JAX's defaults for None)
        fill_value = params.get("fill_value")
        if fill_value is None:
            dtype = operand.dtype
            if np.issubdtype(dtype, np.floating):
                fill_value = np.nan
            elif dtype == np.bool_:
                fill_value = True
            else:
                info = np.iinfo(dtype)
                fill_value = info.min if np.issubdtype(dtype, np.signedinteger) else info.max
        value = f"({' && '.join(inside) or '1'} ? {value} : {c_literal(fill_value, operand.dtype)})"
    unit.emit(f"  {out.expr}[o] = {value};")
    return out


def _sort(unit: Unit, operands: list[Ref], params: dict) -> list[Ref]:
    dim, num_keys = int(params["dimension"]), int(params["num_keys"])
    shape = operands[0].shape
    n = shape[dim]
    other = [d for d in range(len(shape)) if d != dim]
    rows = np.transpose(_index_grid(shape), (*other, dim)).reshape(-1, n)
    stride = _strides(shape)[dim]
    outs = [unit.array(shape, o.dtype) for o in operands]
    if rows.size == 0:
        return outs

    def less(k: int, a: str, b: str) -> str:
        key = operands[k]
        if np.issubdtype(key.dtype, np.floating):
            return f"{unit.helper('hx_total_lt')}({key.at(a)}, {key.at(b)})"
        return f"({key.at(a)} < {key.at(b)})"

    def lt(a: str, b: str) -> str:
        expr = less(num_keys - 1, a, b)
        for k in range(num_keys - 2, -1, -1):  # lexicographic over the keys
            eq = f"(!{less(k, a, b)} && !{less(k, b, a)})"
            expr = f"({less(k, a, b)} || ({eq} && {expr}))"
        return expr

    unit.emit(f"for (int r = 0; r < {rows.shape[0]}; r++) {{")
    unit.emit(f"  int base = {unit.table(rows[:, 0])}[r], perm[{n}];")
    unit.emit(f"  for (int j = 0; j < {n}; j++) perm[j] = j;")
    unit.emit(f"  for (int j = 1; j < {n}; j++) {{")  # insertion sort: stable
    unit.emit("    int p = perm[j], m = j;")
    cond = lt(f"base + p * {stride}", f"base + perm[m - 1] * {stride}")
    unit.emit(f"    while (m > 0 && {cond}) {{ perm[m] = perm[m - 1]; m--; }}")
    unit.emit("    perm[m] = p;")
    unit.emit("  }")
    for o, src in zip(outs, operands, strict=True):
        unit.emit(
            f"  for (int j = 0; j < {n}; j++) {o.expr}[base + j * {stride}] = "
            f"{src.at(f'base + perm[j] * {stride}')};"
        )
    unit.emit("}")
    return outs


def _lu(unit: Unit, x: Ref, out_avals) -> list[Ref]:
    *batch, m, n = x.shape
    nb = int(np.prod(batch, dtype=np.int64))
    lu, piv, perm = (unit.array(a.shape, a.dtype) for a in out_avals)
    if piv.dtype != np.int32 or perm.dtype != np.int32:
        raise NotImplementedError("c_codegen: lu with pivots that are not int32")
    k = min(m, n)
    unit.helper("hx_lu")
    unit.emit(f"for (int b = 0; b < {nb}; b++)")
    unit.emit(
        f"  hx_lu({x.expr} + b * {m * n}, {lu.expr} + b * {m * n}, {piv.expr} + b * {k}, "
        f"{perm.expr} + b * {m}, {m}, {n});"
    )
    return [lu, piv, perm]


def _triangular_solve(unit: Unit, a: Ref, b: Ref, params: dict) -> Ref:
    if params.get("conjugate_a") and np.iscomplexobj(np.zeros((), a.dtype)):
        raise NotImplementedError("c_codegen: triangular_solve of complex matrices")
    *batch, m, _ = a.shape
    left = bool(params["left_side"])
    n = b.shape[-1] if left else b.shape[-2]
    nb = int(np.prod(batch, dtype=np.int64))
    if tuple(b.shape[:-2]) != tuple(batch):
        raise NotImplementedError("c_codegen: triangular_solve with broadcast batch dimensions")
    out = unit.array(b.shape, b.dtype)
    flags = ", ".join(
        str(int(bool(params[k]))) for k in ("left_side", "lower", "transpose_a", "unit_diagonal")
    )
    unit.helper("hx_trsm")
    unit.emit(f"for (int b = 0; b < {nb}; b++)")
    unit.emit(
        f"  hx_trsm({a.expr} + b * {m * m}, {b.expr} + b * {m * n}, {out.expr} + b * {m * n}, "
        f"{m}, {n}, {flags});"
    )
    return out


def _qr(unit: Unit, x: Ref, params: dict, out_avals) -> list[Ref]:
    if params.get("pivoting"):
        raise NotImplementedError("c_codegen: qr with pivoting")
    *batch, m, n = x.shape
    nb = int(np.prod(batch, dtype=np.int64))
    q, r = (unit.array(a.shape, a.dtype) for a in out_avals)
    full = int(bool(params["full_matrices"]))
    work = unit.array((m * n + n,), np.float64)
    qs, rs = int(np.prod(q.shape[-2:])), int(np.prod(r.shape[-2:]))
    unit.helper("hx_qr")
    unit.emit(f"for (int b = 0; b < {nb}; b++)")
    unit.emit(
        f"  hx_qr({x.expr} + b * {m * n}, {q.expr} + b * {qs}, {r.expr} + b * {rs}, {work.expr}, "
        f"{m}, {n}, {full});"
    )
    return [q, r]


# --- the interpreter ----------------------------------------------------------------------------------
def _closed(value: Any) -> tuple[Any, list[Any]]:
    """(jaxpr, consts) of a ClosedJaxpr or an open Jaxpr."""
    if hasattr(value, "jaxpr") and hasattr(value, "consts"):
        return value.jaxpr, list(value.consts)
    return value, []


def _read(unit: Unit, env: dict, atom: Any) -> Ref:
    if isinstance(atom, jcore.Literal):
        dtype = np.dtype(atom.aval.dtype)
        value = np.asarray(atom.val, dtype)
        if value.ndim == 0:
            return Ref(c_literal(value, dtype), (), dtype, literal=True)
        return unit.constant(value)
    return env[atom]


def _live_equations(jaxpr: Any, needed: Sequence[bool]) -> list[tuple[Any, list[bool]]]:
    """The equations some needed output depends on, each with which of its outputs are needed
    (the primitives translated here have no side effects, so the others are left out)."""
    live = {v for v, n in zip(jaxpr.outvars, needed, strict=True) if n and isinstance(v, jcore.Var)}
    kept = []
    for eqn in reversed(jaxpr.eqns):
        outs = [not isinstance(v, jcore.DropVar) and v in live for v in eqn.outvars]
        if any(outs):
            kept.append((eqn, outs))
            live.update(a for a in eqn.invars if isinstance(a, jcore.Var))
    return kept[::-1]


def _emit_jaxpr(
    unit: Unit, jaxpr: Any, consts: Sequence[Any], args: Sequence[Ref], needed: Sequence[bool] | None = None
) -> list[Ref | None]:
    """Emits the equations of a jaxpr applied to `args`; the references of its outputs (None for
    an output that is not `needed`)."""
    needed = [True] * len(jaxpr.outvars) if needed is None else list(needed)
    env: dict[Any, Ref] = {}
    for var, value in zip(jaxpr.constvars, consts, strict=True):
        env[var] = unit.constant(value)
    if len(args) != len(jaxpr.invars):
        raise ValueError(f"c_codegen: {len(args)} arguments for a jaxpr of {len(jaxpr.invars)}")
    env.update(zip(jaxpr.invars, args, strict=True))
    for eqn, outs_needed in _live_equations(jaxpr, needed):
        ins = [_read(unit, env, a) for a in eqn.invars]
        outs = _emit_equation(unit, eqn, ins, outs_needed)
        for var, ref in zip(eqn.outvars, outs, strict=True):
            if not isinstance(var, jcore.DropVar):
                env[var] = ref
    return [_read(unit, env, v) if n else None for v, n in zip(jaxpr.outvars, needed, strict=True)]


def shape_of(aval: Any) -> tuple[int, ...]:
    return tuple(int(s) for s in aval.shape)


def _emit_equation(unit: Unit, eqn: Any, ins: list[Ref], needed: list[bool]) -> list[Ref | None]:
    """The C of one equation (calls inlined, computing their `needed` outputs only)."""
    name, params = eqn.primitive.name, eqn.params
    avals = [v.aval for v in eqn.outvars]
    shape, dtype = (shape_of(avals[0]), np.dtype(avals[0].dtype)) if avals else ((), None)
    for aval in avals:
        c_type(aval.dtype, f"(the output of {name}) ")

    # calls: inline
    if name in ("jit", "pjit", "closed_call", "core_call", "remat", "checkpoint", "custom_jvp_call"):
        key = "call_jaxpr" if "call_jaxpr" in params else "jaxpr"
        return _emit_jaxpr(unit, *_closed(params[key]), ins, needed)
    if name in ("custom_vjp_call", "custom_vjp_call_jaxpr"):
        key = "call_jaxpr" if "call_jaxpr" in params else "fun_jaxpr"
        jaxpr, consts = _closed(params[key])
        return _emit_jaxpr(unit, jaxpr, consts, ins[len(ins) - len(jaxpr.invars) :], needed)
    if name == "custom_linear_solve":
        lengths = params["const_lengths"]
        skip = lengths.matvec + lengths.vecmat
        solve_consts = ins[skip : skip + lengths.solve]
        b = ins[skip + lengths.solve + lengths.transpose_solve :]
        return _emit_jaxpr(unit, *_closed(params["jaxprs"].solve), [*solve_consts, *b], needed)

    # identities and aliases
    if name in _ALIASES:
        return [x._replace(shape=shape_of(a)) for x, a in zip(ins, avals, strict=True)]
    if name == "reduce_precision":
        if params["exponent_bits"] >= 11 and params["mantissa_bits"] >= 52:
            return [ins[0]]
        raise NotImplementedError("c_codegen: reduce_precision below float64")
    if name == "convert_element_type":
        return [_convert(unit, ins[0], dtype)._replace(shape=shape)]

    # elementwise
    if name in _ELEMENTWISE:
        fn = _ELEMENTWISE[name](unit, ins[0].dtype)
        return [unit.elementwise(shape, dtype, ins, fn)]
    if name == "integer_pow":
        one = "1.0" if np.issubdtype(dtype, np.floating) else "1"
        return [unit.elementwise(shape, dtype, ins, lambda a: _integer_pow(a, int(params["y"]), one))]
    if name == "round":
        method = int(params.get("rounding_method", 0))  # 0: half away from zero, 1: half to even
        fn = "round" if method == 0 else "nearbyint"
        return [unit.elementwise(shape, dtype, ins, lambda a: f"{fn}({a})")]
    if name == "select_n":
        pred = ins[0]

        def select(p: str, *c: str) -> str:
            if pred.dtype == np.bool_:
                return f"({p} ? {c[1]} : {c[0]})" if len(c) == 2 else c[0]
            expr = c[-1]
            for k in range(len(c) - 2, -1, -1):
                expr = f"({p} == {k} ? {c[k]} : {expr})"
            return expr

        return [unit.elementwise(shape, dtype, ins, select)]
    if name == "clamp":
        mx, mn = _c_max(unit, dtype), _c_min(unit, dtype)
        return [unit.elementwise(shape, dtype, [ins[1], ins[0], ins[2]], lambda x, lo, hi: mn(mx(x, lo), hi))]

    # data movement through static index tables
    if name == "broadcast_in_dim":
        x, dims = ins[0], tuple(int(d) for d in params["broadcast_dimensions"])
        grid = _index_grid(x.shape).reshape(
            [x.shape[dims.index(d)] if d in dims else 1 for d in range(len(shape))]
        )
        return [unit.gather_static(x, np.broadcast_to(grid, shape), shape)]
    if name == "transpose":
        x = ins[0]
        return [unit.gather_static(x, np.transpose(_index_grid(x.shape), params["permutation"]), shape)]
    if name == "slice":
        x = ins[0]
        strides = params["strides"] or (1,) * len(x.shape)
        index = tuple(
            slice(int(s), int(e), int(t))
            for s, e, t in zip(params["start_indices"], params["limit_indices"], strides, strict=True)
        )
        return [unit.gather_static(x, _index_grid(x.shape)[index], shape)]
    if name == "rev":
        x = ins[0]
        return [unit.gather_static(x, np.flip(_index_grid(x.shape), tuple(params["dimensions"])), shape)]
    if name == "tile":
        x = ins[0]
        return [unit.gather_static(x, np.tile(_index_grid(x.shape), tuple(params["reps"])), shape)]
    if name == "split":
        x, axis = ins[0], int(params["axis"])
        cuts = np.cumsum(params["sizes"])[:-1]
        parts = np.split(_index_grid(x.shape), cuts, axis=axis)
        return [unit.gather_static(x, part, shape_of(a)) for part, a in zip(parts, avals, strict=True)]
    if name in ("concatenate", "stack"):
        out = unit.array(shape, dtype)
        positions = _index_grid(shape)
        if name == "concatenate":
            axis = int(params["dimension"])
            cuts = np.cumsum([x.shape[axis] for x in ins])[:-1]
            pieces = np.split(positions, cuts, axis=axis)
        else:
            axis = int(params["axis"])
            pieces = [np.take(positions, k, axis=axis) for k in range(len(ins))]
        for x, piece in zip(ins, pieces, strict=True):
            unit.copy_into(out, piece, x, np.arange(piece.size) if not x.literal else np.zeros(piece.size))
        return [out]
    if name == "iota":
        dim, ishape = int(params["dimension"]), tuple(int(s) for s in params["shape"])
        values = np.broadcast_to(
            np.arange(ishape[dim]).reshape([-1 if d == dim else 1 for d in range(len(ishape))]), ishape
        )
        array = np.ascontiguousarray(values, dtype)
        return [Ref(unit.static_array(array, "c"), shape, dtype)]

    # structured
    if name == "dot_general":
        return [_dot_general(unit, ins[0], ins[1], params, shape, dtype)]
    if name in ("reduce_sum", "reduce_prod", "reduce_max", "reduce_min", "reduce_or", "reduce_and"):
        return [_reduce(unit, ins[0], params["axes"], shape, dtype, name)]
    if name == "gather":
        return [_gather(unit, ins[0], ins[1], params, shape)]
    if name == "sort":
        return _sort(unit, ins, params)
    if name == "lu":
        return _lu(unit, ins[0], avals)
    if name == "triangular_solve":
        return [_triangular_solve(unit, ins[0], ins[1], params)]
    if name == "qr":
        return _qr(unit, ins[0], params, avals)
    raise NotImplementedError(f"c_codegen: primitive {name!r} is not supported (params {sorted(params)})")


def c_function(unit: Unit, closed: Any, name: str, storage: str = "") -> str:
    """The C function ``int name(const T *in0, ..., T *out0, ...)`` of a closed jaxpr."""
    jaxpr, consts = _closed(closed)
    args, params = [], []
    for k, var in enumerate(jaxpr.invars):
        ctype = c_type(var.aval.dtype, f"(input {k}) ")
        params.append(f"const {ctype} *in{k}")
        args.append(Ref(f"in{k}", shape_of(var.aval), np.dtype(var.aval.dtype)))
    for k, var in enumerate(jaxpr.outvars):
        params.append(f"{c_type(var.aval.dtype, f'(output {k}) ')} *out{k}")
    body_start = len(unit.body)
    results = _emit_jaxpr(unit, jaxpr, consts, args)
    for k, ref in enumerate(results):
        unit.loop(ref.size, lambda i, k=k, ref=ref: f"out{k}[{i}] = {ref.at(i)}")
    body = c_storage.share_storage(unit.body[body_start:])
    del unit.body[body_start:]
    signature = f"{storage}int {name}({', '.join(params) or 'void'})"
    return signature + " {\n" + "\n".join(body) + "\n  return 0;\n}"


def jaxpr_c_source(closed: Any, name: str) -> str:
    """A C99 translation unit with ``int name(const T *in0, ..., T *out0, ...)``: the closed
    jaxpr's inputs, then its outputs, as pointers to row-major arrays (returns 0)."""
    unit = Unit()
    function = c_function(unit, closed, name)
    header = f"/* Generated by hexapod_mjx.export.c_codegen from a jaxpr: {name}. Do not edit. */"
    return unit.source(header, function)
