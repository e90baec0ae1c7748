"""The NumPy runtime: replays are bit-identical (in this process and another), and its controller
equals the JAX controller in float64 on the recorded trajectory to 1e-9."""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexapod_mjx import constants as C
from hexapod_mjx.controllers import config, gait, residual, walking
from hexapod_mjx.runtime import bundle as B
from hexapod_mjx.runtime.bringup import Stage, residual_fade, stage_at
from hexapod_mjx.runtime.controller import RuntimeController
from hexapod_mjx.runtime.hardware import count_resolution, encoder_angles
from hexapod_mjx.runtime.loop import run_loop
from hexapod_mjx.runtime.mujoco_backend import MujocoHardware
from hexapod_mjx.runtime.replay_backend import ReplayHardware
from hexapod_mjx.runtime.tick_log import read_log

SECONDS = 3.0  # bring-up 1.52 s, then 1.5 s of walking


def _record(run_logged, bundle: B.Bundle, seed: int) -> tuple[pathlib.Path, pathlib.Path]:
    """Runs a bundle on the mujoco backend for `SECONDS`, logging every tick next to the bundle."""
    controller = RuntimeController(bundle)
    hardware = MujocoHardware(controller.robot, seed=seed)
    log_path = bundle.path.parent / "run.log"
    ticks = int(SECONDS / controller.dt)
    result, _, _ = run_logged(controller, hardware, ticks, log_path, header={"backend": "mujoco"})
    assert result.faults == 0 and result.end == "time"
    return bundle.path, log_path


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, export_thesis, run_logged) -> tuple[pathlib.Path, pathlib.Path]:
    """A bundle of the thesis controller and the log of a mujoco run of it."""
    return _record(run_logged, export_thesis(tmp_path_factory.mktemp("runtime")), 3)


@pytest.fixture(scope="module")
def recorded_with_policy(tmp_path_factory, export_thesis, run_logged) -> tuple[pathlib.Path, pathlib.Path]:
    """The same with a random residual MLP in the bundle (faded in while walking)."""
    bundle = export_thesis(tmp_path_factory.mktemp("runtime_policy"), policy_hidden=(32,))
    return _record(run_logged, bundle, 4)


def test_the_run_walks_through_every_stage(recorded):
    _, log_path = recorded
    _, rec = read_log(log_path)
    assert set(np.unique(rec["stage"])) == {Stage.ZERO_TORQUE, Stage.TO_HOME, Stage.STAND, Stage.WALK}
    assert rec["fresh"].all() and not rec["faults"].any()
    walk = rec[rec["stage"] == Stage.WALK]
    assert np.ptp(walk["gait_phase"]) > 0.9  # a full cycle
    assert np.abs(walk["command"]).max() > 0.5  # the controller works, not a zero command


def test_replay_is_bit_identical_twice_and_to_the_recording(recorded, replay_commands):
    bundle_path, log_path = recorded
    _, rec = read_log(log_path)
    first, second = (replay_commands(RuntimeController(B.load_bundle(bundle_path)), log_path) for _ in "ab")
    assert first.shape == rec["command"].shape
    assert np.array_equal(first, second)
    assert np.array_equal(first, rec["command"])


def test_replay_in_another_process_is_bit_identical(recorded, tmp_path, hexapod):
    bundle_path, log_path = recorded
    out = tmp_path / "replay.log"
    argv = ["run", "--bundle", str(bundle_path), "--hardware", "replay", "--replay", str(log_path)]
    done = hexapod(*argv, "--free-run", "--quiet", "--log", str(out))
    assert done.returncode == 0, done.stderr
    _, original = read_log(log_path)
    _, replayed = read_log(out)
    assert np.array_equal(replayed["command"], original["command"])
    assert np.array_equal(replayed["controller_current"], original["controller_current"])


