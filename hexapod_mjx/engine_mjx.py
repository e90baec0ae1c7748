"""The MJX engine of `hexapod_mjx.sim.HexapodSim` (``engine="mjx"``, the default): one physics
substep of one robot as `mjx.step` (vmap batches it, ``jax.grad`` differentiates it), and the
quantities the simulator's callers read from MJX's data.

The C MuJoCo engine (`hexapod_mjx.engine_mujoco`) has the same methods; `HexapodSim` calls only
these, so the actuation, the sensor models and the closed loop are one code for both.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from hexapod_mjx import constants as C
from hexapod_mjx.mjx_import import mjx
from hexapod_mjx.model import OPTION_FIELDS, VARIED_FIELDS, build_model, model_indices, varied_arrays
from hexapod_mjx.params import ContactSmoothing, HexapodParams


def cast_floats(tree, dtype):
    """Casts every floating leaf (jax or numpy; numpy stays numpy, as MJX keeps some static): keeps
    scan carries at one dtype when jax_enable_x64 promotes intermediate results."""

    def cast(x):
        if isinstance(x, (jax.Array, np.ndarray)) and jnp.issubdtype(x.dtype, jnp.floating):
            return x.astype(dtype)
        return x

    return jax.tree_util.tree_map(cast, tree)


def smoothed(model: mjx.Model, smoothing: ContactSmoothing) -> mjx.Model:
    """The model with its foot-floor contact pairs softened as `smoothing` says (solref
    ``(timeconst, dampratio)``, the solimp width); every other field as it was."""
    solref = jnp.broadcast_to(
        jnp.asarray([smoothing.timeconst, smoothing.dampratio], model.pair_solref.dtype),
        model.pair_solref.shape,
    )
    solimp = model.pair_solimp.at[:, 2].set(smoothing.width)
    return model.replace(pair_solref=solref, pair_solimp=solimp)


def with_smoothed_backward(step, smoothing: ContactSmoothing):
    """`step(model, data, torque) -> data` whose forward is `step`'s and whose vector-Jacobian
    product is that of `step` on the `smoothed` model, linearized at the same (model, data,
    torque): the real trajectory, the smoothed model's sensitivities (a `jax.custom_vjp`)."""

    @jax.custom_vjp
    def stepped(model, data, torque):
        return step(model, data, torque)

    def forward(model, data, torque):
        return step(model, data, torque), (model, data, torque)

    def backward(inputs, cotangent):
        _, vjp = jax.vjp(lambda m, d, t: step(smoothed(m, smoothing), d, t), *inputs)
        return vjp(cotangent)

    stepped.defvjp(forward, backward)
    return stepped


class MjxEngine:
    """MJX physics for `HexapodSim`, in the simulator's dtype.

    Args:
      params: the robot.
      dtype: float32 or float64.
      backward: None (default): ``jax.grad`` differentiates the step itself; a
        `ContactSmoothing`: the step's gradient is the smoothed contact model's
        (`with_smoothed_backward`), the forward unchanged.
    """

    name = "mjx"
    differentiable = True

    def __init__(self, params: HexapodParams, dtype: Any, backward: ContactSmoothing | None = None):
        self.dtype = jnp.dtype(dtype)
        self.backward = backward
        self._step = (
            self._exact_step if backward is None else with_smoothed_backward(self._exact_step, backward)
        )
        self.mj_model = build_model(params)
        self.model = cast_floats(mjx.put_model(self.mj_model), self.dtype)
        index = model_indices(self.mj_model)
        self.actuator_ids, self.torso_id, self.foot_geoms = (
            index.actuator_ids,
            index.torso_id,
            index.foot_geoms,
        )

    def nominal_model(self) -> tuple[jax.Array, ...]:
        """The model's varied arrays as built (`VARIED_FIELDS`)."""
        return varied_arrays(self.model)

    def model_for(self, variation) -> mjx.Model:
        """The MJX model with one robot's varied arrays (traced fields are fine: vmap, grad)."""
        fields = {f: getattr(variation, f) for f in VARIED_FIELDS}
        options = self.model.opt.replace(**{f: fields.pop(f) for f in OPTION_FIELDS})
        return self.model.replace(opt=options, **fields)

    def init(self, model: mjx.Model, qpos: jax.Array) -> mjx.Data:
        """One robot at rest at `qpos`, kinematics and sensors computed (`mjx.forward`)."""
        data = cast_floats(mjx.make_data(model), self.dtype)
        data = data.replace(qpos=jnp.asarray(qpos, self.dtype))
        return cast_floats(mjx.forward(model, data), self.dtype)

    def step(self, model: mjx.Model, data: mjx.Data, torque: jax.Array) -> mjx.Data:
        """One physics substep with the motor torques `torque` (nu,) on the rotors (its gradient:
        the constructor's `backward`)."""
        return self._step(model, data, torque)

    def _exact_step(self, model: mjx.Model, data: mjx.Data, torque: jax.Array) -> mjx.Data:
        ctrl = data.ctrl.at[self.actuator_ids].set(torque)
        # Cast back: under jax_enable_x64 MJX promotes some float32 arrays to float64.
        return cast_floats(mjx.step(model, data.replace(ctrl=ctrl)), self.dtype)

    # --- read-outs ---------------------------------------------------------------------------
    def sensordata(self, data: mjx.Data) -> jax.Array:
        return data.sensordata

    def foot_contact(self, data: mjx.Data) -> jax.Array:
        """(6,) a foot closer than `constants.CONTACT_DISTANCE` to the ground."""
        contact = data._impl.contact if hasattr(data, "_impl") else data.contact  # MJX 3.17 moved it
        near = (contact.dist < C.CONTACT_DISTANCE)[:, None]
        touches = (contact.geom[:, :, None] == self.foot_geoms[None, None, :]).any(axis=1) & near
        return jnp.any(touches, axis=0)

    def foot_positions(self, data: mjx.Data) -> jax.Array:
        return data.geom_xpos[self.foot_geoms]

    def torso_quat(self, data: mjx.Data) -> jax.Array:
        return data.xquat[self.torso_id]

    def torso_rotation(self, data: mjx.Data) -> jax.Array:
        return data.xmat[self.torso_id]

    def torso_subtree_com(self, data: mjx.Data) -> jax.Array:
        return data.subtree_com[self.torso_id]

    def actuator_force(self, data: mjx.Data) -> jax.Array:
        return data.actuator_force

    def mj_data(self, data: mjx.Data) -> mujoco.MjData:
        """One robot's state as a C MuJoCo MjData."""
        return mjx.get_data(self.mj_model, data)
