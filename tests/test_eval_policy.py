"""The residual policy in the evaluation and the runtime: one operation chain
(`runtime.policy.apply_ops`) for NumPy and JAX, equal to the runtime's buffered `MlpPolicy`, and
one per-tick policy step (`eval.walk.policy_step`) whose NumPy and JAX results agree and whose
observation is the residual task's (`controllers.residual.sensed_observation`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexapod_mjx.controllers import config, residual
from hexapod_mjx.controllers.residual import ResidualScales
from hexapod_mjx.eval import sim2sim
from hexapod_mjx.eval.walk import ResidualPolicy, Segment, initial_poses, policy_step, zero_policy
from hexapod_mjx.runtime.policy import MlpPolicy, PolicyOp, apply_ops
from hexapod_mjx.sim import HexapodSim

N_IN, N_OUT = residual.observation_size(), 36


def random_ops(seed=0, hidden=16):
    """normalizer, Gemm-as-MatMul+Add, Elu, MatMul+Add, Tanh: the shape of rsl-rl's export."""
    rng = np.random.default_rng(seed)
    return [
        PolicyOp("Sub", rng.normal(size=N_IN), 1.0),
        PolicyOp("Div", rng.uniform(0.5, 2.0, size=N_IN), 1.0),
        PolicyOp("MatMul", rng.normal(size=(N_IN, hidden)) / np.sqrt(N_IN), 1.0),
        PolicyOp("Add", rng.normal(size=hidden), 1.0),
        PolicyOp("Elu", None, 1.0),
        PolicyOp("MatMul", rng.normal(size=(hidden, N_OUT)), 1.0),
        PolicyOp("Add", rng.normal(size=N_OUT), 1.0),
        PolicyOp("Tanh", None, 1.0),
    ]


def test_apply_ops_equals_the_runtime_policy_and_batches():
    ops = random_ops()
    obs = np.random.default_rng(1).normal(size=(5, N_IN))
    runtime = MlpPolicy(ops, N_IN, N_OUT)
    expected = np.stack([runtime(o).copy() for o in obs])
    np.testing.assert_allclose(apply_ops(ops, obs, np), expected, rtol=0, atol=1e-12)
    got = jax.jit(lambda x: apply_ops(ops, x, jnp))(jnp.asarray(obs))
    np.testing.assert_allclose(np.asarray(got), expected, atol=1e-12)
    assert np.abs(expected).max() < 1.0 and np.abs(expected).std() > 0.1  # the tanh head is active
    with pytest.raises(ValueError, match="allowed"):
        apply_ops([PolicyOp("Softmax", None, 1.0)], obs, np)


def test_policy_step_numpy_equals_jax_and_builds_the_task_observation():
    rng = np.random.default_rng(2)
    policy = ResidualPolicy(random_ops(3), ResidualScales(foot_offset=0.04, current=1.0, gain=0.6))
    joint, motor = rng.normal(size=18), rng.normal(size=18)
    gyro, roll_pitch = rng.normal(size=3), rng.normal(size=2) * 0.05
    memory = (
        joint - 0.004 * rng.normal(size=18),
        motor - 0.004 * rng.normal(size=18),
        rng.uniform(-1, 1, 36),
    )
    home = (rng.normal(size=18), rng.normal(size=18))
    phase, command, dt = 0.3, np.array([0.1, -0.02, 0.2]), 0.004
    args = (joint, motor, gyro, roll_pitch, memory, phase, command, home, dt)
    res_np, mem_np = policy_step(policy, *args, np)
    res_jax, mem_jax = jax.jit(lambda *a: policy_step(policy, *a, jnp))(*args)
    np.testing.assert_allclose(np.asarray(res_jax.foot_offset), res_np.foot_offset, atol=1e-5)
    np.testing.assert_allclose(np.asarray(res_jax.current), res_np.current, atol=1e-5)
    # the action is the chain on the residual task's observation, clipped, times the gain, scaled
    obs = residual.sensed_observation(
        gyro=gyro,
        roll_pitch=roll_pitch,
        joint=joint - home[0],
        motor=motor - home[1],
        joint_rate=(joint - memory[0]) / dt,
        motor_rate=(motor - memory[1]) / dt,
        gait_phase=phase,
        command=command,
        last_action=memory[2],
    )
    action = 0.6 * np.clip(apply_ops(policy.ops, obs.astype(np.float32), np), -1, 1)
    np.testing.assert_allclose(mem_np[2], action, atol=1e-6)
    np.testing.assert_allclose(res_np.current, 1.0 * action[18:], atol=1e-6)
    np.testing.assert_allclose(res_np.foot_offset, 0.04 * action[:18].reshape(6, 3), atol=1e-6)
    assert mem_np[0] is joint and mem_np[1] is motor  # the next tick's rates start from these


def test_zero_policy_walks_exactly_like_the_base_controller():
    """The evaluation runs the MJX controllers without a policy through the residual's program
    with `zero_policy` (to share its compilation): that walk must be the base's, bit for bit.
    Checked here on the C MuJoCo walk, which runs the same `policy_step`."""
    policy = ResidualPolicy(random_ops(4), ResidualScales(0.04, 1.0))
    zero = zero_policy(policy)
    obs = np.random.default_rng(5).normal(size=(7, N_IN))
    assert np.count_nonzero(apply_ops(zero.ops, obs, np)) == 0
    assert np.count_nonzero(apply_ops(policy.ops, obs, np)) > 0
    ctrl = config.default_controller().controller
    poses = np.asarray(initial_poses(HexapodSim(ctrl.robot), 1, 0))
    segments = [Segment(0.0, vx=0.12)]
    base = sim2sim.c_mujoco_walk(ctrl, segments, 0.4, poses)
    with_zero = sim2sim.c_mujoco_walk(ctrl, segments, 0.4, poses, zero)
    with_policy = sim2sim.c_mujoco_walk(ctrl, segments, 0.4, poses, policy)
    assert np.array_equal(base.base, with_zero.base) and np.array_equal(base.joints, with_zero.joints)
    assert not np.allclose(base.joints, with_policy.joints, atol=1e-4)  # a policy does act
