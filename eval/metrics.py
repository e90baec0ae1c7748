"""Locomotion metrics as small pure NumPy functions of time series (no simulator, no JAX).

Every function takes arrays with leading axes ``(ticks, robots, ...)`` or just ``(robots, ...)``
and returns one value per robot, so a scenario's robots (one per seed) give a mean and a
standard deviation (`summarize`). The evaluation battery (`hexapod_mjx.eval.battery`) feeds them
the series of `hexapod_mjx.eval.walk.WalkSeries`; tests/test_eval_metrics.py checks each one
against hand-computed cases.

Conventions: speeds in m/s, angles in rad, powers in W, g = `constants.GRAVITY` (9.81 m/s^2).
The thesis reference values these metrics are compared with (roll/pitch within 0.05 rad while
walking, swing joint tracking error 0.033 rad without and 0.010 rad with feedforward, ch. 7-8)
are `constants.THESIS_TILT_BAND` and `constants.THESIS_SWING_TRACKING`, reported by
`hexapod_mjx.eval.report`.
"""

from __future__ import annotations

import numpy as np

from hexapod_mjx import actuator
from hexapod_mjx.constants import GRAVITY
from hexapod_mjx.envs.task import rotate_to_body


# --- aggregation ---------------------------------------------------------------------------------
def summarize(values: np.ndarray) -> dict[str, float | int]:
    """{mean, std, n} over the finite entries of a per-robot metric (population std, 0 for n = 1;
    mean and std NaN for n = 0)."""
    v = np.asarray(values, dtype=float).reshape(-1)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"mean": float("nan"), "std": float("nan"), "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std()), "n": int(v.size)}


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a proportion (95 % for z = 1.96): `successes` of `n` trials
    -> (low, high); (nan, nan) for n = 0. Unlike mean +- z std it stays within [0, 1] and is not
    empty at 0 or n successes."""
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def summarize_survival(survival: np.ndarray) -> dict[str, float | int]:
    """`summarize` of a 0/1 survival per robot, with its 95 % Wilson interval (ci_low, ci_high)."""
    out = summarize(survival)
    v = np.asarray(survival, dtype=float).reshape(-1)
    low, high = wilson_interval(int(np.sum(v[np.isfinite(v)] > 0.5)), out["n"])
    return {**out, "ci_low": low, "ci_high": high}


def project_along(points: np.ndarray, gravity: np.ndarray) -> np.ndarray:
    """Points (..., 3) projected along `gravity` (3,) (broadcast) onto the plane z = 0: their
    (x, y) there, (..., 2). For gravity along -z, just (x, y); on a slope (gravity tilted, the
    floor's frame) the support polygon and the centre of mass as gravity sees them."""
    g = np.asarray(gravity, float)
    return points[..., :2] - points[..., 2:3] * g[..., :2] / g[..., 2:3]


def rms(x: np.ndarray, axis: int = 0) -> np.ndarray:
    """Root mean square along `axis`: sqrt(mean(x^2))."""
    return np.sqrt(np.mean(np.square(x), axis=axis))


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over `window` ticks along axis 0 ((ticks - window + 1, ...) out): averages a
    gait cycle so the stride's own oscillation does not count as a tracking error.

    Raises:
        ValueError: when window is not in 1..ticks.
    """
    n = x.shape[0]
    if not 1 <= window <= n:
        raise ValueError(f"window = {window}; allowed range: 1 <= window <= ticks = {n}")
    c = np.cumsum(np.concatenate([np.zeros_like(x[:1]), x], axis=0), axis=0)
    return (c[window:] - c[:-window]) / window


# --- pose and heading ----------------------------------------------------------------------------
def body_velocity(position_xy: np.ndarray, yaw: np.ndarray, dt: float) -> np.ndarray:
    """Horizontal velocity (ticks - 1, robots, 2) in each robot's heading frame from world
    positions (ticks, robots, 2) by finite differences (yaw (ticks, robots), the heading at the
    end of each tick)."""
    v_world = np.diff(position_xy, axis=0) / dt
    return rotate_to_body(v_world, yaw[1:], xp=np)


def progress_ratio(
    position_xy: np.ndarray, yaw: np.ndarray, command_xy: np.ndarray, dt: float, min_speed: float
) -> np.ndarray:
    """Distance made good along the commanded path over that path's length (robots,).

    The commanded displacement integrates the planar command (ticks - 1, 2), given in the robot's
    heading frame, along each robot's own heading (yaw (ticks, robots), the heading at the end of
    each tick); the robot's displacement from the first to the last tick (positions (ticks,
    robots, 2)) is projected on it. 1: as far as commanded, 0: nowhere (or sideways), negative:
    backwards (a robot sliding down a slope it was sent up). NaN where the commanded path is
    shorter than ``min_speed`` times the time (turning in place)."""
    planned = rotate_to_body(command_xy, -yaw[1:], xp=np).sum(axis=0) * dt  # heading frame to world
    moved = position_xy[-1] - position_xy[0]
    length_sq = np.sum(planned**2, axis=-1)
    duration = (position_xy.shape[0] - 1) * dt
    defined = length_sq >= (min_speed * duration) ** 2
    return np.where(defined, np.sum(moved * planned, axis=-1) / np.where(defined, length_sq, 1.0), np.nan)


def tilt_statistics(roll_pitch: np.ndarray) -> dict[str, np.ndarray]:
    """Per-robot roll and pitch RMS and largest magnitude over time, from (ticks, robots, 2)."""
    return {
        "roll_rms": rms(roll_pitch[..., 0]),
        "pitch_rms": rms(roll_pitch[..., 1]),
        "roll_max_abs": np.abs(roll_pitch[..., 0]).max(axis=0),
        "pitch_max_abs": np.abs(roll_pitch[..., 1]).max(axis=0),
    }


# --- speed ---------------------------------------------------------------------------------------
def average_speed(position_xy: np.ndarray, dt: float) -> np.ndarray:
    """Straight-line distance from the first to the last tick over the elapsed time (robots,)."""
    duration = (position_xy.shape[0] - 1) * dt
    return actuator.speed_of_progress(position_xy[-1] - position_xy[0], duration)


def froude_number(speed: np.ndarray, leg_length: float, g: float = GRAVITY) -> np.ndarray:
    """Fr = v^2 / (g l) with l the hip height (walk-run transition near Fr = 0.4-0.5)."""
    return np.square(speed) / (g * leg_length)


def body_lengths_per_second(speed: np.ndarray, body_length: float) -> np.ndarray:
    """Speed in body lengths per second (RHex: about 1; statically walking hexapods 0.1-0.22)."""
    return np.asarray(speed) / body_length


def tracking_rms(measured: np.ndarray, commanded: np.ndarray) -> np.ndarray:
    """RMS over time of the error norm |measured - commanded| (last axis the vector, if any)."""
    error = np.asarray(measured) - np.asarray(commanded)
    if error.ndim >= 3:
        error = np.linalg.norm(error, axis=-1)
    return rms(error)


# --- energy --------------------------------------------------------------------------------------
def mechanical_power(torque: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """Positive and negative work both cost, sum over joints of |tau phi'| (W), (..., joints) ->
    (...): the motors' joint-side mechanical power with no regeneration."""
    return np.sum(np.abs(torque * velocity), axis=-1)


