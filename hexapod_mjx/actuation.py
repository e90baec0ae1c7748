"""The actuation of one physics substep, written once for the three engines that step the robot:
the batched MJX simulator (`hexapod_mjx.sim`, JAX), the runtime's C MuJoCo backend
(`hexapod_mjx.runtime.mujoco_backend`, NumPy) and the sim-to-sim walk (`hexapod_mjx.eval.sim2sim`,
NumPy). It imports no JAX: the array namespace ``xp`` is the caller's.

A control period holds one commanded current for ``ctrl_dt / sim_dt`` physics substeps; each
substep pushes that command into the delay line (`sensors.delayed_command`: the command issued
``delay`` seconds ago, linearly interpolated, thesis 7.1.1), passes the delayed command through
the motor model (`actuator.motor_torque`: amplifier current limit and back-EMF, joint-side
torque eta n k_t I, eq. 7.7) and the caller writes the torque into the engine's actuator controls
and steps it. Over a period the engines report the current of the last substep and a joint as
saturated when any substep of the period saturated it.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from hexapod_mjx import actuator, sensors
from hexapod_mjx.params import ActuatorParams


class SubstepActuation(NamedTuple):
    """Result of `actuation_substep`.

    Attributes:
      history: (slots, joints) the delay line with this substep's command newest (last).
      motor: the motor model's output for the delayed command (torque to apply, current that
        flows, saturation).
    """

    history: Any
    motor: actuator.MotorOutput


def delay_steps(act: ActuatorParams, sim_dt: float, delay: Any = None) -> Any:
    """The actuation delay in physics substeps, delay / sim_dt (``delay`` defaults to
    ``act.delay``; the simulator passes each robot's randomized one)."""
    return (act.delay if delay is None else delay) / sim_dt


def actuation_substep(
    history: Any,
    command: Any,
    motor_velocity: Any,
    delay_substeps: Any,
    act: ActuatorParams,
    xp: Any = np,
) -> SubstepActuation:
    """The delay line and the motor model of one physics substep (module docstring).

    Args:
      history: (slots, joints) commanded currents per substep, newest last
        (`sensors.delay_history_length` slots); not modified.
      command: (joints,) the current commanded this control period (A).
      motor_velocity: (joints,) joint-side motor velocity phi' now (rad/s), for the back-EMF.
      delay_substeps: the actuation delay in substeps (`delay_steps`), at most slots - 2.
      act: actuator parameters.
      xp: array namespace.

    Returns:
      `SubstepActuation`: the shifted delay line and the motor output; the caller applies
      ``motor.torque`` to the rotors' actuators and steps the physics once.
    """
    history = xp.concatenate([history[1:], command[None]], axis=0)
    delayed = sensors.delayed_command(history, delay_substeps, xp)
    return SubstepActuation(history, actuator.motor_torque(delayed, motor_velocity, act, xp))
