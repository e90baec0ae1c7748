"""Figures of a walk in the style of the thesis's Figs. 7.7-7.8: body coordinates and joint errors.

`plot_walk` draws, over time, the body height (true and the controller's estimate, eq. 6.1),
roll and pitch with the thesis's +-0.05 rad band, and the joint tracking error q_ref - q per joint
type (mean absolute over the six legs), for one robot of a batch with the spread of the batch
shaded behind it. Matplotlib runs headless (Agg backend); the figure goes to a file.
"""

from __future__ import annotations

import numpy as np

from hexapod_mjx.constants import THESIS_SWING_TRACKING, THESIS_TILT_BAND
from hexapod_mjx.controllers import walking
from hexapod_mjx.eval.walk import WalkSeries
from hexapod_mjx.sim import roll_pitch_from_quat


def plot_walk(
    ctrl: walking.WalkingController, series: WalkSeries, path: str, robot: int = 0, dpi: int = 100
) -> None:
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
    fig.suptitle(
        f"walk: robot {robot} of {batch} (band: batch min-max; dotted: thesis +-{THESIS_TILT_BAND:g} rad)"
    )
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


# --- evaluation report figures (`hexapod_mjx.eval.report`) ------------------------------------------


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str, dpi: int) -> None:
    fig.savefig(path, dpi=dpi)
    fig.clf()
    _pyplot().close(fig)


def plot_joint_tracking(
    ctrl: walking.WalkingController,
    series: WalkSeries,
    path: str,
    leg: int = 0,
    cycles: float = 2.0,
    dpi: int = 80,
) -> None:
    """Joint tracking while walking (the thesis's joint tracking figures, ch. 7): q_ref - q of the
    three joints of one leg of robot 0 over `cycles` gait cycles after the first, with the swing
    phases shaded and the thesis's mean errors (0.033 rad feedback only, 0.010 with feedforward)."""
    plt = _pyplot()
    dt = ctrl.robot.sim.ctrl_dt
    start = int(round(ctrl.gait.cycle_time / dt))
    stop = min(series.base.shape[0], start + int(round(cycles * ctrl.gait.cycle_time / dt)))
    t = np.arange(start, stop) * dt
    error = np.asarray(series.joint_error)[start:stop, 0].reshape(-1, 6, 3)[:, leg]
    swing = np.asarray(series.stance_weight)[start:stop, 0, leg] < 0.5
    fig, ax = plt.subplots(figsize=(7, 3.2), constrained_layout=True)
    ax.fill_between(t, -0.06, 0.06, where=swing, color="0.9", lw=0, label="swing")
    for j in range(3):
        ax.plot(t, error[:, j], lw=1, label=f"joint {j + 1}")
    for (name, value), style in zip(THESIS_SWING_TRACKING.items(), (":", "--"), strict=True):
        ax.axhline(value, color="r", lw=0.7, ls=style, label=f"thesis mean |e|, {name}: {value} rad")
        ax.axhline(-value, color="r", lw=0.7, ls=style)
    ax.set_ylim(-0.06, 0.06)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("q_ref - q (rad)")
    ax.set_title(f"joint tracking error, leg {leg + 1} of robot 0 (nominal walk)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=3, loc="lower right")
    _save(fig, path, dpi)


def plot_speeds(rows: dict[str, list[tuple[float, dict]]], path: str, dpi: int = 80) -> None:
    """Achieved against commanded speed and electrical cost of transport, per controller.

    Args:
      rows: {controller: [(commanded m/s, scenario summary), ...]} of the speed scenarios.
    """
    plt = _pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(8, 3.2), constrained_layout=True)
    top = max(v for r in rows.values() for v, _ in r)
    a.plot([0, top], [0, top], "k:", lw=0.7, label="command")
    for name, r in rows.items():
        v = np.array([c for c, _ in r])
        for ax, key in ((a, "speed_mps"), (b, "cot_electrical")):
            mean = np.array([s.get(key, {}).get("mean", np.nan) for _, s in r])
            std = np.array([s.get(key, {}).get("std", np.nan) for _, s in r])
            ax.errorbar(v, mean, yerr=std, marker="o", ms=3, capsize=2, lw=1, label=name)
    a.set_xlabel("commanded speed (m/s)")
    a.set_ylabel("achieved speed (m/s)")
    b.set_xlabel("commanded speed (m/s)")
    b.set_ylabel("electrical cost of transport")
    for ax in (a, b):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    _save(fig, path, dpi)


