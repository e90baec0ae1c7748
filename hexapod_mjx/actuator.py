"""The motor and amplifier model of one SEA joint: commanded current to joint-side motor torque.

Written once against an array namespace ``xp`` (numpy for the runtime, jax.numpy for training).
The amplifier saturates the current at +-current_limit (thesis 7.1.3, Fig. 7.6), and the
back-EMF bounds it further along the motor's speed-torque line: with supply voltage V, terminal
resistance R and k_e = k_t = V / omega_no_load, the current that can flow at shaft speed omega is
(V - k_e omega) / R at most and (-V - k_e omega) / R at least, so the torque falls linearly to
zero at the 4300 rpm no-load speed (ch. 3). The joint-side torque is eta * n * k_t * I
(eq. 7.7 inverted, with gear efficiency eta). Saturation is reported, never silent.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from hexapod_mjx.constants import GRAVITY, STANDING_SPEED
from hexapod_mjx.params import ActuatorParams


class MotorOutput(NamedTuple):
    """Result of `motor_torque`.

    Attributes:
      torque: joint-side motor torque tau_m (N m), same shape as the command.
      current: the current that actually flows (A), after the limits.
      saturated: True where the command exceeded a limit.
    """

    torque: Any
    current: Any
    saturated: Any


def current_bounds(motor_velocity: Any, act: ActuatorParams, xp: Any = np) -> tuple[Any, Any]:
    """Lower and upper current reachable at joint-side motor velocity phi' (A).

    Args:
      motor_velocity: phi' (rad/s, joint side); the shaft turns n times faster.
      act: actuator parameters.
      xp: array namespace.
    """
    shaft_speed = act.gear_ratio * motor_velocity
    back_emf = act.torque_constant * shaft_speed
    upper = xp.minimum(act.current_limit, (act.supply_voltage - back_emf) / act.terminal_resistance)
    lower = xp.maximum(-act.current_limit, (-act.supply_voltage - back_emf) / act.terminal_resistance)
    return lower, upper


def motor_torque(current: Any, motor_velocity: Any, act: ActuatorParams, xp: Any = np) -> MotorOutput:
    """Joint-side torque for a commanded current (eq. 7.7 inverted, with the limits above).

    Args:
      current: commanded motor current (A), any shape.
      motor_velocity: phi' (rad/s, joint side), broadcastable to `current`.
      act: actuator parameters.
      xp: array namespace.
    """
    lower, upper = current_bounds(motor_velocity, act, xp)
    applied = xp.minimum(xp.maximum(current, lower), upper)
    torque = act.gear_efficiency * act.gear_ratio * act.torque_constant * applied
    return MotorOutput(torque=torque, current=applied, saturated=(current > upper) | (current < lower))


def current_for_torque(torque: Any, act: ActuatorParams) -> Any:
    """The current I = tau / (eta k_t n) that produces a joint-side torque (eq. 7.7)."""
    return torque / (act.gear_efficiency * act.torque_constant * act.gear_ratio)


def electrical_power(current: Any, motor_velocity: Any, act: ActuatorParams) -> Any:
    """Electrical power drawn by each motor, I (R I + k_e n phi') (W): the copper loss I^2 R
    plus the power converted to mechanical (negative while the motor brakes and regenerates).

    Args:
      current: the current that flows (A), e.g. `MotorOutput.current`.
      motor_velocity: phi' (rad/s, joint side); the shaft turns n times faster.
      act: actuator parameters.
    """
    back_emf = act.torque_constant * act.gear_ratio * motor_velocity
    return current * (act.terminal_resistance * current + back_emf)


def power_drawn(current: Any, motor_velocity: Any, act: ActuatorParams, xp: Any = np) -> Any:
    """Electrical power drawn from the supply by all motors (W), (..., joints) -> (...): the sum
    over joints of max(0, `electrical_power`). A braking motor returns power, which the
    amplifiers are taken not to recover, so it counts as 0 (the cost of transport's numerator)."""
    return xp.sum(xp.maximum(electrical_power(current, motor_velocity, act), 0.0), axis=-1)


def cost_of_transport(
    power: Any, mass: float, speed: Any, xp: Any = np, speed_floor: float | None = None
) -> Any:
    """The electrical cost of transport P / (m g v), dimensionless: the energy drawn per weight
    per distance, E / (m g d) with E = P T and d = v T over the same time T. The one definition:
    the evaluation's metrics and reports, the tuning objective and the residual comparison all
    call it.

    Args:
      power: P, the mean power drawn from the supply over the window (W): the mean of
        `power_drawn` (copper loss included, braking motors counted as 0).
      mass: m, the robot's nominal total mass (kg, `HexapodParams.total_mass`).
      speed: v, the speed of progress over the same window (m/s, `speed_of_progress`);
        broadcastable to `power`.
      xp: array namespace.
      speed_floor: None (the evaluation): NaN where v < `constants.STANDING_SPEED` (1 mm/s),
        where a robot stands and the cost is not defined. A speed (the tuning objective): v is
        taken as at least this, so a standing robot scores a large finite cost, not infinity or
        NaN, and the value stays differentiable.

    g is `constants.GRAVITY`.
    """
    if speed_floor is not None:
        return power / (mass * GRAVITY * xp.maximum(speed, speed_floor))
    moving = speed >= STANDING_SPEED
    return xp.where(moving, power, xp.nan) / (mass * GRAVITY * xp.where(moving, speed, 1.0))


def speed_of_progress(displacement: Any, duration: Any, xp: Any = np, eps: float = 0.0) -> Any:
    """The speed v of `cost_of_transport`, m/s, (..., 2) -> (...): the straight-line horizontal
    distance covered over a window, |displacement|, over its `duration` (s). The one definition:
    the evaluation's metrics (`eval.metrics.average_speed`, from positions), the tuning objective
    (from the integrated velocity) and the residual comparison all call it. `eps` (m^2) keeps
    the square root differentiable at zero displacement (the objective's gradients)."""
    return xp.sqrt(xp.sum(displacement**2, axis=-1) + eps) / duration
