"""The gymnasium front ends: registered ids, check_env (render included), seeding, refused
actions, the vector env against the functional env, NEXT_STEP autoreset, offscreen frames.

Compiles: the single-robot reset/step (shared by every HexapodGymEnv with the default task, and
the reference the vector env is checked against) and the batched reset/step of one small vector
env."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import warnings

import gymnasium
import jax
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import hexapod_mjx.envs  # noqa: F401  (registers the ids)
from hexapod_mjx.envs.gym_env import HexapodGymEnv, HexapodVectorEnv
from hexapod_mjx.envs.task import TaskParams

TICK = 0.004  # s, the control step
SHORT = 5 * TICK  # a 5-step episode
N = 2
ACTIONS = 36


@pytest.fixture(scope="module")
def single() -> HexapodGymEnv:
    env = HexapodGymEnv(task="residual", episode_seconds=SHORT)
    env.reset(seed=0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def venv() -> HexapodVectorEnv:
    env = gymnasium.make_vec(
        "HexapodResidual-v0", num_envs=N, vectorization_mode="vector_entry_point", episode_seconds=SHORT
    )
    env.reset(seed=0)
    yield env
    env.close()


def _actions(seed: int, shape: tuple[int, ...]) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1, 1, shape).astype(np.float32) for _ in range(6)]


# --- registration --------------------------------------------------------------------------------
def test_registered_ids_spaces_and_kwargs(venv):
    plain = gymnasium.make("HexapodPlain-v0", task_params=TaskParams(task="plain", episode_seconds=1.0))
    assert plain.action_space.shape == (18,) and plain.unwrapped.max_episode_steps == 250
    assert plain.unwrapped.functional_env.task.task == "plain"
    with pytest.raises(ValueError, match=r"task_params.task = 'residual'"):
        gymnasium.make("HexapodPlain-v0", task_params=TaskParams())
    assert isinstance(venv.unwrapped, HexapodVectorEnv)
    assert venv.metadata["autoreset_mode"] is gymnasium.vector.AutoresetMode.NEXT_STEP
    assert venv.single_action_space.shape == (ACTIONS,) and venv.action_space.shape == (N, ACTIONS)
    assert venv.observation_space["state"].shape == (N, 118)
    assert venv.observation_space["privileged_state"].shape == (N, 178)


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="render_mode = 'human'; allowed: None or 'rgb_array'"):
        HexapodGymEnv(render_mode="human")
    with pytest.raises(ValueError, match="task = 'walk'; allowed"):
        HexapodGymEnv(task="walk")
    with pytest.raises(ValueError, match=r"episode_seconds = 0; allowed range: finite, > 0 s"):
        HexapodGymEnv(episode_seconds=0)
    with pytest.raises(ValueError, match=r"episode_seconds = inf; allowed range: finite, > 0 s"):
        HexapodVectorEnv(num_envs=1, episode_seconds=float("inf"))
    with pytest.raises(ValueError, match="num_envs = 0; allowed range: integer >= 1"):
        HexapodVectorEnv(num_envs=0)


# --- check_env and rendering ---------------------------------------------------------------------
def _check_and_render() -> dict:
    """check_env on the registered residual env with render_mode rgb_array, then one frame."""
    env = gymnasium.make("HexapodResidual-v0", render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    env.reset(seed=1)
    env.step(np.zeros(ACTIONS, np.float32))
    frame = env.render()
    env.close()
    env.close()  # a second close is allowed
    return {
        "warnings": [str(w.message) for w in caught if "WARN" in str(w.message)],
        "shape": list(frame.shape),
        "dtype": str(frame.dtype),
        "std": float(frame.std()),
    }


def _gl_in_process() -> bool:
    import mujoco

    return getattr(mujoco, "GLContext", None) is not None and mujoco.GLContext.__module__ in (
        "mujoco.egl",
        "mujoco.osmesa",
    )


def test_check_env_and_render():
    if _gl_in_process():
        result = _check_and_render()
    else:  # mujoco was imported (by another test module) before MUJOCO_GL=egl could be set
        tests = pathlib.Path(__file__).parent
        script = (
            f"import json, sys; sys.path.insert(0, {str(tests)!r}); import conftest; "
            "import test_gym_env as t; print('RESULT', json.dumps(t._check_and_render()))"
        )
        run = subprocess.run(
            [sys.executable, "-c", script],
            env={**os.environ, "MUJOCO_GL": "egl"},
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert run.returncode == 0, run.stderr[-3000:]
        result = json.loads(run.stdout.split("RESULT", 1)[1])
    # the only complaints allowed: the infinite observation bounds
    assert all("infinity" in w for w in result["warnings"]), result["warnings"]
    assert result["shape"] == [240, 320, 3] and result["dtype"] == "uint8"
    assert result["std"] > 5.0  # not a blank frame


# --- seeding and the single env ------------------------------------------------------------------
def test_seeded_reset_repeatable(single):
    a, _ = single.reset(seed=7)
    a_next, _ = single.reset()
    b, info = single.reset(seed=7)
    b_next, _ = single.reset()
    c, _ = single.reset(seed=8)
    for key in ("state", "privileged_state"):
        np.testing.assert_array_equal(a[key], b[key])
        np.testing.assert_array_equal(a_next[key], b_next[key])
        assert a[key].dtype == np.float32 and not np.shares_memory(a[key], b[key])
    assert not np.array_equal(a["privileged_state"], c["privileged_state"])
    assert not np.array_equal(a["privileged_state"], a_next["privileged_state"])
    assert info == {"time": 0.0, "elapsed_steps": 0}


def test_single_truncation_and_types(single):
    single.reset(seed=2)
    for k, action in enumerate(_actions(0, (ACTIONS,))[:5], start=1):
        obs, reward, terminated, truncated, info = single.step(action)
        assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
        assert terminated is False and truncated is (k == 5)
        assert info["elapsed_steps"] == k and info["time"] == pytest.approx(k * TICK, rel=1e-5)
        assert all(type(v) in (float, int) for v in info.values())
        assert obs in single.observation_space
    with pytest.raises(RuntimeError, match="episode ended"):
        single.step(np.zeros(ACTIONS, np.float32))
    single.reset()
    single.step(np.zeros(ACTIONS))  # float64 accepted


BAD_ACTIONS = [
    (np.zeros(35, np.float32), r"action shape \(35,\); expected \(36,\)"),
    (np.zeros((1, 36), np.float32), r"action shape \(1, 36\); expected \(36,\)"),
    (np.zeros(36, np.int64), "action dtype int64; allowed: float32 or float64"),
    (np.array([None] * 36), "action dtype object; allowed: float32 or float64"),
    (np.zeros(36, np.float16), "action dtype float16; allowed: float32 or float64"),
    (np.where(np.arange(36) == 3, np.nan, 0.0), r"non-finite element\(s\), first action\[3\] = nan"),
    (np.where(np.arange(36) >= 30, -np.inf, 0.0), r"6 non-finite element\(s\), first action\[30\] = -inf"),
    (np.where(np.arange(36) == 5, 1.5, 0.0), r"outside the allowed range \[-1, 1\], first action\[5\] = 1.5"),
    ([[0.0], [0.0, 1.0]], "action is not an array"),
]


@pytest.mark.parametrize("action,message", BAD_ACTIONS)
def test_bad_action_refused(single, action, message):
    single.reset(seed=3)
    with pytest.raises(ValueError, match=message):
        single.step(action)
    single.step(np.zeros(ACTIONS, np.float32))  # still usable


def test_bad_reset_arguments(venv):
    with pytest.raises(ValueError, match=r"seed = -1; allowed: None or one integer in \[0, 2\*\*31\)"):
        venv.reset(seed=-1)
    with pytest.raises(ValueError, match=r"seed = \[1, 2\]"):
        venv.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="options = .*allowed: None or {}"):
        venv.reset(seed=0, options={"reset_mask": np.ones(N, bool)})


# --- vector env ----------------------------------------------------------------------------------
def test_bad_vector_actions_refused(venv):
    venv.reset(seed=0)
    good = np.zeros((N, ACTIONS), np.float32)
    with pytest.raises(ValueError, match=rf"actions shape \(36,\); expected \({N}, 36\)"):
        venv.step(good[0])
    with pytest.raises(ValueError, match="actions dtype int32; allowed: float32 or float64"):
        venv.step(good.astype(np.int32))
    bad = good.copy()
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"first actions\[1, 2\] = nan; allowed range: finite"):
        venv.step(bad)
    bad[1, 2] = -1.01
    with pytest.raises(ValueError, match=r"outside the allowed range \[-1, 1\], first actions\[1, 2\]"):
        venv.step(bad)
    venv.step(good)


def test_vector_env_matches_functional_env(venv):
    """The vector env's batch against each robot run alone through the functional env (its
    single-robot reset and step: the programs the single env compiled, no new compile)."""
    seed, steps = 11, 4  # before the 5-step time limit
    env = venv.unwrapped.functional_env
    obs, info = venv.reset(seed=seed)
    assert obs in venv.observation_space and np.all(info["elapsed_steps"] == 0)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    states = [reset(key) for key in jax.random.split(jax.random.PRNGKey(seed), N)]
    for k in range(steps + 1):
        if k:
            action = _actions(1, (N, ACTIONS))[k]
            obs, reward, terminated, truncated, infos = venv.step(action)
            states = [step(s, jax.numpy.asarray(a)) for s, a in zip(states, action, strict=True)]
            # float32 round-off of the batched program against the single one: ~5e-6 in reward
            np.testing.assert_allclose(reward, [float(s.reward) for s in states], rtol=1e-4, atol=2e-5)
            np.testing.assert_array_equal(terminated, [float(s.done) > 0.5 for s in states])
            assert not truncated.any() and reward.dtype == np.float64 and terminated.dtype == bool
            np.testing.assert_allclose(infos["alive"], [float(s.metrics["alive"]) for s in states])
        for key in ("state", "privileged_state"):
            expected = np.stack([np.asarray(s.obs[key]) for s in states])
            np.testing.assert_allclose(obs[key], expected, rtol=1e-4, atol=1e-5)


def test_next_step_autoreset(venv):
    venv.reset(seed=5)
    actions = _actions(2, (N, ACTIONS))
    for k in range(5):
        obs, reward, terminated, truncated, infos = venv.step(actions[k])
    last = obs
    assert truncated.all() and not terminated.any() and np.all(reward != 0.0)
    assert np.all(infos["elapsed_steps"] == 5)
    # the next call ignores the actions, resets and returns the first observation of new episodes
    obs, reward, terminated, truncated, infos = venv.step(actions[5])
    assert np.all(reward == 0.0) and not terminated.any() and not truncated.any()
    assert np.all(infos["time"] == 0.0) and np.all(infos["elapsed_steps"] == 0)
    assert not infos["_alive"].any() and infos["_time"].all()
    np.testing.assert_array_equal(obs["state"][:, -ACTIONS:], 0.0)  # last action of a fresh episode
    assert not np.allclose(obs["privileged_state"], last["privileged_state"])
    obs, reward, terminated, truncated, infos = venv.step(actions[0])
    assert np.all(infos["elapsed_steps"] == 1) and np.all(reward != 0.0) and infos["_alive"].all()
    np.testing.assert_allclose(obs["state"][:, -ACTIONS:], actions[0])


def test_the_c_engine_is_a_constructor_argument(venv):
    """``engine="mujoco"`` through gymnasium's kwargs: the same robots from the same seed, the
    same observations to the engines' agreement after a few steps."""
    c = gymnasium.make_vec(
        "HexapodResidual-v0",
        num_envs=N,
        vectorization_mode="vector_entry_point",
        episode_seconds=SHORT,
        engine="mujoco",
    )
    try:
        assert c.unwrapped.batched.env.backend == "mujoco" and venv.unwrapped.batched.env.backend == "mjx"
        obs_c, _ = c.reset(seed=0)
        obs_x, _ = venv.reset(seed=0)
        zero = np.zeros((N, ACTIONS), np.float32)
        for _ in range(3):
            obs_c, reward_c, *_ = c.step(zero)
            obs_x, reward_x, *_ = venv.step(zero)
        for key in obs_x:
            np.testing.assert_allclose(obs_c[key], obs_x[key], atol=0.05, err_msg=key)
        np.testing.assert_allclose(reward_c, reward_x, rtol=0.05, atol=1e-3)
    finally:
        c.close()
