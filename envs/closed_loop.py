"""The closed loop of controller and simulator, written once: `closed_loop_tick` steps one robot
one control period, `closed_loop_rollout` scans it over the ticks of a command schedule.

A tick (thesis ch. 7's control loop at ``ctrl_dt`` = 4 ms): the controller reads the sensor
readings the last tick left (encoders, IMU: `sim.Readings`) and commands motor currents; an
optional horizontal push is held on the torso for the tick; the simulator runs its substeps with
those currents (`HexapodSim.step_one`: delay line, motor model, physics, new readings). The
rollout adds an optional residual policy in the loop (it reads the same readings and returns a
`walking.Residual` for the tick) and hands each tick's `Tick` to the caller's ``observe``, which
folds it into a running value and/or records per-tick outputs.

Every closed loop of the project runs through here: the environment step
(`envs.hexapod_env.HexapodEnv`, one tick per call, its rewards and observations), the tuning
objective (`training.objective`, the rollout folded into per-robot totals) and the evaluation
rollouts (`eval.walk`, the rollout recorded as time series for the battery's metrics). They
differ only in what they make of a tick. One robot per call: ``jax.vmap`` for a batch.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from hexapod_mjx.controllers import gait, walking
from hexapod_mjx.sim import HexapodSim, Readings, SimState, cast_floats

# A controller as the loop sees it: (its state, the readings) -> (new state, currents (18,) A, info).
Control = Callable[[Any, Readings], tuple[Any, jax.Array, Any]]
# A residual policy in the loop: (readings, its memory, gait phase (6,), command velocity (3,))
# -> (the tick's `walking.Residual`, its new memory).
Policy = Callable[[Readings, Any, jax.Array, jax.Array], tuple[walking.Residual, Any]]


class Tick(NamedTuple):
    """One robot's tick, as `closed_loop_rollout` hands it to ``observe``."""

    t: jax.Array  # the tick's index (0 = the first tick of the schedule)
    state: SimState  # the simulator after the tick (its readings are the next tick's input)
    controller: Any  # the controller's state after the tick
    current: jax.Array  # (18,) the commanded motor currents, A
    info: walking.TickInfo  # the controller's diagnostics


def walking_control(
    ctrl: walking.WalkingController, command: gait.GaitCommand, residual: walking.Residual | None = None
) -> Control:
    """The thesis walking controller (`walking.walking_step`: gait, inverse kinematics, body and
    joint control, ch. 6-7) for one tick's `command`, plus an optional residual."""

    def control(cstate: walking.WalkingState, r: Readings):
        meas = walking.Measurements(r.joint_angle, r.motor_angle, r.gyro, r.roll_pitch)
        return walking.walking_step(cstate, meas, command, ctrl, jnp, residual)

    return control


def with_push(sim: HexapodSim, state: SimState, push: jax.Array) -> SimState:
    """`state` with the force `push` (3,) N (world frame) applied at the torso's centre of mass
    (MuJoCo's ``xfrc_applied``) until it is changed: held for the ticks that set it."""
    xfrc = state.data.xfrc_applied.at[sim.torso_id, :3].set(push)
    return state.replace(data=state.data.replace(xfrc_applied=xfrc))


def closed_loop_tick(
    sim: HexapodSim, state: SimState, cstate: Any, control: Control, push: jax.Array | None = None
) -> tuple[SimState, Any, jax.Array, Any]:
    """One control period of one robot: ``control`` on ``state.readings``, the optional `push`
    on the torso, `HexapodSim.step_one` with the currents. Returns (simulator state, controller
    state (in the simulator's dtype, whatever ``jax_enable_x64`` promotes), currents, info)."""
    cstate, current, info = control(cstate, state.readings)
    cstate = cast_floats(cstate, sim.dtype)
    if push is not None:
        state = with_push(sim, state, push)
    return sim.step_one(state, current), cstate, current, info


def closed_loop_rollout(
    sim: HexapodSim,
    ctrl: walking.WalkingController,
    state: SimState,
    cstate: walking.WalkingState,
    commands: gait.GaitCommand,
    observe: Callable[[Any, Tick], tuple[Any, Any]],
    acc: Any = None,
    *,
    pushes: jax.Array | None = None,
    policy: Policy | None = None,
    memory: Any = None,
    start: Any = 0,
    checkpoint: bool = False,
) -> tuple[tuple[SimState, walking.WalkingState, Any, Any], Any]:
    """The walking controller `ctrl` in the loop with `sim` for one robot, one ``lax.scan`` over
    the ticks of `commands` (a `gait.GaitCommand` with a leading tick axis).

    Args:
      observe: ``(acc, tick) -> (acc, out)``: folds each `Tick` into the running value `acc`
        and returns the tick's recorded outputs (stacked over ticks; None records nothing).
      acc: the running value's start (any pytree, or None).
      pushes: (ticks, 3) force on the torso per tick (N, world frame; `with_push`), or None.
      policy: a residual `Policy` read every tick before the controller, or None; `memory` is
        its memory's start.
      start: the index of the first tick (for a schedule run in pieces; traced or not).
      checkpoint: rematerialize each tick in the backward pass (``jax.checkpoint``): gradients
        through long rollouts in memory proportional to the ticks, not to their intermediates.

    Returns ((simulator state, controller state, policy memory, acc) after the last tick,
    the recorded outputs with a leading tick axis).
    """

    def body(carry, inputs):
        state, cstate, memory, acc = carry
        t, command, push = inputs
        residual = None
        if policy is not None:
            residual, memory = policy(state.readings, memory, cstate.gait.phase, command.velocity)
        state, cstate, current, info = closed_loop_tick(
            sim, state, cstate, walking_control(ctrl, command, residual), push
        )
        acc, out = observe(acc, Tick(t, state, cstate, current, info))
        return (state, cstate, memory, acc), out

    if checkpoint:
        body = jax.checkpoint(body)
    ticks = commands.velocity.shape[0]
    carry = (state, cast_floats(cstate, sim.dtype), memory, acc)
    return jax.lax.scan(body, carry, (start + jnp.arange(ticks), commands, pushes))
