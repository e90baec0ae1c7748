"""Names and index conventions of the SEA hexapod model (no logic).

Legs are numbered 1-6 as in the thesis: leg k's root sits at angle (k-1)*pi/3 about the body z
axis (eq. 5.5). Per-leg arrays are ordered [joint 1, joint 2, joint 3]; the 18-vectors of the
simulation API are leg-major (leg 1 joints 1-3, leg 2 joints 1-3, ...).
"""

from __future__ import annotations

import math
from types import MappingProxyType

NUM_LEGS = 6
JOINTS_PER_LEG = 3
NUM_JOINTS = NUM_LEGS * JOINTS_PER_LEG

LEG_NAMES = tuple(f"leg{k}" for k in range(1, NUM_LEGS + 1))
LEG_ANGLES = tuple((k - 1) * math.pi / 3 for k in range(1, NUM_LEGS + 1))

TORSO = "torso"
ROOT_JOINT = "root"
FLOOR = "floor"
IMU_SITE = "imu"
GYRO_SENSOR = "gyro"
ACCELEROMETER_SENSOR = "accelerometer"
HOME_KEY = "home"
CONTACT_DISTANCE = 1e-3  # m: a foot closer than this to the ground is in contact (`HexapodSim.foot_contact`)


def link_joint(leg: str, j: int) -> str:
    """The link-side hinge of joint j (kinematic angle theta_j) of a leg."""
    return f"{leg}_theta{j}"


def rotor_joint(leg: str, j: int) -> str:
    """The motor-side hinge of joint j (motor angle phi_j at the joint side)."""
    return f"{leg}_motor{j}"


def spring_tendon(leg: str, j: int) -> str:
    """The torsional spring of joint j, a fixed tendon of length q_j - phi_j (eq. 4.14)."""
    return f"{leg}_spring{j}"


def motor_actuator(leg: str, j: int) -> str:
    """The actuator driving the rotor of joint j (ctrl = joint-side motor torque)."""
    return f"{leg}_motor{j}"


def foot_geom(leg: str) -> str:
    """The sphere foot geom of a leg (the only geoms in contact)."""
    return f"{leg}_foot"


def foot_site(leg: str) -> str:
    """The site at the foot sphere centre (the thesis's leg tip o_3)."""
    return f"{leg}_foot"


def root_site(leg: str) -> str:
    """The site at the leg root frame 0 (joint 1 axis, x radial outward, z up)."""
    return f"{leg}_root"


LINK_JOINTS = tuple(link_joint(leg, j) for leg in LEG_NAMES for j in (1, 2, 3))
ROTOR_JOINTS = tuple(rotor_joint(leg, j) for leg in LEG_NAMES for j in (1, 2, 3))
SPRING_TENDONS = tuple(spring_tendon(leg, j) for leg in LEG_NAMES for j in (1, 2, 3))
MOTOR_ACTUATORS = tuple(motor_actuator(leg, j) for leg in LEG_NAMES for j in (1, 2, 3))
FOOT_GEOMS = tuple(foot_geom(leg) for leg in LEG_NAMES)
FOOT_SITES = tuple(foot_site(leg) for leg in LEG_NAMES)
ROOT_SITES = tuple(root_site(leg) for leg in LEG_NAMES)

# --- physical constants and thesis reference figures ---------------------------------------------
# m/s^2: g of the body controller's weight term m g (eq. 7.5), of the cost of transport's
# denominator m g v (`actuator.cost_of_transport`) and of the Froude number; the MJCF's world
# gravity (`model.build_mjcf`) is written from it too.
GRAVITY = 9.81
# m/s: below it a robot stands and its cost of transport is not defined (NaN)
STANDING_SPEED = 1e-3

THESIS_TILT_BAND = 0.05  # rad, roll and pitch while walking (thesis ch. 8, Figs. 7.7-7.8)
# rad, mean |e| of the swing joints on the 0.5 Hz swing trajectory (thesis Fig. 7.5)
THESIS_SWING_TRACKING = MappingProxyType({"feedback only": 0.033, "with feedforward": 0.010})
