"""Batched MJX simulation of the SEA hexapod: build once, `reset(rng, batch)`, jitted `step`.

`step(state, motor_current)` holds an (batch, 18) current command for one control period,
runs `n_substeps = ctrl_dt / sim_dt` physics steps in a `lax.scan`, each one passing the command
through the actuation delay line (thesis 7.1.1: about 9 ms) and the motor model
(`hexapod_mjx.actuation.actuation_substep`, shared with the C MuJoCo engines), and returns the
new state with named sensor readings: quantized joint and motor encoders, IMU gyro,
accelerometer and roll/pitch with configurable noise.

An environment whose physics turns non-finite keeps its last finite state and is flagged in
`SimState.diverged`; NaN never reaches the readings.

Two engines step the physics behind the same interface (``engine=``): ``"mjx"``
(`hexapod_mjx.engine_mjx`, jit-, vmap- and grad-safe, on any JAX backend) and ``"mujoco"``
(`hexapod_mjx.engine_mujoco`: C MuJoCo in float64 on MuJoCo's thread pool, several times MJX's
throughput on a CPU, no gradients). Everything else here (actuation, sensors, divergence) is one
code for both.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from hexapod_mjx import actuation, sensors
from hexapod_mjx import constants as C
from hexapod_mjx.engine_mjx import MjxEngine, cast_floats
from hexapod_mjx.model import VARIED_FIELDS, build_model, model_indices
from hexapod_mjx.params import ContactSmoothing, HexapodParams, param

CONTACT_DISTANCE = C.CONTACT_DISTANCE
ENGINES = ("mjx", "mujoco")
ENGINE_CHOICES = ("auto", *ENGINES)
__all__ = [
    "ENGINES",
    "HexapodSim",
    "PhysicsVariation",
    "Readings",
    "SimState",
    "cast_floats",
    "resolve_engine",
]


def engine_param() -> Any:
    """The ``engine`` field of a run's settings (`TuneConfig`, `TrainConfig`): one of
    `ENGINE_CHOICES`, default ``"auto"`` (`resolve_engine`)."""
    return param(
        "auto",
        unit="",
        choices=ENGINE_CHOICES,
        source="chosen",
        why="physics engine (`sim.resolve_engine`: auto is C MuJoCo on a CPU, else MJX)",
    )


def resolve_engine(engine: str = "auto", gradients: bool = False) -> str:
    """The engine a run steps: `engine` when it names one; ``"auto"``: MJX where the run needs
    gradients or JAX runs on an accelerator, else (a CPU) the C MuJoCo engine, measured the
    faster there (docs/BENCHMARKS.md, "The C MuJoCo engine").

    Raises:
      ValueError: an unknown name, or ``"mujoco"`` for a run that needs gradients.
    """
    if engine not in ENGINE_CHOICES:
        raise ValueError(f"engine = {engine!r}; allowed: one of {ENGINE_CHOICES}")
    if engine == "auto":
        return "mjx" if gradients or jax.default_backend() != "cpu" else "mujoco"
    if gradients and engine == "mujoco":
        raise ValueError("engine = 'mujoco' has no gradients; allowed for a gradient method: 'mjx' or 'auto'")
    return engine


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
class PhysicsVariation:
    """One robot's physical parameters where they may differ from the nominal model.

    Domain randomization (`hexapod_mjx.envs.randomize`) samples one per robot at every reset;
    `HexapodSim.nominal_variation` is the model as built. Model arrays are absolute values
    (MuJoCo's own fields), the rest multiply or replace `HexapodParams` values.
    """

    pair_friction: jax.Array  # (npair, 5) foot-floor contact friction (MuJoCo pair_friction)
    body_mass: jax.Array  # (nbody,) kg
    body_inertia: jax.Array  # (nbody, 3) principal inertia, kg m^2
    body_ipos: jax.Array  # (nbody, 3) centre of mass in the body frame, m
    tendon_stiffness: jax.Array  # (18,) SEA spring k_s per joint, N m/rad
    # (3,) m/s^2, world frame (MuJoCo's opt.gravity). A slope is the flat floor with gravity
    # tilted: the world is the floor's frame; the inclinometer reads tilt against gravity.
    gravity: jax.Array
    torque_constant_scale: jax.Array  # () multiplies ActuatorParams.torque_constant (k_t = k_e)
    delay: jax.Array  # () actuation delay, s (<= ActuatorParams.max_delay)
    noise_scale: jax.Array  # () multiplies every IMU noise standard deviation
    encoder_step_scale: jax.Array  # () multiplies both encoders' resolution (>= 1: coarser)


def slope_gravity(slope: Any, uphill: Any, xp: Any = np) -> Any:
    """Gravity (..., 3) m/s^2 on a floor inclined by `slope` degrees (scalar or (...,)) whose uphill
    direction is `uphill` (...,) rad from the world's x axis, in the floor's frame: a slope is the
    flat floor with gravity tilted, -g (sin(slope) h + cos(slope) z), h the uphill unit vector."""
    a = xp.radians(xp.asarray(slope, dtype=float))[..., None]
    h = xp.stack([xp.cos(uphill), xp.sin(uphill), xp.zeros_like(uphill)], axis=-1)
    return -C.GRAVITY * (xp.sin(a) * h + xp.cos(a) * xp.asarray([0.0, 0.0, 1.0]))


@struct.dataclass
class SimState:
    """Simulation state. Batched (`reset`, `step`): every field has a leading batch axis;
    single robot (`init_one`, `step_one`): none."""

    data: Any  # the engine's: mjx.Data (engine "mjx") or engine_mujoco.CData (engine "mujoco")
    command_history: jax.Array  # (history, 18) commanded currents per substep, newest last
    rng: jax.Array  # (2,) PRNG key for sensor noise
    diverged: jax.Array  # () True once the physics went non-finite (state then frozen)
    readings: Readings
    variation: PhysicsVariation


def quantize(angle: jax.Array, counts_per_rev: float) -> jax.Array:
    """An encoder reading: the angle rounded to the encoder's resolution 2 pi / counts.

    Straight-through: the value is exactly the rounded angle (``angle - stop_gradient(angle)``
    is exactly 0 for a finite angle), the gradient is the identity, d reading / d angle = 1.
    `jnp.round` alone has zero derivative almost everywhere, which would cut every feedback path
    (encoder -> controller -> motor -> physics) out of gradients through a closed-loop rollout,
    e.g. `jax.grad` of a rollout objective with respect to controller gains.
    """
    rounded = sensors.counts_to_angle(sensors.encoder_counts(angle, counts_per_rev, jnp), counts_per_rev)
    return rounded + (angle - jax.lax.stop_gradient(angle))


def roll_pitch_from_quat(quat: jax.Array, xp: Any = jnp) -> jax.Array:
    """Roll and pitch (Z-Y-X Euler) of a body from its (w, x, y, z) quaternion, shape (..., 2)
    (`sensors.roll_pitch_from_quat`, here for the JAX callers)."""
    return sensors.roll_pitch_from_quat(quat, xp)


def yaw_from_quat(quat: jax.Array, xp: Any = jnp) -> jax.Array:
    """Heading (Z-Y-X Euler yaw) of a body from its (w, x, y, z) quaternion, shape (...)."""
    w, x, y, z = (quat[..., i] for i in range(4))
    return xp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class HexapodSim:
    """The batched hexapod simulator. Build once; `reset` and `step` are jitted.

    Args:
      params: the robot; defaults to `HexapodParams()`.
      dtype: jnp.float32 (default) or jnp.float64 (needs `jax_enable_x64`).
      engine: ``"mjx"`` (default) or ``"mujoco"`` (module docstring).
      threads: the ``"mujoco"`` engine's worker threads (default: this process's share of the
        machine's cores, `engine_mujoco.default_threads`).
      backward: the ``"mjx"`` engine's gradient: None (default) differentiates the real step; a
        `params.ContactSmoothing` differentiates a softer contact at the same states
        (`engine_mjx.with_smoothed_backward`; the forward is the real model either way).
    """

    def __init__(
        self,
        params: HexapodParams | None = None,
        dtype=jnp.float32,
        engine: str = "mjx",
        threads: int | None = None,
        backward: ContactSmoothing | None = None,
    ):
        if engine not in ENGINES:
            raise ValueError(f"HexapodSim.engine = {engine!r}; allowed: one of {ENGINES}")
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
        if engine == "mujoco":
            if backward is not None:
                raise ValueError("HexapodSim.backward needs gradients; allowed with engine 'mujoco': None")
            from hexapod_mjx.engine_mujoco import MujocoEngine

            self.engine = MujocoEngine(self.params, dtype, threads)
        else:
            self.engine = MjxEngine(self.params, dtype, backward)
        m = self.mj_model
        (
            self.link_qpos,
            self.rotor_qpos,
            self.rotor_dof,
            self.actuator_ids,
            self.gyro_adr,
            self.accel_adr,
            self.torso_id,
            self.foot_geoms,
        ) = model_indices(m)
        self.home_qpos = np.array(m.key(C.HOME_KEY).qpos)
        self.history_len = sensors.delay_history_length(
            self.params.actuator.max_delay, self.params.sim.sim_dt
        )
        self.n_substeps = self.params.sim.n_substeps
        self._reset_jit = jax.jit(self._reset, static_argnames="batch")
        self.step = jax.jit(self._step)

    @property
    def differentiable(self) -> bool:
        """Whether ``jax.grad`` goes through `step` (the MJX engine; not the C one)."""
        return self.engine.differentiable

    def nominal_variation(self) -> PhysicsVariation:
        """The physical parameters of the model as built (no randomization)."""
        dt = self.dtype
        arrays = dict(zip(VARIED_FIELDS, self.engine.nominal_model(), strict=True))
        return PhysicsVariation(
            **{name: jnp.asarray(a, dt) for name, a in arrays.items()},
            torque_constant_scale=jnp.ones((), dt),
            delay=jnp.asarray(self.params.actuator.delay, dt),
            noise_scale=jnp.ones((), dt),
            encoder_step_scale=jnp.ones((), dt),
        )

    def model_for(self, variation: PhysicsVariation) -> Any:
        """The engine's model of one robot with its varied arrays (MJX: an `mjx.Model`, traced
        fields are fine: vmap, grad)."""
        return self.engine.model_for(variation)

    # --- reset -------------------------------------------------------------------------------
    def init_one(
        self, rng: jax.Array, variation: PhysicsVariation | None = None, qpos: jax.Array | None = None
    ) -> SimState:
        """One robot at rest (unbatched; jit/vmap-safe): in the home pose with the springs relaxed,
        or at `qpos` (nq,); sensors read the initial pose."""
        variation = self.nominal_variation() if variation is None else variation
        model = self.model_for(variation)
        data = self.engine.init(model, jnp.asarray(self.home_qpos if qpos is None else qpos, self.dtype))
        key, noise_key = jax.random.split(rng)
        zeros = jnp.zeros((C.NUM_JOINTS,), self.dtype)
        return SimState(
            data=data,
            command_history=jnp.zeros((self.history_len, C.NUM_JOINTS), self.dtype),
            rng=key,
            diverged=jnp.zeros((), bool),
            readings=self._readings(data, noise_key, zeros, zeros.astype(bool), variation),
            variation=variation,
        )

    def _reset(self, rng: jax.Array, batch: int, variation: PhysicsVariation, qpos: jax.Array) -> SimState:
        return jax.vmap(self.init_one)(jax.random.split(rng, batch), variation, qpos)

    def reset(
        self,
        rng: jax.Array,
        batch: int,
        variation: PhysicsVariation | None = None,
        qpos: jax.Array | None = None,
    ) -> SimState:
        """A batch of robots at rest, in the home pose (springs relaxed) or at `qpos` (batch, nq);
        `batch` is an int >= 1. `variation`: batched `PhysicsVariation` (leading axis `batch`), or
        None for the nominal model.
        """
        if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
            raise ValueError(f"batch = {batch!r}; allowed range: integer >= 1")
        if variation is None:
            nominal = self.nominal_variation()
            variation = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (int(batch), *x.shape)), nominal)
        if qpos is None:
            qpos = jnp.broadcast_to(
                jnp.asarray(self.home_qpos, self.dtype), (int(batch), len(self.home_qpos))
            )
        return self._reset_jit(rng, int(batch), variation, qpos)

    # --- step --------------------------------------------------------------------------------
    def step_one(self, state: SimState, motor_current: jax.Array) -> SimState:
        """One control period of one robot (unbatched; jit/vmap-safe): `motor_current` (18,) in A."""
        data, history, variation = state.data, state.command_history, state.variation
        command = motor_current.astype(self.dtype)
        model = self.model_for(variation)
        nominal = self.params.actuator
        # k_t = V / omega_no_load (ActuatorParams.torque_constant): scaling k_t scales the back-EMF too.
        act = dataclasses.replace(
            nominal, no_load_speed_rpm=nominal.no_load_speed_rpm / variation.torque_constant_scale
        )
        delay = actuation.delay_steps(act, self.params.sim.sim_dt, variation.delay)

        def substep(carry, _):
            data, history = carry
            # The delay line and the motor model (`actuation.actuation_substep`, thesis 7.1.1, eq. 7.7)
            history, out = actuation.actuation_substep(
                history, command, data.qvel[self.rotor_dof], delay, act, jnp
            )
            data = self.engine.step(model, data, out.torque)
            return (data, history), (out.current, out.saturated)

        (new_data, history), (current, saturated) = jax.lax.scan(
            substep, (data, history), None, length=self.n_substeps
        )
        finite = jnp.all(jnp.isfinite(new_data.qpos)) & jnp.all(jnp.isfinite(new_data.qvel))
        new_data = jax.tree_util.tree_map(lambda n, o: jnp.where(finite, n, o), new_data, data)
        rng, noise_key = jax.random.split(state.rng)
        applied = jnp.where(finite, current[-1], 0.0)
        readings = self._readings(new_data, noise_key, applied, jnp.any(saturated, axis=0), variation)
        return state.replace(
            data=new_data,
            command_history=history,
            rng=rng,
            diverged=state.diverged | ~finite,
            readings=readings,
        )

    def _step(self, state: SimState, motor_current: jax.Array) -> SimState:
        batch = state.diverged.shape[0]
        if motor_current.shape != (batch, C.NUM_JOINTS):
            raise ValueError(
                f"motor_current shape {motor_current.shape}; expected (batch, 18) = ({batch}, 18)"
            )
        return jax.vmap(self.step_one)(state, motor_current)

    # --- sensors -----------------------------------------------------------------------------
    def _readings(self, data: Any, rng: jax.Array, current, saturated, variation) -> Readings:
        sp = self.params.sensor
        k_gyro, k_acc, k_rp = jax.random.split(rng, 3)
        coarse, noise = variation.encoder_step_scale, variation.noise_scale
        motor_counts = sp.motor_encoder_counts * self.params.actuator.gear_ratio / coarse
        sensordata = self.engine.sensordata(data)
        gyro = sensordata[self.gyro_adr : self.gyro_adr + 3]
        accel = sensordata[self.accel_adr : self.accel_adr + 3]
        roll_pitch = sensors.inclination(self.engine.torso_quat(data), variation.gravity, jnp)
        return Readings(
            joint_angle=quantize(data.qpos[self.link_qpos], sp.joint_encoder_counts / coarse),
            motor_angle=quantize(data.qpos[self.rotor_qpos], motor_counts),
            gyro=gyro + noise * sp.gyro_noise * jax.random.normal(k_gyro, (3,), gyro.dtype),
            accelerometer=accel
            + noise * sp.accelerometer_noise * jax.random.normal(k_acc, (3,), accel.dtype),
            roll_pitch=roll_pitch + noise * sp.roll_pitch_noise * jax.random.normal(k_rp, (2,), gyro.dtype),
            motor_current=current,
            current_saturated=saturated,
        )

    # --- helpers -----------------------------------------------------------------------------
    def spring_deflection(self, state: SimState) -> jax.Array:
        """True spring deflection q_sea - phi per joint (..., 18), q_sea = [th1, th2, vth3]
        (batched or single-robot state)."""
        lead = state.data.qpos.shape[:-1]
        q = state.data.qpos[..., self.link_qpos].reshape(*lead, C.NUM_LEGS, 3)
        q_sea = q.at[..., 2].add(q[..., 1])  # vartheta3 = theta2 + theta3 (eq. 4.3)
        phi = state.data.qpos[..., self.rotor_qpos].reshape(*lead, C.NUM_LEGS, 3)
        return (q_sea - phi).reshape(*lead, C.NUM_JOINTS)

    def foot_contact(self, data: Any) -> jax.Array:
        """True foot contacts (6,) of one robot's data: a foot closer than `CONTACT_DISTANCE` to
        the ground (the simulator's truth; the controller estimates contact from spring
        deflection instead, thesis 6.2.3)."""
        return self.engine.foot_contact(data)

    def foot_positions(self, data: Any) -> jax.Array:
        """The feet's positions (6, 3), world frame, of one robot's data."""
        return self.engine.foot_positions(data)

    def torso_quat(self, data: Any) -> jax.Array:
        """The torso's orientation (4,) (w, x, y, z) of one robot's data."""
        return self.engine.torso_quat(data)

    def torso_rotation(self, data: Any) -> jax.Array:
        """The torso's rotation matrix (3, 3), body to world, of one robot's data."""
        return self.engine.torso_rotation(data)

    def torso_subtree_com(self, data: Any) -> jax.Array:
        """The robot's centre of mass (3,) (the torso's subtree) of one robot's data."""
        return self.engine.torso_subtree_com(data)

    def motor_torque(self, data: Any) -> jax.Array:
        """The torques (18,) the motor actuators applied in the last physics substep (N m)."""
        return self.engine.actuator_force(data)[self.actuator_ids]

    def mj_data(self, state: SimState, index: int | None = 0) -> mujoco.MjData:
        """One environment's state as a C MuJoCo MjData (for inspection and comparison); `index`
        None: `state` is one robot's (unbatched)."""
        one = state.data if index is None else jax.tree_util.tree_map(lambda x: x[index], state.data)
        return self.engine.mj_data(one)
