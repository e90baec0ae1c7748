"""HexapodEnv under Brax 0.14.2: the training wrappers (Vmap + Episode + AutoReset) and a tiny
`brax.training.agents.ppo.train` run with the dict observation (policy on "state", value on
"privileged_state"), which needs the `jax.device_put_replicated` shim of
`hexapod_mjx.envs.brax_compat` on JAX 0.10.

These run with 64-bit JAX off, in their own process (tests/test_float32_suite.py): Brax's EpisodeWrapper
creates its counters (``steps``, ``truncation``, ``episode_done``, the episode metrics) with
``jnp.zeros``, i.e. in JAX's default float, and then overwrites ``truncation``/``episode_done``
with values of the env's ``done`` dtype. Under x64 the default float is float64 while the env is
float32, so the wrapped state changes dtype after the first step and every scan over it (the
EpisodeWrapper's action-repeat scan, ppo's unroll) fails with "carry input and carry output
must have equal types". Brax needs the env dtype to be JAX's default float: float32 without x64
(the usual training setup), or ``HexapodEnv(dtype=jnp.float64)`` under x64.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexapod_mjx.envs import brax_compat
from hexapod_mjx.envs.hexapod_env import HexapodEnv

EPISODE = 16
NUM_ENVS = 4


@pytest.fixture(scope="module")
def env():
    return HexapodEnv()


def test_shim_restores_device_put_replicated():
    assert hasattr(jax, "device_put_replicated")
    assert not brax_compat.install()  # already there: a second install is a no-op
    devices = jax.local_devices()
    tree = {"a": jnp.arange(3.0), "b": jnp.int32(7)}
    out = jax.device_put_replicated(tree, devices)
    assert out["a"].shape == (len(devices), 3) and out["b"].shape == (len(devices),)
    np.testing.assert_array_equal(np.asarray(out["a"])[0], np.arange(3.0))
    assert {s.device for s in out["a"].addressable_shards} == set(devices)
    with pytest.raises(ValueError):
        brax_compat.device_put_replicated(tree, [])


def test_training_wrap_reset_step_truncation(env):
    from brax.envs.wrappers import training

    wrapped = training.wrap(env, episode_length=EPISODE, action_repeat=1)
    reset, step = jax.jit(wrapped.reset), jax.jit(wrapped.step)
    state = reset(jax.random.split(jax.random.PRNGKey(0), NUM_ENVS))
    assert state.obs["state"].shape == (NUM_ENVS, 118)
    assert state.obs["privileged_state"].shape == (NUM_ENVS, 178)
    assert state.reward.shape == (NUM_ENVS,) and state.done.dtype == jnp.float32
    actions = jnp.zeros((NUM_ENVS, env.action_size))  # the thesis controller alone: no falls
    for i in range(1, EPISODE + 1):
        state = step(state, actions)
        assert np.all(np.asarray(state.info["steps"]) == i)
        assert np.all(np.isfinite(np.asarray(state.reward)))
        if i < EPISODE:
            assert not np.any(np.asarray(state.done))
    # the episode ended by the time limit (truncation, not a fall) and every metric was summed
    np.testing.assert_array_equal(np.asarray(state.done), 1.0)
    np.testing.assert_array_equal(np.asarray(state.info["truncation"]), 1.0)
    np.testing.assert_array_equal(np.asarray(state.info["episode_metrics"]["length"]), EPISODE)
    assert set(state.metrics) <= set(state.info["episode_metrics"])
    # AutoResetWrapper: the observation is the episode's first again, the counter restarts
    for key in ("state", "privileged_state"):
        np.testing.assert_array_equal(np.asarray(state.obs[key]), np.asarray(state.info["first_obs"][key]))
    state = step(state, actions)
    assert np.all(np.asarray(state.info["steps"]) == 1) and not np.any(np.asarray(state.done))
    assert step._cache_size() == 1  # the wrapped state keeps its dtypes: one compiled step


def test_ppo_train_smoke_dict_obs(env):
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    network_factory = functools.partial(
        ppo_networks.make_ppo_networks,
        policy_obs_key="state",
        value_obs_key="privileged_state",
        policy_hidden_layer_sizes=(16, 16),
        value_hidden_layer_sizes=(16, 16),
    )
    progress = []
    make_policy, params, metrics = ppo.train(
        env,
        num_timesteps=64,
        episode_length=EPISODE,
        num_envs=NUM_ENVS,
        batch_size=NUM_ENVS,
        num_minibatches=1,
        unroll_length=4,
        num_updates_per_batch=1,
        num_evals=1,
        num_eval_envs=NUM_ENVS,
        normalize_observations=True,
        network_factory=network_factory,
        seed=0,
        progress_fn=lambda step, m: progress.append((step, dict(m))),
    )
    assert progress and progress[-1][0] >= 64
    assert "eval/episode_reward" in metrics
    for name, value in metrics.items():
        assert np.all(np.isfinite(np.asarray(value))), name
    for leaf in jax.tree_util.tree_leaves(params):
        assert np.all(np.isfinite(np.asarray(leaf)))
    # the trained policy acts on the "state" observation of one robot
    policy = make_policy(params, deterministic=True)
    obs = {k: jnp.zeros(shape) for k, shape in env.observation_size.items()}
    action, _ = policy(obs, jax.random.PRNGKey(2))
    assert action.shape == (env.action_size,) and np.all(np.abs(np.asarray(action)) <= 1.0)


def test_this_process_runs_with_64_bit_jax_off():
    assert not jax.config.jax_enable_x64
