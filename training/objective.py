"""The gait-tuning objective: closed-loop MJX rollouts of candidate parameter sets, scored.

Each robot runs the thesis controller (`controllers.walking`) with one candidate `GaitValues`
and walks straight ahead at the candidate's own command v = R / (beta t_c) on randomized
physics (`envs.randomize`: friction, masses, COM, spring stiffness, k_t, delay, sensor noise).
After ``settle_seconds`` the rollout accumulates, per robot:

* ``speed``: mean forward velocity in the robot's own (yawing) frame, m/s
* ``tracking``: distance of the mean body velocity (forward, lateral) from the command, m/s
* ``cost_of_transport``: `actuator.cost_of_transport` of the mean electrical power drawn
  (`actuator.power_drawn`: I (R I + k_e n phi') of the 18 motors, copper loss included, no
  regeneration) and the speed of progress (`actuator.speed_of_progress`: the straight-line
  distance over the scored time, as the evaluation measures it; taken as at least
  ``min_speed``, so a robot that stands scores badly, not infinitely)
* ``roll_rms``, ``pitch_rms``, ``tilt_max``: body attitude (true, from the simulator)
* ``saturated_fraction``: the fraction of scored ticks on which a current limit bound any of the
  18 motor commands (the amplifier's limit, thesis 7.1.3; as `hexapod walk` reports it)
* ``fallen``: the termination criterion of the environments (`envs.task.fallen`), or diverged
  physics. A fallen robot stops accumulating distance: falls cost speed too.

``loss = - w_speed speed + w_shortfall max(0, speed_target - speed) + w_cot CoT + w_tilt (roll_rms +
pitch_rms) + w_excess max(0, tilt_max - tilt_limit) + w_saturation max(0, saturated_fraction -
saturation_limit) + w_fall fallen + w_tracking tracking`` (minimized), mean over a candidate's
robots. The shortfall and saturation terms are off (weight 0) in the default weights; they turn
the objective into "cheapest walk at or above a speed, inside the current limit". Everything is
differentiable except the fall indicator and the saturation fraction. `rollout_totals` runs the closed loop
(`envs.closed_loop.closed_loop_rollout`) over windows of
``window_seconds``; with ``truncate`` the simulator and controller state is passed through
``stop_gradient`` between windows (truncated backpropagation through time), so a gradient only
flows back one window, and every tick is rematerialized (`jax.checkpoint`) to bound memory.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from hexapod_mjx import actuator
from hexapod_mjx.controllers import gait, walking
from hexapod_mjx.envs import closed_loop
from hexapod_mjx.envs import task as task_lib
from hexapod_mjx.envs.randomize import RandomizationParams, random_pose, sample_variation
from hexapod_mjx.params import Validated, param
from hexapod_mjx.sim import HexapodSim, SimState, cast_floats, roll_pitch_from_quat, yaw_from_quat
from hexapod_mjx.training.tunable import TuningSpace

COMPONENTS = (
    "speed",
    "tracking",
    "cost_of_transport",
    "roll_rms",
    "pitch_rms",
    "tilt_max",
    "saturated_fraction",
    "fallen",
)


@dataclass(frozen=True)
class ObjectiveWeights(Validated):
    """Weights of the loss terms (module docstring); 0 switches a term off."""

    speed: float = param(10.0, unit="s/m", lo=0.0, source="chosen", why="reward per m/s forward")
    cost_of_transport: float = param(
        0.2, unit="-", lo=0.0, source="chosen", why="per unit CoT (the default gait's is ~4-5)"
    )
    tilt_rms: float = param(20.0, unit="1/rad", lo=0.0, source="chosen", why="per rad of roll + pitch RMS")
    tilt_excess: float = param(
        1000.0,
        unit="1/rad",
        lo=0.0,
        source="chosen",
        why="per rad of peak tilt above tilt_limit: the default gait's objective; at 100 (limit "
        "0.035 rad) CMA-ES trades tilt for speed (checkpoints/tuned_gait_fast.json)",
    )
    tilt_limit: float = param(
        0.03,
        unit="rad",
        lo=0.0,
        lo_open=True,
        source="thesis 7.3",
        why="margin under the thesis's 0.05 rad roll/pitch band, so held-out robots stay inside it",
    )
    fall: float = param(5.0, unit="-", lo=0.0, source="chosen", why="per fallen robot")
    tracking: float = param(5.0, unit="s/m", lo=0.0, source="chosen", why="per m/s of velocity error")
    speed_shortfall: float = param(
        0.0, unit="s/m", lo=0.0, source="chosen", why="per m/s of speed below speed_target (0: off)"
    )
    speed_target: float = param(
        0.0, unit="m/s", lo=0.0, hi=2.0, source="chosen", why="the speed below which speed_shortfall counts"
    )
    saturation: float = param(
        0.0,
        unit="-",
        lo=0.0,
        source="chosen",
        why="per unit of the fraction of ticks with a current limit binding above saturation_limit (0: off)",
    )
    saturation_limit: float = param(
        0.01,
        unit="-",
        lo=0.0,
        hi=1.0,
        source="chosen",
        why="margin under the 2 % of ticks issue 26 allows, so held-out robots stay inside it",
    )


@dataclass(frozen=True)
class RolloutConfig(Validated):
    """Length, randomization and truncation of the tuning rollouts."""

    seconds: float = param(4.0, unit="s", lo=0.1, hi=60.0, source="chosen", why="rollout length")
    settle_seconds: float = param(
        1.0, unit="s", lo=0.0, hi=30.0, source="chosen", why="start-up (command ramp, pose) not scored"
    )
    window_seconds: float = param(
        0.5,
        unit="s",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="scan window; with truncation the gradient horizon (one gait cycle-ish)",
    )
    min_speed: float = param(
        0.02, unit="m/s", lo=0.0, lo_open=True, source="chosen", why="floor of the CoT's distance"
    )
    randomize: bool = param(
        True, unit="", choices=(False, True), source="chosen", why="randomized physics (envs.randomize)"
    )

    def windows(self, dt: float) -> tuple[int, int]:
        """(ticks per scan window, windows) at control period `dt`: the rollout steps whole
        windows, ``seconds`` rounded up to the next one."""
        window = max(1, int(round(self.window_seconds / dt)))
        return window, -(-int(round(self.seconds / dt)) // window)

    def _check_relations(self) -> None:
        if self.settle_seconds >= self.seconds:
            raise ValueError(
                f"RolloutConfig.settle_seconds = {self.settle_seconds} s; allowed: < seconds "
                f"= {self.seconds} s"
            )


@struct.dataclass
class Totals:
    """Per-robot sums over the scored part of a rollout."""

    distance: jax.Array  # forward, body frame, m
    lateral: jax.Array  # m
    displacement: jax.Array  # (2,) horizontal, world frame, m
    energy: jax.Array  # J
    tilt_sq: jax.Array  # (2,) sum of roll^2, pitch^2 over scored ticks
    tilt_max: jax.Array  # rad
    saturated: jax.Array  # scored ticks with a current limit binding
    fallen: jax.Array  # bool
    ticks: jax.Array  # scored ticks


def initial_states(sim: HexapodSim, key: jax.Array, robots: int, randomize: bool = True) -> SimState:
    """`robots` robots at rest with random headings and, if `randomize`, randomized physics."""
    k_var, k_pose, k_reset = jax.random.split(key, 3)
    if randomize:
        ranges = RandomizationParams()
        variation = jax.vmap(lambda k: sample_variation(k, sim, ranges))(jax.random.split(k_var, robots))
    else:
        variation = None
    qpos = jax.vmap(lambda k: random_pose(k, sim))(jax.random.split(k_pose, robots))
    return sim.reset(k_reset, robots, variation=variation, qpos=qpos)


def rollout_totals(
    sim: HexapodSim,
    space: TuningSpace,
    config: RolloutConfig,
    u: jax.Array,
    state: SimState,
    truncate: bool = False,
) -> tuple[Totals, jax.Array]:
    """One robot (unbatched; vmap for a batch): candidate u (dim,) from `state`.

    Returns the `Totals` and the commanded speed."""
    values = space.from_unconstrained(u)
    ctrl = space.controller(values)
    v_cmd = space.speed(values)
    dt = sim.params.sim.ctrl_dt
    dtype = sim.dtype
    zero = jnp.zeros((), dtype)
    command = gait.GaitCommand(
        velocity=jnp.stack([v_cmd, zero, zero]).astype(dtype),
        phases=ctrl.gait.phase_offsets(jnp),
        duty_factor=jnp.asarray(ctrl.gait.duty_factor),
    )
    cstate = cast_floats(walking.init_walking(ctrl, jnp), dtype)  # whatever x64 promotes
    window, windows = config.windows(dt)
    settle = int(round(config.settle_seconds / dt))
    standing = sim.params.pose.standing_height
    task = task_lib.TaskParams()
    act = sim.params.actuator
    commands = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (window, *jnp.shape(x))), command)

    def fold(acc: Totals, tick: closed_loop.Tick):
        t, state = tick.t, tick.state
        qpos, qvel = state.data.qpos, state.data.qvel
        rp = roll_pitch_from_quat(qpos[3:7])
        yaw = yaw_from_quat(qpos[3:7])
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        forward, lateral = c * qvel[0] + s * qvel[1], -s * qvel[0] + c * qvel[1]
        power = actuator.power_drawn(state.readings.motor_current, qvel[sim.rotor_dof], act, jnp)
        fell = task_lib.fallen(qpos[2], rp, standing, task) | state.diverged
        w = ((t >= settle) & ~acc.fallen).astype(dtype)
        acc = Totals(
            distance=acc.distance + w * forward * dt,
            lateral=acc.lateral + w * lateral * dt,
            displacement=acc.displacement + w * qvel[:2] * dt,
            energy=acc.energy + w * power * dt,
            tilt_sq=acc.tilt_sq + w * rp**2,
            tilt_max=jnp.maximum(acc.tilt_max, w * jnp.max(jnp.abs(rp))),
            saturated=acc.saturated + w * jnp.any(state.readings.current_saturated).astype(dtype),
            fallen=acc.fallen | ((t >= settle) & fell),
            ticks=acc.ticks + (t >= settle).astype(dtype),
        )
        return acc, None

    def run_window(carry, start):
        state, cstate, acc = carry
        if truncate:
            state, cstate = jax.lax.stop_gradient((state, cstate))
        (state, cstate, _, acc), _ = closed_loop.closed_loop_rollout(
            sim, ctrl, state, cstate, commands, fold, acc, start=start, checkpoint=True
        )
        return (state, cstate, acc), None

    acc0 = Totals(
        zero, zero, jnp.zeros(2, dtype), zero, jnp.zeros(2, dtype), zero, zero, jnp.zeros((), bool), zero
    )
    (_, _, acc), _ = jax.lax.scan(run_window, (state, cstate, acc0), jnp.arange(windows) * window)
    return acc, v_cmd


def components(totals: Totals, v_cmd: jax.Array, mass: float, config: RolloutConfig, dt: float) -> dict:
    """The reported terms (module docstring) of one or many robots' `Totals`."""
    duration = jnp.maximum(totals.ticks, 1.0) * dt
    speed = totals.distance / duration
    lateral = totals.lateral / duration
    eps = 1e-12
    rms = jnp.sqrt(totals.tilt_sq / jnp.maximum(totals.ticks, 1.0)[..., None] + eps)
    return {
        "speed": speed,
        "tracking": jnp.sqrt((speed - v_cmd) ** 2 + lateral**2 + eps),
        "cost_of_transport": actuator.cost_of_transport(
            totals.energy / duration,
            mass,
            actuator.speed_of_progress(totals.displacement, duration, jnp, eps),
            jnp,
            speed_floor=config.min_speed,
        ),
        "roll_rms": rms[..., 0],
        "pitch_rms": rms[..., 1],
        "tilt_max": totals.tilt_max,
        "saturated_fraction": totals.saturated / jnp.maximum(totals.ticks, 1.0),
        "fallen": totals.fallen.astype(speed.dtype),
        "speed_command": v_cmd,
    }


