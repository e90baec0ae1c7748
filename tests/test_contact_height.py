"""Contact virtual sensor (6.2.3) and height estimate (eq. 6.1) of controllers/estimation.py."""

from __future__ import annotations

import numpy as np
import pytest

from hexapod_mjx import frames
from hexapod_mjx.controllers import estimation
from hexapod_mjx.controllers.body_control import rotation_world_from_body
from hexapod_mjx.params import HexapodParams

PARAMS = HexapodParams()
CP = estimation.ContactParams()


def test_hysteresis_switches_at_thresholds_without_chatter():
    state = estimation.init_contact(standing=False)
    mid = 0.5 * (CP.on_threshold + CP.off_threshold)
    band = CP.on_threshold - CP.off_threshold
    rng = np.random.default_rng(0)
    signal = np.concatenate(
        [np.linspace(0, 2 * CP.on_threshold, 50), np.linspace(2 * CP.on_threshold, 0, 50)]
    )
    history = []
    for s in signal:
        state, _ = estimation.contact_update(state, np.full(6, s), CP)
        history.append(state.in_contact[0])
    history = np.array(history)
    first_on = np.argmax(history > 0.5)
    first_off = 50 + np.argmax(history[50:] < 0.5)
    assert signal[first_on] > CP.on_threshold and signal[first_on - 1] <= CP.on_threshold
    assert signal[first_off] < CP.off_threshold and signal[first_off - 1] >= CP.off_threshold
    # noise smaller than the band around the middle never toggles the latch
    state = estimation.ContactState(in_contact=np.ones(6))
    for _ in range(200):
        state, _ = estimation.contact_update(state, mid + rng.uniform(-0.4, 0.4, 6) * band, CP)
        assert np.all(state.in_contact == 1.0)


def test_standing_deflection_reads_as_contact():
    from hexapod_mjx.controllers.stand import home_hold_reference

    deflection2 = (
        home_hold_reference(PARAMS).joint_torque.reshape(6, 3)[:, 1] / PARAMS.actuator.spring_stiffness[1]
    )
    _, weight = estimation.contact_update(estimation.init_contact(), deflection2, CP)
    assert np.all(weight == 1.0)


@pytest.mark.parametrize("roll_pitch", [(0.0, 0.0), (0.08, -0.05)])
def test_height_estimate_recovers_hip_height_on_flat_ground(roll_pitch):
    """Feet on the floor z = 0 under a body at height h with roll/pitch: eq. 6.1 returns h."""
    q = np.broadcast_to(PARAMS.home_dynamic_angles(), (6, 3))
    feet = frames.foot_positions_in_body(q, PARAMS)
    rot = rotation_world_from_body(np.array(roll_pitch))
    # place the body so the lowest points of the tilted feet all touch z = 0: pick the height from
    # the mean foot depth (a level floor is what eq. 6.1 assumes)
    world_z = (feet @ rot.T)[:, 2] - PARAMS.leg.foot_radius
    h_true = -world_z.mean()
    h, valid = estimation.height_estimate(feet, np.ones(6), np.array(roll_pitch), PARAMS)
    assert valid and h == pytest.approx(h_true, abs=1e-12)
    if roll_pitch == (0.0, 0.0):
        assert h == pytest.approx(PARAMS.pose.standing_height, abs=1e-9)
    h_none, valid_none = estimation.height_estimate(feet, np.zeros(6), np.array(roll_pitch), PARAMS)
    assert not valid_none and h_none == 0.0


def test_bad_thresholds_are_rejected():
    with pytest.raises(ValueError, match="ContactParams.off_threshold"):
        estimation.ContactParams(on_threshold=0.001, off_threshold=0.002)
