"""The generated MJCF against the thesis: figures of chapter 3, DH kinematics, SEA wiring."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from hexapod_mjx import constants as C
from hexapod_mjx import kinematics
from hexapod_mjx.model import build_model, hexapod_mjcf
from hexapod_mjx.params import ActuatorParams, BodyParams, HexapodParams, LegParams, PoseParams

PARAMS = HexapodParams()


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return build_model(PARAMS)


def _set_link_angles(m, d, theta):  # theta: (6, 3) kinematic angles
    for k, leg in enumerate(C.LEG_NAMES):
        for j in range(3):
            d.qpos[m.jnt_qposadr[m.joint(C.link_joint(leg, j + 1)).id]] = theta[k, j]
    mujoco.mj_kinematics(m, d)


def _foot_in_leg_frame(m, d, leg):
    root = m.site(C.root_site(leg)).id
    foot = m.site(C.foot_site(leg)).id
    rot = d.site_xmat[root].reshape(3, 3)
    return rot.T @ (d.site_xpos[foot] - d.site_xpos[root]), rot


def test_masses_match_thesis(model):
    assert np.isclose(model.body_mass.sum(), 9.48, atol=1e-9)  # ch. 3: 9.48 kg without battery
    legs = [b for b in range(model.nbody) if model.body(b).name.startswith("leg1_")]
    link_mass = sum(model.body_mass[b] for b in legs)
    rotors = [model.body(C.rotor_joint("leg1", j)).id for j in (1, 2, 3)]
    assert np.isclose(
        link_mass - sum(model.body_mass[r] for r in rotors) + PARAMS.leg.actuator_mass, 0.9, atol=1e-3
    )


@pytest.mark.parametrize("theta2, height", [(math.pi / 4, 0.43), (-math.pi / 4, 0.60)])
def test_retracted_and_extended_heights(model, theta2, height):
    """Robot height 0.43 m legs retracted, 0.60 m extended (ch. 3), measured on the MJCF."""
    d = mujoco.MjData(model)
    d.qpos[:3] = 0.0
    d.qpos[3:7] = (1, 0, 0, 0)
    theta = np.tile([0.0, theta2, -math.pi / 2 - theta2], (6, 1))  # tibia vertical
    _set_link_angles(model, d, theta)
    lowest = min(d.site_xpos[model.site(s).id][2] for s in C.FOOT_SITES) - PARAMS.leg.foot_radius
    body = model.geom("body")
    top = d.geom_xpos[body.id][2] + model.geom_size[body.id][1]
    assert top - lowest == pytest.approx(height, abs=2e-3)


def test_six_legs_sixty_degrees_apart(model):
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, 0)
    mujoco.mj_kinematics(model, d)
    angles = [math.atan2(*d.site_xpos[model.site(s).id][1::-1]) for s in C.ROOT_SITES]
    assert np.allclose(np.unwrap(angles), np.arange(6) * math.pi / 3, atol=1e-9)


def test_mjcf_foot_matches_analytic_fk_and_jacobian(model):
    """FK of the MJCF foot sites = eq. 4.6 (<= 1e-6 m); MJCF Jacobian = eq. 4.12 (float64)."""
    rng = np.random.default_rng(0)
    d = mujoco.MjData(model)
    geom = PARAMS.leg.geometry
    for _ in range(20):
        theta = rng.uniform(PARAMS.joint_lower, PARAMS.joint_upper, size=(6, 3))
        d.qpos[3:7] = rng.normal(size=4)
        d.qpos[3:7] /= np.linalg.norm(d.qpos[3:7])
        d.qpos[:3] = rng.normal(size=3)
        _set_link_angles(model, d, theta)
        mujoco.mj_comPos(model, d)
        q = kinematics.dynamic_angles(theta)
        for k, leg in enumerate(C.LEG_NAMES):
            local, rot = _foot_in_leg_frame(model, d, leg)
            assert np.abs(local - kinematics.foot_position(q[k], geom)).max() <= 1e-6
            jac = np.zeros((3, model.nv))
            mujoco.mj_jacSite(model, d, jac, None, model.site(C.foot_site(leg)).id)
            cols = [model.jnt_dofadr[model.joint(C.link_joint(leg, j)).id] for j in (1, 2, 3)]
            j_kin = rot.T @ jac[:, cols]  # columns d/dtheta1, d/dtheta2, d/dtheta3
            # chain rule to the dynamic angles (eq. 4.3): d/dtheta2|vartheta3 = d/dth2 - d/dth3
            j_dyn = np.stack([j_kin[:, 0], j_kin[:, 1] - j_kin[:, 2], j_kin[:, 2]], axis=1)
            assert np.abs(j_dyn - kinematics.foot_jacobian(q[k], geom)).max() <= 1e-9


def test_remote_drive_link3_orientation_follows_vartheta3(model):
    """Eq. 4.5: link 3's orientation w.r.t. link 1 depends on vartheta3 only, not theta2."""
    d = mujoco.MjData(model)
    orientations = []
    for theta2 in (-0.5, 0.0, 0.6):
        vartheta3 = -1.2
        _set_link_angles(model, d, np.tile([0.3, theta2, vartheta3 - theta2], (6, 1)))
        coxa = d.xmat[model.body("leg2_coxa").id].reshape(3, 3)
        tibia = d.xmat[model.body("leg2_tibia").id].reshape(3, 3)
        orientations.append(coxa.T @ tibia)
    assert np.allclose(orientations[0], orientations[1], atol=1e-12)
    assert np.allclose(orientations[0], orientations[2], atol=1e-12)


