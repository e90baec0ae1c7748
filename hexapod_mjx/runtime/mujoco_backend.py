"""The `mujoco` backend: the C MuJoCo model in-process, with the simulator's sensor and actuator models.

The sim-to-sim check: the same model as the MJX simulator (`hexapod_mjx.model.build_model`), the
same actuation delay line and motor model at physics-step resolution (the simulator's own
`hexapod_mjx.actuation.actuation_substep`: delay, current limit and back-EMF), and
the same sensors (`hexapod_mjx.sensors`: encoders quantized to integer counts, gyro,
accelerometer and roll/pitch with white noise of `SensorParams`), on C MuJoCo in float64.

Lockstep: each `write` holds the command for one control period (``ctrl_dt / sim_dt`` physics
steps); the next `read` sees the state after it. A disabled drive passes no current. After a
`write`, ``applied_current`` is the current of its last substep and ``saturated`` marks the
joints saturated in any of its substeps (as `hexapod_mjx.sim` reports them).
"""

from __future__ import annotations

import mujoco
import numpy as np

from hexapod_mjx import actuation, sensors
from hexapod_mjx import constants as C
from hexapod_mjx.model import START_DROP, START_JOINT_SPREAD, build_model, model_indices, start_pose
from hexapod_mjx.params import HexapodParams
from hexapod_mjx.runtime.hardware import Hardware, HardwareError, SensorBuffer, motor_counts_per_rev


class MujocoHardware(Hardware):
    """C MuJoCo stand-in for the robot.

    Args:
      robot: the simulated robot.
      seed: seeds the sensor noise and the initial pose.
      random_start: start as `eval.walk` does (`model.start_pose`: random heading, joints
        +-0.02 rad around home, springs relaxed, dropped from up to 5 mm; NumPy's draws, not
        JAX's); False: exactly the home pose.
    """

    name = "mujoco"

    def __init__(self, robot: HexapodParams, seed: int = 0, random_start: bool = True) -> None:
        self.robot = robot
        self.model = build_model(robot)
        self.data = mujoco.MjData(self.model)
        self.index = model_indices(self.model)
        self.n_substeps = robot.sim.n_substeps
        self.delay_steps = actuation.delay_steps(robot.actuator, robot.sim.sim_dt)
        self.history = np.zeros(
            (sensors.delay_history_length(robot.actuator.max_delay, robot.sim.sim_dt), C.NUM_JOINTS)
        )
        self.rng = np.random.default_rng(seed)
        self.random_start = random_start
        self.enabled = False
        self.command = np.zeros(C.NUM_JOINTS)
        self.applied_current = np.zeros(C.NUM_JOINTS)
        self.saturated = np.zeros(C.NUM_JOINTS, bool)
        self.sequence = 0

    def open(self) -> None:
        """Resets to the (randomized) home pose at rest."""
        m, d = self.model, self.data
        mujoco.mj_resetDataKeyframe(m, d, m.key(C.HOME_KEY).id)
        if self.random_start:
            yaw, drop = self.rng.uniform(-np.pi, np.pi), self.rng.uniform(0.0, START_DROP)
            noise = self.rng.uniform(-START_JOINT_SPREAD, START_JOINT_SPREAD, C.NUM_JOINTS)
            d.qpos[:] = start_pose(
                d.qpos.copy(),
                self.index.link_qpos,
                self.index.rotor_qpos,
                yaw,
                drop,
                noise,
                free_base=not self.robot.sim.fixed_base,
            )
        mujoco.mj_forward(m, d)
        self.history[:] = 0.0

    def read(self, out: SensorBuffer) -> bool:
        """The sensors of the current state: integer encoder counts, IMU with noise."""
        d, sp = self.data, self.robot.sensor
        out.joint_counts[:] = sensors.encoder_counts(d.qpos[self.index.link_qpos], sp.joint_encoder_counts)
        out.motor_counts[:] = sensors.encoder_counts(
            d.qpos[self.index.rotor_qpos], motor_counts_per_rev(self.robot)
        )
        out.gyro[:] = d.sensordata[
            self.index.gyro_adr : self.index.gyro_adr + 3
        ] + sp.gyro_noise * self.rng.standard_normal(3)
        out.accelerometer[:] = d.sensordata[
            self.index.accel_adr : self.index.accel_adr + 3
        ] + sp.accelerometer_noise * self.rng.standard_normal(3)
        out.roll_pitch[:] = sensors.roll_pitch_from_quat(
            d.xquat[self.index.torso_id]
        ) + sp.roll_pitch_noise * self.rng.standard_normal(2)
        out.base_truth[:] = d.qpos[:7]
        out.estop = False
        out.sequence = self.sequence
        return True

    def write(self, current: np.ndarray) -> None:
        """Holds `current` for one control period through the delay line and the motor model."""
        m, d = self.model, self.data
        self.command[:] = current if self.enabled else 0.0
        self.saturated[:] = False
        for _ in range(self.n_substeps):
            self.history, out = actuation.actuation_substep(
                self.history,
                self.command,
                d.qvel[self.index.rotor_dof],
                self.delay_steps,
                self.robot.actuator,
            )
            d.ctrl[self.index.actuator_ids] = out.torque
            mujoco.mj_step(m, d)
            self.saturated |= out.saturated
        self.applied_current[:] = out.current
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            raise HardwareError("mujoco backend: the physics diverged (non-finite state)")
        self.sequence += 1

    def enable(self) -> None:
        """Drives on."""
        self.enabled = True

    def disable(self) -> None:
        """Drives off: no current flows from the next write on."""
        self.enabled = False
