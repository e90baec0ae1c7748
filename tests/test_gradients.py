"""Gradients of 1 s closed-loop rollouts with respect to controller parameters (jax.grad through
`eval.walk.closed_loop_scan`: gait, inverse kinematics, joint and body control, 500 MJX steps).

The encoder readings are straight-through quantized (`hexapod_mjx.sim.quantize`): exactly the
rounded value, identity gradient. A plain `jnp.round` has zero derivative, which cuts every
feedback path out of the gradient: on the smooth problem below the joint-gain derivative then
comes out exactly 0 and the step-height derivative 8x too large (finite differences: -0.0634 and
0.0029).

Smooth sub-problem (float64): the body welded 1 m up (`fixed_base`), the walking controller asked
to walk at 0.12 m/s so the legs swing in the air (no contacts, no current saturation), joint
encoders of 2^40 counts/rev (quantization steps of 6e-12 rad: the objective is smooth). The
objective is the mean squared joint tracking error over 1 s. `jax.grad` with respect to a joint
feedback gain scale, a feedforward inertia scale, the body roll/pitch spring and the gait's step
height agrees with central finite differences (relative step 1e-3) to ~1e-6 (truncation, O(h^2));
asserted within 1e-4.

On the ground (float64, the gait-tuning objective of `hexapod tune --method grad`, encoders of
2^40 counts/rev): over 0.12 s, where no foot changes contact between the perturbed rollouts,
`jax.grad` equals central differences for the gait timing, stroke, step height, joint gains and
virtual springs (4e-7 to 2e-4 relative; asserted within 1e-3). Over 1 s it does not: contact
events make the objective jump (central differences grow like 1 / step), which is why
`hexapod tune --method grad` truncates its gradients to short windows. With the default
4096-count encoders the differences see the quantized (piecewise constant) feedback and the
straight-through gradient the unquantized one: they differ by design.

Each gradient is one compile of grad-of-scan-of-MJX: about 1-2 min on a 2-core CPU.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexapod_mjx.controllers import walking
from hexapod_mjx.eval.walk import Segment, closed_loop_scan, command_schedule
from hexapod_mjx.params import HexapodParams
from hexapod_mjx.sim import HexapodSim, quantize

SECONDS = 1.0
FD_STEP = 1e-3  # relative central-difference step
FD_RTOL = 1e-4  # observed <= 1.2e-6 at this step (truncation of the joint gain, O(h^2))
AIR_NAMES = ("gain_scale", "inertia_scale", "k_roll_pitch", "step_height")
AIR_THETA = np.array([1.0, 1.0, 100.0, 0.03])
GROUND_THETA = {"k_height": 3000.0, "k_roll_pitch": 100.0, "step_height": 0.03, "gain_scale": 1.0}


def controller_with(ctrl: walking.WalkingController, **theta) -> walking.WalkingController:
    """The controller with some parameters replaced by (possibly traced) values; gains and the
    feedforward inertia as scales of their per-joint defaults (a (3,) array: tuple fields of
    tracers are not range-checked as arrays are)."""
    body = {k: theta[k] for k in ("k_height", "k_roll_pitch") if k in theta}
    joint = {}
    if "gain_scale" in theta:
        joint["gain"] = theta["gain_scale"] * jnp.asarray(ctrl.joint.gain)
    if "inertia_scale" in theta:
        joint["inertia"] = theta["inertia_scale"] * jnp.asarray(ctrl.joint.inertia)
    gait = {"step_height": theta["step_height"]} if "step_height" in theta else {}
    return dataclasses.replace(
        ctrl,
        body=dataclasses.replace(ctrl.body, **body),
        joint=dataclasses.replace(ctrl.joint, **joint),
        gait=dataclasses.replace(ctrl.gait, **gait),
    )


def forward_commands(ctrl: walking.WalkingController, batch: int):
    """Walk forward at 0.12 m/s for SECONDS, (ticks, batch) command arrays."""
    ticks = int(round(SECONDS / ctrl.robot.sim.ctrl_dt))
    cmd = command_schedule(ctrl, [Segment(0.0, vx=0.12)], ticks)
    return jax.tree_util.tree_map(lambda x: jnp.asarray(np.repeat(x[:, None], batch, axis=1)), cmd)


def test_quantize_is_exact_with_identity_gradient():
    resolution = 2 * np.pi / 4096
    for dtype in (jnp.float32, jnp.float64):
        angle = jnp.linspace(-3.0, 3.0, 20001, dtype=dtype)
        rounded = jnp.round(angle / resolution) * resolution
        value = jax.jit(quantize, static_argnums=1)(angle, 4096)
        assert value.dtype == dtype and bool(jnp.all(value == rounded))  # bit-exact
        counts = np.asarray(value, np.float64) / resolution
        assert np.allclose(counts, np.round(counts), atol=1e-3)
        grad = jax.grad(lambda a: jnp.sum(quantize(a, 4096) * jnp.arange(a.size)))(angle)
        np.testing.assert_array_equal(np.asarray(grad), np.arange(angle.size, dtype=dtype))


# --- smooth sub-problem: walking in the air, float64 ------------------------------------------
@pytest.fixture(scope="module")
def air():
    robot = HexapodParams().replace(sim=dict(fixed_base=True), sensor=dict(joint_encoder_counts=2**40))
    ctrl = walking.WalkingController(robot=robot)
    sim = HexapodSim(robot, dtype=jnp.float64)
    commands = forward_commands(ctrl, 1)
    state = sim.reset(jax.random.PRNGKey(0), 1)
    cstate = jax.vmap(lambda _: walking.init_walking(ctrl, jnp))(jnp.arange(1))

    def objective(theta):
        c = controller_with(ctrl, **dict(zip(AIR_NAMES, theta, strict=True)))
        series = closed_loop_scan(sim, c, state, cstate, commands)
        return jnp.mean(series.joint_error**2), series.saturated.any()

    theta0 = jnp.asarray(AIR_THETA)
    start = time.perf_counter()
    value_and_grad = jax.jit(jax.value_and_grad(objective, has_aux=True))
    (value, saturated), grad = value_and_grad(theta0)
    grad = np.asarray(grad)
    grad_s = time.perf_counter() - start
    steps = FD_STEP * AIR_THETA
    points = [theta0.at[i].add(s * steps[i]) for i in range(len(AIR_NAMES)) for s in (1.0, -1.0)]
    start = time.perf_counter()  # the same compiled program's values: no second compilation
    values = np.array([float(value_and_grad(point)[0][0]) for point in points])
    fd = (values[0::2] - values[1::2]) / (2 * steps)
    print(
        f"air: J = {float(value):.6g} rad^2; grad compile+run {grad_s:.0f} s, "
        f"{len(points)} finite-difference rollouts {time.perf_counter() - start:.0f} s"
    )
    for name, g, f in zip(AIR_NAMES, grad, fd, strict=True):
        print(f"  dJ/d{name}: grad {g:.9g}, central difference {f:.9g}, rel. diff {f / g - 1:.2e}")
    return float(value), bool(saturated), grad, fd


def test_air_rollout_is_the_smooth_problem(air):
    value, saturated, _, _ = air
    assert np.isfinite(value) and value > 0
    assert not saturated, "a current limit bound: the objective is only piecewise smooth"


def test_air_gradient_matches_finite_differences(air):
    _, _, grad, fd = air
    assert np.all(np.isfinite(grad)) and np.all(grad != 0)
    np.testing.assert_allclose(grad, fd, rtol=FD_RTOL)


# --- on the ground: the gait-tuning objective, float64 -----------------------------------------
GROUND_CHECKED = (
    "cycle_time", "stroke", "step_height", "joint_gain_scale[0]", "joint_gain_scale[1]",
    "joint_gain_scale[2]", "k_height", "k_roll_pitch", "b_roll_pitch",
)  # fmt: skip
GROUND_FD_STEP = 1e-5  # in the unconstrained u; 1e-4 and 1e-6 give the same differences (smooth)


@pytest.fixture(scope="module")
def ground():
    """jax.grad of `training.objective.Objective.mean_loss` (the `hexapod tune --method grad`
    objective: speed, tracking, CoT, tilt) over 0.12 s of two robots walking on the ground from
    the thesis defaults, and central differences of the same function in u."""
    from hexapod_mjx.benchmarks.gradient import gradient_cost
    from hexapod_mjx.training.objective import Objective, RolloutConfig, initial_states
    from hexapod_mjx.training.tunable import TuningSpace

    fine = dict(joint_encoder_counts=2**40, motor_encoder_counts=2**40)
    robot = HexapodParams().replace(sensor=fine)
    sim = HexapodSim(robot, dtype=jnp.float64)
    space = TuningSpace(base=walking.WalkingController(robot=robot))
    config = RolloutConfig(seconds=0.12, settle_seconds=0.0, window_seconds=0.12, randomize=False)
    objective = Objective(sim, space, config=config)
    starts = initial_states(sim, jax.random.PRNGKey(3), 2, randomize=False)
    u0 = space.to_unconstrained(space.initial_values())

    # the benchmark's programs (`hexapod bench`'s grad_* keys): one compile serves both
    cost, value_and_grad = gradient_cost(objective, u0, starts, cold=False)
    grad = np.asarray(value_and_grad(u0, starts)[1])
    index = [space.labels().index(n) for n in GROUND_CHECKED]
    eye = np.eye(len(u0))[index]
    points = jnp.concatenate([u0 + GROUND_FD_STEP * eye, u0 - GROUND_FD_STEP * eye])
    values = np.array([float(value_and_grad(point, starts)[0]) for point in points])  # compiled once
    fd = (values[: len(index)] - values[len(index) :]) / (2 * GROUND_FD_STEP)
    print(f"ground: {cost}")
    for name, g, f in zip(GROUND_CHECKED, grad[index], fd, strict=True):
        print(f"  dJ/d{name}: grad {g:.9g}, central difference {f:.9g}, rel. diff {f / g - 1:.2e}")
    return grad, grad[index], fd, cost


def test_tuning_objective_gradient_on_the_ground_matches_finite_differences(ground):
    """Short enough that no foot changes contact between u +- h: the pathwise gradient through
    contact, IK, joint and body control and 60 MJX steps equals central differences (observed
    4e-7 to 2e-4 relative). Excluded: duty_factor at the thesis's 0.5 sits on the kink of the
    cycle time's lower bound max(0.5 s, 0.25 s / (1 - beta)); standing_height differs by ~25 %
    (left open; see the issue notes)."""
    grad, checked, fd, _ = ground
    assert np.all(np.isfinite(grad)) and np.all(checked != 0)
    np.testing.assert_allclose(checked, fd, rtol=1e-3)


def test_the_gradient_benchmark_times_the_same_rollout_forward_and_backward(ground):
    """`benchmarks.gradient.gradient_cost` (``hexapod bench``'s grad_* keys) on the fixture's
    objective: both programs of 2 robots x one 0.12 s window, finite positive figures, the ratio
    the quotient of the two throughputs and below 1 (forward+backward contains the forward), and
    the backward program holding more memory than the forward (the carries it keeps)."""
    *_, cost = ground
    ticks = round(0.12 / HexapodParams().sim.ctrl_dt)
    assert (cost["grad_robots"], cost["grad_ticks"], cost["grad_window_ticks"]) == (2, ticks, ticks)
    for name in ("grad_forward", "grad"):
        for key in ("compile_s", "first_call_s", "env_steps_per_s", "memory_mb"):
            value = cost[f"{name}_{key}"]
            assert np.isfinite(value) and value > 0, (name, key, value)
    assert cost["grad_to_forward_ratio"] == pytest.approx(
        cost["grad_env_steps_per_s"] / cost["grad_forward_env_steps_per_s"], rel=1e-3
    )
    assert cost["grad_to_forward_ratio"] < 1.0
    assert cost["grad_memory_mb"] > cost["grad_forward_memory_mb"]
