"""The tuned parameter set: bounded transforms that invert, and controllers built from them."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexapod_mjx.controllers.walking import WalkingController
from hexapod_mjx.training.tunable import FIELDS, TuningSpace, concrete

SPACE = TuningSpace()


def _as_array(values):
    return np.concatenate([np.atleast_1d(np.asarray(getattr(values, n), float)) for n in FIELDS])


def test_the_base_controller_is_the_starting_point_exactly():
    values = SPACE.initial_values()
    ctrl = SPACE.controller(concrete(values))
    base = WalkingController()
    # Equal up to the round trip of the gains through a scale of 1 and the stroke form of the speed.
    assert ctrl.gait == base.gait
    assert ctrl.body == base.body
    assert ctrl.robot == base.robot
    assert ctrl.joint.gain == pytest.approx(base.joint.gain, rel=1e-15)
    assert float(SPACE.speed(values)) == pytest.approx(0.12, rel=1e-15)
    u = SPACE.to_unconstrained(values)
    back = SPACE.from_unconstrained(u)
    np.testing.assert_allclose(_as_array(back), _as_array(values), rtol=1e-12, atol=1e-15)


def test_every_vector_maps_inside_the_bounds_and_back():
    rng = np.random.default_rng(0)
    for scale in (0.5, 3.0, 12.0):
        u = jnp.asarray(rng.normal(0.0, scale, (64, SPACE.dim)))
        values = jax.vmap(SPACE.from_unconstrained)(u)
        for name in FIELDS:
            lo, hi = getattr(SPACE, name)
            x = np.asarray(getattr(values, name))
            assert np.all((x >= lo) & (x <= hi)), name
        # the cycle time always leaves the swing its minimum: (1 - beta) t_c >= min_swing_time
        swing = (1 - np.asarray(values.duty_factor)) * np.asarray(values.cycle_time)
        assert np.all(swing >= SPACE.base.gait.min_swing_time - 1e-12)
        if scale < 5:  # away from saturation of the sigmoid the inverse is exact
            again = jax.vmap(SPACE.to_unconstrained)(values)
            np.testing.assert_allclose(np.asarray(again), np.asarray(u), rtol=1e-9, atol=1e-9)


def test_every_concrete_set_is_a_valid_controller():
    rng = np.random.default_rng(1)
    for row in rng.normal(0.0, 4.0, (16, SPACE.dim)):
        values = concrete(SPACE.from_unconstrained(jnp.asarray(row)))
        ctrl = SPACE.controller(values)  # range checks of every parameter object run here
        assert ctrl.gait.cycle_time * (1 - ctrl.gait.duty_factor) >= ctrl.gait.min_swing_time - 1e-12
        assert ctrl.joint.gain == pytest.approx(
            tuple(np.asarray(values.joint_gain_scale) * np.asarray(WalkingController().joint.gain))
        )


def test_traced_controllers_equal_concrete_ones():
    """Under jit and vmap the controller is built from tracers (no range check fires) and carries
    the same numbers as the concrete build."""
    rng = np.random.default_rng(2)
    u = jnp.asarray(rng.normal(0.0, 1.0, (3, SPACE.dim)))

    def numbers(ui):
        c = SPACE.controller(SPACE.from_unconstrained(ui))
        return jnp.stack(
            [
                c.gait.cycle_time,
                c.gait.duty_factor,
                c.robot.pose.standing_height,
                c.body.k_height,
                *c.joint.gain,
            ]
            + list(c.gait.phase_offsets(jnp))
        )

    traced = jax.jit(jax.vmap(numbers))(u)
    for i in range(3):
        c = SPACE.controller(concrete(SPACE.from_unconstrained(u[i])))
        want = [
            c.gait.cycle_time,
            c.gait.duty_factor,
            c.robot.pose.standing_height,
            c.body.k_height,
            *c.joint.gain,
        ]
        want += list(c.gait.phase_offsets())
        np.testing.assert_allclose(np.asarray(traced[i]), want, rtol=1e-12)


def test_bad_bounds_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="TuningSpace.k_height"):
        TuningSpace(k_height=(0.0, 100.0))
    with pytest.raises(ValueError, match="TuningSpace.stroke"):
        TuningSpace(stroke=(0.2, 0.1))
    with pytest.raises(ValueError, match="step_height lies outside"):
        TuningSpace(step_height=(0.05, 0.08))  # the thesis's 0.03 m must be inside
    wave = dataclasses.replace(WalkingController().gait, pattern="wave", duty_factor=5 / 6, cycle_time=1.5)
    with pytest.raises(ValueError, match="pattern"):
        TuningSpace(base=dataclasses.replace(WalkingController(), gait=wave))
