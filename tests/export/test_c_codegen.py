"""The translation of JAX to C (`export.c_codegen.jaxpr_c_source`), compiled by the runtime's loader
(`runtime.native_tick.load_library`): the hardest primitives equal JAX (LU, triangular solves and
QR written out, sorts, gathers, contractions, conversions and special values), the blocked matrix
products sum in the order of k, and an unknown primitive is refused by name. The native tick as a
whole is tests/runtime/test_runtime_native_tick.py.
"""

from __future__ import annotations

import ctypes
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexapod_mjx.export import c_codegen
from hexapod_mjx.runtime import native_tick


def test_an_unknown_primitive_is_refused_naming_it():
    closed = jax.make_jaxpr(lambda x: jax.lax.cumsum(x))(jnp.ones(3))
    with pytest.raises(NotImplementedError, match="primitive 'cumsum'"):
        c_codegen.jaxpr_c_source(closed, "f")


def _primitives(a, b, x, keys, values, index):
    """The primitives whose XLA semantics the translation writes out, on small operands."""
    lu, pivots, permutation = jax.lax.linalg.lu(a)
    out = [lu, pivots, permutation, jnp.linalg.solve(a, b)]
    for left, lower, transpose, unit in itertools.product((True, False), repeat=4):
        rhs = b if left else jnp.swapaxes(b, -1, -2)
        out.append(
            jax.lax.linalg.triangular_solve(
                a, rhs, left_side=left, lower=lower, transpose_a=transpose, unit_diagonal=unit
            )
        )
    for matrix in (x, x.T, a[0]):  # tall, wide, square
        out += [*jnp.linalg.qr(matrix), *jnp.linalg.qr(matrix, mode="complete")]
    out += list(jax.lax.sort((keys, -keys, values), dimension=1, num_keys=1))
    out += list(jax.lax.sort((keys, values, -keys), dimension=0, num_keys=2))
    out += [
        jnp.take_along_axis(a, permutation[:, None, :], axis=2),  # batched gather
        x[index],  # with negative indices
        jnp.take(x, index + 7, axis=0, mode="clip"),  # clamped
        jnp.einsum("bij,bjk->bik", a, b),
        jnp.einsum("bij,bkj->kbi", a, a),
        jnp.tensordot(a, a, axes=([1, 2], [2, 1])),
        x @ x.T,
    ]
    special = keys.ravel()  # NaN, infinities, signed zeros
    out += [special.astype(jnp.int32), special.astype(jnp.int64), special.astype(jnp.uint8)]
    out += [jnp.maximum(special, 0.5), jnp.minimum(special, 0.5), jnp.fmod(values, -2.5)]
    out += [jnp.sign(special), jnp.clip(special, -1.0, 1.0), jnp.round(x * 3.0), jnp.isfinite(special)]
    out += [jax.lax.integer_pow(x, -3), jax.lax.integer_pow(x, 5), jax.nn.sigmoid(x), jnp.expm1(x)]
    out += [jax.lax.select_n(index % 3, x[:4, 0], x[:4, 1], x[:4, 2]), jnp.max(keys, axis=1)]
    out += [jnp.min(a, axis=(0, 2)), jnp.any(jnp.isnan(keys), axis=0), jnp.sum(a, axis=1)]
    return out


def _call_generated(fn, args, name: str, source_check=None) -> list[np.ndarray]:
    """`fn`'s jaxpr translated to C (`c_codegen.jaxpr_c_source`), compiled and called once on
    `args`: its outputs. `source_check` sees the C source first."""
    closed = jax.make_jaxpr(fn)(*args)
    source = c_codegen.jaxpr_c_source(closed, name)
    if source_check is not None:
        source_check(source)
    library = native_tick.load_library(source)
    outs = [np.zeros(v.aval.shape, v.aval.dtype) for v in closed.jaxpr.outvars]
    ins = [np.ascontiguousarray(v) for v in args]
    assert getattr(library, name)(*(ctypes.c_void_p(v.ctypes.data) for v in (*ins, *outs))) == 0
    return outs


def test_tricky_primitives_equal_jax(native_cache):
    rng = np.random.default_rng(1)
    a = rng.standard_normal((2, 4, 4)) + 3.0 * np.eye(4)
    a[1, 0, :] = [0.1, 5.0, -2.0, 1.0]  # pivoting moves rows
    args = (
        a,
        rng.standard_normal((2, 4, 3)),
        rng.standard_normal((5, 3)),
        np.array([[1.0, np.nan, -0.0, 0.0, -np.inf, 1.0], [2.0, 2.0, 1.0, np.nan, -1.0, 2.0]]),
        np.arange(12.0).reshape(2, 6),
        np.array([4, -1, 0, 2], dtype=np.int32),
    )
    outs = _call_generated(_primitives, args, "primitives")
    expected = jax.jit(_primitives)(*args)
    assert len(outs) == len(expected)
    for k, (got, want) in enumerate(zip(outs, expected, strict=True)):
        want = np.asarray(want)
        assert got.dtype == want.dtype and got.shape == want.shape, k
        if np.issubdtype(want.dtype, np.floating):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12, err_msg=f"output {k}")
        else:
            np.testing.assert_array_equal(got, want, err_msg=f"output {k}")


def _products(w, x, v, m):
    return x @ w, jnp.einsum("bk,bkr->br", v, m)


def test_the_blocked_products_sum_each_output_in_the_order_of_k(native_cache):
    """The matrix products whose right-hand rows are contiguous (the policy's layers) sum each
    output in blocks of registers (`c_codegen.DOT_BLOCK`, a remainder block when it does not divide
    the width): bit for bit the plain sum over k in order, written here in NumPy, for widths
    that are and are not multiples of the block, one group and batched groups."""
    rng = np.random.default_rng(4)
    w = rng.standard_normal((37, 2 * c_codegen.DOT_BLOCK + 3))  # a remainder block of 3
    x = rng.standard_normal((3, 37))
    v, m = rng.standard_normal((2, 5)), rng.standard_normal((2, 5, c_codegen.DOT_BLOCK))
    x[0, 4], w[6, 2] = np.nan, -np.inf  # propagate to their row and column only

    def blocks(source: str) -> None:  # two full blocks and a remainder, then one
        assert source.count("s0 = 0") == 3 + 1

    outs = _call_generated(_products, (w, x, v, m), "products", blocks)
    plain = np.zeros((3, w.shape[1])), np.zeros((2, c_codegen.DOT_BLOCK))
    for k in range(w.shape[0]):
        plain[0][:] = plain[0] + x[:, k : k + 1] * w[k]
    for k in range(v.shape[1]):
        plain[1][:] = plain[1] + v[:, k : k + 1] * m[:, k]
    for got, want in zip(outs, plain, strict=True):
        np.testing.assert_array_equal(got, want)
    assert np.isnan(outs[0][0]).all() and not np.isfinite(outs[0][:, 2]).any()
    assert np.isfinite(outs[0][1:, 3:]).all() and np.isfinite(outs[1]).all()