@pytest.mark.parametrize("recording", ["recorded", "recorded_with_policy"])
def test_numpy_runtime_equals_the_jax_controller_in_float64(recording, request):
    """The recorded walking ticks (and the policy's residual, when the bundle has one) through
    jitted JAX `walking_step` in float64: the currents agree to 1e-9."""
    bundle_path, log_path = request.getfixturevalue(recording)
    bundle = B.load_bundle(bundle_path)
    ctrl, robot = bundle.controller.controller, bundle.controller.controller.robot
    _, rec = read_log(log_path)
    walk = np.flatnonzero(rec["stage"] == Stage.WALK)
    dt = robot.sim.ctrl_dt
    velocity = np.asarray(bundle.controller.command.velocity)
    commands = [
        gait.gait_command(ctrl.gait, *(stage_at(k * dt, bundle.bringup).progress * velocity)) for k in walk
    ]
    command = gait.GaitCommand(
        *(jnp.asarray(np.stack([getattr(c, f) for c in commands])) for f in gait.GaitCommand._fields)
    )
    counts = np.concatenate([rec["joint_counts"][walk], rec["motor_counts"][walk]], axis=1)
    angles = encoder_angles(counts, count_resolution(robot))
    meas = walking.Measurements(
        jnp.asarray(angles[:, : C.NUM_JOINTS]),
        jnp.asarray(angles[:, C.NUM_JOINTS :]),
        jnp.asarray(rec["gyro"][walk]),
        jnp.asarray(rec["roll_pitch"][walk]),
    )
    fade = np.array([residual_fade(k * dt, bundle.bringup) for k in walk])
    action = jnp.asarray(fade[:, None] * rec["action"][walk])
    scales = bundle.policy_scales

    @jax.jit
    def run(meas, command, action):
        def body(state, x):
            correction = (  # the recorded action is the applied one (residual gain included)
                None
                if scales is None
                else residual.residual_from_action(x[2], scales.foot_offset, scales.current)
            )
            state, current, _ = walking.walking_step(
                state, walking.Measurements(*x[0]), gait.GaitCommand(*x[1]), ctrl, jnp, correction
            )
            return state, current

        xs = (tuple(meas), tuple(command), action)
        return jax.lax.scan(body, walking.init_walking(ctrl, jnp), xs)[1]

    current = np.asarray(run(meas, command, action))
    assert current.dtype == np.float64
    expected = rec["controller_current"][walk]
    assert np.abs(expected).max() > 0.5
    assert (scales is None) == (not rec["action"][walk].any())  # the policy acted when present
    assert np.abs(current - expected).max() < 1e-9


def test_memoized_numpy_constants_are_exact_read_only_and_bypassed_under_jax(monkeypatch):
    """`memo.numpy_constant` (the NumPy tick's precomputed leg frames and joint filters) changes no
    bit of the controller, caches per parameter object, and leaves JAX calls alone."""
    from hexapod_mjx import frames
    from hexapod_mjx.controllers import joint_control

    ctrl = config.thesis_controller().controller
    home = np.tile(ctrl.robot.home_dynamic_angles(), 6)
    rng = np.random.default_rng(1)
    inputs = [
        walking.Measurements(
            home + 0.01 * rng.standard_normal(18),
            home,
            0.1 * rng.standard_normal(3),
            0.01 * rng.standard_normal(2),
        )
        for _ in range(60)
    ]
    command = gait.gait_command(ctrl.gait, 0.12, 0.0, 0.0)

    def currents():
        state, out = walking.init_walking(ctrl, np), []
        for meas in inputs:
            state, current, _ = walking.walking_step(state, meas, command, ctrl, np)
            out.append(current)
        return np.array(out)

    cached = currents()
    rotations = frames.leg_root_rotations(np)
    assert rotations is frames.leg_root_rotations(np) and not rotations.flags.writeable
    other = joint_control.JointControlParams(gain=(1.0, 1.0, 1.0))
    assert not np.array_equal(
        joint_control.controller_biquad(other, 0.004, np).b,
        joint_control.controller_biquad(ctrl.joint, 0.004, np).b,
    )
    assert isinstance(frames.leg_root_rotations(jnp), jax.Array)  # JAX: computed, not cached
    for module, name in (
        (frames, "leg_root_rotations"),
        (frames, "leg_root_positions"),
        (joint_control, "per_joint"),
        (joint_control, "controller_biquad"),
        (gait, "nominal_foot_positions"),
    ):
        monkeypatch.setattr(module, name, getattr(module, name).__wrapped__)
    assert np.array_equal(cached, currents())


def test_a_paced_replay_that_spins_gives_the_same_commands_at_the_rate(recorded, replay_commands):
    """Pacing, with the last 2 ms of each 4 ms period busy-waited (`run_loop(spin_us=...)`),
    changes when a tick runs, not what it computes; the absolute deadlines hold the mean period."""
    bundle_path, log_path = recorded
    free = replay_commands(RuntimeController(B.load_bundle(bundle_path)), log_path)
    controller = RuntimeController(B.load_bundle(bundle_path))
    hardware = ReplayHardware(log_path)
    hardware.open()
    result = run_loop(hardware, controller, 100, paced=True, spin_us=2000.0)
    np.testing.assert_array_equal(hardware.commands[:100], free[:100])
    mean_period = np.mean(result.period_ns[1:100]) * 1e-9
    assert mean_period == pytest.approx(controller.dt, rel=0.1)
    with pytest.raises(ValueError, match=r"spin_us = -1.0; allowed range: \[0, inf\)"):
        run_loop(hardware, controller, 1, spin_us=-1.0)