# --- feet ----------------------------------------------------------------------------------------
def foot_slip_speed(foot_xy: np.ndarray, contact: np.ndarray, dt: float) -> np.ndarray:
    """Mean horizontal speed of the feet while on the ground (robots,), from positions (ticks,
    robots, feet, 2) and contact (ticks, robots, feet): a foot in contact at both ends of a tick
    should not move. NaN for a robot with no such foot-tick."""
    speed = np.linalg.norm(np.diff(foot_xy, axis=0), axis=-1) / dt
    held = contact[1:] & contact[:-1]
    count = held.sum(axis=(0, 2))
    with np.errstate(invalid="ignore"):
        return np.where(count > 0, (speed * held).sum(axis=(0, 2)) / np.maximum(count, 1), np.nan)


def static_stability_margin(com_xy: np.ndarray, feet_xy: np.ndarray, contact: np.ndarray) -> np.ndarray:
    """Static stability margin (McGhee and Frank): the shortest distance from the centre of mass's
    ground projection to an edge of the support polygon, the convex hull of the feet on the ground;
    negative outside the polygon (the robot would tip over if it stopped moving).

    Args:
      com_xy: (..., 2). feet_xy: (..., feet, 2). contact: (..., feet) bool.

    Returns:
      (...) margin in m: the smallest signed distance to the hull edges' lines (positive inside).
      With two feet on the ground the polygon is a segment and the margin is minus the distance to
      its line (never positive); with fewer than two, NaN.
    """
    p = np.asarray(feet_xy, dtype=float)
    c = np.asarray(com_xy, dtype=float)
    on = np.asarray(contact, dtype=bool)
    n = p.shape[-2]
    i, j = np.nonzero(~np.eye(n, dtype=bool))  # ordered pairs of distinct feet: edge i -> j
    pi, pj = p[..., i, :], p[..., j, :]  # (..., pairs, 2)
    edge = pj - pi
    # An ordered pair is a counter-clockwise hull edge when every foot on the ground lies on or to
    # the left of the line i -> j (cross product >= 0).
    rel = p[..., None, :, :] - pi[..., :, None, :]  # (..., pairs, feet, 2)
    cross = edge[..., None, 0] * rel[..., 1] - edge[..., None, 1] * rel[..., 0]
    length = np.linalg.norm(edge, axis=-1)
    tol = 1e-9 * np.maximum(length, 1e-12)[..., None]
    left = np.all((cross >= -tol) | ~on[..., None, :], axis=-1)
    valid = on[..., i] & on[..., j] & left & (length > 1e-9)
    rc = c[..., None, :] - pi
    with np.errstate(divide="ignore", invalid="ignore"):
        distance = (edge[..., 0] * rc[..., 1] - edge[..., 1] * rc[..., 0]) / length
    margin = np.where(valid, distance, np.inf).min(axis=-1)
    return np.where(np.isfinite(margin), margin, np.nan)


