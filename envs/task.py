"""The locomotion task shared by every environment front end: settings, observations, rewards.

One definition, used by the functional JAX env (`hexapod_env.HexapodEnv`) and through it by the
gymnasium, vector and rsl-rl front ends:

* `TaskParams`: episode length, command ranges and resampling, pushes, residual action scales,
  termination thresholds; `RewardScales`: one scale per named reward term.
* `observations(...)`: ``{"state": what the robot senses, "privileged_state": state + what only
  the simulator knows}`` (asymmetric actor-critic).
* `reward_terms(...)`: the unscaled terms; the env multiplies by `RewardScales` and logs each.
* `fallen(...)`: termination (the time limit is truncation and lives in the wrappers).

Pure functions over arrays of one robot (jit/vmap-safe).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp

from hexapod_mjx.controllers import residual
from hexapod_mjx.model import START_JOINT_SPREAD
from hexapod_mjx.params import Validated, param

TASKS = ("residual", "plain")


@dataclass(frozen=True)
class RewardScales(Validated):
    """Weights of the reward terms (per control step; the sum of scaled terms is the reward)."""

    tracking_velocity: float = param(1.0, unit="-", source="chosen", why="exp(-|v_xy - v_cmd|^2 / sigma^2)")
    tracking_yaw_rate: float = param(0.5, unit="-", source="chosen", why="exp(-(w_z - w_cmd)^2 / sigma^2)")
    orientation: float = param(-5.0, unit="1/rad^2", source="chosen", why="roll^2 + pitch^2")
    height: float = param(-20.0, unit="1/m^2", source="chosen", why="(h - standing height)^2")
    electrical_power: float = param(
        -0.01,
        unit="1/W",
        source="chosen",
        why="electrical power drawn by the motors (`actuator.power_drawn`, the cost of transport's "
        "numerator): 0.01/W prices a constant residual current as the CoT does",
    )
    action_rate: float = param(-0.01, unit="-", source="chosen", why="|a_t - a_(t-1)|^2")
    action_magnitude: float = param(
        0.0,
        unit="-",
        source="chosen",
        why="|a_t|^2: on the residual task the price of leaving the base controller (0: off; "
        "`hexapod train` sets -0.02 so that the residual acts when a push calls for it)",
    )
    foot_slip: float = param(
        -1.0, unit="s^2/m^2", source="chosen", why="sum over feet on the ground |v_xy|^2"
    )
    joint_limits: float = param(-10.0, unit="1/rad", source="chosen", why="angle beyond the soft joint range")
    spring_limits: float = param(-10.0, unit="1/rad", source="chosen", why="deflection beyond its limit")
    alive: float = param(0.2, unit="-", source="chosen", why="per step not fallen")


@dataclass(frozen=True)
class TaskParams(Validated):
    """Settings of the locomotion task (defaults: the thesis robot walking on flat ground)."""

    task: str = param(
        "residual",
        unit="",
        choices=TASKS,
        source="chosen",
        why="residual: the thesis controller plus the action; plain: the action sets joint "
        "references tracked by the thesis joint controllers (no gait, no body control)",
    )
    episode_seconds: float = param(20.0, unit="s", lo=0.0, lo_open=True, source="chosen", why="time limit")
    vx_range: tuple[float, float] = param(
        (0.0, 0.15), unit="m/s", lo=-0.5, hi=0.5, source="chosen", why="forward command range"
    )
    vy_range: tuple[float, float] = param(
        (-0.08, 0.08), unit="m/s", lo=-0.5, hi=0.5, source="chosen", why="lateral command range"
    )
    yaw_rate_range: tuple[float, float] = param(
        (-0.3, 0.3), unit="rad/s", lo=-2.0, hi=2.0, source="chosen", why="turning command range"
    )
    command_seconds: float = param(
        5.0, unit="s", lo=0.0, lo_open=True, source="chosen", why="the command is resampled this often"
    )
    push_interval: tuple[float, float] = param(
        (3.0, 6.0), unit="s", lo=0.0, lo_open=True, source="chosen", why="time between pushes, uniform"
    )
    push_force: float = param(
        0.0,
        unit="N",
        lo=0.0,
        hi=500.0,
        source="chosen",
        why="largest horizontal push on the torso (magnitude uniform in [0, this]); 0: no pushes",
    )
    push_seconds: float = param(0.1, unit="s", lo=0.0, lo_open=True, source="chosen", why="push duration")
    foot_offset_scale: float = param(
        residual.DEFAULT_SCALES.foot_offset,
        unit="m",
        lo=0.0,
        source="chosen",
        why="residual foot-target offset at |action| = 1 (`residual.ResidualScales`: 40 % of the "
        "tuned gait's 0.10 m stroke)",
    )
    current_scale: float = param(
        residual.DEFAULT_SCALES.current,
        unit="A",
        lo=0.0,
        source="chosen",
        why="residual current at |action| = 1 (`residual.ResidualScales`: 10 % of the 5 A limit)",
    )
    gate_tilt: tuple[float, float] = residual.gate_band_param(
        "gate_tilt",
        why="residual task: (on, full) sensed tilt max(|roll|, |pitch|) over which the action's "
        "share rises from 0 to 1 (`residual.disturbance_gate`); (0, 0) with gate_rate (0, 0): no gate",
    )
    gate_rate: tuple[float, float] = residual.gate_band_param(
        "gate_rate", why="residual task: (on, full) sensed tilt rate max(|gyro x|, |gyro y|), likewise"
    )
    joint_scale: float = param(
        0.5, unit="rad", lo=0.0, lo_open=True, source="chosen", why="plain task: joint reference offset at 1"
    )
    randomize: bool = param(
        True, unit="", choices=(False, True), source="chosen", why="domain randomization at every reset"
    )
    joint_noise: float = param(
        START_JOINT_SPREAD,
        unit="rad",
        lo=0.0,
        hi=0.3,
        source="chosen",
        why="initial joint and motor angle spread (`model.start_pose`)",
    )
    fall_height_fraction: float = param(
        0.6, unit="-", lo=0.0, hi=1.0, source="chosen", why="fallen below this fraction of standing height"
    )
    fall_tilt: float = param(0.5, unit="rad", lo=0.0, hi=3.2, lo_open=True, source="chosen", why="fallen")
    velocity_sigma: float = param(0.05, unit="m/s", lo=0.0, lo_open=True, source="chosen", why="tracking")
    yaw_rate_sigma: float = param(0.2, unit="rad/s", lo=0.0, lo_open=True, source="chosen", why="tracking")
    joint_soft_margin: float = param(
        0.1, unit="rad", lo=0.0, source="chosen", why="soft joint range: the hard range less this margin"
    )
    spring_deflection_limit: float = param(
        0.2, unit="rad", lo=0.0, lo_open=True, source="chosen", why="spring deflection counted as a limit"
    )
    rewards: RewardScales = dataclasses.field(default_factory=RewardScales)

    def _check_relations(self) -> None:
        for name in ("vx_range", "vy_range", "yaw_rate_range", "push_interval"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"TaskParams.{name} = {(lo, hi)!r}; allowed: low <= high")
        for name in residual.GATE_BANDS:
            residual.check_gate_band(f"TaskParams.{name}", getattr(self, name))
        if self.task != "residual" and self.gated:
            raise ValueError(
                f"TaskParams.gate_tilt = {self.gate_tilt!r}, gate_rate = {self.gate_rate!r} with task "
                f"{self.task!r}; allowed: a gate on the residual task only ((0, 0) otherwise)"
            )

    @property
    def action_size(self) -> int:
        """36 for the residual task (18 foot-offset + 18 current channels), 18 for the plain one."""
        return 36 if self.task == "residual" else 18

    @property
    def gated(self) -> bool:
        """Whether `residual.disturbance_gate` can hold the action back (a band other than (0, 0))."""
        return (tuple(self.gate_tilt), tuple(self.gate_rate)) != (residual.NO_GATE, residual.NO_GATE)

    def residual_scales(self, gain: float = 1.0) -> residual.ResidualScales:
        """The residual action scales and gate of this task (`residual.ResidualScales`), at `gain`."""
        return residual.ResidualScales(
            self.foot_offset_scale, self.current_scale, gain, tuple(self.gate_tilt), tuple(self.gate_rate)
        )


def rotate_to_body(vector_world: jax.Array, yaw: jax.Array, xp: Any = jnp) -> jax.Array:
    """A world-frame horizontal vector (..., 2) in the heading frame of a robot with this yaw
    (the one heading rotation of the toolkit: the env's observations, the evaluation metrics)."""
    c, s = xp.cos(yaw), xp.sin(yaw)
    x, y = vector_world[..., 0], vector_world[..., 1]
    return xp.stack([c * x + s * y, -s * x + c * y], axis=-1)


def observations(
    *,
    gyro: jax.Array,
    roll_pitch: jax.Array,
    joint: jax.Array,
    motor: jax.Array,
    joint_rate: jax.Array,
    motor_rate: jax.Array,
    gait_phase: jax.Array,
    command: jax.Array,
    last_action: jax.Array,
    base_velocity: jax.Array,
    base_angular_velocity: jax.Array,
    height: jax.Array,
    foot_contact: jax.Array,
    spring_deflection: jax.Array,
    physics: jax.Array,
    push_force: jax.Array,
) -> dict[str, jax.Array]:
    """The observation dict of one robot (flat float vectors).

    ``state`` (sensed, `residual.sensed_observation`; what the runtime feeds the policy): gyro (3),
    roll and pitch (2), joint and motor encoder angles relative to the home pose (18 + 18), their
    rates (18 + 18), gait phase sin/cos (2), command (vx, vy, yaw rate) (3), last action.
    ``privileged_state``: the state plus body-frame base velocity (3) and angular velocity (3),
    torso height (1), true foot contacts (6), spring deflections (18), the randomized physical
    parameters (`randomize.variation_features`) and the push force on the torso (3).
    """
    state = residual.sensed_observation(
        gyro=gyro,
        roll_pitch=roll_pitch,
        joint=joint,
        motor=motor,
        joint_rate=joint_rate,
        motor_rate=motor_rate,
        gait_phase=gait_phase,
        command=command,
        last_action=last_action,
        xp=jnp,
    )
    privileged = jnp.concatenate(
        [
            state,
            base_velocity,
            base_angular_velocity,
            height[None],
            foot_contact,
            spring_deflection,
            physics,
            push_force,
        ]
    )
    return {"state": state, "privileged_state": privileged}


def reward_terms(
    task: TaskParams,
    *,
    velocity_body: jax.Array,
    yaw_rate: jax.Array,
    command: jax.Array,
    roll_pitch: jax.Array,
    height: jax.Array,
    standing_height: float,
    electrical_power: jax.Array,
    action: jax.Array,
    last_action: jax.Array,
    foot_velocity: jax.Array,
    foot_contact: jax.Array,
    joint_angle: jax.Array,
    joint_range: jax.Array,
    spring_deflection: jax.Array,
    fallen: jax.Array,
) -> dict[str, jax.Array]:
    """The unscaled reward terms of one step, keyed as `RewardScales`' fields.

    Args (keyword): velocity_body (2,) and yaw_rate () of the torso in its heading frame;
    command (3,); roll_pitch (2,); height (); electrical_power () drawn by the motors (W,
    `actuator.power_drawn`); action, last_action; foot_velocity (6, 2) horizontal;
    foot_contact (6,) in {0, 1};
    joint_angle (18,) kinematic; joint_range (18, 2) hard limits; spring_deflection (18,);
    fallen () bool.
    """
    velocity_error = jnp.sum((velocity_body - command[:2]) ** 2)
    lo = joint_range[:, 0] + task.joint_soft_margin
    hi = joint_range[:, 1] - task.joint_soft_margin
    return {
        "tracking_velocity": jnp.exp(-velocity_error / task.velocity_sigma**2),
        "tracking_yaw_rate": jnp.exp(-((yaw_rate - command[2]) ** 2) / task.yaw_rate_sigma**2),
        "orientation": jnp.sum(roll_pitch**2),
        "height": (height - standing_height) ** 2,
        "electrical_power": electrical_power,
        "action_rate": jnp.sum((action - last_action) ** 2),
        "action_magnitude": jnp.sum(action**2),
        "foot_slip": jnp.sum(foot_contact * jnp.sum(foot_velocity**2, axis=-1)),
        "joint_limits": jnp.sum(jax.nn.relu(lo - joint_angle) + jax.nn.relu(joint_angle - hi)),
        "spring_limits": jnp.sum(jax.nn.relu(jnp.abs(spring_deflection) - task.spring_deflection_limit)),
        "alive": 1.0 - fallen.astype(height.dtype),
    }


def scaled_reward(
    terms: dict[str, jax.Array], scales: RewardScales
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """(sum of scale * term, {name: scale * term}) over the terms of `reward_terms`."""
    scaled = {name: getattr(scales, name) * value for name, value in terms.items()}
    return sum(scaled.values()), scaled


def fallen(
    height: jax.Array, roll_pitch: jax.Array, standing_height: float, task: TaskParams, xp: Any = jnp
) -> jax.Array:
    """Termination: torso below `fall_height_fraction` of the standing height or tilted past
    `fall_tilt` in roll or pitch; height (...), roll_pitch (..., 2) -> (...). The one fall
    criterion of the toolkit: the environments and the evaluation (`hexapod_mjx.eval`) use it."""
    low = height < task.fall_height_fraction * standing_height
    return low | xp.any(xp.abs(roll_pitch) > task.fall_tilt, axis=-1)


def sample_command(rng: jax.Array, task: TaskParams, dtype: Any = jnp.float32) -> jax.Array:
    """A command (vx, vy, yaw rate), each uniform in its range."""
    lo = jnp.asarray([task.vx_range[0], task.vy_range[0], task.yaw_rate_range[0]], dtype)
    hi = jnp.asarray([task.vx_range[1], task.vy_range[1], task.yaw_rate_range[1]], dtype)
    return jax.random.uniform(rng, (3,), dtype, minval=lo, maxval=hi)