def test_series_elastic_actuator_wiring(model):
    """Armature = J_rotor n^2; each spring spans q_sea - phi with k_s, b_s; hard stops set."""
    act = PARAMS.actuator
    for leg in C.LEG_NAMES:
        for j in (1, 2, 3):
            rotor = model.joint(C.rotor_joint(leg, j))
            assert model.dof_armature[rotor.dofadr[0]] == pytest.approx(act.rotor_inertia * 60**2)
            tendon = model.tendon(C.spring_tendon(leg, j))
            assert model.tendon_stiffness[tendon.id] == pytest.approx(act.spring_stiffness[j - 1])
            assert model.tendon_damping[tendon.id] == pytest.approx(act.spring_damping[j - 1])
            link = model.joint(C.link_joint(leg, j))
            assert model.jnt_limited[link.id]
    # spring length = q_sea - phi: set theta and phi, compare with eq. 4.3 / 4.14
    d = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    d.qpos[7:] = rng.uniform(-0.5, 0.5, size=model.nq - 7)
    mujoco.mj_forward(model, d)
    for leg in C.LEG_NAMES:
        th = [d.qpos[model.joint(C.link_joint(leg, j)).qposadr[0]] for j in (1, 2, 3)]
        phi = [d.qpos[model.joint(C.rotor_joint(leg, j)).qposadr[0]] for j in (1, 2, 3)]
        q_sea = kinematics.dynamic_angles(np.array(th))
        lengths = [d.ten_length[model.tendon(C.spring_tendon(leg, j)).id] for j in (1, 2, 3)]
        assert np.allclose(lengths, q_sea - np.array(phi), atol=1e-12)


def test_home_keyframe_feet_on_floor_springs_relaxed(model):
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, model.key(C.HOME_KEY).id)
    mujoco.mj_forward(model, d)
    assert np.abs(d.ten_length).max() < 1e-12
    feet_z = [d.site_xpos[model.site(s).id][2] for s in C.FOOT_SITES]
    assert np.allclose(feet_z, PARAMS.leg.foot_radius, atol=1e-9)
    pairs = {
        frozenset((model.geom(a).name, model.geom(b).name))
        for a, b in zip(model.pair_geom1, model.pair_geom2, strict=True)
    }
    assert pairs == {frozenset((foot, C.FLOOR)) for foot in C.FOOT_GEOMS}
    assert model.opt.iterations == 1 and model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP


def test_heightfield_terrain_compiles_with_foot_pairs():
    m = build_model(PARAMS.replace(terrain=dict(kind="heightfield")))
    assert m.nhfield == 1 and m.geom_type[m.geom(C.FLOOR).id] == mujoco.mjtGeom.mjGEOM_HFIELD
    assert m.npair == 6
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)  # level start patch: feet touch at z = 0
    assert d.ncon == 6 and np.all(np.abs(d.contact.dist) < 1e-4)


@pytest.mark.parametrize(
    "build, field, allowed",
    [
        (lambda: BodyParams(mass=-1.0), "BodyParams.mass", "> 0 kg"),
        (
            lambda: ActuatorParams(spring_stiffness=(100.0, 0.0, 100.0)),
            "ActuatorParams.spring_stiffness",
            "> 0",
        ),
        (lambda: ActuatorParams(spring_stiffness=(100.0, float("nan"), 100.0)), "spring_stiffness", "> 0"),
        (lambda: LegParams(a2=0.0), "LegParams.a2", "> 0 m"),
        (lambda: LegParams(theta2_range=(0.5, -0.5)), "LegParams.theta2_range", "lower bound"),
        (lambda: HexapodParams(pose=PoseParams(standing_height=0.9)), "PoseParams.standing_height", "< 0."),
        (lambda: HexapodParams(leg=LegParams(a31=0.05)), "PoseParams.standing_height", "allowed range"),
        (lambda: HexapodParams().replace(sim=dict(ctrl_dt=0.003)), "SimParams.ctrl_dt", "multiple"),
        (lambda: HexapodParams().replace(terrain=dict(kind="stairs")), "TerrainParams.kind", "'flat'"),
    ],
)
def test_bad_parameters_name_field_and_range(build, field, allowed):
    with pytest.raises(ValueError) as info:
        build()
    assert field in str(info.value) and allowed in str(info.value)


def test_mjcf_is_generated_not_stored():
    """Different parameters change the model: the MJCF comes from the parameter object."""
    longer = PARAMS.replace(leg=dict(a31=0.3), pose=dict(standing_height=0.32))
    assert hexapod_mjcf(longer) != hexapod_mjcf(PARAMS)
    m = build_model(longer)
    assert m.body_pos[m.body("leg1_tibia").id][0] == pytest.approx(PARAMS.leg.a2)
    assert m.site_pos[m.site("leg1_foot").id][0] == pytest.approx(0.3)


def test_heightfield_contacts_in_mjx():
    """MJX collides the sphere feet with the height field like C MuJoCo does."""
    import jax
    from mujoco import mjx

    m = build_model(PARAMS.replace(terrain=dict(kind="heightfield")))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    d.qpos[0] = 1.2  # walk the robot onto the rough part
    d.qpos[2] += 0.01  # feet resting on the bumps
    mujoco.mj_forward(m, d)
    assert d.ncon >= 4
    mx = mjx.put_model(m)
    dx = jax.jit(mjx.forward)(mx, mjx.put_data(m, d))
    c_dist = {(int(c.geom1), int(c.geom2)): c.dist for c in d.contact}
    x_dist = np.asarray(dx._impl.contact.dist)
    x_geom = np.asarray(dx._impl.contact.geom)
    # every C contact within margin appears in MJX at the same distance
    for (g1, g2), dist in c_dist.items():
        match = [x_dist[i] for i in range(len(x_dist)) if {g1, g2} == set(x_geom[i].tolist())]
        assert match and min(abs(np.array(match) - dist)) < 1e-6
