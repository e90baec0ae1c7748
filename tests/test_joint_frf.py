"""Thesis 7.1.1 in simulation: closed-loop FRF identification of joint 1 of leg 1, leg in the air.

The hexapod is welded 1 m above the floor (`fixed_base`, gravity on), as on the thesis bench.
Every motor is held by a gentle motor-side PD, C(z) = kp + kd (1 - z^-1) / T on the motor angle
phi (current units, eq. 7.7), and a random-phase multisine current w (1-150 Hz) is added at the
plant input of joint 1, the yaw joint (no gravity torque), as in Fig. 7.1. The plant input u is
the commanded current, so the 9 ms actuator delay is part of the identified plant, as in the
thesis. The plant follows indirectly from the closed-loop FRFs (eq. 7.4), from current to the
motor angle phi (collocated) and to the joint angle theta1 (non-collocated, eq. 7.3).

The feedback and the FRFs use the true qpos, not the encoder readings: above the resonance the
joint moves by micro-radians, far below the 4096 counts/rev joint encoder (1.5 mrad) and the
2880 counts/rev Hall sensor; float64 keeps that motion above rounding. One jitted `lax.scan` over
`HexapodSim.step` (ctrl_dt = sim_dt = 1 ms) runs the 10 s experiment: one compile.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hexapod_mjx import actuator
from hexapod_mjx import constants as C
from hexapod_mjx import identification as ident
from hexapod_mjx.params import HexapodParams
from hexapod_mjx.sim import HexapodSim

DT = 1e-3  # control = physics period (s)
PERIOD = 2000  # samples per multisine period: 0.5 Hz lines
N_PERIODS = 5  # the first is the transient, four are averaged
KP, KD = 20.0, 0.5  # motor-side PD at the joint side (N m/rad, N m s/rad)
RMS = 0.3  # excitation current RMS (A)
JOINT = 0  # leg 1, joint 1 (leg-major 18-vector)


@dataclasses.dataclass(frozen=True)
class Experiment:
    params: HexapodParams
    f: np.ndarray  # excited lines (Hz)
    sensitivity: np.ndarray  # S = T_wu
    controller: np.ndarray  # C(e^{j w T}) in A/rad
    motor: np.ndarray  # identified plant current -> phi (rad/A)
    joint: np.ndarray  # identified plant current -> theta1 (rad/A)
    model: ident.TwoMassFrf  # delay-free eq. 7.1-7.3 with the MJCF's values, times the torque gain
    resonance: float  # eq. C.1 with armature, spring and the leg's inertia about joint 1 (Hz)
    mass_matrix_row: np.ndarray  # row of theta1 in M(q_home)
    peak_current: float  # max |commanded current| over all joints (A)
    saturated: bool  # any current limit bound during the run
    peak_excursion: float  # max |link angle - home| over all joints (rad)


@pytest.fixture(scope="module")
def experiment() -> Experiment:
    params = HexapodParams().replace(sim=dict(fixed_base=True, ctrl_dt=DT, sim_dt=DT))
    act = params.actuator
    sim = HexapodSim(params, jnp.float64)
    kp, kd = actuator.current_for_torque(KP, act), actuator.current_for_torque(KD, act)
    phi_ref = jnp.asarray(sim.home_qpos[sim.rotor_qpos])
    lines = ident.log_lines(1.0, 150.0, 100, PERIOD, DT)
    w = ident.multisine(lines, PERIOD, N_PERIODS, rms=RMS)

    @jax.jit
    def run(w):
        state = sim.reset(jax.random.PRNGKey(0), 1)

        def control_period(carry, w_k):
            state, phi_prev = carry
            phi = state.data.qpos[0, sim.rotor_qpos]
            u = kp * (phi_ref - phi) - kd * (phi - phi_prev) / DT
            u = u.at[JOINT].add(w_k)
            new = sim.step(state, u[None])
            record = dict(
                u=u,
                phi=phi[JOINT],
                theta=state.data.qpos[0, sim.link_qpos[JOINT]],
                link=state.data.qpos[0, sim.link_qpos],
                saturated=new.readings.current_saturated[0],
            )
            return (new, phi), record

        return jax.lax.scan(control_period, (state, phi_ref), w)[1]

    rec = jax.tree_util.tree_map(np.asarray, run(jnp.asarray(w)))

    def spectrum(x):
        return ident.line_spectra(x, lines, PERIOD, skip=1)

    t_wu, t_wy, t_wtheta = (spectrum(x) / spectrum(w) for x in (rec["u"][:, JOINT], rec["phi"], rec["theta"]))
    f = lines / (PERIOD * DT)
    z = np.exp(2j * np.pi * f * DT)

    m, d = sim.mj_model, mujoco.MjData(sim.mj_model)
    d.qpos[:] = sim.home_qpos
    mujoco.mj_forward(m, d)
    mass = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, mass)
    dof = m.jnt_dofadr[m.joint(C.LINK_JOINTS[JOINT]).id]
    j_m, j_l, k_s = act.armature, mass[dof, dof], act.spring_stiffness[0]
    gain = act.gear_efficiency * act.gear_ratio * act.torque_constant  # N m/A, eq. 7.7
    frf = ident.two_mass_frf(f, j_m, j_l, k_s, act.spring_damping[0], act.motor_damping)
    return Experiment(
        params=params,
        f=f,
        sensitivity=t_wu,
        controller=kp + kd * (1 - 1 / z) / DT,
        motor=ident.plant_from_closed_loop(t_wy, t_wu),
        joint=ident.plant_from_closed_loop(t_wtheta, t_wu),
        model=ident.TwoMassFrf(motor=gain * frf.motor, joint=gain * frf.joint),
        resonance=float(np.sqrt(k_s * (j_m + j_l) / (j_m * j_l)) / (2 * np.pi)),
        mass_matrix_row=mass[dof],
        peak_current=float(np.abs(rec["u"]).max()),
        saturated=bool(rec["saturated"].any()),
        peak_excursion=float(np.abs(rec["link"] - sim.home_qpos[sim.link_qpos]).max()),
    )


def test_excitation_stays_linear(experiment):
    """No current limit binds and no joint nears a hard stop: the plant seen is linear."""
    assert not experiment.saturated
    assert experiment.peak_current < 0.5 * experiment.params.actuator.current_limit
    assert experiment.peak_excursion < 0.15  # rad; the nearest stop is 0.6 rad away at home
    # Joint 1 is inertially decoupled from the rest at home, so the two-mass model applies.
    row = np.delete(experiment.mass_matrix_row, np.argmax(experiment.mass_matrix_row))
    assert np.max(np.abs(row)) < 1e-12


def test_eq_7_4_agrees_with_closed_loop_ratio(experiment):
    """H = (1 - S) / (C S) with the known PD equals T_wy / T_wu on a noise-free loop."""
    via_sensitivity = ident.plant_from_sensitivity(experiment.sensitivity, experiment.controller)
    assert np.max(np.abs(via_sensitivity / experiment.motor - 1)) < 1e-3


def test_motor_side_is_a_mass(experiment):
    """Fig. 7.2: the actuator FRF (current to phi) has the -2 slope of a mass on both sides of
    the joint's resonance, at the level of eq. 7.7's torque over the total inertia below it."""
    f, h = experiment.f, experiment.motor
    assert ident.loglog_slope(f, h, (1.0, 8.0)) == pytest.approx(-2.0, abs=0.3)
    assert ident.loglog_slope(f, h, (60.0, 150.0)) == pytest.approx(-2.0, abs=0.3)
    low = (f >= 2.0) & (f <= 8.0)
    expected_low = np.abs(experiment.model.motor[low])
    assert np.abs(h[low]) == pytest.approx(expected_low, rel=0.05)


def test_joint_side_is_a_two_mass_spring_damper(experiment):
    """Fig. 7.2 / eq. 7.3: the joint FRF (current to theta1) falls at -2, resonates where the
    armature, the 100 N m/rad spring and the leg's inertia about joint 1 put it (~27 Hz), then
    falls at -4."""
    f, h = experiment.f, experiment.joint
    assert ident.loglog_slope(f, h, (1.0, 6.0)) == pytest.approx(-2.0, abs=0.3)
    # |H| f^2 is flat along the -2 asymptote; the resonance is its peak above that level.
    compensated = np.abs(h) * f**2
    asymptote = np.median(compensated[(f >= 1.0) & (f <= 6.0)])
    f_peak, peak = ident.resonance_peak(f, compensated, (8.0, 80.0))
    assert f_peak == pytest.approx(experiment.resonance, rel=0.03)
    assert 15.0 < f_peak < 40.0
    assert peak / asymptote > 3.0  # the lightly damped spring: ~5x (14 dB) above the asymptote
    assert ident.loglog_slope(f, h, (50.0, 120.0)) == pytest.approx(-4.0, abs=0.4)


def test_actuator_delay_is_9_ms(experiment):
    """7.1.1: 'the delay of the actuators is approximately 9 ms', read off the phase of both
    FRFs against the delay-free two-mass model."""
    delay = experiment.params.actuator.delay
    for h, ref in ((experiment.motor, experiment.model.motor), (experiment.joint, experiment.model.joint)):
        tau = ident.delay_from_phase(experiment.f, h, ref, (1.0, 150.0))
        assert tau == pytest.approx(delay, abs=1e-3)
        assert tau == pytest.approx(0.009, abs=1e-3)
