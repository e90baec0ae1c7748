"""The argument types and output conventions every ``hexapod`` command shares.

Argument types raise ``argparse.ArgumentTypeError`` with the allowed range, so argparse reports a
bad value in one line under the option's name and exits with status 2. A refused file or
combination found after parsing goes through `refuse` (one line on stderr, exit status 2); a
command's JSON result goes through `write_json_result` (stdout, and ``--json FILE``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from typing import Any

from hexapod_mjx import scaleout

ENGINE_HELP = (
    "physics engine: mjx (JAX, differentiable, any backend), mujoco (C MuJoCo on every core, "
    "faster on a CPU) or auto: mujoco on a CPU, mjx on an accelerator (default: auto)"
)


def add_engine_argument(parser: argparse.ArgumentParser) -> None:
    """``--engine auto|mjx|mujoco`` (`sim.resolve_engine`; the choices are spelled here so the
    parser imports no JAX; a test keeps them equal to `sim.ENGINE_CHOICES`)."""
    parser.add_argument("--engine", choices=("auto", "mjx", "mujoco"), default="auto", help=ENGINE_HELP)


def batch_sizes_arg(text: str) -> tuple[int, ...]:
    """Parses ``"1,64,256"`` into (1, 64, 256); argparse reports errors under the option name."""
    parts = [p.strip() for p in text.split(",")]
    try:
        sizes = tuple(int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a comma-separated list of integers (e.g. 1,64,256,1024)"
        ) from None
    bad = [s for s in sizes if s < 1]
    if bad:
        raise argparse.ArgumentTypeError(f"{text!r}: batch sizes must be integers >= 1, got {bad[0]}")
    return sizes


def _float_arg(text: str, ok: Callable[[float], bool], allowed: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and ok(value)):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number {allowed}")
    return value


def positive_float_arg(text: str) -> float:
    """Parses a finite number > 0."""
    return _float_arg(text, lambda v: v > 0, "> 0")


def positive_floats_arg(text: str) -> tuple[float, ...]:
    """Comma-separated finite numbers > 0 (rollout lengths, budgets in minutes)."""
    return tuple(positive_float_arg(part) for part in text.split(","))


def nonnegative_float_arg(text: str) -> float:
    """Parses a finite number >= 0."""
    return _float_arg(text, lambda v: v >= 0, ">= 0")


def finite_float_arg(text: str) -> float:
    """Parses a finite number (NaN and infinities are refused)."""
    return _float_arg(text, lambda v: True, "")


def unit_fraction_arg(text: str) -> float:
    """Parses a finite number in (0, 1]."""
    return _float_arg(text, lambda v: 0 < v <= 1, "in (0, 1]")


def unit_fractions_arg(text: str) -> tuple[float, ...]:
    """Parses a comma-separated list of finite numbers in (0, 1], each once."""
    values = tuple(unit_fraction_arg(part) for part in text.split(","))
    if len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(f"{text!r} names a value twice")
    return values


def probability_arg(text: str) -> float:
    """Parses a finite number in [0, 1) (a probability short of certainty)."""
    return _float_arg(text, lambda v: 0 <= v < 1, "in [0, 1)")


def positive_int_arg(text: str) -> int:
    """Parses an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: must be an integer >= 1")
    return value


def ranged_arg(convert: Callable[[str], float], lo: float, hi: float) -> Callable[[str], float]:
    """An argparse type: `convert` (int or float) of the text, within [lo, hi]."""

    def parse(text: str) -> float:
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not {'an integer' if convert is int else 'a number'}"
            ) from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text}: allowed range {lo:g} to {hi:g}")
        return value

    return parse


def choices_list_arg(allowed: tuple[str, ...]) -> Callable[[str], tuple[str, ...]]:
    """An argparse type: a non-empty comma-separated list of names of `allowed`."""

    def parse(text: str) -> tuple[str, ...]:
        names = tuple(n for n in text.split(",") if n)
        unknown = sorted(set(names) - set(allowed))
        if unknown or not names:
            raise argparse.ArgumentTypeError(
                f"{text!r}; allowed: a comma-separated list of {', '.join(allowed)}"
            )
        return names

    return parse


def refuse(command: str, message: Any) -> int:
    """Reports a refused input of ``hexapod COMMAND`` in one line on stderr; returns exit status 2.
    In a run of several processes (`scaleout`) every process refuses and process 0 reports."""
    if scaleout.is_main():
        print(f"hexapod {command}: {message}", file=sys.stderr)
    return 2


def rollout_seconds_error(option: str, seconds: tuple[float, ...]) -> str | None:
    """The one-line refusal of a rollout length outside `RolloutConfig`'s bounds (``--seconds``
    of bench-gradients, ``--grad-seconds`` of bench), or None; checked before minutes of
    benchmarks. The import is inside, so building the parser stays JAX-free."""
    import dataclasses

    from hexapod_mjx.training.objective import RolloutConfig

    for value in seconds:
        try:
            dataclasses.replace(RolloutConfig(), seconds=value)
        except ValueError as e:
            return f"{option}: {e}"
    return None


def write_json_result(result: Any, path: str | None) -> None:
    """A command's JSON result: to stdout, and to the file `path` (``--json FILE``) if given."""
    text = json.dumps(result, indent=2) + "\n"
    sys.stdout.write(text)
    if path:
        with open(path, "w", encoding="utf-8") as f:
            f.write(text)
