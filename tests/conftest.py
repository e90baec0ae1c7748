"""Shared test setup: 64-bit JAX available (the simulator still defaults to float32) and JAX's
persistent compilation cache, so each MJX program compiles once per machine."""

from __future__ import annotations

import os
import pathlib

import jax

jax.config.update("jax_enable_x64", True)
_CACHE = pathlib.Path(
    os.environ.get("HEXAPOD_JAX_CACHE", pathlib.Path(__file__).parent.parent / ".jax_cache")
)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
