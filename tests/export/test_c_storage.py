"""Shared storage of generated C's local arrays (`export.c_storage`): arrays that are live at
the same time never overlap, the arenas are smaller than the arrays they hold, and the planned
source computes what the unplanned one does (the native tick's parity with NumPy,
tests/runtime/test_runtime_native_tick.py, runs on the planned source)."""

from __future__ import annotations

import numpy as np
import pytest

from hexapod_mjx.controllers.config import default_controller_or_thesis
from hexapod_mjx.export import c_storage
from hexapod_mjx.export.bundle import export_bundle
from hexapod_mjx.runtime import native_tick as N

BODY = [
    "  double v1[4];",
    "  for (int i = 0; i < 4; i++) v1[i] = in0[i];",
    "  double v2[4];",
    "  for (int i = 0; i < 4; i++) v2[i] = 2.0 * v1[i];",  # v1's last use: v2 cannot take its place
    "  double v3[4];",
    "  for (int i = 0; i < 4; i++) v3[i] = v2[i] + 1.0;",
    "  double v4[1];",  # a single element stays a local
    "  v4[0] = v3[0];",
    "  double v5[4];",
    "  for (int i = 0; i < 4; i++) v5[i] = v3[i] * v4[0];",
    "  for (int i = 0; i < 4; i++) out0[i] = v5[i];",
]


@pytest.fixture(scope="module")
def tick_body(tmp_path_factory):
    """The native tick's function body as `c_codegen` writes it, before `share_storage` (captured
    while exporting the shipped gait's bundle)."""
    captured = []
    original = c_storage.share_storage

    def capture(body, *args):
        captured.append(list(body))
        return original(body, *args)

    c_storage.share_storage = capture
    try:
        export_bundle(
            tmp_path_factory.mktemp("bundle") / "b", default_controller_or_thesis(), native_tick=True
        )
    finally:
        c_storage.share_storage = original
    assert len(captured) == 3  # hexapod_tick_impl, then the update's readings and clamp
    return captured[0]


def _overlap(a: tuple[int, int], b: tuple[int, int]) -> bool:
    return a[0] < b[1] and b[0] < a[1]


def test_a_hand_written_body_shares_what_is_dead_and_nothing_that_is_live():
    offsets, sizes = c_storage.plan(BODY)
    assert "v4" not in offsets
    # v1 dies where v2 is computed; v3 can take v1's place; v5 can take v2's
    assert offsets == {"v1": 0, "v2": 4, "v3": 0, "v5": 4} and sizes == {"double": 8}
    shared = c_storage.share_storage(BODY)
    assert shared[0] == "  double hx_arena_double[8];"
    assert "  double *const v3 = hx_arena_double + 0;" in shared and "  double v4[1];" in shared


def _compiled(body: list[str]):
    source = "#include <stdint.h>\nint f(const double *in0, double *out0) {\n" + "\n".join(body)
    library = N.load_library(source + "\n  return 0;\n}\n")
    return library.f


def test_the_planned_body_computes_what_the_unplanned_one_does():
    import ctypes

    pointer = ctypes.POINTER(ctypes.c_double)
    x = np.array([0.5, -1.0, 3.0, np.nan])
    results = []
    for body in (BODY, c_storage.share_storage(BODY)):
        out = np.zeros(4)
        _compiled(body)(x.ctypes.data_as(pointer), out.ctypes.data_as(pointer))
        results.append(out)
    np.testing.assert_array_equal(results[0], results[1])
    np.testing.assert_array_equal(results[0], (2.0 * x + 1.0) * (2.0 * x[0] + 1.0))


def test_the_tick_arrays_live_at_once_never_share_memory(tick_body):
    ranges = c_storage.live_ranges(tick_body)
    offsets, sizes = c_storage.plan(tick_body)
    placed = sorted(offsets)
    assert len(placed) > 100
    for i, a in enumerate(placed):
        start_a, end_a, type_a, size_a = ranges[a]
        assert offsets[a] + size_a <= sizes[type_a]
        for b in placed[i + 1 :]:
            start_b, end_b, type_b, size_b = ranges[b]
            if type_a == type_b and _overlap((start_a, end_a + 1), (start_b, end_b + 1)):
                assert not _overlap((offsets[a], offsets[a] + size_a), (offsets[b], offsets[b] + size_b)), (
                    a,
                    b,
                )
    # the arenas hold a fraction of the arrays
    assert sum(sizes.values()) < 0.25 * sum(ranges[a][3] for a in placed)
