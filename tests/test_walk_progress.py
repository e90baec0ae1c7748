"""`eval.walk.closed_loop_scan` with progress: the ticks in calls of about a second, reported as
they finish, computing the same walk as one call (what ``hexapod walk`` shows). The program that
also returns its final state is a different XLA program, so the two agree to float32 round-off,
not bit for bit, and round-off grows: a last-bit difference flips a quantized encoder count, and the
contacts amplify it (on a 2026-12-24 host, 2 robots: the series parted after 79 ticks, 0.32 s, and
the 2-s speeds differed by 1.6 %, on an earlier host they agreed to 1e-3 over 2 s). So the series
are compared over their first 40 ticks and the walks by their metrics."""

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
    """2 s of 2 robots: the same first 40 ticks to float32 round-off, the same walk (speed within
    5 %, no fall) and the progress reported."""
    ctrl = config.thesis_controller().controller
    segments = [walk.Segment(0.0, vx=0.1)]
    reported: list[float] = []
    one, series_one = walk.walk_rollout(ctrl, segments, 2.0, 2, seed=3)
    chunked, series_chunked = walk.walk_rollout(ctrl, segments, 2.0, 2, seed=3, progress=reported.append)
    assert reported == [0.0, 1.0, 2.0]  # compiled, then each second of 250 ticks
    leaves = jax.tree_util.tree_leaves
    for a, b in zip(leaves(series_one), leaves(series_chunked), strict=True):
        np.testing.assert_allclose(np.asarray(a, float)[:40], np.asarray(b, float)[:40], rtol=1e-3, atol=1e-4)
    assert chunked["speed_mps"] == pytest.approx(one["speed_mps"], rel=0.05)
    assert one["speed_mps"] > 0.05  # a walk, not a robot standing still (commanded 0.1 m/s)
    # the state crosses the chunk boundary (tick 250) unchanged: the torso moves there as much as
    # in any other tick, not back to its start
    torso_steps = np.abs(np.diff(np.asarray(series_chunked.base)[:, :, :3], axis=0)).max(axis=(1, 2))
    assert torso_steps[249] <= 2 * np.delete(torso_steps, 249).max()
    assert chunked["falls"] == one["falls"] == 0
