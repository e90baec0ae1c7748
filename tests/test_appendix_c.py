"""Appendix C in MJX: the two-inertia rig of Table C.1 resonates at 71 Hz (eq. C.1).

The rig is built by `two_inertia_mjcf` with the same series elastic actuator builder as the
robot, so these tests check the SEA wiring itself: a rotor with armature I1, a link with inertia
I2 and a fixed tendon link - motor with stiffness k. The frequencies are measured from simulated
time series (zero crossings of the free vibration, the peak of a multisine FRF), never read off
the model. All runs share one jitted program: the MJX model is an argument, so changing
inertias, stiffness or damping does not recompile.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from hexapod_mjx import identification as ident
from hexapod_mjx.model import two_inertia_mjcf

DT = 2e-4  # the rig's time step (5 kHz, 70 steps per 71 Hz period)
N_STEPS = 10_000  # 2 s
PERIOD = 5_000  # 1 s multisine period: 1 Hz lines


def _expected(i1: float, i2: float, k: float) -> float:
    """Eq. C.1: f = sqrt(k (I1 + I2) / (I1 I2)) / (2 pi) [Hz]."""
    return math.sqrt(k * (i1 + i2) / (i1 * i2)) / (2 * math.pi)


def _rig(**kwargs):
    m = mujoco.MjModel.from_xml_string(two_inertia_mjcf(**kwargs))
    motor = int(m.jnt_qposadr[m.joint("motor").id])
    link = int(m.jnt_qposadr[m.joint("link").id])
    return m, mjx.put_model(m), motor, link


@jax.jit
def _simulate(model: mjx.Model, qpos0: jax.Array, torque: jax.Array) -> jax.Array:
    """qpos before each step, (N_STEPS, 2), driving the motor actuator with `torque[t]`."""
    data = mjx.make_data(model).replace(qpos=qpos0)

    def step(data, tau):
        new = mjx.step(model, data.replace(ctrl=tau[None]))
        # under jax_enable_x64 MJX returns some int32 fields as int64: keep the carry's types
        return jax.tree_util.tree_map(lambda n, o: n.astype(o.dtype), new, data), data.qpos

    _, qpos = jax.lax.scan(step, data, torque)
    return qpos


def _free_vibration(i1: float, i2: float, k: float, deflection: float = 0.01):
    """Motor and link angles of the undamped rig released from rest with a spring deflection."""
    _, model, motor, link = _rig(motor_inertia=i1, link_inertia=i2, stiffness=k)
    qpos0 = np.zeros(2)
    qpos0[link] = deflection
    qpos = np.asarray(_simulate(model, jnp.asarray(qpos0), jnp.zeros(N_STEPS)))
    return qpos[:, motor], qpos[:, link]


def _zero_crossing_frequency(x: np.ndarray, dt: float) -> float:
    """Frequency of an oscillation from its zero crossings, linearly interpolated between samples."""
    sign = np.signbit(x)
    i = np.nonzero(sign[1:] != sign[:-1])[0]
    t = (i + x[i] / (x[i] - x[i + 1])) * dt
    assert len(t) > 20, "no oscillation"
    return (len(t) - 1) / (2 * (t[-1] - t[0]))


def test_free_vibration_resonates_at_71_hz():
    """Table C.1 (I1 = I2 = 0.1 kg m^2, k = 1e4 N m/rad): the deflection x2 - x1 rings at 71 Hz."""
    phi, theta = _free_vibration(0.1, 0.1, 1e4)
    f = _zero_crossing_frequency(theta - phi, DT)
    assert f == pytest.approx(_expected(0.1, 0.1, 1e4), rel=0.02)  # 71.18 Hz, eq. C.1
    assert round(f) == 71  # "an eigenfrequency of 71 Hz is expected"


@pytest.mark.parametrize(
    "i1, i2, k",
    [
        (0.1, 0.1, 4e4),  # four times stiffer: twice the frequency
        (0.3, 0.1, 1e4),  # unequal inertias: eq. C.1 is not symmetric in a wrongly wired rig
        (0.1, 0.3, 1e4),
    ],
)
def test_frequency_follows_eq_c1(i1, i2, k):
    base_phi, base_theta = _free_vibration(0.1, 0.1, 1e4)
    phi, theta = _free_vibration(i1, i2, k)
    f = _zero_crossing_frequency(theta - phi, DT)
    assert f == pytest.approx(_expected(i1, i2, k), rel=0.02)
    if k == 4e4:
        assert f / _zero_crossing_frequency(base_theta - base_phi, DT) == pytest.approx(2.0, rel=0.02)
    # The spring acts between rotor and link (tension link - motor), not to the world nor on their
    # sum: starting from rest the angular momentum I1 phi' + I2 theta' stays zero, so
    # I1 phi + I2 theta keeps its initial value I2 * 0.01 while both swing.
    momentum_angle = i1 * phi + i2 * theta
    assert np.ptp(phi) > 1e-3 and np.ptp(theta) > 1e-3
    assert np.max(np.abs(momentum_angle - i2 * 0.01)) < 1e-6 * i2 * 0.01


def test_torque_to_deflection_frf_peaks_at_71_hz():
    """Fig. C.1: FRF from motor torque to x2 - x1 from a multisine run; its peak is eq. C.1.

    A little spring damping (b = 1 N m s/rad, damping ratio 0.02) lets the response settle; the
    undamped rig would ring forever at its resonance.
    """
    _, model, motor, link = _rig(damping=1.0)
    lines = np.arange(30, 151)  # 30-150 Hz on the 1 Hz grid of the period
    torque = ident.multisine(lines, PERIOD, N_STEPS // PERIOD, rms=10.0)
    qpos = np.asarray(_simulate(model, jnp.zeros(2), jnp.asarray(torque)))
    deflection = qpos[:, link] - qpos[:, motor]
    h = ident.line_spectra(deflection, lines, PERIOD) / ident.line_spectra(torque, lines, PERIOD)
    f = lines / (PERIOD * DT)
    f_peak, _ = ident.resonance_peak(f, h, (30.0, 150.0))
    assert f_peak == pytest.approx(_expected(0.1, 0.1, 1e4), rel=0.02)
    assert round(f_peak) == 71
    # The whole FRF is the two-mass model (eq. 7.1, 7.2): deflection = Theta - Phi, magnitude and
    # phase. This fails for a spring with the wrong sign, to the world, or on the wrong joints.
    # Near the peak the Euler step's 0.03 % frequency shift costs a few per cent.
    model_frf = ident.two_mass_frf(f, 0.1, 0.1, 1e4, damping=1.0)
    error = np.abs(h / (model_frf.joint - model_frf.motor) - 1)
    assert np.max(error) < 0.1
    assert np.max(error[np.abs(f - _expected(0.1, 0.1, 1e4)) > 5]) < 0.02


def test_h1_estimate_of_a_random_excitation_peaks_at_71_hz():
    """The same FRF by the H1 estimator (Welch, 2 Hz resolution) from a white-noise torque."""
    _, model, motor, link = _rig(damping=1.0)
    torque = np.random.default_rng(0).normal(0.0, 10.0, N_STEPS)
    qpos = np.asarray(_simulate(model, jnp.zeros(2), jnp.asarray(torque)))
    f, h = ident.frf_h1(torque, qpos[:, link] - qpos[:, motor], DT, nperseg=2500)
    band = (f >= 30.0) & (f <= 150.0)
    f_peak, _ = ident.resonance_peak(f[band], h[band], (30.0, 150.0))
    assert f_peak == pytest.approx(_expected(0.1, 0.1, 1e4), rel=0.02)
    model_frf = ident.two_mass_frf(f[band], 0.1, 0.1, 1e4, damping=1.0)
    assert np.median(np.abs(h[band] / (model_frf.joint - model_frf.motor) - 1)) < 0.05
