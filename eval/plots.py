"""Figures of a walk in the style of the thesis's Figs. 7.7-7.8: body coordinates and joint errors.

`plot_walk` draws, over time, the body height (true and the controller's estimate, eq. 6.1),
roll and pitch with the thesis's +-0.05 rad band, and the joint tracking error q_ref - q per joint
type (mean absolute over the six legs), for one robot of a batch with the spread of the batch
shaded behind it. Matplotlib runs headless (Agg backend); the figure goes to a file.
"""

from __future__ import annotations

import numpy as np

from hexapod_mjx.controllers import walking
from hexapod_mjx.eval.walk import WalkSeries
from hexapod_mjx.sim import roll_pitch_from_quat

THESIS_TILT_BAND = 0.05  # rad, roll and pitch while walking (thesis ch. 8)


def plot_walk(ctrl: walking.WalkingController, series: WalkSeries, path: str, robot: int = 0) -> None:
    """Writes the walk figure of `series` (a `walk_rollout` result) to `path` (.png, .svg, .pdf).

    Raises:
        ValueError: when `robot` is not an index of the batch.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ticks, batch = series.base.shape[:2]
    if not 0 <= robot < batch:
        raise ValueError(f"robot = {robot}; allowed range: 0 <= robot < batch = {batch}")
    t = np.arange(1, ticks + 1) * ctrl.robot.sim.ctrl_dt
    roll_pitch = np.asarray(roll_pitch_from_quat(np.asarray(series.base[..., 3:7])))
    joint_mae = np.abs(np.asarray(series.joint_error)).reshape(ticks, batch, 6, 3).mean(axis=2)
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True, constrained_layout=True)

    def spread(ax, values, label, color):
        ax.fill_between(t, values.min(axis=1), values.max(axis=1), color=color, alpha=0.2, lw=0)
        ax.plot(t, values[:, robot], color=color, lw=1, label=label)

    spread(axes[0], series.base[..., 2], "true", "C0")
    axes[0].plot(t, series.height_estimate[:, robot], "C1--", lw=1, label="estimate (eq. 6.1)")
    axes[0].axhline(ctrl.robot.pose.standing_height, color="k", lw=0.5)
    axes[0].set_ylabel("body height (m)")
    for ax, i, name in ((axes[1], 0, "roll"), (axes[2], 1, "pitch")):
        spread(ax, roll_pitch[..., i], name, "C0")
        for sign in (-1, 1):
            ax.axhline(sign * THESIS_TILT_BAND, color="r", lw=0.5, ls=":")
        ax.set_ylabel(f"{name} (rad)")
    for j in range(3):
        spread(axes[3], joint_mae[..., j], f"joint {j + 1}", f"C{j}")
    axes[3].set_ylabel("|q_ref - q| (rad)")
    axes[3].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(f"walk: robot {robot} of {batch} (band: batch min-max; dotted: thesis +-0.05 rad)")
    fig.savefig(path, dpi=100)
    plt.close(fig)
