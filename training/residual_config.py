"""The settings of residual-policy training (``hexapod train``): one typed, bounded dataclass and
its translation into the configuration dict rsl-rl-lib's `OnPolicyRunner` reads.

Defaults (documented per field below) are what the shipped policy was trained with: 256 robots x
24 steps per PPO iteration on the residual task over the tuned gait, pushes up to 150 N with a
curriculum on their strength, domain randomization of the env issue, asymmetric actor-critic
(actor on ``state``, critic on ``privileged_state``), a tanh-bounded actor whose last layer
starts at zero so the first policy is the base controller.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from hexapod_mjx.controllers import residual
from hexapod_mjx.envs.randomize import RandomizationParams
from hexapod_mjx.envs.task import RewardScales, TaskParams
from hexapod_mjx.params import TerrainParams, Validated, param
from hexapod_mjx.sim import engine_param

META = "meta.json"  # a run folder's configuration, base controller and provenance
STATE = "state.pt"  # a run folder's PPO state (policy, optimizer, curriculum)


def _choice(default: Any, choices: tuple, why: str) -> Any:
    return param(default, unit="", choices=choices, source="chosen", why=why)


@dataclass(frozen=True)
class TrainConfig(Validated):
    """Everything that determines a residual training run (stored in its checkpoints)."""

    seed: int = param(0, unit="-", lo=0, hi=2**31 - 1, source="chosen", why="torch and env randomness")
    budget_minutes: float = param(
        60.0, unit="min", lo=0.0, lo_open=True, source="issue", why="wall clock incl. compilation"
    )
    max_iterations: int = param(
        0, unit="-", lo=0, source="chosen", why="stop after this many PPO iterations; 0: budget only"
    )
    num_envs: int = param(
        256, unit="-", lo=1, hi=65536, source="measured", why="robots (CPU: 2.7-3.1k steps/s)"
    )
    num_steps_per_env: int = param(
        24, unit="-", lo=1, hi=1000, source="rsl_rl", why="rollout length per iteration"
    )
    engine: str = engine_param()
    episode_seconds: float = param(
        TaskParams().episode_seconds,
        unit="s",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="time limit (`TaskParams.episode_seconds`, whose default is this one)",
    )
    push_force: float = param(
        150.0,
        unit="N",
        lo=0.0,
        hi=500.0,
        source="measured",
        why="largest push (curriculum scales it): the tuned base falls from about 100 N x 0.1 s",
    )
    curriculum_start: float = param(
        0.5, unit="-", lo=0.0, hi=1.0, source="chosen", why="initial fraction of push_force"
    )
    curriculum_step: float = param(
        0.05, unit="-", lo=0.0, hi=1.0, source="chosen", why="push fraction change per promotion or demotion"
    )
    curriculum_window: int = param(
        10,
        unit="-",
        lo=1,
        hi=1000,
        source="chosen",
        why="iterations at one push level before the fall rate over them may change it "
        "(one fall in one 256 x 24-step iteration is already 2.4 per robot-minute)",
    )
    unpushed_fraction: float = param(
        0.25,
        unit="-",
        lo=0.0,
        hi=1.0,
        source="chosen",
        why="robots never pushed (the first of the batch): flat walking keeps its share of the reward",
    )
    # The domain randomization redrawn at every reset (`envs.randomize.RandomizationParams`: friction,
    # masses, CoM, springs, k_t, delay, sensor noise, slopes), e.g. ``--set
    # randomization.slope=[0,10] --set randomization.sloped_fraction=0.5``. Its defaults, so level
    # floors: on the default gait a 5 (10) deg slope makes the base's reward per step -1.0 (-3.2)
    # against +0.8 level, so a fall would pay (docs/TRAINING.md, run 5). The held-out comparison
    # keeps the ranges and is always level.
    randomization: RandomizationParams = dataclasses.field(default_factory=RandomizationParams)
    # The training floor (`params.TerrainParams`, e.g. ``--set terrain.kind=heightfield --set
    # terrain.roughness=0.05``): every robot of the batch on it, reset on its level start patch
    # (0.5 m radius); flat by default. The held-out comparison is always on the plane.
    terrain: TerrainParams = dataclasses.field(default_factory=TerrainParams)
    current_scale: float = param(
        residual.DEFAULT_SCALES.current,
        unit="A",
        lo=0.0,
        hi=5.0,
        source="chosen",
        why="residual motor current at |action| = 1 (`TaskParams.current_scale`; the one default, "
        "`residual.ResidualScales`: 10 % of the 5 A limit)",
    )
    gate_tilt: tuple[float, float] = residual.gate_band_param(
        "gate_tilt",
        why="the residual's disturbance gate on the sensed tilt, (on, full) (`TaskParams.gate_tilt`, "
        "`residual.disturbance_gate`); (0, 0) and gate_rate (0, 0): no gate, the residual always applies",
    )
    gate_rate: tuple[float, float] = residual.gate_band_param(
        "gate_rate", why="the gate on the sensed tilt rate, (on, full) (`TaskParams.gate_rate`)"
    )
    promote_fall_rate: float = param(
        0.5,
        unit="1/robot-min",
        lo=0.0,
        source="chosen",
        why="raise the pushes after a window with fewer falls per robot-minute than this",
    )
    demote_fall_rate: float = param(
        2.0, unit="1/robot-min", lo=0.0, source="chosen", why="lower them after one with more falls"
    )
    # The env's reward scales except three, so that a constant residual costs what it does on
    # the flat: electrical power at 0.03/W (0.36 per step at the base's 12 W), the residual's
    # |a|^2 at 0.02, and an alive bonus of 0.5 that keeps the per-step reward of a pushed robot's
    # recovery worth more than falling (measured: 0.17 per step for the base at 0.05/W, alive 0.2).
    rewards: RewardScales = dataclasses.field(
        default_factory=lambda: RewardScales(electrical_power=-0.03, action_magnitude=-0.02, alive=0.5)
    )
    actor_hidden: tuple[int, ...] = param(
        (128, 128), unit="-", lo=1, hi=4096, source="chosen", why="actor MLP widths (small: 1 kHz runtime)"
    )
    critic_hidden: tuple[int, ...] = param(
        (256, 256), unit="-", lo=1, hi=4096, source="chosen", why="critic MLP"
    )
    activation: str = _choice(
        "elu", ("elu", "relu", "tanh"), "hidden activation (the runtime supports these)"
    )
    init_noise_std: float = param(
        0.2, unit="-", lo=0.0, lo_open=True, hi=2.0, source="chosen", why="initial action std (action units)"
    )
    learning_rate: float = param(
        5e-4, unit="-", lo=0.0, lo_open=True, hi=1.0, source="chosen", why="Adam step (adaptive by KL)"
    )
    entropy_coef: float = param(0.003, unit="-", lo=0.0, source="chosen", why="PPO entropy bonus")
    gamma: float = param(0.99, unit="-", lo=0.0, hi=1.0, source="rsl_rl", why="discount per 4 ms step")
    lam: float = param(0.95, unit="-", lo=0.0, hi=1.0, source="rsl_rl", why="GAE lambda")
    clip_param: float = param(0.2, unit="-", lo=0.0, lo_open=True, source="rsl_rl", why="PPO ratio clip")
    desired_kl: float = param(
        0.02,
        unit="-",
        lo=0.0,
        lo_open=True,
        source="measured",
        why="adaptive lr target (rsl-rl's 0.01 held the lr at its 1e-5 floor with 36 action dimensions)",
    )
    num_learning_epochs: int = param(5, unit="-", lo=1, hi=100, source="rsl_rl", why="epochs per iteration")
    num_mini_batches: int = param(4, unit="-", lo=1, hi=1024, source="rsl_rl", why="minibatches per epoch")
    save_interval: int = param(25, unit="-", lo=1, source="chosen", why="iterations between checkpoints")

    def _check_relations(self) -> None:
        if not self.promote_fall_rate <= self.demote_fall_rate:
            raise ValueError(
                f"TrainConfig.promote_fall_rate = {self.promote_fall_rate!r}; allowed: <= demote_fall_rate "
                f"({self.demote_fall_rate!r})"
            )
        if (self.num_envs * self.num_steps_per_env) % self.num_mini_batches:
            raise ValueError(
                f"TrainConfig.num_mini_batches = {self.num_mini_batches}; allowed: a divisor of "
                f"num_envs x num_steps_per_env = {self.num_envs * self.num_steps_per_env}"
            )
        for name in residual.GATE_BANDS:
            residual.check_gate_band(f"TrainConfig.{name}", getattr(self, name))
        for name in ("actor_hidden", "critic_hidden"):
            widths = getattr(self, name)
            if not widths or any(isinstance(w, bool) or not isinstance(w, int) for w in widths):
                raise ValueError(f"TrainConfig.{name} = {widths!r}; allowed: a non-empty tuple of integers")


ACTOR_CLASS = "hexapod_mjx.training.residual_policy:ResidualActor"


def rsl_rl_config(cfg: TrainConfig) -> dict[str, Any]:
    """The `OnPolicyRunner` configuration (rsl-rl-lib 5.x) of `cfg`: PPO, the bounded zero-start
    actor on the ``state`` group with its normalizer (baked into the ONNX export), an MLP critic
    on ``privileged_state``, tensorboard logging."""
    gaussian = {"class_name": "GaussianDistribution", "init_std": cfg.init_noise_std, "std_type": "log"}
    return {
        "seed": cfg.seed,
        "num_steps_per_env": cfg.num_steps_per_env,
        "save_interval": cfg.save_interval,
        "obs_groups": {"actor": ["state"], "critic": ["privileged_state"]},
        "logger": "tensorboard",
        "check_for_nan": True,
        "actor": {
            "class_name": ACTOR_CLASS,
            "hidden_dims": list(cfg.actor_hidden),
            "activation": cfg.activation,
            "obs_normalization": True,
            "distribution_cfg": gaussian,
        },
        "critic": {
            "class_name": "MLPModel",
            "hidden_dims": list(cfg.critic_hidden),
            "activation": cfg.activation,
            "obs_normalization": True,
        },
        "algorithm": {
            "class_name": "PPO",
            "num_learning_epochs": cfg.num_learning_epochs,
            "num_mini_batches": cfg.num_mini_batches,
            "clip_param": cfg.clip_param,
            "gamma": cfg.gamma,
            "lam": cfg.lam,
            "value_loss_coef": 1.0,
            "entropy_coef": cfg.entropy_coef,
            "learning_rate": cfg.learning_rate,
            "max_grad_norm": 1.0,
            "use_clipped_value_loss": True,
            "schedule": "adaptive",
            "desired_kl": cfg.desired_kl,
        },
    }
