"""Frequency-response identification of the SEA joints, as in thesis section 7.1.1.

The thesis identifies each joint in closed loop (Fig. 7.1): an excitation w is added to the
controller output, the loop runs, and the plant follows from the measured closed-loop FRFs with
the known controller C (eq. 7.4). The plant of one joint is the two-mass-spring-damper of
eq. 7.1-7.3: collocated (motor angle phi) a -2 slope with an antiresonance/resonance pair,
non-collocated (joint angle theta) a -2 slope, a resonance, then a -4 slope.

Everything here is plain numpy/scipy on recorded time series:

* `log_lines`, `multisine`: a periodic random-phase multisine on chosen DFT lines;
* `line_spectra`: per-line DFT coefficients averaged over the steady-state periods;
* `frf_h1`: the H1 estimator Pxy / Pxx for non-periodic (random, chirp) excitation;
* `plant_from_sensitivity` (eq. 7.4) and `plant_from_closed_loop` (T_wy / T_wu);
* `two_mass_frf`: the model of eq. 7.1-7.3, the delay-free reference;
* `loglog_slope`, `resonance_peak`, `delay_from_phase`: read slopes, a resonance and a pure
  delay off an FRF;
* `joint_resonances`: each joint's two-inertia resonance from the generated model (appendix C),
  the reference the identified FRFs are read against.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from scipy import signal

if TYPE_CHECKING:
    from hexapod_mjx.params import HexapodParams


def log_lines(f_min: float, f_max: float, n_lines: int, period: int, dt: float) -> np.ndarray:
    """DFT line indices of a period of `period` samples, log-spaced over [f_min, f_max] Hz.

    Line l has frequency l / (period dt). Lines that round to the same index are merged, so fewer
    than `n_lines` may come back at the low end.

    Args:
      f_min: lowest frequency (Hz), above the resolution 1 / (period dt).
      f_max: highest frequency (Hz), below the Nyquist frequency 1 / (2 dt).
      n_lines: number of log-spaced frequencies requested.
      period: samples per multisine period.
      dt: sample time (s).

    Returns:
      Sorted unique line indices (int).
    """
    df = 1.0 / (period * dt)
    if not df <= f_min < f_max < 0.5 / dt:
        raise ValueError(
            f"band [{f_min}, {f_max}] Hz; allowed: {df:g} Hz (resolution) <= f_min < f_max < "
            f"{0.5 / dt:g} Hz (Nyquist)"
        )
    lines = np.round(np.geomspace(f_min, f_max, n_lines) / df).astype(int)
    return np.unique(lines)


def multisine(lines: np.ndarray, period: int, n_periods: int, rms: float = 1.0, seed: int = 0) -> np.ndarray:
    """A periodic random-phase multisine, equal amplitude on each of `lines`.

    x[n] = A sum_l cos(2 pi l n / period + phi_l) with phases phi_l uniform in [0, 2 pi), scaled
    so that its RMS is `rms`. Being periodic, its spectrum has no leakage once the response is
    in steady state, and every non-excited line carries only noise and nonlinear distortion.

    Args:
      lines: DFT line indices (from `log_lines`).
      period: samples per period.
      n_periods: number of periods to return.
      rms: RMS value of the signal.
      seed: seed of the random phases.

    Returns:
      The signal, shape (n_periods * period,).
    """
    phases = np.random.default_rng(seed).uniform(0.0, 2 * np.pi, len(lines))
    n = np.arange(period)
    one = np.cos(2 * np.pi * np.outer(n, lines) / period + phases).sum(axis=1)
    one *= rms / np.sqrt(np.mean(one**2))
    return np.tile(one, n_periods)


def line_spectra(x: np.ndarray, lines: np.ndarray, period: int, skip: int = 1) -> np.ndarray:
    """DFT coefficients of `x` at `lines`, averaged over its whole periods after the first `skip`.

    Args:
      x: a time series of a periodic excitation experiment, shape (n, ...) (time first).
      lines: DFT line indices.
      period: samples per period.
      skip: leading periods dropped as the transient.

    Returns:
      Complex coefficients, shape (len(lines), ...).
    """
    x = np.asarray(x)
    n_periods = x.shape[0] // period - skip
    if n_periods < 1:
        raise ValueError(f"{x.shape[0]} samples hold no whole period of {period} after skipping {skip}")
    blocks = x[skip * period : (skip + n_periods) * period].reshape(n_periods, period, *x.shape[1:])
    return np.fft.fft(blocks.mean(axis=0), axis=0)[lines]


def frf_h1(x: np.ndarray, y: np.ndarray, dt: float, nperseg: int) -> tuple[np.ndarray, np.ndarray]:
    """H1 estimate H = P_xy / P_xx of the FRF from x to y (Welch averaging, Hann window).

    Unbiased for noise on y; the estimator of choice for random or chirp excitation.

    Args:
      x: input time series.
      y: output time series, same length.
      dt: sample time (s).
      nperseg: samples per Welch segment (frequency resolution 1 / (nperseg dt)).

    Returns:
      (f, H): frequencies (Hz) and the complex FRF.
    """
    f, pxy = signal.csd(x, y, fs=1.0 / dt, nperseg=nperseg)
    _, pxx = signal.welch(x, fs=1.0 / dt, nperseg=nperseg)
    return f, pxy / pxx


def plant_from_sensitivity(sensitivity: np.ndarray, controller: np.ndarray) -> np.ndarray:
    """The plant from the closed-loop sensitivity and a known controller, eq. 7.4.

    H = (1 - S) / (C S), with S = 1 / (1 + H C) the FRF from the excitation w at the plant input
    to the plant input u = w - C y (Fig. 7.1).

    Args:
      sensitivity: S(j omega), the measured FRF from w to u.
      controller: C(j omega) at the same frequencies (from y to -u).
    """
    return (1.0 - sensitivity) / (controller * sensitivity)


def plant_from_closed_loop(t_wy: np.ndarray, t_wu: np.ndarray) -> np.ndarray:
    """The plant as the ratio of two closed-loop FRFs, H = T_wy / T_wu (indirect identification).

    With u = w - C y and y = H u, T_wu = S and T_wy = H S, so the ratio is H without knowing C.
    For a noise-free loop it equals eq. 7.4 exactly (`plant_from_sensitivity`), since then
    1 - S = C T_wy; with noise it avoids the error of an imperfectly known C, and it holds for any
    output y of the plant, not only the one fed back (e.g. the joint angle theta while the loop
    is closed on the motor angle phi).

    Args:
      t_wy: FRF from the excitation w to the plant output y.
      t_wu: FRF from w to the plant input u.
    """
    return t_wy / t_wu


class TwoMassFrf(NamedTuple):
    """FRFs of the two-mass model from motor torque tau_m (rad / (N m))."""

    motor: np.ndarray  # Phi / T_m, collocated
    joint: np.ndarray  # Theta / T_m, non-collocated (eq. 7.3)


def two_mass_frf(
    f: np.ndarray,
    motor_inertia: float,
    link_inertia: float,
    stiffness: float,
    damping: float = 0.0,
    motor_damping: float = 0.0,
) -> TwoMassFrf:
    """The delay-free model of one joint: eq. 7.1, 7.2 (with viscous motor damping b_m).

    J_m s^2 Phi = T_m + (k_s + b_s s)(Theta - Phi) - b_m s Phi and
    J_l s^2 Theta = -(k_s + b_s s)(Theta - Phi); the thesis writes (k_s + b_s) for k_s + b_s s.
    With b_m = 0 the joint FRF is eq. 7.3; both have the resonance
    sqrt(k_s (J_m + J_l) / (J_m J_l)) (eq. C.1), the motor FRF also the antiresonance
    sqrt(k_s / J_l).

    Args:
      f: frequencies (Hz).
      motor_inertia: J_m, rotor inertia at joint side (kg m^2).
      link_inertia: J_l, load inertia about the joint (kg m^2).
      stiffness: k_s (N m/rad).
      damping: b_s, spring damping (N m s/rad).
      motor_damping: b_m, rotor damping to the frame (N m s/rad).
    """
    s = 2j * np.pi * np.asarray(f, dtype=float)
    spring = stiffness + damping * s
    load = link_inertia * s**2 + spring
    den = (motor_inertia * s**2 + motor_damping * s + spring) * load - spring**2
    return TwoMassFrf(motor=load / den, joint=spring / den)


def loglog_slope(f: np.ndarray, h: np.ndarray, band: tuple[float, float]) -> float:
    """Slope of log10 |H| against log10 f over `band` (least squares): -2 for a mass, -4 above
    the resonance of the non-collocated joint FRF (Fig. 7.2).

    Args:
      f: frequencies (Hz).
      h: complex FRF at f.
      band: (f_lo, f_hi) in Hz; needs two or more frequencies inside.
    """
    f = np.asarray(f, dtype=float)
    inside = (f >= band[0]) & (f <= band[1])
    if inside.sum() < 2:
        raise ValueError(f"band {band} Hz holds {int(inside.sum())} frequencies; need >= 2")
    slope, _ = np.polyfit(np.log10(f[inside]), np.log10(np.abs(h[inside])), 1)
    return float(slope)


def resonance_peak(f: np.ndarray, h: np.ndarray, band: tuple[float, float]) -> tuple[float, float]:
    """Frequency and magnitude of the largest |H| in `band`, refined by a parabola in log |H|.

    The parabola passes through the largest line and its two neighbours (any spacing), so the
    peak is located between the lines, e.g. the resonance of eq. C.1 on a 1 Hz grid.

    Args:
      f: frequencies (Hz), increasing.
      h: FRF (complex or magnitude) at f; weight it first to find a peak above an asymptote, e.g.
        |H| f^2 for the resonance of a -2 sloped FRF.
      band: (f_lo, f_hi) in Hz to search.

    Returns:
      (f_peak, |H|_peak).
    """
    f = np.asarray(f, dtype=float)
    log_mag = np.log(np.abs(h))
    inside = np.nonzero((f >= band[0]) & (f <= band[1]))[0]
    if inside.size == 0:
        raise ValueError(f"band {band} Hz holds no frequency")
    i = inside[np.argmax(log_mag[inside])]
    if i == 0 or i == len(f) - 1:
        return float(f[i]), float(np.exp(log_mag[i]))
    a, b, c = np.polyfit(f[i - 1 : i + 2], log_mag[i - 1 : i + 2], 2)
    if a >= 0:  # flat top: no interior maximum
        return float(f[i]), float(np.exp(log_mag[i]))
    f_peak = -b / (2 * a)
    return float(f_peak), float(np.exp(c - b**2 / (4 * a)))


def delay_from_phase(f: np.ndarray, h: np.ndarray, reference: np.ndarray, band: tuple[float, float]) -> float:
    """A pure delay tau read off the phase of H relative to a delay-free reference model.

    Fits angle(H / H_ref) = phi_0 - 2 pi f tau by least squares over `band` (the phase unwrapped
    along increasing f; the free offset phi_0 absorbs a sign or a constant phase). Thesis 7.1.1
    reads about 9 ms this way off the identified actuator FRFs.

    Args:
      f: frequencies (Hz), increasing.
      h: measured complex FRF at f.
      reference: delay-free model FRF at f (e.g. `two_mass_frf`), any gain.
      band: (f_lo, f_hi) in Hz; lines must be dense enough that the phase moves < pi between them.

    Returns:
      tau in seconds (positive for a lag).
    """
    f = np.asarray(f, dtype=float)
    inside = (f >= band[0]) & (f <= band[1])
    if inside.sum() < 2:
        raise ValueError(f"band {band} Hz holds {int(inside.sum())} frequencies; need >= 2")
    phase = np.unwrap(np.angle(h[inside] / reference[inside]))
    slope, _ = np.polyfit(2 * np.pi * f[inside], phase, 1)
    return float(-slope)


def joint_resonances(params: HexapodParams) -> list[dict[str, float]]:
    """Undamped resonance of each joint of a leg in the air (body welded), other joints locked.

    The link-side inertia J_l is the diagonal entry of the joint-space mass matrix at the home
    pose; the rotor inertia J_m is the armature. With the rotor free (two-inertia system,
    appendix C) f = sqrt(k (1/J_l + 1/J_m)) / 2 pi; with the rotor held, f = sqrt(k / J_l) / 2 pi.

    Args:
      params: the robot.

    Returns:
      One dict per joint 1-3 with ``stiffness``, ``link_inertia``, ``rotor_inertia``,
      ``free_rotor_hz`` and ``held_rotor_hz``.
    """
    import mujoco

    from hexapod_mjx import constants as C
    from hexapod_mjx.model import build_model

    m = build_model(params.replace(sim=dict(fixed_base=True)))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key(C.HOME_KEY).id)
    mujoco.mj_forward(m, d)
    mass = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, mass)
    leg = C.LEG_NAMES[0]
    out = []
    for j in range(1, C.JOINTS_PER_LEG + 1):
        link = m.jnt_dofadr[m.joint(C.link_joint(leg, j)).id]
        rotor = m.jnt_dofadr[m.joint(C.rotor_joint(leg, j)).id]
        k = float(m.tendon_stiffness[m.tendon(C.spring_tendon(leg, j)).id])
        j_link, j_rotor = float(mass[link, link]), float(mass[rotor, rotor])
        out.append(
            dict(
                stiffness=k,
                link_inertia=j_link,
                rotor_inertia=j_rotor,
                free_rotor_hz=math.sqrt(k * (1 / j_link + 1 / j_rotor)) / (2 * math.pi),
                held_rotor_hz=math.sqrt(k / j_link) / (2 * math.pi),
            )
        )
    return out
