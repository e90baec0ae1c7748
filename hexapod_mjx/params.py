"""Typed, bounded, documented parameters of the SEA hexapod: the one place every number lives.

Each field carries its unit, allowed range and source as dataclass metadata. Values the thesis
(Willems 2011, "Control of a hexapodal robot", chapter 3) gives are marked ``thesis``; values it
does not give are marked ``chosen`` with the reasoning that ties them to the thesis figures
(height 0.43-0.60 m, 9.48 kg, 0.9 kg legs, 4300 rpm, 60:1, +-5 A). ``docs/PARAMETERS.md`` is
generated from this metadata (``hexapod info --params``); a test keeps the two in step.

Validation runs at construction: a value outside its range raises ``ValueError`` naming the
field, the value and the allowed range. Nothing is clamped.

Every parameter class (a subclass of `Validated`) is a JAX pytree: its float fields (a
``tuple[float, ...]`` field is a tuple of leaves) and its nested parameter groups are children,
its structural fields (ints, strings, bools, and fields marked ``metadata=STATIC``) are static
treedef data, so ``jax.jit(f)(ctrl)`` traces a controller's numbers and compiles once for every
set of the same structure. This module does not import JAX (the NumPy runtime imports it); see
`register_pytrees` for how the classes get registered.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import typing
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hexapod_mjx import kinematics


def param(
    default: Any,
    *,
    unit: str,
    source: str,
    why: str,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: tuple[object, ...] | None = None,
) -> Any:
    """A dataclass field with unit, bounds (or allowed choices) and provenance in its metadata."""
    meta = dict(
        unit=unit, source=source, why=why, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, choices=choices
    )
    return field(default=default, metadata=meta)


def _range_text(meta: dict) -> str:
    if meta["choices"] is not None:
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo, hi = meta["lo"], meta["hi"]
    parts = []
    if lo is not None:
        parts.append(f"{'>' if meta['lo_open'] else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if meta['hi_open'] else '<='} {hi:g}")
    return " and ".join(parts) + (f" {meta['unit']}" if meta["unit"] not in ("", "-") else "")


def _check_value(owner: str, name: str, value: Any, meta: dict) -> None:
    where = f"{owner}.{name}"
    if meta["choices"] is not None:
        if value not in meta["choices"]:
            raise ValueError(f"{where} = {value!r}; allowed: {_range_text(meta)}")
        return
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(
                f"{where} = {value!r}; must be a finite number, allowed range: {_range_text(meta)}"
            )
        lo, hi = meta["lo"], meta["hi"]
        bad_lo = lo is not None and (v <= lo if meta["lo_open"] else v < lo)
        bad_hi = hi is not None and (v >= hi if meta["hi_open"] else v > hi)
        if bad_lo or bad_hi:
            raise ValueError(f"{where} = {value!r} {meta['unit']}; allowed range: {_range_text(meta)}")


def _traced(value: Any) -> bool:
    """True for a JAX tracer (a value under jit/vmap/grad) that has no concrete value."""
    if not hasattr(value, "aval"):
        return False
    try:
        float(value)
    except TypeError:
        return True
    return False


def _concrete(value: Any) -> Any:
    """A concrete JAX scalar as a float (a tuple element-wise); other values unchanged."""
    if isinstance(value, tuple):
        return tuple(_concrete(v) for v in value)
    return float(value) if hasattr(value, "aval") else value


STATIC = {"static": True}  # field metadata: a static (treedef) field of the pytree, see `Validated`

_PENDING: list[type] = []  # parameter classes not yet registered with JAX (`register_pytrees`)


def register_pytrees() -> None:
    """Registers every parameter class defined so far as a JAX pytree (imports JAX).

    The mechanism, without importing JAX here: each `Validated` subclass is queued when it is
    defined; the queue is registered (a) by this function, which the JAX-side modules that pass
    parameters to traced functions call when they are imported (`hexapod_mjx.eval.walk`,
    `hexapod_mjx.training.tunable`), and (b) by the first construction of any parameter object
    once JAX is imported (``"jax" in sys.modules``), so classes defined later register too. A
    process that never imports JAX (the runtime) never registers anything. Idempotent.
    """
    import jax

    while _PENDING:
        _register(jax, _PENDING.pop(0))


def _is_child(f: dataclasses.Field, hint: Any) -> bool:
    """Whether field `f` (declared type `hint`) is a pytree child: a nested parameter group, a
    float or a tuple of floats, unless its metadata says ``static``."""
    if "static" in f.metadata:
        return not f.metadata["static"]
    if isinstance(hint, type) and issubclass(hint, Validated):
        return True
    args = typing.get_args(hint) if typing.get_origin(hint) is tuple else (hint,)
    return all(a is float or a is Ellipsis for a in args)


def _register(jax: Any, cls: type) -> None:
    """Registers dataclass `cls` with its children (`_is_child`) as leaves and the rest static.

    Unflattening does not run ``__init__``: JAX rebuilds pytrees from tracers and also from
    placeholders (``vmap``'s axis specs, ``None``), which no range check would accept. Build
    parameter sets with the constructor or ``dataclasses.replace`` to have them checked."""
    hints = typing.get_type_hints(cls)
    fields = dataclasses.fields(cls)
    children = tuple(f.name for f in fields if _is_child(f, hints[f.name]))
    static = tuple(f.name for f in fields if f.name not in children)
    keys = tuple(jax.tree_util.GetAttrKey(name) for name in children)

    def flatten(obj: Any) -> tuple[list, tuple]:
        return [getattr(obj, n) for n in children], tuple(getattr(obj, n) for n in static)

    def flatten_with_keys(obj: Any) -> tuple[list, tuple]:
        return [(k, getattr(obj, n)) for k, n in zip(keys, children, strict=True)], flatten(obj)[1]

    def unflatten(aux: tuple, leaves: Any) -> Any:
        obj = object.__new__(cls)
        for names, values in ((children, leaves), (static, aux)):
            for name, value in zip(names, values, strict=True):
                object.__setattr__(obj, name, value)
        return obj

    jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)


class Validated:
    """Base of the parameter classes: checks every field against its metadata after construction,
    and makes the class a JAX pytree (see the module docstring and `register_pytrees`).

    Fields holding JAX tracers (a parameter under ``jax.jit``, ``grad`` or ``vmap``, as gait
    tuning and the closed-loop rollouts do) cannot be range-checked and are accepted as they
    are, and the cross-field checks are skipped for an object holding any; they are checked when
    a concrete parameter set is built from them."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        _PENDING.append(cls)  # registered once JAX is there: the class body is not a dataclass yet

    def __post_init__(self) -> None:
        if _PENDING and "jax" in sys.modules:
            register_pytrees()
        traced = False
        for f in dataclasses.fields(self):
            if "unit" not in f.metadata:  # a `param` field; groups check themselves
                continue
            value = getattr(self, f.name)
            elements = value if isinstance(value, tuple) else (value,)
            if any(_traced(v) for v in elements):
                traced = True
                continue
            _check_value(type(self).__name__, f.name, _concrete(value), dict(f.metadata))
        if not traced:  # cross-field checks need every value
            self._check_relations()

    def _check_relations(self) -> None:
        """Cross-field checks; subclasses override."""


@dataclass(frozen=True)
class BodyParams(Validated):
    """The torso: a cylinder holding the 18 motors, electronics and the leg roots."""

    mass: float = param(
        4.08,
        unit="kg",
        lo=0.0,
        lo_open=True,
        source="thesis ch. 3 (derived)",
        why="9.48 kg robot without battery minus six 0.9 kg legs",
    )
    battery_mass: float = param(
        0.0,
        unit="kg",
        lo=0.0,
        source="thesis ch. 3",
        why="the 9.48 kg excludes the 1 kg battery; set 1.0 to carry it",
    )
    radius: float = param(
        0.15, unit="m", lo=0.0, lo_open=True, source="thesis ch. 3", why="body diameter 30 cm"
    )
    height_above_hips: float = param(
        0.22,
        unit="m",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="top of the motor tower above the hip plane; with the leg lengths gives the thesis's "
        "0.43 m (retracted) and 0.60 m (extended) robot heights",
    )
    hip_radius: float = param(
        0.10,
        unit="m",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="leg roots inside the 0.15 m rim so the standing footprint (foot radius ~0.28 m) "
        "stays near the 0.52 m RoboCup square",
    )


@dataclass(frozen=True)
class LegParams(Validated):
    """One 3-DOF leg (DH frames of Fig. 4.2b / appendix A); all six are identical."""

    a1: float = param(
        0.04,
        unit="m",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="coxa: short yaw link, keeps the footprint inside the RoboCup square",
    )
    a2: float = param(
        0.12,
        unit="m",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="femur: 2*a2*sin(45 deg) = 0.17 m = the thesis's 0.60-0.43 m height range",
    )
    a31: float = param(
        0.275,
        unit="m",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="tibia length: hip at 0.295 m on a vertical tibia, robot 0.515 m tall, "
        "mid-way between the thesis's 0.43 and 0.60 m",
    )
    a32: float = param(
        0.02,
        unit="m",
        lo=0.0,
        source="chosen",
        why="foot offset normal to the tibia (the E term of eq. A.20)",
    )
    foot_radius: float = param(
        0.02, unit="m", lo=0.0, lo_open=True, source="chosen", why="rubber sphere foot"
    )
    actuator_mass: float = param(
        0.54,
        unit="kg",
        lo=0.0,
        source="chosen",
        why="three EC 45 flat motors + GS 38 A gearheads (~0.18 kg each), mounted in the body "
        "(thesis ch. 3: actuators at the body), counted in the 0.9 kg leg module",
    )
    coxa_mass: float = param(
        0.16,
        unit="kg",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="hip bracket, encoder, cable pulleys",
    )
    femur_mass: float = param(
        0.12,
        unit="kg",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="aluminium link with cable guide",
    )
    tibia_mass: float = param(
        0.08,
        unit="kg",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="light tube and foot; 0.54+0.16+0.12+0.08 = 0.9 kg leg (thesis)",
    )
    theta1_range: tuple[float, float] = param(
        (-0.87, 0.87),
        unit="rad",
        lo=-math.pi,
        hi=math.pi,
        source="chosen",
        why="+-50 deg hard stops: neighbours sit 60 deg apart, a 45 deg stroke (ch. 3) fits",
    )
    theta2_range: tuple[float, float] = param(
        (-math.pi / 4, math.pi / 4),
        unit="rad",
        lo=-math.pi,
        hi=math.pi,
        source="chosen",
        why="+-45 deg: fully retracted / extended gives the 0.43 / 0.60 m heights of ch. 3",
    )
    theta3_range: tuple[float, float] = param(
        (-2.6, -0.3),
        unit="rad",
        lo=-math.pi,
        hi=math.pi,
        source="chosen",
        why="kinematic knee angle theta3 = vartheta3 - theta2 (eq. 4.3); tibia folds downward",
    )

    @property
    def geometry(self) -> kinematics.LegGeometry:
        """The link lengths used by the analytic kinematics (eq. 4.6)."""
        return kinematics.LegGeometry(a1=self.a1, a2=self.a2, a31=self.a31, a32=self.a32)

    @property
    def mass(self) -> float:
        """Leg module mass including its body-mounted actuators [kg]."""
        return self.actuator_mass + self.coxa_mass + self.femur_mass + self.tibia_mass

    def _check_relations(self) -> None:
        for name in ("theta1_range", "theta2_range", "theta3_range"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"LegParams.{name} = {(lo, hi)!r}; lower bound must be < upper bound")


@dataclass(frozen=True)
class ActuatorParams(Validated):
    """The series elastic actuator of every joint (eq. 4.13, 4.14, 7.7), motor to joint."""

    gear_ratio: float = param(
        60.0, unit="-", lo=1.0, source="thesis ch. 3", why="Maxon GS 38 A gearhead, 60:1"
    )
    no_load_speed_rpm: float = param(
        4300.0,
        unit="rpm",
        lo=0.0,
        lo_open=True,
        source="thesis ch. 3",
        why="EC 45 flat no-load speed",
    )
    supply_voltage: float = param(
        24.0,
        unit="V",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="8 Li-ion polymer cells in two 4S strings (ch. 3); sets k_t",
    )
    terminal_resistance: float = param(
        1.2,
        unit="ohm",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="EC 45 flat class winding; with 24 V gives a 20 A stall current, so the +-5 A "
        "limit binds below ~75 % of the no-load speed",
    )
    current_limit: float = param(
        5.0,
        unit="A",
        lo=0.0,
        lo_open=True,
        source="thesis 7.1.3",
        why="amplifier limit +-5 A seen in Fig. 7.6",
    )
    gear_efficiency: float = param(
        0.7,
        unit="-",
        lo=0.0,
        hi=1.0,
        lo_open=True,
        source="chosen",
        why="3-stage planetary gearhead, applied to the output torque",
    )
    rotor_inertia: float = param(
        9.35e-6,
        unit="kg m^2",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="EC 45 flat rotor 92.5 g cm^2 + gearhead input 1 g cm^2 (catalogue class); "
        "reflected through 60:1 it gives 0.034 kg m^2 at the joint (MJCF armature)",
    )
    spring_stiffness: tuple[float, float, float] = param(
        (100.0, 100.0, 100.0),
        unit="N m/rad",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="torsion rod: joint-1 resonance 27 Hz in the air (tests/test_joint_frf.py), "
        "well above the 2.6-3.3 Hz bandwidth "
        "and between the 15 Hz lead pole and 25 Hz low-pass of Table 7.1; standing deflection "
        "~12 joint-encoder counts, enough for the contact virtual sensor (6.2.3)",
    )
    spring_damping: tuple[float, float, float] = param(
        (0.1, 0.1, 0.1),
        unit="N m s/rad",
        lo=0.0,
        source="chosen",
        why="lightly damped torsion rod (damping ratio ~0.1), a clear resonance as in Fig. 7.2",
    )
    motor_damping: float = param(
        0.05,
        unit="N m s/rad",
        lo=0.0,
        source="chosen",
        why="viscous gearhead/bearing loss at the joint side",
    )
    delay: float = param(
        0.009,
        unit="s",
        lo=0.0,
        hi=0.1,
        source="thesis 7.1.1",
        why="actuator delay read off the identified FRFs",
    )
    max_delay: float = param(
        0.02,
        unit="s",
        lo=0.0,
        hi=0.1,
        source="chosen",
        why="longest delay the simulator's delay line holds (randomization draws 0-15 ms)",
    )

    def _check_relations(self) -> None:
        if self.delay > self.max_delay:
            raise ValueError(
                f"ActuatorParams.delay = {self.delay} s; allowed range: <= ActuatorParams.max_delay = "
                f"{self.max_delay} s (the delay line's length)"
            )

    @property
    def no_load_speed(self) -> float:
        """Motor shaft no-load speed [rad/s]."""
        return self.no_load_speed_rpm * 2.0 * math.pi / 60.0

    @property
    def torque_constant(self) -> float:
        """k_t = k_e = V / omega_no_load [N m/A] (eq. 7.7 uses it with the gear ratio n)."""
        return self.supply_voltage / self.no_load_speed

    @property
    def armature(self) -> float:
        """Rotor inertia reflected to the joint side, J_m = J_rotor n^2 [kg m^2] (eq. 4.13)."""
        return self.rotor_inertia * self.gear_ratio**2


@dataclass(frozen=True)
class SensorParams(Validated):
    """Encoders and the CHR-6d IMU (thesis ch. 3)."""

    joint_encoder_counts: int = param(
        4096, unit="counts/rev", lo=1, source="thesis ch. 3", why="absolute joint encoders"
    )
    motor_encoder_counts: int = param(
        48,
        unit="counts/motor rev",
        lo=1,
        source="chosen",
        why="EC 45 flat Hall sensors: 8 pole pairs x 6 states; x60 gear = 2880 counts per joint rev",
    )
    gyro_noise: float = param(
        0.01,
        unit="rad/s",
        lo=0.0,
        source="chosen",
        why="CHR-6d rate gyro white noise std, datasheet class",
    )
    accelerometer_noise: float = param(
        0.05, unit="m/s^2", lo=0.0, source="chosen", why="CHR-6d accelerometer white noise std"
    )
    roll_pitch_noise: float = param(
        0.005, unit="rad", lo=0.0, source="chosen", why="CHR-6d inclinometer output noise std"
    )
    imu_height: float = param(
        0.11, unit="m", lo=0.0, source="chosen", why="IMU mid-way up the body, on its axis"
    )


@dataclass(frozen=True)
class ContactParams(Validated):
    """Foot-floor contact pairs (spheres against the plane or height field)."""

    friction: float = param(
        0.8,
        unit="-",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="rubber on carpet; mid of the 0.4-1.25 range used for randomization",
    )
    timeconst: float = param(
        0.02,
        unit="s",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="MuJoCo default contact stiffness time constant (>= 2 sim_dt)",
    )
    dampratio: float = param(
        1.0, unit="-", lo=0.0, lo_open=True, source="chosen", why="critically damped contact"
    )


@dataclass(frozen=True)
class ContactSmoothing(Validated):
    """A softer foot-floor contact for the backward pass only (`HexapodSim` ``backward=``): the MJX
    engine's step keeps the real contact (`ContactParams`) forward, and its vector-Jacobian product
    is the smoothed model's at the same state (issue 27 part 2(b); the surrogate gradient through
    contact of Song, Kim and Scaramuzza 2024). A longer time constant and a wider impedance ramp make
    the contact force a smoother function of penetration and velocity, so the gradient sees a
    landing coming and a lift-off going instead of a switch."""

    timeconst: float = param(
        0.05,
        unit="s",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="contact stiffness time constant of the backward model (the real contact: 0.02 s)",
    )
    dampratio: float = param(1.0, unit="-", lo=0.0, lo_open=True, source="chosen", why="critically damped")
    width: float = param(
        0.01,
        unit="m",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="penetration over which the impedance ramps from 0.9 to 0.95 (MuJoCo solimp width; "
        "the real contact: 0.001 m)",
    )


@dataclass(frozen=True)
class TerrainParams(Validated):
    """The floor: a plane, or a height field generated from a seed."""

    kind: str = param(
        "flat",
        unit="",
        choices=("flat", "heightfield", "steps"),
        source="chosen",
        why="flat as in the thesis experiments; heightfield: smooth rough ground; steps: square "
        "blocks of random height (a height field too)",
    )
    size: float = param(5.0, unit="m", lo=0.5, source="chosen", why="half-width of the floor")
    roughness: float = param(
        0.03,
        unit="m",
        lo=0.0,
        hi=0.2,
        source="chosen",
        why="height-field peak-to-peak height (low obstacles, ch. 7.3)",
    )
    resolution: int = param(
        128, unit="cells", lo=8, hi=1024, source="chosen", why="height-field rows and columns"
    )
    step_width: float = param(
        0.3, unit="m", lo=0.05, hi=2.0, source="chosen", why="side of one block of the steps terrain"
    )
    seed: int = param(0, unit="", lo=0, source="chosen", why="height-field random seed")


@dataclass(frozen=True)
class SimParams(Validated):
    """Integration and solver settings, tuned for MJX speed (issue: few iterations, no eulerdamp)."""

    sim_dt: float = param(
        0.002,
        unit="s",
        lo=0.0,
        hi=0.01,
        lo_open=True,
        source="chosen",
        why="<= 1/10 of the fastest spring-inertia period (tibia mode ~37 Hz)",
    )
    ctrl_dt: float = param(
        0.004,
        unit="s",
        lo=0.0,
        hi=0.1,
        lo_open=True,
        source="chosen",
        why="250 Hz control, above the 25 Hz low-pass of Table 7.1 by 10x",
    )
    iterations: int = param(
        1,
        unit="",
        lo=1,
        hi=100,
        source="chosen",
        why="one solver iteration: fastest in MJX and reverse-differentiable",
    )
    ls_iterations: int = param(
        4,
        unit="",
        lo=1,
        hi=50,
        source="chosen",
        why="few line-search steps (MJX speed advice); 2 is ~12 % faster in MJX but MJX and C MuJoCo "
        "then differ 60x more over 1 s (0.2 mm vs 4 um), so 4",
    )
    solver: str = param(
        "newton",
        unit="",
        choices=("newton", "cg"),
        source="chosen",
        why="MJX supports CG and Newton only",
    )
    fixed_base: bool = param(
        False,
        unit="",
        choices=(False, True),
        source="chosen",
        why="weld the body 1 m above the floor, legs in the air (joint identification, 7.1.1)",
    )

    @property
    def n_substeps(self) -> int:
        """Physics steps per control step, round(ctrl_dt / sim_dt)."""
        return int(round(self.ctrl_dt / self.sim_dt))

    def _check_relations(self) -> None:
        ratio = self.ctrl_dt / self.sim_dt
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError(
                f"SimParams.ctrl_dt = {self.ctrl_dt} s must be a whole multiple (>= 1) "
                f"of SimParams.sim_dt = {self.sim_dt} s"
            )


@dataclass(frozen=True)
class PoseParams(Validated):
    """The home (standing) pose, given as a foot position in each leg's root frame."""

    standing_height: float = param(
        0.295,
        unit="m",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="hip plane above the floor with the femur level and the tibia vertical: "
        "robot top at 0.515 m, centre of the 0.43-0.60 m range of ch. 3",
    )
    foot_reach: float = param(
        0.18,
        unit="m",
        lo=0.0,
        lo_open=True,
        source="chosen",
        why="radial foot distance from the leg root: a1 + a2 + a32",
    )


@dataclass(frozen=True)
class HexapodParams(Validated):
    """Everything needed to generate the MJCF and run the simulation.

    As a pytree only the standing `pose` is traced (its floats are leaves): the other groups are
    static, since they make the MJX model and the simulator's timing, which a compiled program
    is specialised to (another robot is another compile); the pose is what the controller reads
    as parameters (the home pose, the height reference) and gait tuning varies."""

    body: BodyParams = field(default_factory=BodyParams, metadata=STATIC)
    leg: LegParams = field(default_factory=LegParams, metadata=STATIC)
    actuator: ActuatorParams = field(default_factory=ActuatorParams, metadata=STATIC)
    sensor: SensorParams = field(default_factory=SensorParams, metadata=STATIC)
    contact: ContactParams = field(default_factory=ContactParams, metadata=STATIC)
    terrain: TerrainParams = field(default_factory=TerrainParams, metadata=STATIC)
    sim: SimParams = field(default_factory=SimParams, metadata=STATIC)
    pose: PoseParams = field(default_factory=PoseParams)

    @property
    def body_length(self) -> float:
        """Body length for speeds in body lengths per second: the 30 cm body diameter (ch. 3) [m]."""
        return 2.0 * self.body.radius

    @property
    def total_mass(self) -> float:
        """Robot mass [kg]: body + battery + six legs (9.48 kg without battery, ch. 3)."""
        return self.body.mass + self.body.battery_mass + 6 * self.leg.mass

    @property
    def joint_lower(self) -> np.ndarray:
        """Lower hard stops, kinematic angles [theta1, theta2, theta3] (rad)."""
        return np.array([r[0] for r in (self.leg.theta1_range, self.leg.theta2_range, self.leg.theta3_range)])

    @property
    def joint_upper(self) -> np.ndarray:
        """Upper hard stops, kinematic angles [theta1, theta2, theta3] (rad)."""
        return np.array([r[1] for r in (self.leg.theta1_range, self.leg.theta2_range, self.leg.theta3_range)])

    def robot_height(self, theta2: float) -> float:
        """Robot top above the floor with femur angle theta2 and a vertical tibia (ch. 3 figures)."""
        leg = self.leg
        hip = leg.a31 + leg.foot_radius - leg.a2 * math.sin(theta2)
        return hip + self.body.height_above_hips

    def home_foot_target(self, xp: Any = np) -> Any:
        """Foot-centre target of the home pose in the leg root frame (x radial, z up) [m].

        With ``xp = jax.numpy`` the pose may be traced (gait tuning varies it)."""
        reach = xp.asarray(self.pose.foot_reach) * 1.0
        return xp.stack([reach, 0.0 * reach, self.leg.foot_radius - self.pose.standing_height + 0.0 * reach])

    def home_dynamic_angles(self, xp: Any = np) -> Any:
        """Home pose [theta1, theta2, vartheta3] from inverse kinematics (A.14-A.21)."""
        res = kinematics.inverse_kinematics(self.home_foot_target(xp), self.leg.geometry, xp=xp)
        return xp.asarray(res.q)

    def _check_relations(self) -> None:
        if _traced(self.pose.standing_height) or _traced(self.pose.foot_reach):
            return  # a traced pose (tuning) is bounded by its transform, checked when concrete
        res = kinematics.inverse_kinematics(self.home_foot_target(), self.leg.geometry)
        q_kin = kinematics.kinematic_angles(np.asarray(res.q))
        within = np.all((q_kin >= self.joint_lower) & (q_kin <= self.joint_upper))
        if not bool(res.reachable) or not within:
            leg = self.leg
            reach = leg.a2 + math.hypot(leg.a31, leg.a32) + leg.foot_radius
            raise ValueError(
                f"PoseParams.standing_height = {self.pose.standing_height} m with "
                f"PoseParams.foot_reach = {self.pose.foot_reach} m: the legs cannot reach the floor "
                f"within the joint ranges; allowed range for standing_height: > {leg.foot_radius} m and "
                f"< {reach:.3f} m (a2 + a3 + foot_radius), inside the theta ranges"
            )
        if self.sim.sim_dt * 2 > self.contact.timeconst:
            raise ValueError(
                f"ContactParams.timeconst = {self.contact.timeconst} s; allowed range: "
                f">= 2 * SimParams.sim_dt = {2 * self.sim.sim_dt} s"
            )

    def replace(self, **groups: Any) -> HexapodParams:
        """Copy with some groups replaced; each value is a group object or a dict of its fields."""
        updates = {}
        for name, value in groups.items():
            current = getattr(self, name)
            updates[name] = dataclasses.replace(current, **value) if isinstance(value, dict) else value
        return dataclasses.replace(self, **updates)


def to_dict(obj: Any) -> dict[str, Any]:
    """A nested parameter dataclass as plain JSON-ready data (tuples become lists).

    Args:
      obj: a frozen dataclass whose fields are numbers, strings, bools, tuples or dataclasses.
    """
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = to_dict(value)
        elif isinstance(value, tuple):
            out[f.name] = [v if isinstance(v, int) and not isinstance(v, bool) else float(v) for v in value]
        elif isinstance(value, (bool, str)):
            out[f.name] = value
        else:
            out[f.name] = value.item() if hasattr(value, "item") else value
    return out


def from_dict(cls: type, data: dict[str, Any], where: str | None = None) -> Any:
    """Rebuilds ``cls`` from `to_dict` output; missing fields keep their defaults.

    Every value passes the class's range checks. Raises ``ValueError`` naming the field for an
    unknown key or a value of the wrong kind (a list where a number belongs, ...).
    """
    where = where or cls.__name__
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a mapping of field names, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {', '.join(unknown)}; allowed: {', '.join(fields)}")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        hint = hints[name]
        target = f"{where}.{name}"
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            kwargs[name] = from_dict(hint, value, target)
        elif typing.get_origin(hint) is tuple:
            if not isinstance(value, (list, tuple)):
                raise ValueError(f"{target} = {value!r}; expected a list of numbers")
            ints = typing.get_args(hint)[:1] == (int,)  # tuple[int, ...]: widths, counts
            if ints and any(
                isinstance(v, bool) or not isinstance(v, (int, float)) or not float(v).is_integer()
                for v in value
            ):
                raise ValueError(f"{target} = {value!r}; expected a list of integers")
            kwargs[name] = tuple(int(v) if ints else float(v) for v in value)
        elif hint is bool or hint is str:
            if not isinstance(value, hint):
                raise ValueError(f"{target} = {value!r}; expected a {hint.__name__}")
            kwargs[name] = value
        elif hint is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{target} = {value!r}; expected an integer")
            kwargs[name] = value
        else:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{target} = {value!r}; expected a number")
            kwargs[name] = float(value)
    return cls(**kwargs)


def parameter_table(params: HexapodParams | None = None) -> str:
    """A Markdown table of every parameter with its value, unit, range, source and reasoning."""
    params = params or HexapodParams()
    rows = ["| parameter | value | unit | allowed | source | why |", "|---|---|---|---|---|---|"]
    for group in dataclasses.fields(params):
        obj = getattr(params, group.name)
        for f in dataclasses.fields(obj):
            meta = dict(f.metadata)
            value = getattr(obj, f.name)
            text = (
                ", ".join(f"{v:g}" for v in value)
                if isinstance(value, tuple)
                else f"{value:g}"
                if isinstance(value, float)
                else str(value)
            )
            rows.append(
                f"| {group.name}.{f.name} | {text} | {meta['unit']} | {_range_text(meta)} | "
                f"{meta['source']} | {meta['why']} |"
            )
    return "\n".join(rows) + "\n"


_DOC_INTRO = """# Parameters of the SEA hexapod model

Generated from the metadata in `hexapod_mjx/params.py` (the one place every number lives) with
`hexapod info --params > docs/PARAMETERS.md`; `tests/test_docs.py` fails when this file and the
code disagree. `thesis` marks a value the thesis (Willems 2011) states; `chosen` marks a value it
does not give, picked to respect its figures (0.43-0.60 m height, 9.48 kg, 0.9 kg legs,
4300 rpm, 60:1, +-5 A, Table 7.1 bandwidths), with the reasoning in the last column.

Derived: torque constant k_t = V / omega_no_load = {kt:.4f} N m/A; armature J_m = J_rotor n^2 =
{arm:.4f} kg m^2; total mass {mass:.2f} kg; robot height {hr:.3f} m with the legs retracted
(theta2 = +45 deg) and {he:.3f} m extended (theta2 = -45 deg), tibia vertical.

"""


def parameter_document(params: HexapodParams | None = None) -> str:
    """docs/PARAMETERS.md: an introduction with the derived quantities, then `parameter_table`."""
    params = params or HexapodParams()
    intro = _DOC_INTRO.format(
        kt=params.actuator.torque_constant,
        arm=params.actuator.armature,
        mass=params.total_mass,
        hr=params.robot_height(params.leg.theta2_range[1]),
        he=params.robot_height(params.leg.theta2_range[0]),
    )
    return intro + parameter_table(params)