def plot_survival_curve(
    curves: dict[str, list[tuple[float, dict]]], mass: float, path: str, dpi: int = 80
) -> None:
    """Survival against push impulse, one line per controller, with 95 % intervals.

    Args:
      curves: {controller: [(impulse N s, survival summary {mean, ci_low, ci_high, n}), ...]}.
      mass: kg, for the velocity-change axis on top (impulse / mass).
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.4), constrained_layout=True)
    for name, rows in curves.items():
        rows = sorted(rows, key=lambda r: r[0])
        j = np.array([r[0] for r in rows])
        mean = np.array([r[1]["mean"] for r in rows])
        low = mean - np.array([r[1].get("ci_low", np.nan) for r in rows])
        high = np.array([r[1].get("ci_high", np.nan) for r in rows]) - mean
        n = min(r[1]["n"] for r in rows)
        ax.errorbar(j, mean, yerr=[low, high], marker="o", ms=3, capsize=2, lw=1, label=f"{name} (n={n})")
    ax.axhline(0.5, color="k", lw=0.5, ls=":")
    ax.set_xlabel("push impulse (N s), 0.1 s, random direction and gait phase")
    ax.set_ylabel("survival")
    ax.set_ylim(-0.03, 1.03)
    top = ax.secondary_xaxis("top", functions=(lambda x: x / mass, lambda v: v * mass))
    top.set_xlabel(f"velocity change (m/s) of the {mass:g} kg robot")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    _save(fig, path, dpi)


def _mean(summary: dict, scenario: str, metric: str) -> float:
    """A summary's mean, NaN where the controller has no such scenario or metric."""
    return summary.get(scenario, {}).get(metric, {}).get("mean", float("nan"))


def plot_scenarios(summaries: dict[str, dict[str, dict]], path: str, dpi: int = 80) -> None:
    """Survival and the largest roll/pitch of every scenario, one bar group per controller.

    Args:
      summaries: {controller: {scenario: summary}} (summary: metric -> {mean, std, n}).
    """
    plt = _pyplot()
    names = list(next(iter(summaries.values())))
    x = np.arange(len(names))
    width = 0.8 / len(summaries)
    fig, (a, b) = plt.subplots(2, 1, figsize=(9, 5), sharex=True, constrained_layout=True)
    for k, (controller, per) in enumerate(summaries.items()):
        offset = (k - (len(summaries) - 1) / 2) * width
        survival = [_mean(per, n, "survival") for n in names]
        tilt = [max(_mean(per, n, "roll_max_abs_rad"), _mean(per, n, "pitch_max_abs_rad")) for n in names]
        a.bar(x + offset, survival, width, label=controller)
        b.bar(x + offset, tilt, width, label=controller)
    b.axhline(THESIS_TILT_BAND, color="r", lw=0.7, ls=":", label=f"thesis {THESIS_TILT_BAND:g} rad")
    a.set_ylabel("survival")
    b.set_ylabel("max |roll|, |pitch| (rad)")
    b.set_xticks(x, names, rotation=60, ha="right", fontsize=7)
    for ax in (a, b):
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7)
    _save(fig, path, dpi)


def plot_push(
    ctrl: walking.WalkingController, series: WalkSeries, force: np.ndarray, path: str, dpi: int = 80
) -> None:
    """Roll and pitch of every robot of the push scenario, with the pushes (|F|) shaded."""
    plt = _pyplot()
    ticks = series.base.shape[0]
    t = np.arange(1, ticks + 1) * ctrl.robot.sim.ctrl_dt
    rp = np.asarray(roll_pitch_from_quat(np.asarray(series.base[..., 3:7]), xp=np))
    pushing = np.linalg.norm(force, axis=-1).max(axis=1) > 0
    fig, axes = plt.subplots(2, 1, figsize=(7, 4), sharex=True, constrained_layout=True)
    for ax, i, name in ((axes[0], 0, "roll"), (axes[1], 1, "pitch")):
        ax.fill_between(t, -0.3, 0.3, where=pushing, color="orange", alpha=0.3, lw=0, label="a push")
        ax.plot(t, rp[..., i], lw=0.7)
        for sign in (-1, 1):
            ax.axhline(sign * THESIS_TILT_BAND, color="r", lw=0.5, ls=":")
        ax.set_ylim(-0.3, 0.3)
        ax.set_ylabel(f"{name} (rad)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper right")
    axes[1].set_xlabel("time (s)")
    _save(fig, path, dpi)


