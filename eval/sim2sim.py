"""Sim-to-sim: the walking controller in NumPy on C MuJoCo, against the same walk in MJX.

`c_mujoco_walk` steps the model in C MuJoCo (float64, ``mujoco.mj_step``) with the controller
written once for both (`controllers.walking.walking_step` with ``xp = numpy``) and the same
actuator and sensor models as `hexapod_mjx.sim`: the delay line and the current and back-EMF
limits (`actuation.actuation_substep`, 7.1.1 and eq. 7.7), quantized joint and motor
encoders (`sensors.encoder_counts`) and the torso's roll and pitch. The sensors are noise-free
so that the walk can be compared one to one with the battery's noise-free MJX twin started from
the same poses (`battery.twin_poses`); what differs is the engine and its float32 vs float64.
It returns a `WalkSeries` of NumPy arrays, so the battery's metrics apply unchanged.
"""

from __future__ import annotations

import mujoco
import numpy as np

from hexapod_mjx import actuation, sensors
from hexapod_mjx import constants as C
from hexapod_mjx.controllers import gait, walking
from hexapod_mjx.eval.walk import ResidualPolicy, Segment, WalkSeries, command_schedule, policy_step
from hexapod_mjx.sim import CONTACT_DISTANCE, HexapodSim, roll_pitch_from_quat


def _encoder(angle: np.ndarray, counts_per_rev: float) -> np.ndarray:
    return sensors.counts_to_angle(sensors.encoder_counts(angle, counts_per_rev, np), counts_per_rev)


def c_mujoco_walk(
    ctrl: walking.WalkingController,
    segments: list[Segment],
    seconds: float,
    poses: np.ndarray,
    policy: ResidualPolicy | None = None,
) -> WalkSeries:
    """Walks one robot per start pose (robots, nq) in C MuJoCo under the NumPy controller (with
    a residual `policy` on top: `eval.walk.policy_step`, the same function the MJX rollouts run).

    Returns:
      `WalkSeries` (ticks, robots, ...) of NumPy float64 arrays, recorded like
      `eval.walk.closed_loop_scan` at the end of every control tick.
    """
    robot = ctrl.robot
    sim = HexapodSim(robot)  # indices and the C model; nothing is compiled
    m = sim.mj_model
    ticks = int(round(seconds / robot.sim.ctrl_dt))
    commands = command_schedule(ctrl, segments, ticks)
    act, sp = robot.actuator, robot.sensor
    motor_counts = sp.motor_encoder_counts * act.gear_ratio
    delay = actuation.delay_steps(act, robot.sim.sim_dt)
    home = (sim.home_qpos[sim.link_qpos], sim.home_qpos[sim.rotor_qpos])
    walks = []
    for pose in np.asarray(poses, float):
        d = mujoco.MjData(m)
        d.qpos[:] = pose
        mujoco.mj_forward(m, d)
        history = np.zeros((sim.history_len, C.NUM_JOINTS))
        state = walking.init_walking(ctrl, np)
        current = np.zeros(C.NUM_JOINTS)
        rows = []
        memory = None
        for t in range(ticks):
            meas = walking.Measurements(
                _encoder(d.qpos[sim.link_qpos], sp.joint_encoder_counts),
                _encoder(d.qpos[sim.rotor_qpos], motor_counts),
                d.sensordata[sim.gyro_adr : sim.gyro_adr + 3].copy(),
                roll_pitch_from_quat(d.xquat[sim.torso_id], xp=np),
            )
            command = gait.GaitCommand(*(np.asarray(f[t]) for f in commands))
            correction = None
            if policy is not None:
                memory = memory or (meas.joint_angle, meas.motor_angle, np.zeros(2 * C.NUM_JOINTS))
                correction, memory = policy_step(
                    policy, *meas, memory, state.gait.phase, command.velocity, home, robot.sim.ctrl_dt, np
                )
            state, command_current, info = walking.walking_step(state, meas, command, ctrl, np, correction)
            saturated = np.zeros(C.NUM_JOINTS, bool)
            for _ in range(sim.n_substeps):
                history, out = actuation.actuation_substep(
                    history, command_current, d.qvel[sim.rotor_dof], delay, act, np
                )
                d.ctrl[sim.actuator_ids] = out.torque
                mujoco.mj_step(m, d)
                current, saturated = out.current, saturated | out.saturated
            rows.append(_record(sim, d, info, current, saturated))
        walks.append(WalkSeries(*(np.stack(f) for f in zip(*rows, strict=True))))
    return WalkSeries(*(np.stack(f, axis=1) for f in zip(*walks, strict=True)))


def _record(sim: HexapodSim, d: mujoco.MjData, info: walking.TickInfo, current, saturated) -> WalkSeries:
    """One tick of the series from the C MuJoCo state (the fields of `closed_loop_scan`)."""
    q = d.qpos[sim.link_qpos].reshape(C.NUM_LEGS, 3).copy()
    q[:, 2] += q[:, 1]  # vartheta3 = theta2 + theta3 (eq. 4.3)
    phi = d.qpos[sim.rotor_qpos].reshape(C.NUM_LEGS, 3)
    near = d.contact.dist[: d.ncon] < CONTACT_DISTANCE
    contact = np.isin(sim.foot_geoms, d.contact.geom[: d.ncon][near])
    return WalkSeries(
        base=d.qpos[:7].copy(),
        joint_error=np.asarray(info.q_ref - info.q).reshape(-1),
        height_estimate=np.asarray(info.height),
        saturated=saturated,
        base_velocity=d.qvel[:6].copy(),
        joints=d.qpos[7:].copy(),
        com=d.subtree_com[sim.torso_id].copy(),
        feet=d.geom_xpos[sim.foot_geoms].copy(),
        foot_contact=contact,
        stance_weight=np.asarray(info.stance_weight),
        motor_current=np.asarray(current),
        motor_velocity=d.qvel[sim.rotor_dof].copy(),
        motor_torque=d.actuator_force[sim.actuator_ids].copy(),
        spring_deflection=(q - phi).reshape(-1),
        diverged=np.asarray(not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all())),
    )
