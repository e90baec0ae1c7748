"""The walking tick as native code: the optional ``tick_backend="native"`` of the runtime (NumPy only).

The bundle's ``tick.c`` is C generated mechanically at export (`hexapod_mjx.export.tick_source`,
`export.c_codegen`) from the jaxpr of the function the xla backend compiles
(`export.xla_tick.tick_function`: the walking controller, the policy, every parameter closed
over), so the control law still has one source.
This module compiles that file once with the system C compiler into a shared library, loads it
with `ctypes` and calls it once per walking tick on preallocated NumPy buffers::

    hexapod_tick(carry (N,) in/out, inputs (79,), outputs (117,))      all float64
    hexapod_update(carry, counts (36,) int32, inputs, outputs, guard (20,))

``hexapod_update`` (`NativeWalkingTick.update`) is the runtime loop's whole walking update in one
call: encoder counts to angles, the sensor margin, the tick, the current clamp
(`export.tick_source`).

The packed layouts (`INPUT_LAYOUT`, `OUTPUT_LAYOUT`, `GUARD_LAYOUT`) are defined here, without JAX,
and shared with `export.xla_tick`. Compiler: ``cc`` (or ``$CC``) with `FLAGS`: ``-O2`` without
``-ffast-math`` and with ``-ffp-contract=off`` (every operation rounded as written, NaNs propagated)
and without ``-march=native`` (the same code on every machine of one architecture). Libraries are
cached in ``~/.cache/hexapod-mjx/native`` (or ``$HEXAPOD_NATIVE_CACHE``) under the sha256 of the
source, the compiler's version and the flags, so a second start does not compile again.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import pathlib
import re
import shlex
import shutil
import subprocess
import tempfile

import numpy as np

from hexapod_mjx import constants as C
from hexapod_mjx.controllers import walking
from hexapod_mjx.layout import layout_size, layout_slices
from hexapod_mjx.runtime.hardware import READINGS_LAYOUT, READINGS_SIZE, readings_views

FLAGS = ("-std=c99", "-O2", "-fno-fast-math", "-ffp-contract=off", "-shared", "-fPIC")
SYMBOL = "hexapod_tick"
UPDATE_SYMBOL = "hexapod_update"
PARAMETERS_PATTERN = re.compile(r'hexapod_parameters_sha256\[\] = "([0-9a-f]*)";')

# (name, size) of each slice of the packed input vector, in order.
INPUT_LAYOUT: tuple[tuple[str, int], ...] = (
    *READINGS_LAYOUT,  # this tick's readings (`hardware.Readings`: joint, motor, gyro, roll/pitch)
    ("previous_joint", C.NUM_JOINTS),  # the previous tick's, for the policy's rates
    ("previous_motor", C.NUM_JOINTS),
    ("command_progress", 1),  # `bringup.stage_at(...).progress`: the command ramp
    ("residual_fade", 1),  # `bringup.residual_fade`
)
# (name, size) of each slice of the packed output vector, in order.
OUTPUT_LAYOUT: tuple[tuple[str, int], ...] = (
    ("current", C.NUM_JOINTS),  # A, before the supervisor's clamp
    ("action", 2 * C.NUM_JOINTS),  # the clipped policy action (zeros without a policy)
    ("action_clipped", 1),  # 1.0 when the policy asked for more than [-1, 1]
    ("gait_phase", 1),  # the gait's global phase after the tick
    ("q_ref", C.NUM_JOINTS),  # `walking.TickInfo`, flattened
    ("q", C.NUM_JOINTS),
    ("stance_weight", C.NUM_LEGS),
    ("contact", C.NUM_LEGS),
    ("height", 1),
    ("wrench", 6),
    ("ik_reachable", C.NUM_LEGS),
)


# (name, size) of each slice of the guard vector of the compiled update (`NativeWalkingTick.update`).
GUARD_LAYOUT: tuple[tuple[str, int], ...] = (
    ("command", C.NUM_JOINTS),  # `safety.limited_current` of the current: what the loop sends
    ("sensor_margin", 1),  # `safety.sensor_margin` of the readings (<= 0: every sensor check passes)
    ("current_peak", 1),  # max |current| (<= the current limit: no clamp)
)


def info_views(out: dict[str, np.ndarray]) -> walking.TickInfo:
    """`walking.TickInfo` as views of the output buffer's parts (``ik_reachable`` as 1.0 / 0.0)."""
    return walking.TickInfo(
        q_ref=out["q_ref"].reshape(C.NUM_LEGS, 3),
        q=out["q"].reshape(C.NUM_LEGS, 3),
        stance_weight=out["stance_weight"],
        contact=out["contact"],
        height=out["height"].reshape(()),
        wrench=out["wrench"],
        ik_reachable=out["ik_reachable"],
    )


