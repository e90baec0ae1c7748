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
import types
from collections.abc import Callable
from typing import Any

import numpy as np

_PLAIN = frozenset({int, float, str, bool, type(None), tuple, types.ModuleType})  # keyed by value
MAX_ENTRIES = 256  # per function


def _key(args: tuple, kwargs: dict[str, Any]) -> tuple | None:
    """The cache key of a call: plain values by (type, value), other objects by identity; None for
    a call with an array argument (not cached)."""
    key = []
    for a in (*args, *kwargs.values()):
        kind = type(a)
        if kind in _PLAIN:
            key.append((kind, a))
        elif kind is np.ndarray or hasattr(a, "aval"):
            return None
        else:
            key.append((id, id(a)))
    return (*key, *kwargs)


def _freeze(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        value.setflags(write=False)
    elif isinstance(value, tuple):
        for v in value:
            _freeze(v)
    return value


def numpy_constant(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Caches ``fn(*args, xp)`` for ``xp is numpy`` (``xp`` the last positional or a keyword).

    Arguments must be parameter objects (frozen; cached by identity) or plain values (numbers,
    strings, tuples of them); a call with an array argument, or a tuple holding one, is not cached.
    """
    cache: dict[tuple, tuple[tuple, Any]] = {}

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        xp = kwargs.get("xp", args[-1] if args else np)
        if xp is not np:
            return fn(*args, **kwargs)
        key = _key(args, kwargs)
        try:
            hit = None if key is None else cache.get(key)
        except TypeError:  # a tuple holding an unhashable value (an array)
            key = None
        if key is None:
            return fn(*args, **kwargs)
        if hit is None:
            if len(cache) >= MAX_ENTRIES:  # many parameter sets in one process (a sweep): start over
                cache.clear()
            hit = (args, kwargs, _freeze(fn(*args, **kwargs)))  # the objects kept: their ids stay unique
            cache[key] = hit
        return hit[2]

    wrapper.cache = cache  # type: ignore[attr-defined]
    return wrapper
