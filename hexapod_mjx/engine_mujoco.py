"""The C MuJoCo engine of `hexapod_mjx.sim.HexapodSim` (``engine="mujoco"``): one physics substep
of a whole batch of robots per call, on MuJoCo's own thread pool (`mujoco.rollout.Rollout`),
reached from the jitted closed loop through ``jax.pure_callback``.

The simulator's actuation (delay line and motor model, `hexapod_mjx.actuation`), its sensor models
and the controller stay in JAX, the same code as with MJX; only the physics step runs in C, in
float64. The robot's C MuJoCo state lives in the JAX state as raw bits (`CData.physics`: MuJoCo's
``mjSTATE_FULLPHYSICS`` vector and the solver's warm start, float64 viewed as uint32 pairs), so it
survives jit, vmap, scan and ``jnp.where`` resets losslessly whatever the simulator's dtype; the
quantities the callers read (qpos, qvel, the IMU sensors, the feet, the torso) come back beside it
in the simulator's dtype. No gradients: a `jax.grad` through this engine fails.

The C model is the simulator's model (`model.hexapod_mjcf`) with three additions that leave its
dynamics as they are (`engine_mjcf`): sensors for the quantities MJX's data holds and rollouts do
not return (foot positions, torso orientation and subtree centre of mass, per-foot contact and
distance), a contact gap of `CONTACT_DISTANCE` on the foot-floor pairs (contacts up to that far
are detected but excluded from the solver, so the contact sensors see a foot as near as MJX's
`foot_contact` does), and MuJoCo's automatic reset on bad accelerations disabled (a diverging
robot turns non-finite and is flagged by the simulator, as with MJX, instead of jumping back to
its model's reference pose).

Per-robot physics (domain randomization and the battery's slopes, `sim.PhysicsVariation`: the
`model.VARIED_FIELDS`, gravity among them): each call receives every
robot's varied model arrays and keeps one C model per robot of each batch size; only rows
that changed since the last call with that batch size are written. Like MJX with `HexapodSim.model_for`, the
body masses' derived subtree masses follow the masses, the other derived constants (``mj_setConst``)
stay nominal.

The warm start of the next step is the solver's acceleration of this one, recovered exactly from
the semi-implicit Euler update ``qvel' = qvel + h qacc`` (the model integrates with Euler and
implicit damping disabled, checked at construction).
"""

from __future__ import annotations

import copy
import math
import threading
import weakref
import xml.etree.ElementTree as ET
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import rollout

from hexapod_mjx import constants as C
from hexapod_mjx import scaleout
from hexapod_mjx.model import VARIED_FIELDS, hexapod_mjcf, model_indices, varied_arrays
from hexapod_mjx.params import HexapodParams

CONTACT_DISTANCE = C.CONTACT_DISTANCE
FULLPHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
CONTROL_SPEC = mujoco.mjtState.mjSTATE_CTRL.value | mujoco.mjtState.mjSTATE_XFRC_APPLIED.value


def engine_mjcf(params: HexapodParams) -> str:
    """The simulator's MJCF with this engine's sensors, foot contact gap and no auto-reset
    (module docstring); sensor order: the model's own, then per foot (contact found, distance),
    per foot its position, the torso's quaternion, the torso's subtree centre of mass."""
    root = ET.fromstring(hexapod_mjcf(params))
    for pair in root.iter("pair"):
        pair.set("gap", repr(CONTACT_DISTANCE))
    option = root.find("option")
    flag = option.find("flag")
    if flag is None:
        flag = ET.SubElement(option, "flag")
    flag.set("autoreset", "disable")
    sensor = root.find("sensor")
    for geom in C.FOOT_GEOMS:
        ET.SubElement(
            sensor, "contact", geom1=geom, geom2=C.FLOOR, num="1", data="found dist", reduce="mindist"
        )
    for geom in C.FOOT_GEOMS:
        ET.SubElement(sensor, "framepos", objtype="geom", objname=geom)
    ET.SubElement(sensor, "framequat", objtype="body", objname=C.TORSO)
    ET.SubElement(sensor, "subtreecom", body=C.TORSO)
    return ET.tostring(root, encoding="unicode")


