"""What every JAX command does before its first compilation: XLA's CPU backend told to compile
without its MLIR fusion emitters (`xla_flags`), MJX imported without Warp's notices, and JAX's
persistent compilation cache switched on.

The cache (`cache_dir`) is ``$XDG_CACHE_HOME/hexapod-mjx/jax`` (``~/.cache/hexapod-mjx/jax``
without XDG) unless the command's ``--jax-cache DIR`` or the environment variable
``HEXAPOD_JAX_CACHE`` moves it; ``off`` (or an empty value) in either turns it off. The option
wins over the variable. A second ``hexapod walk`` then loads its programs instead of compiling
them again.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Mapping
from pathlib import Path

CACHE_ENV = "HEXAPOD_JAX_CACHE"
_OFF = ("", "off")

FUSION_EMITTERS_FLAG = "--xla_cpu_use_fusion_emitters"
CPU_XLA_FLAGS = f"{FUSION_EMITTERS_FLAG}=false"


def xla_flags(current: str) -> str:
    """``XLA_FLAGS`` with XLA's CPU fusion emitters off (`CPU_XLA_FLAGS` appended), unless
    `current` already sets ``--xla_cpu_use_fusion_emitters`` either way (the user's choice stands).

    The CPU backend then emits fused loops with its elemental emitters. Side by side on a 2-core
    CPU (docs/BENCHMARKS.md, 2026-12-25, one core each): ``hexapod bench`` at batch 256 compiles in
    18.5 and 17.0 s against 33.3 and 32.4 s, its MJX and env rows as fast or within the
    pair-to-pair spread, and ``hexapod train`` makes as many PPO steps per second. Accelerator
    backends ignore ``xla_cpu_*`` flags. XLA reads the variable when JAX starts its backend, so
    this has to be set before; processes started afterwards inherit it.
    """
    if FUSION_EMITTERS_FLAG in current:
        return current
    return f"{current} {CPU_XLA_FLAGS}".strip()


def default_cache_dir(environ: Mapping[str, str] = os.environ) -> Path:
    """``$XDG_CACHE_HOME/hexapod-mjx/jax``, or ``~/.cache/hexapod-mjx/jax`` without XDG."""
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "hexapod-mjx" / "jax"


def cache_dir(option: str | None, environ: Mapping[str, str] = os.environ) -> Path | None:
    """The compilation cache directory a command uses, or None when it is turned off.

    Args:
      option: the command's ``--jax-cache`` value (None: not given).
      environ: the environment (``HEXAPOD_JAX_CACHE``, ``XDG_CACHE_HOME``).
    """
    chosen = option if option is not None else environ.get(CACHE_ENV)
    if chosen is None:
        return default_cache_dir(environ)
    return None if chosen.strip().lower() in _OFF else Path(chosen).expanduser()


def add_jax_cache_argument(parser: argparse.ArgumentParser) -> None:
    """The ``--jax-cache DIR|off`` option every JAX command takes."""
    parser.add_argument(
        "--jax-cache",
        default=None,
        metavar="DIR|off",
        help=f"JAX's persistent compilation cache (default: ${CACHE_ENV}, else "
        "$XDG_CACHE_HOME/hexapod-mjx/jax; 'off' turns it off)",
    )


def start_jax(option: str | None) -> Path | None:
    """Imports MJX quietly (`hexapod_mjx.mjx_import`) and points JAX's persistent compilation
    cache at `cache_dir(option)`; returns that directory (None: off)."""
    import jax

    from hexapod_mjx import mjx_import  # noqa: F401  (the first import of mujoco.mjx, filtered)

    where = cache_dir(option)
    if where is None:
        jax.config.update("jax_enable_compilation_cache", False)
    else:
        jax.config.update("jax_enable_compilation_cache", True)
        jax.config.update("jax_compilation_cache_dir", str(where))
    return where
