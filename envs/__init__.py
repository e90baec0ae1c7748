"""Environments over the hexapod simulator (installed as ``hexapod_mjx.envs``).

Importing this package registers the gymnasium ids (when gymnasium is installed; string entry
points, so nothing heavy such as jax or mujoco is imported here):

* ``HexapodResidual-v0``: the residual task (thesis controller plus the action, 36 actions);
* ``HexapodPlain-v0``: the plain task (joint reference offsets, 18 actions).

``gymnasium.make(id, **kwargs)`` builds `gym_env.HexapodGymEnv` and ``gymnasium.make_vec(id,
num_envs)`` `gym_env.HexapodVectorEnv` (one MJX batch); kwargs such as ``task_params`` or
``episode_seconds`` pass through. Without importing this package first, name the module in the
id: ``gymnasium.make("hexapod_mjx.envs:HexapodResidual-v0")``.
"""

try:
    import gymnasium as _gymnasium
except ImportError:  # gymnasium is optional (the "rl" extra)
    _gymnasium = None

GYM_IDS = {"HexapodResidual-v0": "residual", "HexapodPlain-v0": "plain"}

if _gymnasium is not None:
    for _id, _task in GYM_IDS.items():
        if _id not in _gymnasium.registry:
            _gymnasium.register(
                id=_id,
                entry_point="hexapod_mjx.envs.gym_env:HexapodGymEnv",
                vector_entry_point="hexapod_mjx.envs.gym_env:HexapodVectorEnv",
                kwargs={"task": _task},
            )
    del _id, _task
