"""Sensor and actuation-delay models shared by the MJX simulator and the C MuJoCo runtime backend.

Written once against an array namespace ``xp`` (numpy or jax.numpy), with no JAX import, so the
NumPy runtime (`hexapod_mjx.runtime`) and `hexapod_mjx.sim` produce the same readings from the
same physics state:

* encoders (thesis ch. 3, 6.2.3 "hardware interfaces"): an angle becomes an integer count of
  2 pi / counts_per_rev steps, and the virtual encoder turns counts back into an angle;
* the inclinometer: roll and pitch (Z-Y-X Euler) of the torso against gravity (`inclination`);
* the actuation delay (section 7.1.1, about 9 ms): a delay line over the commands of the last
  physics steps, linearly interpolated for delays that are not a whole number of steps.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def encoder_resolution(counts_per_rev: Any) -> Any:
    """Angle of one encoder count, 2 pi / counts_per_rev (rad)."""
    return 2 * np.pi / counts_per_rev


def encoder_counts(angle: Any, counts_per_rev: Any, xp: Any = np) -> Any:
    """The count an ideal encoder reports for an angle: round(angle / resolution) (float-valued)."""
    return xp.round(angle / encoder_resolution(counts_per_rev))


def counts_to_angle(counts: Any, counts_per_rev: Any) -> Any:
    """The virtual encoder: the angle of an encoder count (rad)."""
    return counts * encoder_resolution(counts_per_rev)


def roll_pitch_from_quat(quat: Any, xp: Any = np) -> Any:
    """Roll and pitch (Z-Y-X Euler) of a body from its (w, x, y, z) quaternion, shape (..., 2)."""
    w, x, y, z = (quat[..., i] for i in range(4))
    roll = xp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = xp.arcsin(xp.clip(2 * (w * y - z * x), -1.0, 1.0))
    return xp.stack([roll, pitch], axis=-1)


def quat_multiply(a: Any, b: Any, xp: Any = np) -> Any:
    """The Hamilton product a b of (w, x, y, z) quaternions (..., 4): rotation b, then a."""
    aw, ax, ay, az = (a[..., i] for i in range(4))
    bw, bx, by, bz = (b[..., i] for i in range(4))
    return xp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def level_quat(gravity: Any, xp: Any = np) -> Any:
    """The shortest rotation (w, x, y, z) that turns the direction against `gravity` (3,) into
    +z: from the world into the frame an inclinometer measures tilt in. Exactly (1, 0, 0, 0) for
    gravity along -z (the half-way quaternion (1 + u.z, u x z) / norm, u = -gravity / |gravity|)."""
    up = -gravity / xp.sqrt(xp.sum(gravity * gravity))
    q = xp.stack([1.0 + up[2], up[1], -up[0], 0.0 * up[0]])
    return q / xp.sqrt(xp.sum(q * q))


def inclination(quat: Any, gravity: Any, xp: Any = np) -> Any:
    """The inclinometer: roll and pitch (Z-Y-X Euler) of a body (world quaternion `quat`)
    against gravity (3,), (2,). With gravity along -z this is `roll_pitch_from_quat` bit for bit;
    on a slope (the floor's frame, gravity tilted) it is the body's tilt from the horizontal."""
    return roll_pitch_from_quat(quat_multiply(level_quat(gravity, xp), quat, xp), xp)


def delay_history_length(max_delay: float, sim_dt: float) -> int:
    """Slots of the delay line: every physics step of the longest delay plus two for interpolation."""
    return int(np.floor(max_delay / sim_dt)) + 2


def delayed_command(history: Any, delay_steps: Any, xp: Any = np) -> Any:
    """The command issued `delay_steps` physics steps ago (linearly interpolated, section 7.1.1).

    Written as hat-function weights over the history (no gather: vmap/grad/x64-safe in JAX).

    Args:
      history: (slots, n) commands per physics step, newest last.
      delay_steps: delay in physics steps (float, at most slots - 2).
      xp: array namespace.

    Returns:
      (n,) the delayed command.
    """
    slots = xp.arange(history.shape[0], dtype=history.dtype)
    position = (history.shape[0] - 1) - xp.asarray(delay_steps).astype(history.dtype)
    weights = xp.maximum(0.0, 1.0 - xp.abs(slots - position))
    return weights @ history
