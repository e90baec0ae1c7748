"""The one start pose (`model.start_pose`) against a hand-computed case, and both of its callers
(`envs.randomize.random_pose` in JAX, the runtime's C MuJoCo backend in NumPy) equal to it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from hexapod_mjx import constants as C
from hexapod_mjx import model
from hexapod_mjx.envs import randomize
from hexapod_mjx.params import HexapodParams
from hexapod_mjx.runtime.mujoco_backend import MujocoHardware
from hexapod_mjx.sim import HexapodSim

ROBOT = HexapodParams()


def test_start_pose_of_known_draws():
    home = model.home_qpos(ROBOT)
    index = model.model_indices(model.build_model(ROBOT))
    offset = np.linspace(-0.02, 0.02, 18)
    q = model.start_pose(home, index.link_qpos, index.rotor_qpos, np.pi / 2, 0.004, offset)
    np.testing.assert_array_equal(q[:2], home[:2])
    assert q[2] == home[2] + 0.004
    np.testing.assert_allclose(q[3:7], [np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)], rtol=1e-15)
    np.testing.assert_array_equal(q[index.link_qpos], home[index.link_qpos] + offset)
    np.testing.assert_array_equal(q[index.rotor_qpos], home[index.rotor_qpos] + offset)
    # JAX gives the same numbers
    qj = model.start_pose(
        jnp.asarray(home), index.link_qpos, index.rotor_qpos, np.pi / 2, 0.004, jnp.asarray(offset), jnp
    )
    np.testing.assert_array_equal(np.asarray(qj), q)


def test_random_pose_and_the_backend_start_from_start_pose():
    sim = HexapodSim(ROBOT, jnp.float64)
    key = jax.random.PRNGKey(3)
    k_yaw, k_joint, k_drop = jax.random.split(key, 3)
    yaw = jax.random.uniform(k_yaw, (), jnp.float64, -jnp.pi, jnp.pi)
    drop = jax.random.uniform(k_drop, (), jnp.float64, maxval=model.START_DROP)
    noise = jax.random.uniform(
        k_joint, (18,), jnp.float64, -model.START_JOINT_SPREAD, model.START_JOINT_SPREAD
    )
    expected = model.start_pose(
        sim.home_qpos, sim.link_qpos, sim.rotor_qpos, float(yaw), float(drop), np.asarray(noise)
    )
    np.testing.assert_allclose(np.asarray(randomize.random_pose(key, sim)), expected, rtol=0, atol=1e-15)
    # the backend draws yaw, drop and the offsets from NumPy's generator, in that order, and starts
    # from its model's keyframe
    hw = MujocoHardware(ROBOT, seed=7)
    hw.open()
    rng = np.random.default_rng(7)
    yaw, drop = rng.uniform(-np.pi, np.pi), rng.uniform(0.0, model.START_DROP)
    noise = rng.uniform(-model.START_JOINT_SPREAD, model.START_JOINT_SPREAD, 18)
    index, home = hw.index, hw.model.key(C.HOME_KEY).qpos  # the MJCF keyframe: home_qpos as written
    expected = model.start_pose(home, index.link_qpos, index.rotor_qpos, yaw, drop, noise)
    np.testing.assert_array_equal(hw.data.qpos, expected)
