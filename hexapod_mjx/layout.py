"""Packed-vector layouts: a tuple of (name, size) parts, laid end to end, as slices and a length
(the residual's observation, the runtime's readings, the compiled tick's inputs and outputs)."""

from __future__ import annotations

from itertools import accumulate

Layout = tuple[tuple[str, int], ...]


def layout_slices(layout: Layout) -> dict[str, slice]:
    """The slice of each named part of a packed vector, in order."""
    ends = accumulate(size for _, size in layout)
    return {name: slice(end - size, end) for (name, size), end in zip(layout, ends, strict=True)}


def layout_size(layout: Layout) -> int:
    """Length of a packed vector."""
    return sum(size for _, size in layout)
