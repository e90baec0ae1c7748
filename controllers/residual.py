"""The residual policy's interface to the thesis controller: its sensed observation and its action.

One definition for training (`hexapod_mjx.envs.task`, `hexapod_mjx.envs.hexapod_env`) and the NumPy
runtime (`hexapod_mjx.runtime`), written against an array namespace ``xp`` with no JAX import:

* `sensed_observation`: what the robot itself measures, in the order of `OBSERVATION_LAYOUT`:
  IMU gyro and roll/pitch, joint and motor encoder angles relative to the home pose and their
  finite-difference rates, the gait phase as sin/cos, the command and the last action;
* `residual_from_action`: a residual-task action in [-1, 1] (36,) as a `walking.Residual`, foot
  offsets (18, times ``foot_offset_scale`` m) then motor currents (18, times ``current_scale`` A);
* `sanitize_action`: an action as applied in training, in the gymnasium front end and deployed;
* `disturbance_gate`: the share of the action applied given the sensed tilt and tilt rate (0 on an
  undisturbed walk, so the base controller walks alone; 1 once a disturbance is sensed);
* `policy_correction`: a trained policy in the loop, from the readings to the residual (the NumPy
  runtime, its compiled ticks and the evaluation's rollouts all call it).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from hexapod_mjx import constants as C
from hexapod_mjx.controllers.walking import Residual
from hexapod_mjx.layout import layout_slices
from hexapod_mjx.params import param

# (name, size) of each slice of the sensed observation, in order (the residual task's 36 actions).
OBSERVATION_LAYOUT: tuple[tuple[str, int], ...] = (
    ("gyro", 3),
    ("roll_pitch", 2),
    ("joint", C.NUM_JOINTS),
    ("motor", C.NUM_JOINTS),
    ("joint_rate", C.NUM_JOINTS),
    ("motor_rate", C.NUM_JOINTS),
    ("gait_phase_sin_cos", 2),
    ("command", 3),
    ("last_action", 2 * C.NUM_JOINTS),
)
# where each slice lies in the flat observation
OBSERVATION_SLICES: dict[str, slice] = layout_slices(OBSERVATION_LAYOUT)
# unit of each observation slice (angles relative to the home pose; command vx, vy, yaw rate)
OBSERVATION_UNITS: tuple[tuple[str, str], ...] = (
    ("gyro", "rad/s"),
    ("roll_pitch", "rad"),
    ("joint", "rad"),
    ("motor", "rad"),
    ("joint_rate", "rad/s"),
    ("motor_rate", "rad/s"),
    ("gait_phase_sin_cos", "-"),
    ("command", "m/s, m/s, rad/s"),
    ("last_action", "-"),
)
# (name, size, unit) of each slice of the residual action.
ACTION_LAYOUT: tuple[tuple[str, int, str], ...] = (
    ("foot_offset", C.NUM_JOINTS, "m"),
    ("current", C.NUM_JOINTS, "A"),
)


def observation_size(action_size: int = 2 * C.NUM_JOINTS) -> int:
    """Length of the sensed observation for a task with `action_size` actions (118 for residual)."""
    return sum(size for name, size in OBSERVATION_LAYOUT if name != "last_action") + action_size


def sensed_observation(
    *,
    gyro: Any,
    roll_pitch: Any,
    joint: Any,
    motor: Any,
    joint_rate: Any,
    motor_rate: Any,
    gait_phase: Any,
    command: Any,
    last_action: Any,
    xp: Any = np,
) -> Any:
    """The actor's observation of one robot, flat, in the order of `OBSERVATION_LAYOUT`.

    Args:
      gyro: (3,) rad/s. roll_pitch: (2,) rad. joint, motor: (18,) encoder angles minus the home
        pose (rad). joint_rate, motor_rate: (18,) rad/s. gait_phase: () global phase in [0, 1)
        (eq. 5.1). command: (3,) vx, vy (m/s), yaw rate (rad/s). last_action: (n,) the previous action.
      xp: array namespace.
    """
    phase = 2 * np.pi * gait_phase
    return xp.concatenate(
        [
            gyro,
            roll_pitch,
            joint,
            motor,
            joint_rate,
            motor_rate,
            xp.stack([xp.sin(phase), xp.cos(phase)]),
            command,
            last_action,
        ]
    )


NO_GATE = (0.0, 0.0)  # a `disturbance_gate` band (on, full) that always applies the whole action
# unit and largest value of each `disturbance_gate` band (the sensed tilt, the sensed tilt rate)
GATE_BANDS: dict[str, tuple[str, float]] = {"gate_tilt": ("rad", 1.0), "gate_rate": ("rad/s", 20.0)}


def gate_band_param(name: str, why: str) -> Any:
    """The parameter field of the `disturbance_gate` band `name` (``gate_tilt`` or ``gate_rate``,
    `GATE_BANDS`): (on, full), each in [0, its largest value], `NO_GATE` by default. The env's
    task and the training run declare their bands with it; `check_gate_band` checks on <= full."""
    unit, hi = GATE_BANDS[name]
    return param(NO_GATE, unit=unit, lo=0.0, hi=hi, source="chosen", why=why)


def check_gate_band(label: str, band: Any) -> None:
    """Raises ValueError naming `label` unless `band` is two finite numbers 0 <= on <= full (the
    one check of a gate band: the task, the training run and a policy's bundle)."""
    try:  # numbers, NumPy and concrete JAX scalars included; no bools or strings
        values = [float(v) for v in band if not isinstance(v, (bool, str, bytes))]
    except (TypeError, ValueError):
        values = []
    pair = isinstance(band, (tuple, list)) and len(band) == len(values) == 2
    if not (pair and all(np.isfinite(values)) and 0.0 <= values[0] <= values[1]):
        raise ValueError(f"{label} = {band!r}; allowed: (on, full) with 0 <= on <= full, finite")


class ResidualScales(NamedTuple):
    """How a residual-task action in [-1, 1] maps to the controller: the one type of the residual
    action scales, with the one default of each. The env's task (`envs.task.TaskParams`
    ``foot_offset_scale``, ``current_scale``), the training run (`TrainConfig.current_scale`),
    the exported policy and the runtime's bundle (`runtime.bundle`) take
    theirs from it.

    Attributes:
      foot_offset: m of foot-target offset per unit action (0.04: 40 % of the tuned gait's
        0.10 m stroke).
      current: A of residual motor current per unit action (0.5: 10 % of the 5 A amplifier
        limit, the value the shipped policy was trained and exported with).
      gain: the share of the trained residual applied, in (0, 1] (`sanitize_action`): 1 as
        trained; less to trade the policy's robustness gain for the base's economy.
      gate_tilt: (on, full) rad of sensed tilt, max(|roll|, |pitch|), at which
        `disturbance_gate` starts to apply the action and applies all of it; (0, 0): always all.
      gate_rate: (on, full) rad/s of sensed tilt rate, max(|gyro x|, |gyro y|), likewise.
    """

    foot_offset: float = 0.04
    current: float = 0.5
    gain: float = 1.0
    gate_tilt: tuple[float, float] = NO_GATE
    gate_rate: tuple[float, float] = NO_GATE


DEFAULT_SCALES = ResidualScales()


def residual_from_action(action: Any, foot_offset_scale: Any, current_scale: Any) -> Residual:
    """A residual-task action (36,) as foot offsets (6, 3) m (body frame) and currents (18,) A."""
    return Residual(
        foot_offset=foot_offset_scale * action[: C.NUM_JOINTS].reshape(C.NUM_LEGS, 3),
        current=current_scale * action[C.NUM_JOINTS :],
    )


ACTION_MODES = ("train", "gym", "deploy")


class SanitizedAction(NamedTuple):
    """An action as applied (`sanitize_action`), with what was done to it."""

    action: Any  # the action applied
    nonfinite: Any  # bool: some element was not finite
    clipped: Any  # bool: some element was outside [-1, 1]


def sanitize_action(
    raw: Any, mode: str, residual_gain: Any = 1.0, xp: Any = np, name: str = "action"
) -> SanitizedAction:
    """A policy's action (..., n) as applied in one of the `ACTION_MODES`, with its flags.

    * ``train`` (the training environment, `envs.hexapod_env`): non-finite elements become 0 and
      elements outside [-1, 1] are clipped; both are flagged (the env logs them as metrics).
    * ``gym`` (the gymnasium front end; NumPy): an action with a non-finite element or one
      outside [-1, 1] is refused: ValueError naming the first such element (`name`) and the range.
    * ``deploy`` (the runtime, its compiled ticks, the evaluation's rollouts): clipped to [-1, 1]
      and scaled by `residual_gain` (in (0, 1]: the share of the trained residual a deployment
      applies, the policy metadata's ``residual_gain``), NaN where it is not finite (a broken
      policy then reaches the runtime's safety supervisor as a non-finite command, not as a
      bounded one). The scaled action is also the ``last_action`` the policy sees next tick, as
      the training env records the action it applied.
    """
    nonfinite = ~xp.isfinite(raw)
    if mode == "train":
        zeroed = xp.where(nonfinite, 0.0, raw)
        outside = xp.abs(zeroed) > 1.0
        return SanitizedAction(xp.clip(zeroed, -1.0, 1.0), xp.any(nonfinite), xp.any(outside))
    if mode == "deploy":
        clipped = xp.any(xp.abs(raw) > 1.0)
        applied = xp.where(nonfinite, xp.nan, residual_gain * xp.clip(raw, -1.0, 1.0))
        return SanitizedAction(applied, xp.any(nonfinite), clipped)
    if mode == "gym":
        outside = np.abs(np.where(nonfinite, 0.0, raw)) > 1.0
        for bad, what, allowed in (
            (nonfinite, "non-finite element(s)", "; allowed range: finite values in [-1, 1]"),
            (outside, "element(s) outside the allowed range [-1, 1]", ""),
        ):
            if bad.any():
                idx = tuple(int(i) for i in np.argwhere(bad)[0])
                where = "[" + ", ".join(map(str, idx)) + "]"
                raise ValueError(
                    f"{name} has {int(bad.sum())} {what}, first {name}{where} = {float(raw[idx])}{allowed}"
                )
        return SanitizedAction(raw, False, False)
    raise ValueError(f"sanitize_action: mode {mode!r}; allowed: {', '.join(ACTION_MODES)}")


def _ramp(signal: Any, band: tuple[float, float], xp: Any) -> Any:
    """0 below band[0], 1 from band[1] on, linear between; a band with on == full is a step at on
    (so (0, 0) is 1 for every signal >= 0)."""
    on, full = band
    if full > on:
        return xp.clip((signal - on) / (full - on), 0.0, 1.0)
    return xp.where(signal >= on, 1.0, 0.0)


def disturbance_gate(
    gyro: Any, roll_pitch: Any, gate_tilt: tuple[float, float], gate_rate: tuple[float, float], xp: Any = np
) -> Any:
    """The share of a residual action applied (...,) in [0, 1], from the sensed IMU (gyro (..., 3)
    rad/s, roll_pitch (..., 2) rad): the larger of a ramp on the tilt max(|roll|, |pitch|) over
    `gate_tilt` and one on the tilt rate max(|gyro x|, |gyro y|) over `gate_rate` (bands (on,
    full); `ResidualScales`). With bands above what an undisturbed walk senses, the gate is 0
    there and the base controller walks alone, exactly; a push tilts the torso through the gate
    within about 0.1 s (docs/TRAINING.md, run 8). Both bands (0, 0): 1, the ungated residual.
    The yaw rate is left out: it is commanded."""
    tilt = xp.max(xp.abs(roll_pitch), axis=-1)
    rate = xp.max(xp.abs(gyro[..., :2]), axis=-1)
    return xp.maximum(_ramp(tilt, gate_tilt, xp), _ramp(rate, gate_rate, xp))


def policy_correction(
    policy: Callable[[Any], Any],
    *,
    joint: Any,
    motor: Any,
    gyro: Any,
    roll_pitch: Any,
    previous_joint: Any,
    previous_motor: Any,
    home_joint: Any,
    home_motor: Any,
    dt: float,
    gait_phase: Any,
    command: Any,
    last_action: Any,
    fade: Any,
    foot_offset_scale: Any,
    current_scale: Any,
    residual_gain: Any,
    gate_tilt: tuple[float, float],
    gate_rate: tuple[float, float],
    xp: Any = np,
) -> tuple[Residual, Any, Any]:
    """One tick of a residual policy on one robot's readings: (residual, action, clipped).

    The policy (observation -> raw action) sees `sensed_observation` of the encoder angles
    relative to the home pose and their finite-difference rates against the previous tick's
    readings (over `dt`), gyro, roll/pitch, the gait phase, the `command` (vx, vy, yaw rate) and its
    last action. Its action as deployed (`sanitize_action`, scaled by `residual_gain`, times
    `disturbance_gate` of this tick's gyro and roll/pitch over `gate_tilt` and `gate_rate`, as the
    training env applies it) is weighted by `fade` (the runtime's fade-in; 1 elsewhere) and scaled
    by `residual_from_action`; the gated action is the next tick's last action.
    """
    observation = sensed_observation(
        gyro=gyro,
        roll_pitch=roll_pitch,
        joint=joint - home_joint,
        motor=motor - home_motor,
        joint_rate=(joint - previous_joint) / dt,
        motor_rate=(motor - previous_motor) / dt,
        gait_phase=gait_phase,
        command=command,
        last_action=last_action,
        xp=xp,
    )
    action, _, clipped = sanitize_action(policy(observation), "deploy", residual_gain, xp)
    action = disturbance_gate(gyro, roll_pitch, gate_tilt, gate_rate, xp) * action
    return residual_from_action(fade * action, foot_offset_scale, current_scale), action, clipped