@struct.dataclass
class CData:
    """One robot's C MuJoCo state and the quantities read from it (batched: a leading axis).

    ``physics`` is the truth the engine steps; the other fields are read-outs of it in the
    simulator's dtype (the feet, torso and sensors at the start of the last physics step, as MJX's
    data holds them after `mjx.step`), except ``ctrl`` and ``xfrc_applied``, the inputs of the
    next step (MuJoCo's names: actuator controls, forces on the bodies).
    """

    physics: jax.Array  # (2 (nstate + nv),) uint32: float64 FULLPHYSICS state, then the warm start
    qpos: jax.Array  # (nq,)
    qvel: jax.Array  # (nv,)
    ctrl: jax.Array  # (nu,) actuator controls of the next step (N m: gear 1, gain 1)
    xfrc_applied: jax.Array  # (nbody, 6) force and torque on each body during the next step
    actuator_force: jax.Array  # (nu,) the actuator forces of the last step (= its ctrl)
    sensordata: jax.Array  # (nsensordata,) the simulator model's own sensors (gyro, accelerometer)
    foot_contact: jax.Array  # (6,) bool: a foot closer than CONTACT_DISTANCE to the floor
    foot_pos: jax.Array  # (6, 3) foot geom positions, world frame
    torso_quat: jax.Array  # (4,) torso orientation (w, x, y, z)
    torso_subtree_com: jax.Array  # (3,) centre of mass of the torso's subtree (the robot)


class _Layout(NamedTuple):
    """Sizes and offsets of the C model's state and sensor vectors."""

    nstate: int
    nq: int
    nv: int
    nu: int
    nbody: int
    nsensor_own: int  # the simulator model's own sensors come first
    contact: slice  # (6, 2) found, distance
    foot_pos: slice
    torso_quat: slice
    subtree_com: slice


def _layout(m: mujoco.MjModel, own_sensors: int) -> _Layout:
    nstate = mujoco.mj_stateSize(m, FULLPHYSICS)
    if nstate != 1 + m.nq + m.nv + m.na:
        raise ValueError(
            f"engine='mujoco': FULLPHYSICS state of {nstate} numbers; expected time, qpos, qvel, act"
        )
    at = own_sensors
    spans = []
    for size in (2 * C.NUM_LEGS, 3 * C.NUM_LEGS, 4, 3):
        spans.append(slice(at, at + size))
        at += size
    if at != m.nsensordata:
        raise ValueError(f"engine='mujoco': {m.nsensordata} sensor numbers; expected {at}")
    return _Layout(nstate, m.nq, m.nv, m.nu, m.nbody, own_sensors, *spans)