def loss(terms: dict, weights: ObjectiveWeights) -> jax.Array:
    """The minimized objective of each robot (module docstring); non-finite -> +inf."""
    w = weights
    value = (
        -w.speed * terms["speed"]
        + w.speed_shortfall * jnp.maximum(w.speed_target - terms["speed"], 0.0)
        + w.cost_of_transport * terms["cost_of_transport"]
        + w.tilt_rms * (terms["roll_rms"] + terms["pitch_rms"])
        + w.tilt_excess * jnp.maximum(terms["tilt_max"] - w.tilt_limit, 0.0)
        + w.saturation * jnp.maximum(terms["saturated_fraction"] - w.saturation_limit, 0.0)
        + w.fall * terms["fallen"]
        + w.tracking * terms["tracking"]
    )
    return jnp.where(jnp.isfinite(value), value, jnp.inf)


class Objective:
    """Scores candidate parameter vectors by batched rollouts (population x seeds robots).

    Args:
      sim: the simulator (its dtype is the rollout dtype). space: the tuned parameters.
      weights: loss weights. config: rollout settings.
    """

    def __init__(
        self,
        sim: HexapodSim,
        space: TuningSpace,
        weights: ObjectiveWeights | None = None,
        config: RolloutConfig | None = None,
    ):
        self.sim, self.space = sim, space
        self.weights = weights or ObjectiveWeights()
        self.config = config or RolloutConfig()
        self.mass = sim.params.total_mass
        self.dt = sim.params.sim.ctrl_dt

    def robot_terms(self, u: jax.Array, state: SimState, truncate: bool = False) -> dict:
        """Terms and loss of a batch of robots: u (robots, dim), state batched (robots)."""
        totals, v_cmd = jax.vmap(
            lambda ui, si: rollout_totals(self.sim, self.space, self.config, ui, si, truncate)
        )(u, state)
        terms = components(totals, v_cmd, self.mass, self.config, self.dt)
        terms["loss"] = loss(terms, self.weights)
        return terms

    def evaluate(self, candidates: jax.Array, state: SimState, sharding: Any = None) -> dict:
        """Every candidate (pop, dim) on every robot start of `state` (seeds): common random
        numbers, robot p * seeds + s runs candidate p from start s. Returns each term's
        candidate mean (pop,) plus ``loss_per_robot`` (pop, seeds). `sharding` (a
        ``jax.sharding.NamedSharding`` of the robot axis) spreads the robots over devices."""
        pop = candidates.shape[0]
        seeds = state.diverged.shape[0]
        u = jnp.repeat(candidates, seeds, axis=0)
        tiled = jax.tree_util.tree_map(lambda x: jnp.tile(x, (pop,) + (1,) * (x.ndim - 1)), state)
        if sharding is not None:
            u, tiled = jax.lax.with_sharding_constraint((u, tiled), sharding)
        terms = self.robot_terms(u, tiled)
        per_robot = jax.tree_util.tree_map(lambda x: x.reshape(pop, seeds), terms)
        out = {k: v.mean(axis=1) for k, v in per_robot.items()}
        out["loss_per_robot"] = per_robot["loss"]
        return out

    def mean_loss(self, u: jax.Array, state: SimState, truncate: bool = True) -> tuple[jax.Array, dict]:
        """One candidate u (dim,) on every robot start of `state`: (mean loss, mean terms).

        Differentiable in u (`jax.grad` with ``has_aux=True``); the fall indicator has no
        gradient; ``truncate`` cuts it to one window (module docstring)."""
        seeds = state.diverged.shape[0]
        terms = self.robot_terms(jnp.broadcast_to(u, (seeds, u.shape[0])), state, truncate)
        means = {k: v.mean() for k, v in terms.items()}
        return means["loss"], means
