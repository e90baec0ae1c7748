"""The walking tick compiled ahead of time by XLA: the optional ``tick_backend="xla"`` of the runtime.

The NumPy tick pays Python overhead on some 300 small array operations. Here the same source,
`controllers.walking.walking_step` with ``xp = jax.numpy`` and, with a policy, its observation
(`controllers.residual.sensed_observation`) and the operation chain `policy.apply_ops`, is traced
for one robot in float64 with every parameter closed over (static), lowered and compiled once at
startup (``jax.jit(...).lower(...).compile()``) and then called once per walking tick. The
controller is a pytree (`params.Validated`) and could be a traced argument instead, as the
training rollouts pass it; here it is closed over on purpose: a bundle runs one parameter set
for its whole life, so XLA folds the parameters into the program, and the same closed jaxpr is
what `export.c_codegen` translates into the native tick with its numbers as C literals::

    (carry (N,), inputs (79,))  ->  (carry (N,), outputs (117,))      all float64

The carry, the `walking.WalkingState` and the last policy action flattened into one vector
(`jax.flatten_util.ravel_pytree`), stays a JAX array from tick to tick. The readings go in as one
preallocated NumPy vector (`INPUT_LAYOUT`), and the currents, the action and the tick's
diagnostics come back as one vector (`OUTPUT_LAYOUT`), copied into a preallocated NumPy buffer
whose named views (`XlaWalkingTick.current`, ``.action``, ``.info``) never change: one
conversion per tick each way, no pytree built in Python.

64-bit: JAX computes in float32 unless ``jax_enable_x64`` is set. This module does not touch the
global flag: it enables x64 only around its own tracing, compilation and each call, with the
thread-local context manager ``jax.enable_x64(True)``, so other JAX users in the same process keep
their setting. The executable is compiled for float64 and refuses float32 arguments, so a call
made outside that context fails loudly instead of computing in float32.

Latency (docs/BENCHMARKS.md): XLA's CPU runtime runs the program's kernels ("thunks") on worker
threads as their inputs become ready, so one call wakes other threads. On this project's 2-core
virtual machine that hand-off dominates: pin the process to one CPU (``hexapod run --realtime``,
`loop.pin_process`) and, in a process that owns its JAX use, call `prefer_inline_execution` before
JAX starts, so the call itself runs on the calling thread.

Even so one call costs 0.2-0.6 ms inside the loop; for tick compute p99 <= 100 us at 1 kHz use
``tick_backend="native"``: `c_codegen` translates the jaxpr of this very `tick_function` into C
at export, and `native_tick` runs it without JAX and without thread hand-offs (docs/BENCHMARKS.md).

The packed layouts (`INPUT_LAYOUT`, `OUTPUT_LAYOUT`) and `info_views` are defined in
`runtime.native_tick` (no JAX) and shared by both compiled backends. This module is part of the
export package because it needs JAX: `export.tick_source` traces its `tick_function` at export,
and `runtime.controller.RuntimeController` imports it only when the xla backend is selected, inside
its constructor, so no runtime module imports JAX and ``--tick-backend xla`` needs the workstation
stack (JAX) on the machine that runs it.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from hexapod_mjx import constants as C
from hexapod_mjx.controllers import gait, residual, walking
from hexapod_mjx.layout import layout_size, layout_slices
from hexapod_mjx.runtime.native_tick import (  # the packed layouts and buffers, shared with native
    INPUT_LAYOUT,
    TickBuffers,
)
from hexapod_mjx.runtime.policy import PolicyOp, apply_ops


def prefer_inline_execution() -> None:
    """Makes JAX run CPU computations on the calling thread, not on its dispatch thread
    (``jax_cpu_enable_async_dispatch = False``): one thread hand-off less per tick.

    Process-wide, and only effective before JAX creates its CPU backend (the first JAX computation
    of the process); later it changes nothing. For processes whose JAX use is the runtime's own
    (``hexapod run``, the tick benchmark); results do not depend on it."""
    jax.config.update("jax_cpu_enable_async_dispatch", False)


def pack_outputs(
    current: Any, action: Any, action_clipped: Any, gait_phase: Any, info: walking.TickInfo
) -> Any:
    """The output vector in the order of `OUTPUT_LAYOUT` (float64)."""
    parts = (current, action, action_clipped, gait_phase, *info)
    return jnp.concatenate([jnp.ravel(jnp.asarray(p, jnp.float64)) for p in parts])


class TickParameters(NamedTuple):
    """What the compiled tick closes over (static: changing any of it means compiling again)."""

    ctrl: walking.WalkingController  # every controller parameter
    velocity: tuple[float, ...]  # (3,) the nominal command (vx, vy, yaw rate), scaled by the ramp
    home_joint: tuple[float, ...]  # (18,) the home pose the policy's observation is relative to
    home_motor: tuple[float, ...]  # (18,)
    policy: tuple[PolicyOp, ...] | None  # the policy's operations, or None for the controller alone
    policy_scales: Any  # `residual.ResidualScales` (with a policy)

    @classmethod
    def of(
        cls,
        ctrl: walking.WalkingController,
        velocity: Any,
        home_joint: Any,
        home_motor: Any,
        policy: list[PolicyOp] | None = None,
        policy_scales: Any = None,
    ) -> TickParameters:
        """From arrays and a list of operations (what `controller.RuntimeController` holds)."""
        as_floats = lambda a: tuple(float(v) for v in np.ravel(a))  # noqa: E731
        ops = None if policy is None else tuple(policy)
        return cls(
            ctrl, as_floats(velocity), as_floats(home_joint), as_floats(home_motor), ops, policy_scales
        )

    def key(self) -> tuple:
        """A hashable key of the parameters (the policy's weights by content)."""
        return (
            *self[:4],
            policy_digest(self.policy),
            None if self.policy_scales is None else tuple(self.policy_scales),
        )


def policy_digest(policy: tuple[PolicyOp, ...] | None) -> str | None:
    """A content hash of a policy's operations (a key for the executable cache)."""
    if policy is None:
        return None
    digest = hashlib.sha256()
    for op in policy:
        digest.update(f"{op.kind}:{op.alpha}:".encode())
        if op.constant is not None:
            digest.update(np.ascontiguousarray(op.constant, np.float64).tobytes())
    return digest.hexdigest()


def tick_function(
    params: TickParameters, unravel: Callable[[Any], tuple[walking.WalkingState, Any]]
) -> Callable[[Any, Any], tuple[Any, Any]]:
    """The walking tick as a pure function ``(carry, inputs) -> (carry, outputs)`` for `jax.jit`.

    It computes what `controller.RuntimeController` computes in its walking stage with NumPy: the
    ramped command, the policy's residual (faded in), `walking.walking_step`."""
    ctrl, policy, scales = params.ctrl, params.policy, params.policy_scales
    velocity, home_joint, home_motor = (np.asarray(v) for v in params[1:4])
    part = layout_slices(INPUT_LAYOUT)
    dt = ctrl.robot.sim.ctrl_dt

    def tick(carry: Any, inputs: Any) -> tuple[Any, Any]:
        state, last_action = unravel(carry)
        value = {name: inputs[s] for name, s in part.items()}
        command_velocity = value["command_progress"][0] * velocity
        command = gait.gait_command(ctrl.gait, *command_velocity, xp=jnp)
        action, clipped = last_action, jnp.asarray(False)
        correction = None
        if policy is not None:
            correction, action, clipped = residual.policy_correction(
                lambda observation: apply_ops(list(policy), observation, jnp),
                joint=value["joint_angle"],
                motor=value["motor_angle"],
                gyro=value["gyro"],
                roll_pitch=value["roll_pitch"],
                previous_joint=value["previous_joint"],
                previous_motor=value["previous_motor"],
                home_joint=home_joint,
                home_motor=home_motor,
                dt=dt,
                gait_phase=state.gait.phase,
                command=command_velocity,
                last_action=last_action,
                fade=value["residual_fade"][0],
                foot_offset_scale=scales.foot_offset,
                current_scale=scales.current,
                residual_gain=scales.gain,
                gate_tilt=scales.gate_tilt,
                gate_rate=scales.gate_rate,
                xp=jnp,
            )
        meas = walking.Measurements(
            value["joint_angle"], value["motor_angle"], value["gyro"], value["roll_pitch"]
        )
        state, current, info = walking.walking_step(state, meas, command, ctrl, jnp, correction)
        new_carry, _ = ravel_pytree((state, action))
        return new_carry, pack_outputs(current, action, clipped, state.gait.phase, info)

    return tick


def initial_carry(ctrl: walking.WalkingController) -> tuple[np.ndarray, Callable[[Any], Any]]:
    """The carry of a robot standing in the home pose (flat float64) and its `unravel`."""
    with jax.enable_x64(True):
        flat, unravel = ravel_pytree((walking.init_walking(ctrl, jnp), jnp.zeros(2 * C.NUM_JOINTS)))
        return np.asarray(flat), unravel


_EXECUTABLES: dict[tuple, Any] = {}  # compiled ticks of this process, by `TickParameters.key`


def compile_walking_tick(params: TickParameters) -> Any:
    """The compiled `tick_function` (a `jax.stages.Compiled`; the carry argument is donated).

    Compiled once per process for each set of parameters: a second controller of the same bundle
    (or of an equal one) reuses the executable."""
    key = params.key()
    if key not in _EXECUTABLES:
        carry, unravel = initial_carry(params.ctrl)
        inputs = np.zeros(layout_size(INPUT_LAYOUT))
        with jax.enable_x64(True):
            jitted = jax.jit(tick_function(params, unravel), donate_argnums=0)
            _EXECUTABLES[key] = jitted.lower(carry, inputs).compile()
    return _EXECUTABLES[key]


class XlaWalkingTick(TickBuffers):
    """The compiled walking tick of one robot, its state and its buffers (`TickBuffers`).

    Fill `inputs` (through its named views in `input`), call `step`, read `outputs` (or `current`,
    `action`, `info`...). Compiling takes seconds and happens here, at construction (once per
    process for the same parameters: `compile_walking_tick`).
    """

    def __init__(self, params: TickParameters) -> None:
        super().__init__()
        self.compiled = compile_walking_tick(params)
        self.x64 = jax.enable_x64(True)  # one context manager, entered around every call
        with self.x64:
            self.carry = jnp.array(initial_carry(params.ctrl)[0])  # this robot's own (donated) buffer

    def step(self) -> np.ndarray:
        """One walking tick on `inputs`; returns the currents (18,) (a view of `outputs`)."""
        with self.x64:
            self.carry, outputs = self.compiled(self.carry, self.inputs)
        np.copyto(self.outputs, outputs)
        return self.current
