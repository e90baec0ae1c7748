"""Batched MJX simulation of the SEA hexapod: build once, `reset(rng, batch)`, jitted `step`.

`step(state, motor_current)` holds an (batch, 18) current command for one control period,
runs `n_substeps = ctrl_dt / sim_dt` physics steps in a `lax.scan`, each one passing the command
through the actuation delay line (thesis 7.1.1: about 9 ms) and the motor model
(`hexapod_mjx.actuator`), and returns the new state with named sensor readings: quantized joint
and motor encoders, IMU gyro, accelerometer and roll/pitch with configurable noise.

An environment whose physics turns non-finite keeps its last finite state and is flagged in
`SimState.diverged`; NaN never reaches the readings.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from hexapod_mjx import actuator
from hexapod_mjx import constants as C
from hexapod_mjx.model import build_model
from hexapod_mjx.params import HexapodParams


@struct.dataclass
class Readings:
    """What the robot's own sensors report, batched (thesis ch. 3)."""

    joint_angle: jax.Array  # (batch, 18) kinematic [theta1, theta2, theta3] per leg, 4096 counts/rev
    motor_angle: jax.Array  # (batch, 18) motor angle phi at joint side, Hall counts
    gyro: jax.Array  # (batch, 3) body angular rate in the IMU frame (rad/s)
    accelerometer: jax.Array  # (batch, 3) specific force in the IMU frame (m/s^2)
    roll_pitch: jax.Array  # (batch, 2) inclinometer roll and pitch (rad)
    motor_current: jax.Array  # (batch, 18) current that flowed at the end of the step (A)
    current_saturated: jax.Array  # (batch, 18) True where a current limit bound the command


@struct.dataclass
class SimState:
    """Batched simulation state; every field has a leading batch axis."""

    data: mjx.Data
    command_history: jax.Array  # (batch, history, 18) commanded currents per substep, newest last
    rng: jax.Array  # (batch, 2) PRNG keys for sensor noise
    diverged: jax.Array  # (batch,) True once the physics went non-finite (state then frozen)
    readings: Readings


def quantize(angle: jax.Array, counts_per_rev: float) -> jax.Array:
    """An encoder reading: the angle rounded to the encoder's resolution 2 pi / counts."""
    resolution = 2 * np.pi / counts_per_rev
    return jnp.round(angle / resolution) * resolution


def roll_pitch_from_quat(quat: jax.Array) -> jax.Array:
    """Roll and pitch (Z-Y-X Euler) of a body from its (w, x, y, z) quaternion, shape (..., 2)."""
    w, x, y, z = (quat[..., i] for i in range(4))
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
    return jnp.stack([roll, pitch], axis=-1)


def _cast_floats(tree, dtype):
    """Casts every floating leaf (jax or numpy; numpy stays numpy, as MJX keeps some static)."""

    def cast(x):
        if isinstance(x, (jax.Array, np.ndarray)) and jnp.issubdtype(x.dtype, jnp.floating):
            return x.astype(dtype)
        return x

    return jax.tree_util.tree_map(cast, tree)


