"""Analytic leg kinematics (Willems 2011, sec. 4.1-4.2, app. A) against independent references."""

from __future__ import annotations

import jax

jax.config.update("jax_enable_x64", True)  # also set by conftest.py

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from hexapod_mjx.kinematics import (  # noqa: E402
    KNEE_DOWN,
    KNEE_UP,
    LegGeometry,
    dynamic_angles,
    foot_jacobian,
    foot_position,
    inverse_kinematics,
    joint_torques_from_foot_force,
    kinematic_angles,
    leg_jacobian,
)

GEOM = LegGeometry(a1=0.04, a2=0.12, a31=0.275, a32=0.02)
E_OFFSET = np.arctan2(GEOM.a32, GEOM.a31)  # eq. A.20
STANDING_Q = np.array([0.0, 0.0, -np.pi / 2])


def sample_q(n: int, seed: int = 0) -> np.ndarray:
    """Random dynamic angles in the set around the standing pose."""
    rng = np.random.default_rng(seed)
    return np.stack(
        [rng.uniform(-0.8, 0.8, n), rng.uniform(-0.8, 0.8, n), rng.uniform(-2.4, -0.7, n)], axis=-1
    )


def radial_extent(q: np.ndarray) -> np.ndarray:
    """Signed distance of the foot from the z0 axis along the leg plane (bracket of eq. 4.6)."""
    return GEOM.a1 + GEOM.a2 * np.cos(q[..., 1]) + GEOM.a31 * np.cos(q[..., 2]) - GEOM.a32 * np.sin(q[..., 2])


def sample_ik_domain(n: int, seed: int = 0) -> np.ndarray:
    """Samples whose foot is radially outward of joint 1, the domain of A.14 theta1 = atan2(y, x)."""
    q = sample_q(4 * n, seed)
    q = q[radial_extent(q) > 1e-3][:n]
    assert q.shape == (n, 3)
    return q


def knee_branch(q: np.ndarray) -> np.ndarray:
    """KNEE_UP where the foot is below the femur line (theta3 + E in (-pi, 0)), else KNEE_DOWN."""
    return np.where(np.sin(q[..., 2] - q[..., 1] + E_OFFSET) < 0, KNEE_UP, KNEE_DOWN)


def dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard Denavit-Hartenberg homogeneous transform."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array(
        [[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1.0]]
    )


def foot_position_from_dh(q: np.ndarray) -> np.ndarray:
    """o_3^0 from eq. A.6: T3 = [R1^0 | o2^0] A3^2 with A1 (A.1), A2 (A.2), A3 (A.3)."""
    th1, th2, vth3 = q
    a1_0 = dh(th1, 0.0, GEOM.a1, np.pi / 2)  # A.1
    a2_1 = dh(th2, 0.0, GEOM.a2, 0.0)  # A.2
    c3, s3 = np.cos(vth3), np.sin(vth3)
    a3_2 = np.array(  # A.3 (explicit, including the a32 offset)
        [
            [c3, -s3, 0, GEOM.a31 * c3 - GEOM.a32 * s3],
            [s3, c3, 0, GEOM.a31 * s3 + GEOM.a32 * c3],
            [0, 0, 1, 0],
            [0, 0, 0, 1.0],
        ]
    )
    t2_0 = a1_0 @ a2_1  # A.5
    a2_0_star = np.eye(4)
    a2_0_star[:3, :3] = a1_0[:3, :3]  # R_1^0
    a2_0_star[:3, 3] = t2_0[:3, 3]  # o_2^0
    return (a2_0_star @ a3_2)[:3, 3]


def test_stretched_pose_eq_4_7():
    expected = [GEOM.a1 + GEOM.a2 + GEOM.a31, 0.0, GEOM.a32]
    np.testing.assert_allclose(foot_position(np.zeros(3), GEOM), expected, atol=1e-15)
    np.testing.assert_allclose(foot_position(jnp.zeros(3), GEOM, xp=jnp), expected, atol=1e-15)


def test_dh_matrix_a1_matches_printed_a1():
    th = 0.7
    c, s = np.cos(th), np.sin(th)
    printed = np.array([[c, 0, s, GEOM.a1 * c], [s, 0, -c, GEOM.a1 * s], [0, 1, 0, 0], [0, 0, 0, 1.0]])
    np.testing.assert_allclose(dh(th, 0.0, GEOM.a1, np.pi / 2), printed, atol=1e-15)


def test_foot_position_matches_dh_composition():
    q = sample_q(200, seed=1) * 2.0  # also outside the standing set
    reference = np.array([foot_position_from_dh(qi) for qi in q])
    np.testing.assert_allclose(foot_position(q, GEOM), reference, atol=1e-14)
    batched = foot_position(q.reshape(20, 10, 3), GEOM)
    np.testing.assert_allclose(batched, reference.reshape(20, 10, 3), atol=1e-14)


