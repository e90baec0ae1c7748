"""Memoized constants for the NumPy path of code written against an array namespace ``xp``.

The controller (`hexapod_mjx.controllers`) recomputes values that depend on its parameters only
(leg frames, the discretized joint filters) in every tick. Under JAX that costs nothing at run
time (``jit`` folds them); in the NumPy runtime it is Python overhead in every tick.
`numpy_constant` caches such a function's result when it is called with ``xp = numpy``: keyed on
the identity of parameter objects (they are frozen dataclasses; the cache keeps a reference, so an
identity is never reused) and the value of plain numbers, strings and tuples of them. The result
is returned read-only. Calls with any other namespace (JAX, where arguments may be tracers) run
the function unchanged, so the JAX results do not change.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np

_PLAIN = (int, float, str, bool, type(None))
MAX_ENTRIES = 256  # per function


def _key_part(value: Any) -> Any:
    if isinstance(value, _PLAIN):
        return (type(value), value)
    if isinstance(value, tuple) and all(isinstance(v, _PLAIN) for v in value):
        return (tuple, value)
    if isinstance(value, np.ndarray) or hasattr(value, "aval"):
        raise TypeError("arrays are not cached")
    return (id, id(value))


def _freeze(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        value.setflags(write=False)
    elif isinstance(value, tuple):
        for v in value:
            _freeze(v)
    return value


def numpy_constant(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Caches ``fn(*args, xp)`` for ``xp is numpy`` (``xp`` the last positional or a keyword).

    Arguments must be parameter objects (frozen; cached by identity) or plain values; a call with
    an array argument is not cached.
    """
    cache: dict[tuple, tuple[tuple, Any]] = {}

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        xp = kwargs.get("xp", args[-1] if args else np)
        if xp is not np:
            return fn(*args, **kwargs)
        try:
            key = tuple(_key_part(a) for a in args) + tuple(
                (k, _key_part(v)) for k, v in sorted(kwargs.items())
            )
        except TypeError:
            return fn(*args, **kwargs)
        hit = cache.get(key)
        if hit is None:
            if len(cache) >= MAX_ENTRIES:  # many parameter sets in one process (a sweep): start over
                cache.clear()
            hit = (args, _freeze(fn(*args, **kwargs)))  # args kept: their ids stay unique
            cache[key] = hit
        return hit[1]

    wrapper.cache = cache  # type: ignore[attr-defined]
    return wrapper
