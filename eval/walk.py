"""Closed-loop walking rollouts of the thesis controller in MJX, and their metrics (Figs. 7.7-7.8).

`walk_rollout` runs a batch of robots from randomized initial conditions under
`controllers.walking` for a command schedule, in one jitted `lax.scan`, and returns the
metrics the thesis reports (speed, roll and pitch, falls) with the time series for plots.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hexapod_mjx.controllers import gait, walking
from hexapod_mjx.envs.randomize import random_pose
from hexapod_mjx.sim import HexapodSim, roll_pitch_from_quat

FALL_HEIGHT_FRACTION = 0.6  # torso below 60 % of the standing height: fallen
FALL_TILT = 0.5  # rad roll or pitch: fallen


@dataclasses.dataclass(frozen=True)
class Segment:
    """A piece of the command schedule: from `start` seconds on, walk with this command."""

    start: float
    vx: float = 0.0
    vy: float = 0.0
    yaw_rate: float = 0.0
    pattern: str | None = None


class WalkSeries(NamedTuple):
    """Per-tick time series, (ticks, batch, ...)."""

    base: Any  # torso position and quaternion (7,)
    joint_error: Any  # q_ref - q, dynamic angles (18,)
    height_estimate: Any  # ()
    saturated: Any  # (18,) a current limit bound the joint's command (bool)


def command_schedule(
    ctrl: walking.WalkingController, segments: list[Segment], ticks: int
) -> gait.GaitCommand:
    """The per-tick gait command arrays (ticks, ...) of a schedule of segments."""
    dt = ctrl.robot.sim.ctrl_dt
    t = np.arange(ticks) * dt
    starts = np.array([s.start for s in segments])
    if starts[0] > 0 or np.any(np.diff(starts) <= 0):
        raise ValueError("segments: start times must begin at 0 s and increase")
    index = np.searchsorted(starts, t, side="right") - 1
    commands = [gait.gait_command(ctrl.gait, s.vx, s.vy, s.yaw_rate, s.pattern) for s in segments]
    return gait.GaitCommand(
        *(np.stack([getattr(commands[i], f) for i in index]) for f in gait.GaitCommand._fields)
    )


def walk_rollouts(
    ctrl: walking.WalkingController,
    schedules: list[list[Segment]],
    seconds: float,
    batch: int,
    seed: int = 0,
    sim: HexapodSim | None = None,
) -> tuple[list[dict], WalkSeries]:
    """Runs `batch` robots per command schedule, all schedules in one batch of
    ``batch * len(schedules)``; returns the metrics of each schedule and the whole series
    (robots of schedule i at ``i * batch : (i + 1) * batch``). See `walk_metrics` for the keys."""
    if not schedules:
        raise ValueError("schedules: allowed: a non-empty list of segment lists")
    sim = sim or HexapodSim(ctrl.robot)
    ticks = int(round(seconds / ctrl.robot.sim.ctrl_dt))
    per = [command_schedule(ctrl, segments, ticks) for segments in schedules]
    commands = jax.tree_util.tree_map(
        lambda *c: jnp.asarray(np.concatenate([np.repeat(x[:, None], batch, axis=1) for x in c], axis=1)),
        *per,
    )
    total = batch * len(schedules)
    rng = jax.random.PRNGKey(seed)
    keys = jax.random.split(jax.random.fold_in(rng, 1), total)
    qpos = jax.vmap(lambda k: random_pose(k, sim))(keys)  # random heading, joints +-0.02 rad
    state = sim.reset(rng, total, qpos=qpos)
    cstate = jax.vmap(lambda _: walking.init_walking(ctrl, jnp))(jnp.arange(total))
    series = closed_loop_scan(sim, ctrl, state, cstate, commands)
    series = jax.tree_util.tree_map(np.asarray, series)
    metrics = [
        walk_metrics(
            ctrl, segments, jax.tree_util.tree_map(lambda x, i=i: x[:, i * batch : (i + 1) * batch], series)
        )
        for i, segments in enumerate(schedules)
    ]
    return metrics, series


def walk_rollout(
    ctrl: walking.WalkingController,
    segments: list[Segment],
    seconds: float,
    batch: int,
    seed: int = 0,
    sim: HexapodSim | None = None,
) -> tuple[dict, WalkSeries]:
    """Runs the walking controller on one schedule; returns (metrics, series)."""
    metrics, series = walk_rollouts(ctrl, [segments], seconds, batch, seed, sim)
    return metrics[0], series


def closed_loop_scan(sim: HexapodSim, ctrl: walking.WalkingController, state, cstate, commands) -> WalkSeries:
    """The controller in the loop with the simulator, one jitted `lax.scan` over the ticks.

    Args:
      sim: the simulator. ctrl: the controller (closed over; its fields may be JAX tracers).
      state: `SimState` (batch). cstate: batched `WalkingState`. commands: `GaitCommand` with
        leading axes (ticks, batch).
    """
    tick = jax.vmap(lambda s, m, c: walking.walking_step(s, m, c, ctrl, jnp))

    @jax.jit
    def run(state, cstate, commands):
        def body(carry, command):
            state, cstate = carry
            r = state.readings
            meas = walking.Measurements(r.joint_angle, r.motor_angle, r.gyro, r.roll_pitch)
            cstate, current, info = tick(cstate, meas, command)
            state = sim.step(state, current)
            out = WalkSeries(
                base=state.data.qpos[:, :7],
                joint_error=(info.q_ref - info.q).reshape(-1, 18),
                height_estimate=info.height,
                saturated=state.readings.current_saturated | state.diverged[:, None],
            )
            return (state, cstate), out

        return jax.lax.scan(body, (state, cstate), commands)[1]

    return run(state, cstate, commands)


def walk_metrics(ctrl: walking.WalkingController, segments: list[Segment], series: WalkSeries) -> dict:
    """Speed, roll/pitch statistics after the first gait cycle, yaw rate and falls.

    ``speed_mps`` is the straight-line distance over the time after the first cycle;
    ``velocity_body_mps`` the mean (vx, vy) in the robot's own, yawing frame (the commanded
    direction), both over the robots that did not fall.
    """
    dt = ctrl.robot.sim.ctrl_dt
    skip = int(round(ctrl.gait.cycle_time / dt))
    base = series.base
    roll_pitch = np.asarray(roll_pitch_from_quat(jnp.asarray(base[..., 3:7])))
    fallen = (base[..., 2] < FALL_HEIGHT_FRACTION * ctrl.robot.pose.standing_height) | (
        np.abs(roll_pitch).max(axis=-1) > FALL_TILT
    )
    falls = fallen.any(axis=0)
    ok = ~falls
    w, x, y, z = (base[..., i] for i in range(3, 7))
    yaw = np.unwrap(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y**2 + z**2)), axis=0)
    duration = (base.shape[0] - skip) * dt
    travel = base[-1, :, :2] - base[skip, :, :2]
    speed = np.linalg.norm(travel, axis=-1) / duration
    yaw_rate = (yaw[-1] - yaw[skip]) / duration
    # Mean velocity in the (yawing) body frame: the walking direction the command asked for.
    v_world = np.diff(base[skip:, :, :2], axis=0) / dt
    c, s = np.cos(yaw[skip + 1 :]), np.sin(yaw[skip + 1 :])
    v_body = np.stack(
        [c * v_world[..., 0] + s * v_world[..., 1], -s * v_world[..., 0] + c * v_world[..., 1]], -1
    )
    v_body = v_body.mean(axis=0)  # (batch, 2)
    rp = roll_pitch[skip:]
    sel = rp[:, ok] if ok.any() else rp
    return {
        "batch": int(base.shape[1]),
        "seconds": float(base.shape[0] * dt),
        "dtype": str(base.dtype),
        "falls": int(falls.sum()),
        "speed_mps": float(speed[ok].mean()) if ok.any() else 0.0,
        "speed_min_mps": float(speed[ok].min()) if ok.any() else 0.0,
        "yaw_rate_radps": float(yaw_rate[ok].mean()) if ok.any() else 0.0,
        "velocity_body_mps": [float(v) for v in v_body[ok].mean(axis=0)] if ok.any() else [0.0, 0.0],
        "roll_max_abs": float(np.abs(sel[..., 0]).max()),
        "pitch_max_abs": float(np.abs(sel[..., 1]).max()),
        "roll_rms": float(np.sqrt(np.mean(sel[..., 0] ** 2))),
        "pitch_rms": float(np.sqrt(np.mean(sel[..., 1] ** 2))),
        "height_mean": float(base[skip:, ok, 2].mean()) if ok.any() else 0.0,
        "joint_error_mae": float(np.abs(series.joint_error[skip:, ok]).mean()) if ok.any() else float("nan"),
        "saturated_fraction": float(series.saturated[skip:].any(axis=-1).mean()),
        "segments": [dataclasses.asdict(s) for s in segments],
    }