def test_dynamic_kinematic_angles_eq_4_3():
    theta = np.array([0.1, 0.3, -1.2])
    np.testing.assert_allclose(dynamic_angles(theta), [0.1, 0.3, -0.9], atol=1e-15)
    q = sample_q(50, seed=2)
    np.testing.assert_allclose(dynamic_angles(kinematic_angles(q)), q, atol=1e-15)
    np.testing.assert_allclose(kinematic_angles(q)[:, 2], q[:, 2] - q[:, 1], atol=1e-15)


def test_foot_jacobian_matches_autodiff():
    jac_auto = jax.vmap(jax.jacfwd(lambda q: foot_position(q, GEOM, xp=jnp)))
    q = sample_q(100, seed=3) * 2.0
    np.testing.assert_allclose(foot_jacobian(q, GEOM), np.asarray(jac_auto(jnp.asarray(q))), atol=1e-10)
    assert foot_jacobian(q.reshape(10, 10, 3), GEOM).shape == (10, 10, 3, 3)


def test_leg_jacobian_structure_eq_4_12():
    q = sample_q(30, seed=4)
    full = leg_jacobian(q, GEOM)
    assert full.shape == (30, 6, 3)
    np.testing.assert_allclose(full[:, :3], foot_jacobian(q, GEOM), atol=1e-15)
    c1, s1 = np.cos(q[:, 0]), np.sin(q[:, 0])
    zero, one = np.zeros(30), np.ones(30)
    angular = np.stack(
        [np.stack([zero, zero, s1], -1), np.stack([zero, zero, -c1], -1), np.stack([one, zero, zero], -1)],
        axis=-2,
    )
    np.testing.assert_allclose(full[:, 3:], angular, atol=1e-15)


def test_ik_inverts_fk():
    q = sample_ik_domain(2000, seed=5)
    p = foot_position(q, GEOM)
    result = inverse_kinematics(p, GEOM, branch=knee_branch(q))
    assert result.reachable.all()
    np.testing.assert_allclose(result.q, q, atol=1e-9)
    # Almost all of the standing set is on the knee-up branch, which is the default.
    up = knee_branch(q) == KNEE_UP
    assert up.mean() > 0.9
    np.testing.assert_allclose(inverse_kinematics(p[up], GEOM).q, q[up], atol=1e-9)


def test_ik_standing_pose_is_knee_up():
    p = foot_position(STANDING_Q, GEOM)
    np.testing.assert_allclose(p, [GEOM.a1 + GEOM.a2 + GEOM.a32, 0.0, -GEOM.a31], atol=1e-15)
    result = inverse_kinematics(p, GEOM, branch=KNEE_UP)
    assert bool(result.reachable)
    np.testing.assert_allclose(result.q, STANDING_Q, atol=1e-12)
    mirrored = inverse_kinematics(p, GEOM, branch=KNEE_DOWN).q
    assert mirrored[1] < -0.5  # knee-down solution drops the femur
    np.testing.assert_allclose(foot_position(mirrored, GEOM), p, atol=1e-12)


@pytest.mark.parametrize("branch", [KNEE_UP, KNEE_DOWN])
def test_fk_of_ik_reproduces_target(branch):
    p = foot_position(sample_ik_domain(500, seed=6), GEOM)
    result = inverse_kinematics(p, GEOM, branch=branch)
    assert result.reachable.all()
    np.testing.assert_allclose(foot_position(result.q, GEOM), p, atol=1e-12)


@pytest.mark.parametrize("xp", [np, jnp], ids=["numpy", "jax"])
def test_unreachable_target_is_flagged_and_finite(xp):
    far = xp.asarray([1.0, 0.0, 0.0])
    result = inverse_kinematics(far, GEOM, xp=xp)
    assert not bool(result.reachable)
    assert np.all(np.isfinite(np.asarray(result.q)))
    # Clipping the radicand gives the fully stretched leg pointing at the target.
    foot = np.asarray(foot_position(result.q, GEOM, xp=xp))
    joint2 = np.array([GEOM.a1, 0.0, 0.0])
    a3 = np.hypot(GEOM.a31, GEOM.a32)
    np.testing.assert_allclose(np.linalg.norm(foot - joint2), GEOM.a2 + a3, atol=1e-12)
    np.testing.assert_allclose(foot[1:], 0.0, atol=1e-12)

    reachable_p = foot_position(sample_ik_domain(4, seed=7), GEOM)
    too_close = np.array([GEOM.a1 + 0.01, 0.0, 0.0])  # inside the |a2 - a3| hole around joint 2
    batch = np.stack(
        [reachable_p[0], [0.0, -1.0, 0.3], reachable_p[1], too_close, reachable_p[2], [0.3, 0.3, -0.5]]
    )
    branch = knee_branch(sample_ik_domain(4, seed=7))
    branches = np.array([branch[0], 1.0, branch[1], 1.0, branch[2], 1.0])
    batch_result = inverse_kinematics(xp.asarray(batch), GEOM, branch=xp.asarray(branches), xp=xp)
    np.testing.assert_array_equal(np.asarray(batch_result.reachable), [True, False, True, False, True, False])
    assert np.all(np.isfinite(np.asarray(batch_result.q)))