class HexapodSim:
    """The batched hexapod simulator. Build once; `reset` and `step` are jitted.

    Args:
      params: the robot; defaults to `HexapodParams()`.
      dtype: jnp.float32 (default) or jnp.float64 (needs `jax_enable_x64`).
    """

    def __init__(self, params: HexapodParams | None = None, dtype=jnp.float32):
        self.params = params or HexapodParams()
        dtype = jnp.dtype(dtype)
        if dtype not in (jnp.dtype(jnp.float32), jnp.dtype(jnp.float64)):
            raise ValueError(f"HexapodSim.dtype = {dtype}; allowed: float32 or float64")
        if dtype == jnp.float64 and not jax.config.jax_enable_x64:
            raise ValueError(
                "HexapodSim.dtype = float64 needs 64-bit JAX: call "
                "jax.config.update('jax_enable_x64', True) before building the simulator"
            )
        self.dtype = dtype
        self.mj_model = build_model(self.params)
        self.mjx_model = _cast_floats(mjx.put_model(self.mj_model), dtype)
        m = self.mj_model
        self.link_qpos = np.array([m.jnt_qposadr[m.joint(n).id] for n in C.LINK_JOINTS])
        self.rotor_qpos = np.array([m.jnt_qposadr[m.joint(n).id] for n in C.ROTOR_JOINTS])
        self.rotor_dof = np.array([m.jnt_dofadr[m.joint(n).id] for n in C.ROTOR_JOINTS])
        self.actuator_ids = np.array([m.actuator(n).id for n in C.MOTOR_ACTUATORS])
        self.gyro_adr = int(m.sensor_adr[m.sensor(C.GYRO_SENSOR).id])
        self.accel_adr = int(m.sensor_adr[m.sensor(C.ACCELEROMETER_SENSOR).id])
        self.torso_id = m.body(C.TORSO).id
        self.home_qpos = np.array(m.key(C.HOME_KEY).qpos)
        delay_steps = self.params.actuator.delay / self.params.sim.sim_dt
        self._delay_whole = int(np.floor(delay_steps))
        self._delay_frac = float(delay_steps - self._delay_whole)
        self.history_len = self._delay_whole + 2
        self.n_substeps = self.params.sim.n_substeps
        self._reset_jit = jax.jit(self._reset, static_argnames="batch")
        self.step = jax.jit(self._step)

    # --- reset -------------------------------------------------------------------------------
    def _reset(self, rng: jax.Array, batch: int) -> SimState:
        data = _cast_floats(mjx.make_data(self.mjx_model), self.dtype)
        data = data.replace(qpos=jnp.asarray(self.home_qpos, self.dtype))
        data = _cast_floats(mjx.forward(self.mjx_model, data), self.dtype)
        data = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch, *x.shape)), data)
        keys = jax.random.split(rng, batch)
        keys, noise_keys = jax.vmap(jax.random.split, out_axes=1)(keys)
        zeros = jnp.zeros((batch, C.NUM_JOINTS), self.dtype)
        readings = jax.vmap(self._readings)(data, noise_keys, zeros, zeros.astype(bool))
        return SimState(
            data=data,
            command_history=jnp.zeros((batch, self.history_len, C.NUM_JOINTS), self.dtype),
            rng=keys,
            diverged=jnp.zeros((batch,), bool),
            readings=readings,
        )

    def reset(self, rng: jax.Array, batch: int) -> SimState:
        """A batch of robots in the home pose, springs relaxed, at rest; `batch` is an int >= 1."""
        if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
            raise ValueError(f"batch = {batch!r}; allowed range: integer >= 1")
        return self._reset_jit(rng, int(batch))

    # --- step --------------------------------------------------------------------------------
    def _physics_substep(self, carry, _):
        data, history = carry
        # Delay line: the current commanded delay seconds ago, linearly interpolated (7.1.1).
        newest = history.shape[0] - 1
        a = history[newest - self._delay_whole]
        b = history[max(newest - self._delay_whole - 1, 0)]
        delayed = (1 - self._delay_frac) * a + self._delay_frac * b
        out = actuator.motor_torque(delayed, data.qvel[self.rotor_dof], self.params.actuator, xp=jnp)
        ctrl = data.ctrl.at[self.actuator_ids].set(out.torque)
        # Cast back: under jax_enable_x64 MJX promotes some float32 arrays to float64.
        data = _cast_floats(mjx.step(self.mjx_model, data.replace(ctrl=ctrl)), self.dtype)
        return (data, history), (out.current, out.saturated)

    def _single_step(self, data, history, rng, diverged, command):
        def substep(carry, _):
            data, history = carry
            history = jnp.concatenate([history[1:], command[None]], axis=0)
            return self._physics_substep((data, history), None)

        (new_data, history), (current, saturated) = jax.lax.scan(
            substep, (data, history), None, length=self.n_substeps
        )
        finite = jnp.all(jnp.isfinite(new_data.qpos)) & jnp.all(jnp.isfinite(new_data.qvel))
        new_data = jax.tree_util.tree_map(lambda n, o: jnp.where(finite, n, o), new_data, data)
        rng, noise_key = jax.random.split(rng)
        applied = jnp.where(finite, current[-1], 0.0)
        readings = self._readings(new_data, noise_key, applied, jnp.any(saturated, axis=0))
        return new_data, history, rng, diverged | ~finite, readings

    def _step(self, state: SimState, motor_current: jax.Array) -> SimState:
        batch = state.diverged.shape[0]
        if motor_current.shape != (batch, C.NUM_JOINTS):
            raise ValueError(
                f"motor_current shape {motor_current.shape}; expected (batch, 18) = ({batch}, 18)"
            )
        command = motor_current.astype(self.dtype)
        data, history, rng, diverged, readings = jax.vmap(self._single_step)(
            state.data, state.command_history, state.rng, state.diverged, command
        )
        return SimState(data=data, command_history=history, rng=rng, diverged=diverged, readings=readings)

    # --- sensors -----------------------------------------------------------------------------
    def _readings(self, data: mjx.Data, rng: jax.Array, current, saturated) -> Readings:
        sp = self.params.sensor
        k_gyro, k_acc, k_rp = jax.random.split(rng, 3)
        motor_counts = sp.motor_encoder_counts * self.params.actuator.gear_ratio
        gyro = data.sensordata[self.gyro_adr : self.gyro_adr + 3]
        accel = data.sensordata[self.accel_adr : self.accel_adr + 3]
        roll_pitch = roll_pitch_from_quat(data.xquat[self.torso_id])
        return Readings(
            joint_angle=quantize(data.qpos[self.link_qpos], sp.joint_encoder_counts),
            motor_angle=quantize(data.qpos[self.rotor_qpos], motor_counts),
            gyro=gyro + sp.gyro_noise * jax.random.normal(k_gyro, (3,), gyro.dtype),
            accelerometer=accel + sp.accelerometer_noise * jax.random.normal(k_acc, (3,), accel.dtype),
            roll_pitch=roll_pitch + sp.roll_pitch_noise * jax.random.normal(k_rp, (2,), gyro.dtype),
            motor_current=current,
            current_saturated=saturated,
        )

    # --- helpers -----------------------------------------------------------------------------
    def spring_deflection(self, state: SimState) -> jax.Array:
        """True spring deflection q_sea - phi per joint (batch, 18), q_sea = [th1, th2, vth3]."""
        q = state.data.qpos[:, self.link_qpos].reshape(-1, C.NUM_LEGS, 3)
        q_sea = q.at[..., 2].add(q[..., 1])  # vartheta3 = theta2 + theta3 (eq. 4.3)
        phi = state.data.qpos[:, self.rotor_qpos].reshape(-1, C.NUM_LEGS, 3)
        return (q_sea - phi).reshape(-1, C.NUM_JOINTS)

    def mj_data(self, state: SimState, index: int = 0) -> mujoco.MjData:
        """One environment's state as a C MuJoCo MjData (for inspection and comparison)."""
        one = jax.tree_util.tree_map(lambda x: x[index], state.data)
        return mjx.get_data(self.mj_model, one)