def plot_sim_to_sim(
    ctrl: walking.WalkingController, mjx: WalkSeries, c: WalkSeries, path: str, dpi: int = 80
) -> None:
    """Torso position and roll/pitch of robot 0 of the MJX twin and of C MuJoCo, same start."""
    plt = _pyplot()
    dt = ctrl.robot.sim.ctrl_dt
    fig, axes = plt.subplots(3, 1, figsize=(7, 5.5), sharex=True, constrained_layout=True)
    for series, name, style in ((mjx, "MJX (float32)", "-"), (c, "C MuJoCo (float64)", "--")):
        base = np.asarray(series.base)[:, 0]
        t = np.arange(1, base.shape[0] + 1) * dt
        rp = roll_pitch_from_quat(base[:, 3:7], xp=np)
        axes[0].plot(t, base[:, 0] - base[0, 0], style, lw=1, label=f"x, {name}")
        axes[0].plot(t, base[:, 1] - base[0, 1], style, lw=1, label=f"y, {name}")
        axes[1].plot(t, base[:, 2], style, lw=1, label=name)
        axes[2].plot(t, rp[:, 0], style, lw=1, label=f"roll, {name}")
        axes[2].plot(t, rp[:, 1], style, lw=1, label=f"pitch, {name}")
    axes[0].set_ylabel("travel (m)")
    axes[1].set_ylabel("height (m)")
    axes[2].set_ylabel("angle (rad)")
    axes[2].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    _save(fig, path, dpi)


def plot_joint_frf(params, path: str, dpi: int = 80) -> None:
    """The model's joint FRFs Theta / T_m of joints 1-3 of a leg in the air (eq. 7.1-7.3,
    `identification.two_mass_frf` with the link inertias of `identification.joint_resonances`), in the
    style of the thesis's identified FRFs (section 7.1.1, without the 9 ms delay)."""
    from hexapod_mjx.identification import joint_resonances, two_mass_frf

    plt = _pyplot()
    f = np.logspace(0, np.log10(200), 400)
    act = params.actuator
    fig, (a, b) = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True, constrained_layout=True)
    for j, r in enumerate(joint_resonances(params)):
        h = two_mass_frf(
            f, r["rotor_inertia"], r["link_inertia"], r["stiffness"], act.spring_damping[j], act.motor_damping
        ).joint
        a.loglog(f, np.abs(h), lw=1, label=f"joint {j + 1} ({r['free_rotor_hz']:.0f} Hz)")
        b.semilogx(f, np.degrees(np.unwrap(np.angle(h))), lw=1)
    a.set_ylabel("|Theta / T_m| (rad/N m)")
    b.set_ylabel("phase (deg)")
    b.set_xlabel("frequency (Hz)")
    for ax in (a, b):
        ax.grid(alpha=0.3, which="both")
    a.legend(fontsize=7)
    _save(fig, path, dpi)


def plot_learning_curve(history: list[dict], path: str, control_dt: float, dpi: int = 80) -> None:
    """Residual training over wall-clock minutes (a ``hexapod train`` ``history.json``): mean
    episode return and length, falls per robot-minute (smoothed over 20 iterations) with the
    push curriculum's level, and the policy's action std."""
    if not history:
        raise ValueError("history: allowed: a non-empty list of iteration records")
    plt = _pyplot()
    minutes = np.array([h.get("wall_s", h["elapsed_s"]) for h in history]) / 60.0

    def column(key: str) -> np.ndarray:
        return np.array([h[key] for h in history], dtype=float)

    def smooth(x: np.ndarray, n: int = 20) -> np.ndarray:
        kernel = np.ones(min(n, len(x))) / min(n, len(x))
        return np.convolve(x, kernel, mode="same")

    fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True, constrained_layout=True)
    axes[0].plot(minutes, column("mean_reward"))
    axes[0].set_ylabel("mean episode return")
    axes[1].plot(minutes, column("mean_episode_length") * control_dt)
    axes[1].set_ylabel("mean episode length (s)")
    axes[2].plot(minutes, smooth(column("fall_rate_per_robot_min")), label="falls / robot-min (smoothed)")
    twin = axes[2].twinx()
    twin.plot(minutes, column("push_scale"), color="tab:orange", label="push scale")
    twin.set_ylabel("push scale", color="tab:orange")
    axes[2].set_ylabel("falls / robot-min")
    axes[3].plot(minutes, column("action_std"))
    axes[3].set_ylabel("action std")
    axes[3].set_xlabel("training time (min, wall clock)")
    _save(fig, path, dpi)
