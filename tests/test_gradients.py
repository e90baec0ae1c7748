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

Full problem (float32, default 4096-count encoders): two robots walk 1 s on the ground; the
objective is -forward distance + a roll/pitch penalty. Its gradient with respect to k_height,
k_roll_pitch, step_height and the joint gain scale is finite and nonzero. Finite differences do
not match it, even in float64: contact events make the objective jump (central differences grow
like 1 / step, 1e-1 ... 1e-4 relative), so only the pathwise derivative is checked.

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
from hexapod_mjx.sim import HexapodSim, quantize, roll_pitch_from_quat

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
    (value, saturated), grad = jax.jit(jax.value_and_grad(objective, has_aux=True))(theta0)
    grad = np.asarray(grad)
    grad_s = time.perf_counter() - start
    steps = FD_STEP * AIR_THETA
    points = [theta0.at[i].add(s * steps[i]) for i in range(len(AIR_NAMES)) for s in (1.0, -1.0)]
    start = time.perf_counter()
    values = np.asarray(jax.jit(jax.vmap(lambda th: objective(th)[0]))(jnp.stack(points)))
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


# --- full problem: walking on the ground, float32 ---------------------------------------------
@pytest.fixture(scope="module")
def ground():
    ctrl = walking.WalkingController()
    sim = HexapodSim(ctrl.robot)
    batch = 2
    commands = forward_commands(ctrl, batch)
    state = sim.reset(jax.random.PRNGKey(3), batch)
    # Two different robots: joint and motor angles +-0.02 rad off home, dropped from <= 5 mm.
    k_joint, k_drop = jax.random.split(jax.random.PRNGKey(4))
    noise = jax.random.uniform(k_joint, (batch, 18), minval=-0.02, maxval=0.02).astype(sim.dtype)
    qpos = state.data.qpos.at[:, sim.link_qpos].add(noise).at[:, sim.rotor_qpos].add(noise)
    qpos = qpos.at[:, 2].add(jax.random.uniform(k_drop, (batch,), maxval=0.005).astype(sim.dtype))
    state = state.replace(data=state.data.replace(qpos=qpos))
    cstate = jax.vmap(lambda _: walking.init_walking(ctrl, jnp))(jnp.arange(batch))

    def objective(theta):
        series = closed_loop_scan(sim, controller_with(ctrl, **theta), state, cstate, commands)
        forward = jnp.mean(series.base[-1, :, 0] - qpos[:, 0])  # heading 0: forward is +x
        tilt = jnp.mean(jnp.sum(roll_pitch_from_quat(series.base[..., 3:7]) ** 2, -1))
        return -forward + 10.0 * tilt, (forward, tilt)

    theta0 = {k: jnp.float32(v) for k, v in GROUND_THETA.items()}
    start = time.perf_counter()
    (value, (forward, tilt)), grad = jax.jit(jax.value_and_grad(objective, has_aux=True))(theta0)
    grad = {k: float(v) for k, v in grad.items()}
    print(
        f"ground: J = {float(value):.6g}, forward {float(forward):.4f} m, mean tilt^2 {float(tilt):.3g} "
        f"rad^2; grad compile+run {time.perf_counter() - start:.0f} s"
    )
    for k, g in grad.items():
        print(f"  dJ/d{k} = {g:.4g} (x value: {g * GROUND_THETA[k]:.3g})")
    return float(value), float(forward), grad


def test_ground_walking_gradient_is_finite_and_nonzero(ground):
    value, forward, grad = ground
    assert np.isfinite(value) and forward > 0.03  # walked forward (0.12 m/s from rest, 1 s)
    assert set(grad) == set(GROUND_THETA)
    for k, g in grad.items():
        assert np.isfinite(g) and g != 0.0, (k, g)
