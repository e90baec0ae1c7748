"""MJCF generation from `HexapodParams`: the hexapod, and the appendix C two-inertia rig.

Both use one series elastic actuator builder, `add_series_elastic_actuator`: a motor-side hinge
(rotor inertia reflected through the gear as armature, eq. 4.13) and a fixed tendon acting as the
torsional spring k_s with damper b_s between the rotor and the link coordinate (eq. 4.14). For
joint 3 the tendon spans theta2 + theta3, so the spring acts on the dynamic angle vartheta3 of the
remotely driven link (eq. 4.3), and link 3's orientation follows theta2 + theta3 (eq. 4.5).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from typing import Any, NamedTuple

import mujoco
import numpy as np

from hexapod_mjx import constants as C
from hexapod_mjx.params import HexapodParams

# A rotor body carries no mass of its own (its inertia is the armature); MuJoCo needs a small
# positive inertial on every moving body.
_ROTOR_MASS = 1e-4
_ROTOR_INERTIA = 1e-8


def _fmt(*values: float) -> str:
    return " ".join(f"{v:.10g}" for v in values)


def _sub(parent: ET.Element, tag: str, **attrs: object) -> ET.Element:
    return ET.SubElement(parent, tag, {k: str(v) for k, v in attrs.items()})


def _quat_z(angle: float) -> str:
    return _fmt(math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2))


def add_series_elastic_actuator(
    rotor_parent: ET.Element,
    tendons: ET.Element,
    actuators: ET.Element,
    *,
    rotor_name: str,
    spring_name: str,
    actuator_name: str,
    axis: Sequence[float],
    link_joints: Sequence[tuple[str, float]],
    armature: float,
    motor_damping: float,
    stiffness: float,
    damping: float,
    pos: Sequence[float] = (0.0, 0.0, 0.0),
) -> None:
    """Adds one series elastic actuator (eq. 4.13, 4.14).

    Args:
      rotor_parent: body the motor is mounted on (the torso: motors sit in the body, ch. 3).
      tendons: the MJCF <tendon> element.
      actuators: the MJCF <actuator> element.
      rotor_name: name of the motor-side hinge; its angle phi is the motor angle at joint side.
      spring_name: name of the fixed tendon acting as the torsional spring.
      actuator_name: name of the torque actuator on the rotor (ctrl = joint-side torque, N m).
      axis: rotor hinge axis in the parent frame.
      link_joints: (joint, coefficient) pairs whose weighted sum is the driven link coordinate q;
        the spring torque is k (q - phi) + b (q' - phi') (eq. 4.14 with damping b_s of eq. 4.13).
      armature: reflected rotor inertia J_m (kg m^2, joint side).
      motor_damping: viscous damping on the rotor (N m s/rad).
      stiffness: spring stiffness k_s (N m/rad).
      damping: spring damping b_s (N m s/rad).
      pos: rotor position in the parent frame (irrelevant to the dynamics).
    """
    rotor = _sub(rotor_parent, "body", name=rotor_name, pos=_fmt(*pos))
    _sub(rotor, "inertial", pos="0 0 0", mass=_ROTOR_MASS, diaginertia=_fmt(*[_ROTOR_INERTIA] * 3))
    _sub(
        rotor,
        "joint",
        name=rotor_name,
        type="hinge",
        axis=_fmt(*axis),
        armature=_fmt(armature),
        damping=_fmt(motor_damping),
        limited="false",
    )
    spring = _sub(
        tendons,
        "fixed",
        name=spring_name,
        stiffness=_fmt(stiffness),
        damping=_fmt(damping),
        springlength="0",
    )
    for joint, coef in link_joints:
        _sub(spring, "joint", joint=joint, coef=_fmt(coef))
    _sub(spring, "joint", joint=rotor_name, coef="-1")
    _sub(actuators, "motor", name=actuator_name, joint=rotor_name, gear="1", ctrllimited="false")


def _capsule_link(body: ET.Element, name: str, end: Sequence[float], mass: float, radius: float) -> None:
    """A slender link from the body origin to `end`: uniform-rod inertial and a visual capsule."""
    end = np.asarray(end, dtype=float)
    length = float(np.linalg.norm(end))
    # Rod inertia about its centre, axis along `end`: m L^2/12 transverse, m r^2/2 axial.
    transverse = mass * (length**2 / 12 + radius**2 / 4)
    axial = mass * radius**2 / 2
    direction = end / length
    rot = np.eye(3) * transverse + (axial - transverse) * np.outer(direction, direction)
    _sub(
        body,
        "inertial",
        pos=_fmt(*(end / 2)),
        mass=_fmt(mass),
        fullinertia=_fmt(rot[0, 0], rot[1, 1], rot[2, 2], rot[0, 1], rot[0, 2], rot[1, 2]),
    )
    _sub(
        body,
        "geom",
        name=name,
        type="capsule",
        fromto=_fmt(0, 0, 0, *end),
        size=_fmt(radius),
        contype="0",
        conaffinity="0",
        group="1",
        mass="0",
        rgba="0.6 0.6 0.65 1",
    )


def _terrain(asset: ET.Element, world: ET.Element, params: HexapodParams) -> None:
    t = params.terrain
    if t.kind == "flat":
        _sub(
            world,
            "geom",
            name=C.FLOOR,
            type="plane",
            size=_fmt(t.size, t.size, 0.05),
            contype="0",
            conaffinity="0",
            rgba="0.8 0.8 0.8 1",
        )
        return
    rng = np.random.default_rng(t.seed)
    n = t.resolution
    xs = np.linspace(-t.size, t.size, n)
    if t.kind == "steps":
        # Square blocks of uniform random height in [0, 1] (scaled by roughness below).
        cell = np.floor((xs + t.size) / t.step_width).astype(int)
        heights = rng.uniform(0.0, 1.0, (cell.max() + 1, cell.max() + 1))
        elevation = heights[cell[:, None], cell[None, :]]
    else:
        noise = rng.standard_normal((n, n))
        # Smooth white noise with a separable box filter (about 0.2 m wavelength), normalised to [0, 1].
        width = max(1, int(round(0.1 * n / (2 * t.size))))
        kernel = np.ones(2 * width + 1) / (2 * width + 1)
        for axis in (0, 1):
            noise = np.apply_along_axis(lambda r: np.convolve(r, kernel, mode="same"), axis, noise)
        elevation = (noise - noise.min()) / max(np.ptp(noise), 1e-12)
    # A level start patch (radius 0.5 m) at the height field's zero, where the robot is reset
    # (blocks are cut by the patch edge: the first step up is at most `roughness`).
    r = np.hypot(*np.meshgrid(xs, xs))
    ramp = 1.0 if t.kind == "steps" else np.clip((r - 0.5) / 0.3, 0.0, 1.0)
    elevation = np.where(r < 0.5, 0.0, elevation * ramp)
    _sub(
        asset,
        "hfield",
        name="terrain",
        nrow=n,
        ncol=n,
        size=_fmt(t.size, t.size, max(t.roughness, 1e-6), 0.1),
        elevation=" ".join(f"{v:.5f}" for v in elevation.ravel()),
    )
    _sub(
        world,
        "geom",
        name=C.FLOOR,
        type="hfield",
        hfield="terrain",
        contype="0",
        conaffinity="0",
        rgba="0.7 0.75 0.7 1",
    )


def hexapod_mjcf(params: HexapodParams | None = None) -> str:
    """The MJCF text of the hexapod described by `params` (see hexapod_mjx.params)."""
    params = params or HexapodParams()
    b, leg, act, sim, con = params.body, params.leg, params.actuator, params.sim, params.contact
    root = ET.Element("mujoco", model="sea_hexapod")
    _sub(root, "compiler", angle="radian", autolimits="true")
    opt = _sub(
        root,
        "option",
        timestep=_fmt(sim.sim_dt),
        iterations=sim.iterations,
        ls_iterations=sim.ls_iterations,
        solver=sim.solver.upper() if sim.solver == "cg" else "Newton",
        cone="pyramidal",
        integrator="Euler",
        jacobian="dense",
        gravity=f"0 0 {-C.GRAVITY:g}",  # MuJoCo's default, written out: the controller's g
    )
    _sub(opt, "flag", eulerdamp="disable")
    asset = _sub(root, "asset")
    world = _sub(root, "worldbody")
    _sub(world, "light", pos="0 0 3", dir="0 0 -1", directional="true")
    _terrain(asset, world, params)
    tendons = ET.Element("tendon")
    actuators = ET.Element("actuator")

    torso_z = 1.0 if sim.fixed_base else params.pose.standing_height
    torso = _sub(world, "body", name=C.TORSO, pos=_fmt(0, 0, torso_z))
    if not sim.fixed_base:
        _sub(torso, "freejoint", name=C.ROOT_JOINT)
    # Body, battery and the 18 body-mounted actuators: one uniform cylinder above the hip plane.
    mass = b.mass + b.battery_mass + 6 * leg.actuator_mass - 18 * _ROTOR_MASS
    h = b.height_above_hips
    ixx = mass * (3 * b.radius**2 + h**2) / 12
    _sub(
        torso,
        "inertial",
        pos=_fmt(0, 0, h / 2),
        mass=_fmt(mass),
        diaginertia=_fmt(ixx, ixx, mass * b.radius**2 / 2),
    )
    _sub(
        torso,
        "geom",
        name="body",
        type="cylinder",
        pos=_fmt(0, 0, h / 2),
        size=_fmt(b.radius, h / 2),
        contype="0",
        conaffinity="0",
        mass="0",
        rgba="0.2 0.3 0.5 1",
    )
    _sub(torso, "site", name=C.IMU_SITE, pos=_fmt(0, 0, params.sensor.imu_height), size="0.01")

    link_radius = 0.012
    for name, psi in zip(C.LEG_NAMES, C.LEG_ANGLES, strict=True):
        hip = (b.hip_radius * math.cos(psi), b.hip_radius * math.sin(psi), 0.0)
        _sub(torso, "site", name=C.root_site(name), pos=_fmt(*hip), quat=_quat_z(psi), size="0.01")
        tangential = (math.sin(psi), -math.cos(psi), 0.0)  # z1 = z2 at theta1 = 0 (eq. A.12, A.13)
        couplings = {
            1: [(C.link_joint(name, 1), 1.0)],
            2: [(C.link_joint(name, 2), 1.0)],
            # remote drive: the spring acts on vartheta3 = theta2 + theta3 (eq. 4.3)
            3: [(C.link_joint(name, 2), 1.0), (C.link_joint(name, 3), 1.0)],
        }
        for j, axis in ((1, (0.0, 0.0, 1.0)), (2, tangential), (3, tangential)):
            add_series_elastic_actuator(
                torso,
                tendons,
                actuators,
                rotor_name=C.rotor_joint(name, j),
                spring_name=C.spring_tendon(name, j),
                actuator_name=C.motor_actuator(name, j),
                axis=axis,
                link_joints=couplings[j],
                armature=act.armature,
                motor_damping=act.motor_damping,
                stiffness=act.spring_stiffness[j - 1],
                damping=act.spring_damping[j - 1],
                pos=hip,
            )
        # The serial chain coxa -> femur -> tibia (Fig. 4.2b). Axis -y for joints 2 and 3:
        # positive theta2 lifts the femur (z = a2 sin theta2, eq. 4.6).
        chain = (
            ("coxa", 1, (0.0, 0.0, 1.0), leg.theta1_range, (leg.a1, 0.0, 0.0), leg.coxa_mass),
            ("femur", 2, (0.0, -1.0, 0.0), leg.theta2_range, (leg.a2, 0.0, 0.0), leg.femur_mass),
            # link 3 ends at the foot centre: a31 along the link, a32 normal to it (A.3)
            ("tibia", 3, (0.0, -1.0, 0.0), leg.theta3_range, (leg.a31, 0.0, leg.a32), leg.tibia_mass),
        )
        parent, pos, quat = torso, hip, _quat_z(psi)
        for segment, j, axis, limits, end, mass in chain:
            body = _sub(parent, "body", name=f"{name}_{segment}", pos=_fmt(*pos), quat=quat)
            _sub(
                body, "joint", name=C.link_joint(name, j), type="hinge", axis=_fmt(*axis), range=_fmt(*limits)
            )
            _capsule_link(body, f"{name}_{segment}", end, mass, link_radius)
            parent, pos, quat = body, end, "1 0 0 0"
        tibia = parent
        _sub(
            tibia,
            "geom",
            name=C.foot_geom(name),
            type="sphere",
            pos=_fmt(leg.a31, 0, leg.a32),
            size=_fmt(leg.foot_radius),
            contype="0",
            conaffinity="0",
            mass="0",
            rgba="0.1 0.1 0.1 1",
        )
        _sub(tibia, "site", name=C.foot_site(name), pos=_fmt(leg.a31, 0, leg.a32), size="0.005")

    root.append(tendons)
    root.append(actuators)
    contact = _sub(root, "contact")
    for name in C.LEG_NAMES:
        _sub(
            contact,
            "pair",
            geom1=C.foot_geom(name),
            geom2=C.FLOOR,
            condim="3",
            friction=_fmt(con.friction, con.friction, 0.005, 0.0001, 0.0001),
            solref=_fmt(con.timeconst, con.dampratio),
        )
    sensor = _sub(root, "sensor")
    _sub(sensor, "gyro", name=C.GYRO_SENSOR, site=C.IMU_SITE)
    _sub(sensor, "accelerometer", name=C.ACCELEROMETER_SENSOR, site=C.IMU_SITE)
    keyframe = _sub(root, "keyframe")
    _sub(keyframe, "key", name=C.HOME_KEY, qpos=_fmt(*home_qpos(params)))
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def home_qpos(params: HexapodParams) -> np.ndarray:
    """qpos of the home pose in MJCF order: [free joint], then per leg rotors then links.

    The rotors (phi) sit at the dynamic link angles [theta1, theta2, vartheta3], springs relaxed.
    """
    q_dyn = params.home_dynamic_angles()
    q_kin = np.array([q_dyn[0], q_dyn[1], q_dyn[2] - q_dyn[1]])  # theta3 = vartheta3 - theta2
    per_leg = np.concatenate([q_dyn, q_kin])
    base = [] if params.sim.fixed_base else [0.0, 0.0, params.pose.standing_height, 1, 0, 0, 0]
    return np.concatenate([base, np.tile(per_leg, C.NUM_LEGS)])


# The random start of a walk (`start_pose`): the ranges its draws are uniform over.
START_JOINT_SPREAD = 0.02  # rad: link and motor angles of the home pose +- this (springs relaxed)
START_DROP = 0.005  # m: the body is dropped from up to this above its standing height


def start_pose(
    home: Any,
    link_qpos: np.ndarray,
    rotor_qpos: np.ndarray,
    yaw: Any,
    drop: Any,
    joint_offset: Any,
    xp: Any = np,
    free_base: bool = True,
) -> Any:
    """A start qpos (nq,) from the home pose (`home_qpos`) and three draws, the one definition
    the environments, the tuning, the evaluation (`envs.randomize.random_pose`, JAX) and the
    runtime's C MuJoCo backend (NumPy) start from: heading `yaw` (rad, about z), the body raised
    by `drop` (m) and `joint_offset` (18,) added to both the link and the motor angles of each
    joint (the springs stay relaxed). The draws are the caller's (uniform in [-pi, pi],
    [0, `START_DROP`] and +-`START_JOINT_SPREAD` by default), each from its own generator.

    Args:
      home: (nq,) the home qpos. link_qpos, rotor_qpos: (18,) their addresses (`ModelIndices`).
      yaw, drop: scalars, ignored without a free base (a welded body: `SimParams.fixed_base`).
      joint_offset: (18,) rad.
      xp: array namespace (elementwise selections only, so every entry is exact: home + draw).
      free_base: the model has the free joint first (qpos[0:7]).
    """
    n = home.shape[0]
    joint = np.zeros(n, int)
    joint[link_qpos] = np.arange(link_qpos.size)
    joint[rotor_qpos] = np.arange(rotor_qpos.size)
    is_joint = np.zeros(n, bool)
    is_joint[link_qpos] = is_joint[rotor_qpos] = True
    qpos = xp.where(is_joint, home + joint_offset[joint], home)
    if free_base:
        yaw = xp.asarray(yaw, dtype=qpos.dtype)
        quat = xp.stack([xp.cos(yaw / 2), 0 * yaw, 0 * yaw, xp.sin(yaw / 2)])
        slot = np.arange(n)
        qpos = xp.where((slot >= 3) & (slot < 7), quat[np.clip(slot - 3, 0, 3)], qpos)
        qpos = xp.where(slot == 2, qpos + drop, qpos)
    return qpos


class ModelIndices(NamedTuple):
    """Addresses in a compiled hexapod model, named once for the MJX simulator and the C MuJoCo
    runtime backend; 18-vectors in `constants` order (leg-major)."""

    link_qpos: np.ndarray  # (18,) qpos of the link hinges (kinematic angles)
    rotor_qpos: np.ndarray  # (18,) qpos of the motor hinges (phi)
    rotor_dof: np.ndarray  # (18,) qvel of the motor hinges
    actuator_ids: np.ndarray  # (18,) motor actuators
    gyro_adr: int  # sensordata address of the gyro (3)
    accel_adr: int  # sensordata address of the accelerometer (3)
    torso_id: int  # the torso body
    foot_geoms: np.ndarray  # (6,) foot geoms


def model_indices(m: mujoco.MjModel) -> ModelIndices:
    """The `ModelIndices` of a model built by `build_model`."""
    return ModelIndices(
        link_qpos=np.array([m.jnt_qposadr[m.joint(n).id] for n in C.LINK_JOINTS]),
        rotor_qpos=np.array([m.jnt_qposadr[m.joint(n).id] for n in C.ROTOR_JOINTS]),
        rotor_dof=np.array([m.jnt_dofadr[m.joint(n).id] for n in C.ROTOR_JOINTS]),
        actuator_ids=np.array([m.actuator(n).id for n in C.MOTOR_ACTUATORS]),
        gyro_adr=int(m.sensor_adr[m.sensor(C.GYRO_SENSOR).id]),
        accel_adr=int(m.sensor_adr[m.sensor(C.ACCELEROMETER_SENSOR).id]),
        torso_id=m.body(C.TORSO).id,
        foot_geoms=np.array([m.geom(g).id for g in C.FOOT_GEOMS]),
    )


# The model arrays a robot's `sim.PhysicsVariation` replaces (domain randomization, the battery's
# slopes), MuJoCo's names; those of `OPTION_FIELDS` live in the model's options (``model.opt``).
VARIED_FIELDS = ("pair_friction", "body_mass", "body_inertia", "body_ipos", "tendon_stiffness", "gravity")
OPTION_FIELDS = ("gravity",)


def varied_arrays(model: Any) -> tuple[Any, ...]:
    """The `VARIED_FIELDS` arrays of a C MuJoCo `MjModel` or an `mjx.Model`, in that order."""
    return tuple(getattr(model.opt if f in OPTION_FIELDS else model, f) for f in VARIED_FIELDS)


def build_model(params: HexapodParams | None = None) -> mujoco.MjModel:
    """Compiles the hexapod MJCF into a C MuJoCo model."""
    return mujoco.MjModel.from_xml_string(hexapod_mjcf(params))


def ground_height(m: mujoco.MjModel, xy: np.ndarray) -> np.ndarray:
    """The floor's height (m, world z) under the points `xy` (..., 2) of the model `m`: 0 on the
    plane; on a height field, the compiled field's elevation (MuJoCo's ``hfield_data``, normalized
    to [0, 1], times its top height, plus the floor geom's z) interpolated bilinearly between its
    samples (points outside the field: its edge). MuJoCo collides with the triangles of those
    samples, which equals the bilinear value at the samples and along the cell edges."""
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, C.FLOOR)
    xy = np.asarray(xy, np.float64)
    z0 = float(m.geom_pos[floor, 2])
    if m.geom_type[floor] != mujoco.mjtGeom.mjGEOM_HFIELD:
        return np.full(xy.shape[:-1], z0)
    h = m.geom_dataid[floor]
    nrow, ncol = int(m.hfield_nrow[h]), int(m.hfield_ncol[h])
    rx, ry, top = (float(v) for v in m.hfield_size[h, :3])
    start = int(m.hfield_adr[h])
    grid = np.asarray(m.hfield_data[start : start + nrow * ncol]).reshape(nrow, ncol) * top
    local = xy - np.asarray(m.geom_pos[floor, :2])
    col = np.clip((local[..., 0] + rx) / (2 * rx) * (ncol - 1), 0.0, ncol - 1.0)
    row = np.clip((local[..., 1] + ry) / (2 * ry) * (nrow - 1), 0.0, nrow - 1.0)
    c0 = np.minimum(np.floor(col).astype(int), ncol - 2)
    r0 = np.minimum(np.floor(row).astype(int), nrow - 2)
    fc, fr = col - c0, row - r0
    low = grid[r0, c0] * (1 - fc) + grid[r0, c0 + 1] * fc
    high = grid[r0 + 1, c0] * (1 - fc) + grid[r0 + 1, c0 + 1] * fc
    return z0 + low * (1 - fr) + high * fr


def two_inertia_mjcf(
    motor_inertia: float = 0.1,
    link_inertia: float = 0.1,
    stiffness: float = 1e4,
    damping: float = 0.0,
    timestep: float = 2e-4,
) -> str:
    """The appendix C verification rig built with the same SEA builder (Table C.1 defaults)."""
    root = ET.Element("mujoco", model="two_inertia")
    _sub(root, "option", timestep=_fmt(timestep), gravity="0 0 0", integrator="Euler")
    world = _sub(root, "worldbody")
    tendons = ET.Element("tendon")
    actuators = ET.Element("actuator")
    link = _sub(world, "body", name="link")
    _sub(
        link,
        "inertial",
        pos="0 0 0",
        mass="1",
        diaginertia=_fmt(link_inertia, link_inertia, link_inertia),
    )
    _sub(link, "joint", name="link", type="hinge", axis="0 0 1")
    add_series_elastic_actuator(
        world,
        tendons,
        actuators,
        rotor_name="motor",
        spring_name="spring",
        actuator_name="motor",
        axis=(0, 0, 1),
        link_joints=[("link", 1.0)],
        armature=motor_inertia,
        motor_damping=0.0,
        stiffness=stiffness,
        damping=damping,
    )
    root.append(tendons)
    root.append(actuators)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")