# --- joints --------------------------------------------------------------------------------------
def swing_tracking_error(joint_error: np.ndarray, stance_weight: np.ndarray) -> np.ndarray:
    """Mean absolute joint tracking error |q_ref - q| of the legs in swing, per joint of a leg.

    Args:
      joint_error: (ticks, robots, legs * 3) dynamic angles, leg-major (thesis joint order).
      stance_weight: (ticks, robots, legs) the gait's stance weight; a leg is in swing below 0.5
        (the weight is 0.5 at lift-off and touch-down, `controllers.gait.foot_targets`).

    Returns:
      (robots, 3) mean over swing ticks and legs for joints 1, 2, 3 (NaN without swing).
    """
    ticks, robots, legs = stance_weight.shape
    error = np.abs(joint_error).reshape(ticks, robots, legs, 3)
    swing = (stance_weight < 0.5)[..., None]
    count = swing.sum(axis=(0, 2))
    with np.errstate(invalid="ignore"):
        return np.where(count > 0, (error * swing).sum(axis=(0, 2)) / np.maximum(count, 1), np.nan)


def peak_fraction(values: np.ndarray, limit: float | np.ndarray) -> np.ndarray:
    """Largest |value| over time and channels as a fraction of its limit (robots,), from
    (ticks, robots, channels): 1 = at the limit."""
    return np.abs(values).max(axis=(0, 2)) / limit