def default_threads() -> int:
    """The cores this process may use (its CPU affinity) shared among the processes the
    launcher started on this machine (``LOCAL_WORLD_SIZE``), at least 1."""
    return max(1, scaleout.usable_cores() // max(1, scaleout.place().local_world_size))


class _RobotModels:
    """The C models of one batch size, one per row (`models`, what `rollout` takes), each
    holding the varied arrays it was last given."""

    def __init__(self, nominal: mujoco.MjModel, batch: int, nominal_arrays: tuple[np.ndarray, ...]):
        self.models = [copy.copy(nominal) for _ in range(batch)]
        self.arrays = tuple(np.broadcast_to(a, (batch, *a.shape)).copy() for a in nominal_arrays)

    def update(self, arrays: tuple[np.ndarray, ...], parents: np.ndarray) -> None:
        batch = len(self.models)
        changed = np.zeros(batch, bool)
        for new, old in zip(arrays, self.arrays, strict=True):
            changed |= np.any((new != old).reshape(batch, -1), axis=1)
        for i in np.flatnonzero(changed):
            m = self.models[i]
            friction, mass, inertia, ipos, stiffness, gravity = (a[i] for a in arrays)
            m.pair_friction[:] = friction
            m.body_mass[:] = mass
            m.body_inertia[:] = inertia
            m.body_ipos[:] = ipos
            m.tendon_stiffness[:] = stiffness
            m.opt.gravity[:] = gravity
            m.body_subtreemass[:] = subtree_mass(mass, parents)
            for store, a in zip(self.arrays, arrays, strict=True):
                store[i] = a[i]


def subtree_mass(mass: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """The mass of each body's subtree (MuJoCo's ``body_subtreemass``) from the body masses and
    the parent of each body (bodies numbered after their parents, as MuJoCo numbers them)."""
    total = np.array(mass, np.float64)
    for body in range(len(total) - 1, 0, -1):
        total[parents[body]] += total[body]
    return total


class MujocoEngine:
    """C MuJoCo physics for `HexapodSim` (module docstring).

    Args:
      params: the robot.
      dtype: the simulator's float dtype (the read-outs' dtype).
      threads: worker threads of the rollout pool (default `default_threads`).
    """

    name = "mujoco"
    differentiable = False

    def __init__(self, params: HexapodParams, dtype: Any, threads: int | None = None):
        threads = default_threads() if threads is None else threads
        if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
            raise ValueError(f"threads = {threads!r}; allowed range: integer >= 1")
        self.dtype = jnp.dtype(dtype)
        self.threads = int(threads)
        own = self.plain_model = mujoco.MjModel.from_xml_string(hexapod_mjcf(params))
        m = self.mj_model = mujoco.MjModel.from_xml_string(engine_mjcf(params))
        if m.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER or not (
            m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP
        ):
            raise ValueError(
                "engine='mujoco' needs SimParams with the Euler integrator and implicit damping off "
                "(its warm start is recovered from the Euler update)"
            )
        if not (np.all(m.actuator_gear[:, 0] == 1) and np.all(m.actuator_gainprm[:, 0] == 1)):
            raise ValueError("engine='mujoco': motor actuators must have gear 1 and gain 1")
        self.layout = _layout(m, own.nsensordata)
        self.sim_dt = float(m.opt.timestep)
        self.parents = np.array(m.body_parentid)
        index = model_indices(m)
        self.actuator_ids = index.actuator_ids
        self.home_qpos = np.array(m.key(C.HOME_KEY).qpos)
        self._placeholder = np.concatenate([[0.0], self.home_qpos, np.zeros(m.nv)])
        self.nominal_arrays = tuple(np.array(a, np.float64) for a in varied_arrays(m))
        # One thread: the calling thread steps the batch (no pool to hand it to: measured faster).
        self._pool = rollout.Rollout(nthread=0 if self.threads == 1 else self.threads)
        weakref.finalize(self, self._pool.close)
        self._datas = [mujoco.MjData(m) for _ in range(self.threads)]
        self._models: dict[int, _RobotModels] = {}
        self._lock = threading.Lock()

    # --- the JAX side --------------------------------------------------------------------------
    def model_for(self, variation) -> tuple[jax.Array, ...]:
        """One robot's varied model arrays (`VARIED_FIELDS`), the model the callbacks receive."""
        return tuple(getattr(variation, f) for f in VARIED_FIELDS)

    def nominal_model(self) -> tuple[np.ndarray, ...]:
        """The model's arrays as built (`VARIED_FIELDS`)."""
        return self.nominal_arrays

    def init(self, model: tuple[jax.Array, ...], qpos: jax.Array) -> CData:
        """One robot at rest at `qpos`, its read-outs computed (``mj_forward``); zero warm start
        (as MJX's fresh data)."""
        lay = self.layout
        zero = jnp.zeros((1,), self.dtype)
        state = jnp.concatenate([zero, qpos.astype(self.dtype), jnp.zeros((lay.nv,), self.dtype)])
        return self._call(
            self._init_host,
            model,
            state,
            jnp.zeros((lay.nu,), self.dtype),
            jnp.zeros((lay.nbody, 6), self.dtype),
        )

    def step(self, model: tuple[jax.Array, ...], data: CData, torque: jax.Array) -> CData:
        """One physics substep of one robot with the motor torques `torque` (nu,) (vmap-safe:
        under vmap one callback steps the whole batch)."""
        ctrl = data.ctrl.at[self.actuator_ids].set(torque.astype(self.dtype))
        return self._call(self._step_host, model, data.physics, ctrl, data.xfrc_applied)

    def _call(self, host, model, first, ctrl, xfrc) -> CData:
        lay, dt = self.layout, self.dtype
        raw = 2 * (lay.nstate + lay.nv)
        shapes = (
            jax.ShapeDtypeStruct((raw,), jnp.uint32),
            jax.ShapeDtypeStruct((lay.nq,), dt),
            jax.ShapeDtypeStruct((lay.nv,), dt),
            jax.ShapeDtypeStruct((self.mj_model.nsensordata,), dt),
        )
        physics, qpos, qvel, sensors = jax.pure_callback(
            host, shapes, first, ctrl, xfrc, *model, vmap_method="broadcast_all"
        )
        contact = sensors[lay.contact].reshape(C.NUM_LEGS, 2)
        return CData(
            physics=physics,
            qpos=qpos,
            qvel=qvel,
            ctrl=ctrl,
            xfrc_applied=xfrc,
            actuator_force=ctrl,
            sensordata=sensors[: lay.nsensor_own],
            foot_contact=(contact[:, 0] > 0) & (contact[:, 1] < CONTACT_DISTANCE),
            foot_pos=sensors[lay.foot_pos].reshape(C.NUM_LEGS, 3),
            torso_quat=sensors[lay.torso_quat],
            torso_subtree_com=sensors[lay.subtree_com],
        )

    # --- the host side -------------------------------------------------------------------------
    def _init_host(self, state, ctrl, xfrc, *model):
        lead = state.shape[:-1]
        batch = math.prod(lead)
        lay = self.layout
        full = np.zeros((batch, lay.nstate + lay.nv))
        full[:, : lay.nstate] = np.asarray(state, np.float64).reshape(batch, lay.nstate)
        return self._run(full, ctrl, xfrc, model, lead, keep_state=True)

    def _step_host(self, physics, ctrl, xfrc, *model):
        lead = physics.shape[:-1]
        batch = math.prod(lead)
        full = np.ascontiguousarray(physics).reshape(batch, -1).view(np.float64)
        return self._run(full, ctrl, xfrc, model, lead, keep_state=False)

    def _run(self, full, ctrl, xfrc, model, lead, keep_state):
        """Steps every robot of the batch once from ``full`` (batch, nstate + nv) float64."""
        lay = self.layout
        batch = full.shape[0]
        nstate, nq, nv = lay.nstate, lay.nq, lay.nv
        state0 = full[:, :nstate].copy()  # writable (the callback's inputs are read-only views)
        warm0 = full[:, nstate:].copy()
        control = np.empty((batch, 1, lay.nu + 6 * lay.nbody))
        control[:, 0, : lay.nu] = np.asarray(ctrl).reshape(batch, lay.nu)
        control[:, 0, lay.nu :] = np.asarray(xfrc).reshape(batch, 6 * lay.nbody)
        # C MuJoCo would zero a non-finite control (or reset a non-finite state) with a warning;
        # the robot is flagged instead, as with MJX: its next state is NaN, which the simulator
        # freezes and marks diverged. C MuJoCo steps a placeholder (the home pose) in its place.
        bad = ~np.all(np.isfinite(control), axis=(1, 2)) | ~np.all(np.isfinite(full), axis=1)
        control[bad] = 0.0
        state0[bad] = self._placeholder
        warm0[bad] = 0.0
        arrays = tuple(
            np.asarray(a, np.float64).reshape(batch, *n.shape)
            for a, n in zip(model, self.nominal_arrays, strict=True)
        )
        state1 = np.empty((batch, 1, nstate))
        sensors = np.empty((batch, 1, self.mj_model.nsensordata))
        with self._lock:
            robots = self._models.get(batch)
            if robots is None:
                robots = self._models[batch] = _RobotModels(self.mj_model, batch, self.nominal_arrays)
            robots.update(arrays, self.parents)
            self._pool.rollout(
                robots.models,
                self._datas,
                state0,
                control,
                control_spec=CONTROL_SPEC,
                skip_checks=True,
                nstep=1,
                initial_warmstart=warm0,
                state=state1,
                sensordata=sensors,
            )
        state1 = state1[:, 0]
        qvel0, qvel1 = state0[:, 1 + nq : 1 + nq + nv], state1[:, 1 + nq : 1 + nq + nv]
        if keep_state:  # a reset: the robot stays where it is, read at rest, zero warm start
            new = np.concatenate([state0, np.zeros((batch, nv))], axis=1)
        else:  # Euler without implicit damping: qvel' = qvel + h qacc, qacc the next warm start
            new = np.concatenate([state1, (qvel1 - qvel0) / self.sim_dt], axis=1)
        new[bad, 1:] = np.nan
        dt = self.dtype
        q = new[:, 1 : 1 + nq]
        v = new[:, 1 + nq : 1 + nq + nv]
        return (
            np.ascontiguousarray(new).view(np.uint32).reshape(*lead, -1),
            q.astype(dt).reshape(*lead, nq),
            v.astype(dt).reshape(*lead, nv),
            sensors[:, 0].astype(dt).reshape(*lead, -1),
        )

    # --- read-outs (the MJX engine's names) -------------------------------------------------------
    def sensordata(self, data: CData) -> jax.Array:
        return data.sensordata

    def foot_contact(self, data: CData) -> jax.Array:
        return data.foot_contact

    def foot_positions(self, data: CData) -> jax.Array:
        return data.foot_pos

    def torso_quat(self, data: CData) -> jax.Array:
        return data.torso_quat

    def torso_rotation(self, data: CData) -> jax.Array:
        """The torso's rotation matrix (3, 3) from its unit quaternion (MuJoCo's ``mju_quat2Mat``)."""
        w, x, y, z = (data.torso_quat[..., i] for i in range(4))
        return jnp.stack(
            [
                jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
            ],
            -2,
        )

    def torso_subtree_com(self, data: CData) -> jax.Array:
        return data.torso_subtree_com

    def actuator_force(self, data: CData) -> jax.Array:
        return data.actuator_force

    # --- inspection ----------------------------------------------------------------------------
    def mj_data(self, data: CData) -> mujoco.MjData:
        """One robot's state as a C MuJoCo MjData of the simulator's model (`model.build_model`,
        without this engine's extra sensors), forward computed."""
        lay, m = self.layout, self.plain_model
        full = np.ascontiguousarray(np.asarray(data.physics)).view(np.float64)
        d = mujoco.MjData(m)
        mujoco.mj_setState(m, d, full[: lay.nstate], FULLPHYSICS)
        d.qacc_warmstart[:] = full[lay.nstate :]
        d.ctrl[:] = np.asarray(data.ctrl)
        d.xfrc_applied[:] = np.asarray(data.xfrc_applied)
        mujoco.mj_forward(m, d)
        return d
