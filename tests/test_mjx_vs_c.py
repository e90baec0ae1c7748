"""MJX and C MuJoCo agree on a 1 s open-loop trajectory of the full robot (float64)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from hexapod_mjx import constants as C
from hexapod_mjx.controllers.stand import home_hold_reference
from hexapod_mjx.model import build_model
from hexapod_mjx.params import HexapodParams

PARAMS = HexapodParams()
DURATION = 1.0
# Stated tolerance: both engines run the same one-iteration Newton solver in float64 but sum in
# different orders. Measured 2026-12-13: 4e-6 m torso and 3.5e-4 rad joint error after 1 s while
# the body moves ~8 cm; the bounds below leave a margin of ~25x and ~15x.
POSITION_TOL = 1e-4  # m, torso position
ANGLE_TOL = 5e-3  # rad, every joint and motor angle


def _open_loop_torques(m: mujoco.MjModel, n: int) -> np.ndarray:
    """Static hold feed-forward plus 1-3 Hz sinusoids per motor: no feedback at all."""
    ref = home_hold_reference(PARAMS)
    t = np.arange(n) * m.opt.timestep
    freq = 1.0 + 2.0 * np.arange(18) / 17
    wiggle = 0.3 * np.sin(2 * np.pi * freq[None, :] * t[:, None] + np.arange(18))
    ctrl = np.zeros((n, m.nu))
    ids = [m.actuator(a).id for a in C.MOTOR_ACTUATORS]
    ctrl[:, ids] = ref.feedforward_torque[None, :] + wiggle
    return ctrl


def test_mjx_matches_c_mujoco_open_loop():
    m = build_model(PARAMS)
    n = int(round(DURATION / m.opt.timestep))
    ctrl = _open_loop_torques(m, n)

    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key(C.HOME_KEY).id)
    c_qpos = np.zeros((n, m.nq))
    for i in range(n):
        d.ctrl[:] = ctrl[i]
        mujoco.mj_step(m, d)
        c_qpos[i] = d.qpos

    mx = mjx.put_model(m)
    dx = mjx.make_data(mx).replace(qpos=jnp.asarray(m.key(C.HOME_KEY).qpos))
    dx = jax.jit(mjx.forward)(mx, dx)  # settles the int dtypes of the carry under x64

    @jax.jit
    def rollout(dx, ctrl):
        def body(dx, u):
            dx = mjx.step(mx, dx.replace(ctrl=u))
            return dx, dx.qpos

        return jax.lax.scan(body, dx, ctrl)[1]

    x_qpos = np.asarray(rollout(dx, jnp.asarray(ctrl)))
    assert x_qpos.dtype == np.float64
    # the trajectory moves: the open-loop motors shift the body by centimetres
    assert np.abs(c_qpos[-1, :3] - c_qpos[0, :3]).max() > 5e-3
    assert np.abs(x_qpos[:, :3] - c_qpos[:, :3]).max() < POSITION_TOL
    assert np.abs(x_qpos[:, 7:] - c_qpos[:, 7:]).max() < ANGLE_TOL
