"""The thesis's hexapod controller (section 7.3), one control tick, written once against ``xp``.

Reference layer (6.2.1): the gait (ch. 5, `gait`) gives foot targets, inverse kinematics
(A.14-A.21) turns them into joint references, and their time derivatives feed the joint
feedforward. Control layer (6.2.2): per-joint lead + low-pass controllers (Table 7.1,
`joint_control`) track the references; the virtual-model body controller (eq. 7.5, 7.6,
`body_control`) asks for a body wrench that the stance legs share (eq. 4.24, weighted by the
gait's smooth stance weight so the force hands over gradually between swing and stance, the
thesis's open problem of ch. 8) and that the Jacobian transpose turns into motor torques
(eq. 4.25-4.26) and currents (eq. 7.7). The control supervisor sums both signals (the thesis's
mode) or switches the stance legs to force control, blended continuously by
`WalkingParams.switching`. Inputs are only what the robot measures: encoders and the IMU.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from hexapod_mjx import actuator, frames, kinematics
from hexapod_mjx import constants as C
from hexapod_mjx.controllers import body_control, estimation, gait, joint_control
from hexapod_mjx.controllers.force_distribution import distribute_wrench_friction, distribute_wrench_weighted
from hexapod_mjx.params import HexapodParams, Validated, param

FORCE_DISTRIBUTIONS = ("weighted", "friction")


@dataclass(frozen=True)
class WalkingParams(Validated):
    """Supervisor and estimator settings of the walking controller."""

    switching: float = param(
        0.0,
        unit="-",
        lo=0.0,
        hi=1.0,
        source="thesis 6.2.2",
        why="0: the thesis's summing supervisor; 1: stance legs under force control only",
    )
    height_rate_time_constant: float = param(
        0.02, unit="s", lo=0.0, lo_open=True, source="chosen", why="low-pass on the height-rate estimate"
    )
    force_distribution: str = param(
        "weighted",
        unit="",
        choices=FORCE_DISTRIBUTIONS,
        source="thesis 4.24 / chosen",
        why="weighted: eq. 4.24 pseudo-inverse with the stance weights; friction: the same cost with "
        "every foot force kept in its friction cone (fixed-iteration ADMM)",
    )
    friction_coefficient: float = param(
        0.5,
        unit="-",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="mu the friction variant assumes; below the 0.8 of the model for a margin",
    )
    friction_iterations: int = param(
        50, unit="-", lo=1, hi=1000, source="chosen", why="ADMM iterations of the friction variant per tick"
    )


@dataclass(frozen=True)
class WalkingController(Validated):
    """All parameters of the controller: the robot and the parameter groups of each layer.

    A JAX pytree like every parameter class (`hexapod_mjx.params.Validated`): under
    ``jax.jit(f)(ctrl, ...)`` its float parameters are traced (the robot's only through its
    pose, `HexapodParams`) and its structure (gait pattern, force distribution, iteration counts,
    the robot's model) is static, so controllers that differ only in their numbers share one
    compiled program; closed over instead, every number is a constant of the program."""

    robot: HexapodParams = field(default_factory=HexapodParams)
    gait: gait.GaitParams = field(default_factory=gait.GaitParams)
    joint: joint_control.JointControlParams = field(default_factory=joint_control.JointControlParams)
    body: body_control.BodyControlParams = field(default_factory=body_control.BodyControlParams)
    contact: estimation.ContactParams = field(default_factory=estimation.ContactParams)
    walking: WalkingParams = field(default_factory=WalkingParams)


class Measurements(NamedTuple):
    """What one control tick reads: the sensors of `hexapod_mjx.sim.Readings`, one robot."""

    joint_angle: Any  # (18,) kinematic [theta1, theta2, theta3] per leg
    motor_angle: Any  # (18,) phi, joint side
    gyro: Any  # (3,)
    roll_pitch: Any  # (2,)


class WalkingState(NamedTuple):
    """Controller memory between ticks."""

    gait: gait.GaitState
    joint: joint_control.JointControlState
    contact: Any  # estimation contact state
    q_ref: Any  # (6, 3) last joint reference (dynamic angles), kept where IK fails
    dq_ref: Any  # (6, 3) last reference velocity, for the acceleration feedforward
    height: Any  # () last height estimate
    height_rate: Any  # () filtered height rate


class Residual(NamedTuple):
    """Learned corrections added to the thesis controller (a residual policy's output).

    foot_offset: (6, 3) m, body frame, added to the gait's foot targets before inverse
    kinematics: foot placement and clearance, the lever for balance on rough ground and after
    pushes, while the joint and body loops keep stabilising. current: (18,) A, added to the
    commanded motor currents: direct force shaping where the virtual model is wrong. Zeros
    reproduce the base controller exactly.
    """

    foot_offset: Any
    current: Any


class TickInfo(NamedTuple):
    """Diagnostics of one tick."""

    q_ref: Any  # (6, 3)
    q: Any  # (6, 3) measured dynamic angles
    stance_weight: Any  # (6,)
    contact: Any  # (6,) estimated contact
    height: Any  # ()
    wrench: Any  # (6,)
    ik_reachable: Any  # (6,)


def init_walking(ctrl: WalkingController, xp: Any = np) -> WalkingState:
    """Controller state for a robot standing in the home pose."""
    q_home = xp.broadcast_to(ctrl.robot.home_dynamic_angles(xp), (C.NUM_LEGS, 3))
    return WalkingState(
        gait=gait.initial_state(ctrl.gait, xp),
        joint=joint_control.init_joint_control((), xp),
        contact=estimation.init_contact(xp=xp),
        q_ref=q_home,
        dq_ref=xp.zeros((C.NUM_LEGS, 3)),
        height=xp.asarray(ctrl.robot.pose.standing_height),
        height_rate=xp.asarray(0.0),
    )


def walking_step(
    state: WalkingState,
    meas: Measurements,
    command: gait.GaitCommand,
    ctrl: WalkingController,
    xp: Any = np,
    residual: Residual | None = None,
) -> tuple[WalkingState, Any, TickInfo]:
    """One control tick: measurements and a gait command in, motor currents (18,) out.

    `residual` (optional) adds a policy's `Residual` to the foot targets and the currents."""
    robot = ctrl.robot
    dt = robot.sim.ctrl_dt
    geom = robot.leg.geometry
    # --- reference: gait -> IK -> joint references and derivatives (6.2.1) ---
    gait_state = gait.gait_step(state.gait, command, ctrl.gait, robot, dt, xp)
    targets = gait.foot_targets_leg_frame(gait_state, ctrl.gait, robot, xp)
    if residual is not None:
        targets = targets._replace(position=targets.position + frames.body_to_leg(residual.foot_offset, xp))
    ik = kinematics.inverse_kinematics(targets.position, geom, xp=xp)
    q_ref = xp.where(ik.reachable[:, None], ik.q, state.q_ref)
    jac = kinematics.foot_jacobian(q_ref, geom, xp)
    dq_ref = xp.linalg.solve(jac, targets.velocity[..., None])[..., 0]
    ddq_ref = (dq_ref - state.dq_ref) / dt
    # --- joint control (7.1.2) on the encoder angles, dynamic convention (eq. 4.3) ---
    q = kinematics.dynamic_angles(meas.joint_angle.reshape(C.NUM_LEGS, 3), xp)
    joint_state, joint_current = joint_control.joint_control_step(
        state.joint,
        q_ref.reshape(-1),
        q.reshape(-1),
        dq_ref.reshape(-1),
        ddq_ref.reshape(-1),
        ctrl.joint,
        dt,
        xp,
        act=robot.actuator,
    )
    # --- estimation: contact virtual sensor (6.2.3), height (6.1) ---
    deflection2 = (
        meas.joint_angle.reshape(C.NUM_LEGS, 3)[:, 1] - meas.motor_angle.reshape(C.NUM_LEGS, 3)[:, 1]
    )
    contact_state, contact_weight = estimation.contact_update(state.contact, deflection2, ctrl.contact, xp)
    feet_body = frames.foot_positions_in_body(q, robot, xp)
    height, height_valid = estimation.height_estimate(feet_body, contact_weight, meas.roll_pitch, robot, xp)
    height = xp.where(height_valid, height, state.height)
    alpha = dt / (dt + ctrl.walking.height_rate_time_constant)
    height_rate = (1 - alpha) * state.height_rate + alpha * (height - state.height) / dt
    # --- body control: virtual springs and dampers (7.2), shared by the stance legs ---
    zero = xp.zeros(())
    wrench = body_control.body_wrench(
        robot.pose.standing_height - height,
        height_rate,
        -meas.roll_pitch,
        meas.gyro[:2],
        xp.zeros(2),
        zero,
        robot.total_mass,
        ctrl.body,
        xp,
    )
    weight = targets.stance_weight
    if ctrl.walking.force_distribution == "friction":
        w = ctrl.walking
        mu = w.friction_coefficient
        forces = distribute_wrench_friction(
            feet_body, weight, wrench, mu, iterations=w.friction_iterations, xp=xp
        )
    else:
        forces = distribute_wrench_weighted(feet_body, weight, wrench, xp=xp)
    body_torque = body_control.stance_motor_torques(q, forces, meas.roll_pitch, robot, xp)
    body_current = actuator.current_for_torque(body_torque.reshape(-1), robot.actuator)
    # --- supervisor (6.2.2): summing, or switching the stance legs to force control ---
    joint_share = 1.0 - ctrl.walking.switching * xp.repeat(weight, 3)
    current = joint_share * joint_current + body_current
    if residual is not None:
        current = current + residual.current
    new_state = WalkingState(
        gait=gait_state,
        joint=joint_state,
        contact=contact_state,
        q_ref=q_ref,
        dq_ref=dq_ref,
        height=height,
        height_rate=height_rate,
    )
    info = TickInfo(
        q_ref=q_ref,
        q=q,
        stance_weight=weight,
        contact=contact_weight,
        height=height,
        wrench=wrench,
        ik_reachable=ik.reachable,
    )
    return new_state, current, info