def test_joint_limits_flag_without_clamping():
    q = np.array([[0.2, 0.1, -1.5], [0.2, 0.6, -1.5], [-0.5, 0.1, -2.2]])
    p = foot_position(q, GEOM)
    lower, upper = np.array([-0.4, -0.5, -2.0]), np.array([0.4, 0.5, -0.5])
    result = inverse_kinematics(p, GEOM, joint_lower=lower, joint_upper=upper)
    np.testing.assert_array_equal(result.reachable, [True, False, False])
    np.testing.assert_allclose(result.q, q, atol=1e-9)
    jax_result = inverse_kinematics(
        jnp.asarray(p), GEOM, joint_lower=jnp.asarray(lower), joint_upper=jnp.asarray(upper), xp=jnp
    )
    np.testing.assert_array_equal(np.asarray(jax_result.reachable), [True, False, False])


def test_jit_and_vmap_match_numpy():
    q = sample_ik_domain(64, seed=8)
    force = np.random.default_rng(8).normal(size=(64, 3))
    p = foot_position(q, GEOM)
    targets = np.concatenate([p, [[1.0, 0.0, 0.0]]])

    fk = jax.jit(jax.vmap(lambda qi: foot_position(qi, GEOM, xp=jnp)))
    jac = jax.jit(jax.vmap(lambda qi: leg_jacobian(qi, GEOM, xp=jnp)))
    tau = jax.jit(jax.vmap(lambda qi, fi: joint_torques_from_foot_force(qi, fi, GEOM, xp=jnp)))
    ik = jax.jit(jax.vmap(lambda pi: inverse_kinematics(pi, GEOM, xp=jnp)))

    np.testing.assert_allclose(np.asarray(fk(q)), p, atol=1e-14)
    np.testing.assert_allclose(np.asarray(jac(q)), leg_jacobian(q, GEOM), atol=1e-14)
    tau_np = joint_torques_from_foot_force(q, force, GEOM)
    np.testing.assert_allclose(np.asarray(tau(q, force)), tau_np, atol=1e-14)
    jax_ik, np_ik = ik(targets), inverse_kinematics(targets, GEOM)
    np.testing.assert_allclose(np.asarray(jax_ik.q), np_ik.q, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(jax_ik.reachable), np_ik.reachable)
    assert not bool(jax_ik.reachable[-1])


def test_ik_gradient_is_finite_even_when_unreachable():
    jac = jax.jacfwd(lambda p: inverse_kinematics(p, GEOM, xp=jnp).q)
    for target in ([1.0, 0.2, -0.1], list(foot_position(STANDING_Q, GEOM))):
        assert np.all(np.isfinite(np.asarray(jac(jnp.asarray(target)))))


def test_virtual_work_torques():
    q = sample_q(50, seed=9)
    force = np.random.default_rng(9).normal(size=(50, 3))
    tau = joint_torques_from_foot_force(q, force, GEOM)
    np.testing.assert_allclose(tau, np.einsum("nij,ni->nj", foot_jacobian(q, GEOM), force), atol=1e-15)
    work_grad = jax.vmap(jax.grad(lambda qi, fi: jnp.dot(fi, foot_position(qi, GEOM, xp=jnp))))
    np.testing.assert_allclose(tau, np.asarray(work_grad(jnp.asarray(q), jnp.asarray(force))), atol=1e-12)


@pytest.mark.parametrize(
    ("field", "value", "bound"),
    [("a1", 0.0, "> 0 m"), ("a2", -0.1, "> 0 m"), ("a31", float("nan"), "> 0 m"), ("a32", -0.01, ">= 0 m")],
)
def test_leg_geometry_validation_names_field(field, value, bound):
    kwargs = {"a1": 0.04, "a2": 0.12, "a31": 0.275, "a32": 0.02, field: value}
    with pytest.raises(ValueError, match=rf"LegGeometry\.{field} = .* m; allowed range: {bound}"):
        LegGeometry(**kwargs)


def test_leg_geometry_accepts_zero_foot_offset():
    geom = LegGeometry(a1=0.04, a2=0.12, a31=0.275, a32=0.0)
    np.testing.assert_allclose(foot_position(np.zeros(3), geom), [0.435, 0.0, 0.0], atol=1e-15)
