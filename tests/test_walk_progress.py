"""`eval.walk.closed_loop_scan` with progress: the ticks in calls of about a second, reported as
they finish, computing the same walk as one call (what ``hexapod walk`` shows). The program that
also returns its final state is a different XLA program, so the two agree to float32 round-off,
not bit for bit."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from hexapod_mjx.controllers import config
from hexapod_mjx.eval import walk


def test_progress_chunks_divide_the_ticks():
    assert walk._progress_chunk(5000, 250) == 250
    assert walk._progress_chunk(300, 250) == 300  # 300 is within two seconds of ticks: one call
    assert walk._progress_chunk(1000, 250) == 250
    assert walk._progress_chunk(990, 250) == 198  # the divisor nearest a second, >= half of one
    assert walk._progress_chunk(1009, 250) == 1009  # a prime: no divisor in range, one call
    for ticks in range(1, 1200, 37):
        chunk = walk._progress_chunk(ticks, 250)
        assert ticks % chunk == 0 and (chunk == ticks or 125 <= chunk <= 500)


def test_a_walk_in_chunks_is_the_walk_in_one_call():
    """2 s of 2 robots: the same series to float32 round-off, and the progress reported."""
    ctrl = config.thesis_controller().controller
    segments = [walk.Segment(0.0, vx=0.1)]
    reported: list[float] = []
    one, series_one = walk.walk_rollout(ctrl, segments, 2.0, 2, seed=3)
    chunked, series_chunked = walk.walk_rollout(ctrl, segments, 2.0, 2, seed=3, progress=reported.append)
    assert reported == [0.0, 1.0, 2.0]  # compiled, then each second of 250 ticks
    leaves = jax.tree_util.tree_leaves
    for a, b in zip(leaves(series_one), leaves(series_chunked), strict=True):
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-3, atol=1e-4)
    assert chunked["speed_mps"] == pytest.approx(one["speed_mps"], rel=1e-3)
    assert chunked["falls"] == one["falls"] == 0