def parameters_sha256(source: str) -> str | None:
    """The parameter digest a generated tick source carries (None when it carries none)."""
    match = PARAMETERS_PATTERN.search(source)
    return match.group(1) if match else None


def compiler() -> list[str]:
    """The C compiler command: ``$CC`` (may carry options) or ``cc``.

    Raises:
      RuntimeError: when it is not found.
    """
    command = shlex.split(os.environ.get("CC") or "cc")
    if not command or shutil.which(command[0]) is None:
        raise RuntimeError(
            f"native tick: no C compiler: {command[0] if command else '$CC'!r} is not on PATH "
            "(install a C compiler such as gcc or clang, or set CC)"
        )
    return command


def compiler_version(command: list[str]) -> str:
    """The compiler's ``--version`` text (part of the cache key)."""
    try:
        done = subprocess.run([*command, "--version"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError) as e:
        raise RuntimeError(f"native tick: the C compiler {command[0]!r} does not run ({e})") from None
    return done.stdout + done.stderr


def cache_dir() -> pathlib.Path:
    """Where compiled ticks are kept: ``$HEXAPOD_NATIVE_CACHE`` or ``~/.cache/hexapod-mjx/native``."""
    configured = os.environ.get("HEXAPOD_NATIVE_CACHE")
    return (
        pathlib.Path(configured) if configured else pathlib.Path.home() / ".cache" / "hexapod-mjx" / "native"
    )


def build_library(source: str) -> pathlib.Path:
    """The shared library of a C source, compiled unless the cache holds it already.

    Raises:
      RuntimeError: no compiler, or the compilation failed (with the compiler's messages).
    """
    command = compiler()
    key = hashlib.sha256(
        "\0".join([source, compiler_version(command), shlex.join(command), *FLAGS]).encode()
    ).hexdigest()
    directory = cache_dir()
    library = directory / f"tick-{key[:40]}.so"
    if library.is_file():
        return library
    directory.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        src, out = pathlib.Path(tmp) / "tick.c", pathlib.Path(tmp) / "tick.so"
        src.write_text(source, encoding="utf-8")
        done = subprocess.run(
            [*command, *FLAGS, "-o", str(out), str(src), "-lm"], capture_output=True, text=True, timeout=600
        )
        if done.returncode != 0:
            raise RuntimeError(
                f"native tick: compiling with {shlex.join(command)} failed (exit {done.returncode}):\n"
                + (done.stderr or done.stdout)[-4000:]
            )
        os.replace(out, library)  # atomic: a concurrent build of the same key writes the same file
    return library


def load_library(source: str) -> ctypes.CDLL:
    """`build_library` loaded with ctypes."""
    return ctypes.CDLL(str(build_library(source)))


class TickBuffers:
    """The packed buffers of one robot's compiled walking tick and their named views, shared by
    the ``native`` and ``xla`` backends: `inputs` (`INPUT_LAYOUT`, filled through `input`) and
    `outputs` (`OUTPUT_LAYOUT`, read through `output`, `current`, `action`, `info`). The inputs
    begin with the packed readings (`hardware.READINGS_LAYOUT`): ``readings`` are views of them,
    so a loop that converts its sensor frame into ``readings`` copies nothing more."""

    def __init__(self) -> None:
        self.inputs = np.zeros(layout_size(INPUT_LAYOUT))
        self.outputs = np.zeros(layout_size(OUTPUT_LAYOUT))
        self.packed_readings = self.inputs[:READINGS_SIZE]
        self.readings = readings_views(self.packed_readings)
        self.input = {name: self.inputs[s] for name, s in layout_slices(INPUT_LAYOUT).items()}
        self.output = {name: self.outputs[s] for name, s in layout_slices(OUTPUT_LAYOUT).items()}
        self.current, self.action = self.output["current"], self.output["action"]
        self.info = info_views(self.output)

    @property
    def action_clipped(self) -> bool:
        """The last tick's policy asked for more than [-1, 1]."""
        return bool(self.output["action_clipped"][0])

    @property
    def gait_phase(self) -> float:
        """The gait's global phase after the last tick."""
        return float(self.output["gait_phase"][0])


class NativeWalkingTick(TickBuffers):
    """The native walking tick of one robot, its state and its buffers (the interface of
    `xla_tick.XlaWalkingTick`).

    Fill `inputs` (through its named views in `input`), call `step`, read `outputs` (or `current`,
    `action`, `info`...). Compiling takes seconds, at construction, and only once per source on a
    machine (`build_library`).

    Args:
      source: the C source from `tick_source.tick_c_source` (a bundle's ``tick.c``).
    """

    def __init__(self, source: str) -> None:
        self.library = load_library(source)
        sizes = {
            name: ctypes.c_int.in_dll(self.library, f"hexapod_{name}_size").value
            for name in ("carry", "input", "output")
        }
        expected = {"input": layout_size(INPUT_LAYOUT), "output": layout_size(OUTPUT_LAYOUT)}
        for name, size in expected.items():
            if sizes[name] != size:
                raise ValueError(
                    f"native tick: the library's hexapod_{name}_size = {sizes[name]}, this runtime's "
                    f"layout has {size} (re-export the bundle)"
                )
        initial = (ctypes.c_double * sizes["carry"]).in_dll(self.library, "hexapod_initial_carry")
        self.carry = np.array(initial, dtype=np.float64)  # this robot's own copy
        super().__init__()
        pointer = ctypes.POINTER(ctypes.c_double)
        self._tick = getattr(self.library, SYMBOL)
        self._tick.argtypes = (pointer, pointer, pointer)
        self._tick.restype = ctypes.c_int
        self._arguments = tuple(a.ctypes.data_as(pointer) for a in (self.carry, self.inputs, self.outputs))
        # the loop's whole walking update (`export.tick_source`), in sources generated with safety limits
        self.counts = np.zeros(2 * C.NUM_JOINTS, np.int32)  # packed encoder counts (`SensorBuffer.counts`)
        self.guard = np.zeros(layout_size(GUARD_LAYOUT))
        self.guarded = {name: self.guard[s] for name, s in layout_slices(GUARD_LAYOUT).items()}
        self.has_update = hasattr(self.library, UPDATE_SYMBOL)
        if self.has_update:
            guard_size = ctypes.c_int.in_dll(self.library, "hexapod_guard_size").value
            if guard_size != self.guard.size:
                raise ValueError(
                    f"native tick: the library's hexapod_guard_size = {guard_size}, this runtime's "
                    f"layout has {self.guard.size} (re-export the bundle)"
                )
            self._update = getattr(self.library, UPDATE_SYMBOL)
            counts_pointer = ctypes.POINTER(ctypes.c_int32)
            self._update.argtypes = (pointer, counts_pointer, pointer, pointer, pointer)
            self._update.restype = ctypes.c_int
            self._update_arguments = (
                self._arguments[0],
                self.counts.ctypes.data_as(counts_pointer),
                *self._arguments[1:],
                self.guard.ctypes.data_as(pointer),
            )

    def step(self) -> np.ndarray:
        """One walking tick on `inputs`; returns the currents (18,) (a view of `outputs`)."""
        status = self._tick(*self._arguments)
        if status != 0:
            raise RuntimeError(f"native tick: {SYMBOL} returned {status}")
        return self.current

    def update(self) -> np.ndarray:
        """The loop's whole walking update (`export.tick_source`) on `counts` and the other `inputs`:
        the readings' angles from the counts, `step`, the guard values (`GUARD_LAYOUT`), this
        tick's angles as the next one's previous angles. Returns the currents (18,) (a view).

        Raises:
          RuntimeError: the bundle's tick.c was generated without it (re-export the bundle).
        """
        if not self.has_update:
            raise RuntimeError(f"native tick: this tick.c has no {UPDATE_SYMBOL} (re-export the bundle)")
        status = self._update(*self._update_arguments)
        if status != 0:
            raise RuntimeError(f"native tick: {UPDATE_SYMBOL} returned {status}")
        return self.current
