"""The gait parameters that tuning varies: typed, bounded, and mapped to an unconstrained vector.

`GaitValues` is one parameter set (a pytree of scalars, jit/vmap/grad-safe); `TuningSpace`
holds each quantity's bounds and builds the `WalkingController` and walking command a set
stands for. The optimizers work on an unconstrained vector u (one entry per tuned scalar):

* linear quantities: x = lo + (hi - lo) sigmoid(u)
* gains (``log`` scale): x = lo (hi / lo)^sigmoid(u), so a step in u is a relative change
* the cycle time has a lower bound that depends on the duty factor, t_c >= t_swing,min / (1 - beta)
  (`GaitParams.min_swing_time`, the wave-gait lesson of issue 3), so every u is a gait the
  controller accepts: t_c = t_min(beta) + (hi - t_min(beta)) sigmoid(u).

Every u maps to an admissible parameter set and back (`to_unconstrained` inverts
`from_unconstrained` inside the bounds), so no optimizer ever needs clipping.

The walking command is the thesis's stroke form (eq. 5.3-5.6): a stroke R walked in the stance
time beta t_c gives the body speed v = R / (beta t_c), straight ahead in the body frame.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hexapod_mjx.controllers.config import NominalCommand
from hexapod_mjx.controllers.walking import WalkingController
from hexapod_mjx.params import register_pytrees

register_pytrees()  # the controllers built here go into traced functions as pytrees


@struct.dataclass
class GaitValues:
    """One gait parameter set (scalars unless noted); see `TuningSpace` for bounds and units."""

    duty_factor: Any  # beta (eq. 5.1)
    cycle_time: Any  # t_c, s
    stroke: Any  # R, m (eq. 5.3): speed R / (beta t_c)
    step_height: Any  # zeta_h, m
    standing_height: Any  # body height, m (PoseParams)
    foot_reach: Any  # stance radius from the leg root, m (PoseParams; zeta_r = hip radius + this)
    phase_shift: Any  # (5,) cycles added to Phi_k of legs 2-6 (leg 1 is the time origin)
    joint_gain_scale: Any  # (3,) multiplies JointControlParams.gain per joint
    k_height: Any  # N/m, eq. 7.5
    b_height: Any  # N s/m
    k_roll_pitch: Any  # N m/rad
    b_roll_pitch: Any  # N m s/rad
    load_ramp: Any  # cycles: force hand-over between swing and stance


FIELDS = tuple(f.name for f in dataclasses.fields(GaitValues))
SIZES = {"phase_shift": 5, "joint_gain_scale": 3}


def _bounds(lo: float, hi: float, why: str, unit: str, scale: str = "linear") -> Any:
    """A (lo, hi) pair of `TuningSpace` with its unit and scale in the metadata."""
    return dataclasses.field(default=(lo, hi), metadata=dict(unit=unit, why=why, scale=scale))


@dataclass(frozen=True)
class TuningSpace:
    """Bounds (lo, hi) of every tuned quantity and the base controller they modify.

    Defaults bracket the thesis controller's values (`WalkingController()` at 0.12 m/s) by about
    x0.25-x4 for gains and by what the leg workspace and the joints' 7.5 rad/s no-load speed
    allow for geometry and timing.
    """

    duty_factor: tuple[float, float] = _bounds(0.45, 0.75, "stance fraction beta (tripod 0.5)", "-")
    cycle_time: tuple[float, float] = _bounds(
        0.5, 2.0, "t_c; the lower bound rises to min_swing_time / (1 - beta)", "s"
    )
    stroke: tuple[float, float] = _bounds(0.02, 0.16, "stroke R; thesis default 0.06 m", "m")
    step_height: tuple[float, float] = _bounds(0.01, 0.08, "swing lift zeta_h", "m")
    standing_height: tuple[float, float] = _bounds(0.25, 0.33, "hip plane above the floor", "m")
    foot_reach: tuple[float, float] = _bounds(0.14, 0.22, "radial foot distance from the leg root", "m")
    phase_shift: tuple[float, float] = _bounds(-0.15, 0.15, "change of Phi_k, legs 2-6", "cycle")
    joint_gain_scale: tuple[float, float] = _bounds(0.5, 2.0, "x Table 7.1-style gains", "-", "log")
    k_height: tuple[float, float] = _bounds(750.0, 12000.0, "virtual height spring", "N/m", "log")
    b_height: tuple[float, float] = _bounds(37.5, 600.0, "virtual height damper", "N s/m", "log")
    k_roll_pitch: tuple[float, float] = _bounds(25.0, 400.0, "virtual roll/pitch spring", "N m/rad", "log")
    b_roll_pitch: tuple[float, float] = _bounds(1.25, 20.0, "virtual roll/pitch damper", "N m s/rad", "log")
    load_ramp: tuple[float, float] = _bounds(0.01, 0.25, "stance-weight ramp width", "cycle")
    base: WalkingController = dataclasses.field(default_factory=WalkingController)

    def __post_init__(self) -> None:
        for name in FIELDS:
            lo, hi = getattr(self, name)
            log = self.scale(name) == "log"
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi and (lo > 0 or not log)):
                raise ValueError(
                    f"TuningSpace.{name} = {(lo, hi)!r}; allowed: finite lo < hi"
                    + (" with lo > 0 (log scale)" if log else "")
                )
        if self.base.gait.pattern != "tripod":
            raise ValueError(f"TuningSpace.base.gait.pattern = {self.base.gait.pattern!r}; allowed: 'tripod'")
        ok, bad = self.contains(self.initial_values())
        if not ok:
            raise ValueError(f"TuningSpace: the base controller's {bad} lies outside its bounds")

    @staticmethod
    def scale(name: str) -> str:
        return dict(dataclasses.fields(TuningSpace)[FIELDS.index(name)].metadata)["scale"]

    @property
    def dim(self) -> int:
        """Length of the unconstrained vector."""
        return sum(SIZES.get(n, 1) for n in FIELDS)

    def labels(self) -> list[str]:
        """One name per entry of the unconstrained vector."""
        return [f"{n}[{i}]" if n in SIZES else n for n in FIELDS for i in range(SIZES.get(n, 1))]

    # --- the base controller's values ---------------------------------------------------------
    def initial_values(self, command: NominalCommand | None = None) -> GaitValues:
        """The base controller's parameters (and its 0.12 m/s command) as a `GaitValues`."""
        command = command or NominalCommand()
        c = self.base
        g, b = c.gait, c.body
        shift = np.asarray(g.phase_shift, float)
        return GaitValues(
            duty_factor=g.duty_factor,
            cycle_time=g.cycle_time,
            stroke=command.speed * g.duty_factor * g.cycle_time,
            step_height=g.step_height,
            standing_height=c.robot.pose.standing_height,
            foot_reach=c.robot.pose.foot_reach,
            phase_shift=shift[1:] - shift[0],
            joint_gain_scale=np.ones(3),
            k_height=b.k_height,
            b_height=b.b_height,
            k_roll_pitch=b.k_roll_pitch,
            b_roll_pitch=b.b_roll_pitch,
            load_ramp=g.load_ramp,
        )

    def contains(self, values: GaitValues) -> tuple[bool, str]:
        """(True, "") when every value lies inside its bounds, else (False, the first name)."""
        for name in FIELDS:
            lo, hi = self._lower(name, values), getattr(self, name)[1]
            x = np.asarray(getattr(values, name), float)
            if not np.all((x >= lo - 1e-12) & (x <= hi + 1e-12)):
                return False, name
        return True, ""

    def _lower(self, name: str, values: GaitValues, xp: Any = np) -> Any:
        lo = getattr(self, name)[0]
        if name != "cycle_time":
            return lo
        t_min = self.base.gait.min_swing_time / (1.0 - values.duty_factor)
        return xp.maximum(lo, t_min)

    # --- transforms ---------------------------------------------------------------------------
    def from_unconstrained(self, u: jax.Array) -> GaitValues:
        """The parameter set of an unconstrained vector u (dim,) (jit/vmap/grad-safe)."""
        out: dict[str, Any] = {}
        i = 0
        for name in FIELDS:  # duty_factor comes before cycle_time: its bound is known
            n = SIZES.get(name, 1)
            s = jax.nn.sigmoid(u[i : i + n] if name in SIZES else u[i])
            i += n
            lo, hi = (
                self._lower(name, GaitValues(**{**dict.fromkeys(FIELDS), **out}), jnp),
                getattr(self, name)[1],
            )
            out[name] = lo * (hi / lo) ** s if self.scale(name) == "log" else lo + (hi - lo) * s
        return GaitValues(**out)

    def to_unconstrained(self, values: GaitValues) -> jax.Array:
        """The vector u with ``from_unconstrained(u) == values`` (values strictly inside the bounds)."""
        parts = []
        for name in FIELDS:
            lo, hi = self._lower(name, values, jnp), getattr(self, name)[1]
            x = jnp.asarray(getattr(values, name))
            s = jnp.log(x / lo) / jnp.log(hi / lo) if self.scale(name) == "log" else (x - lo) / (hi - lo)
            parts.append(jnp.atleast_1d(jnp.log(s) - jnp.log1p(-s)))
        return jnp.concatenate(parts)

    # --- what a parameter set means -------------------------------------------------------------
    def controller(self, values: GaitValues) -> WalkingController:
        """The base controller with this parameter set: one path for concrete and traced values.

        Concrete numbers become Python floats (range-checked, and the same leaf types as a
        controller file's, so ``jax.jit(f)(ctrl)`` compiles one program for both); tracers (the
        objective builds the controller from a traced u) are kept and pass the checks."""
        c = self.base
        shift = (0.0, *_scalars(values.phase_shift))
        scale = _scalars(values.joint_gain_scale)
        gait = dataclasses.replace(
            c.gait,
            duty_factor=_scalars(values.duty_factor),
            cycle_time=_scalars(values.cycle_time),
            step_height=_scalars(values.step_height),
            load_ramp=_scalars(values.load_ramp),
            phase_shift=shift,
        )
        joint = dataclasses.replace(
            c.joint, gain=tuple(s * g for s, g in zip(scale, c.joint.gain, strict=True))
        )
        body = dataclasses.replace(
            c.body,
            k_height=_scalars(values.k_height),
            b_height=_scalars(values.b_height),
            k_roll_pitch=_scalars(values.k_roll_pitch),
            b_roll_pitch=_scalars(values.b_roll_pitch),
        )
        pose = dict(standing_height=_scalars(values.standing_height), foot_reach=_scalars(values.foot_reach))
        return dataclasses.replace(c, robot=c.robot.replace(pose=pose), gait=gait, joint=joint, body=body)

    @staticmethod
    def speed(values: GaitValues) -> Any:
        """Commanded forward speed v = R / (beta t_c) (eq. 5.3-5.6), m/s."""
        return values.stroke / (values.duty_factor * values.cycle_time)

    def command(self, values: GaitValues) -> NominalCommand:
        """The straight-ahead command of a concrete parameter set."""
        return NominalCommand(speed=float(self.speed(values)))

    def describe(self, values: GaitValues) -> dict[str, Any]:
        """A concrete parameter set as plain numbers, plus the commanded speed."""
        out = {n: np.asarray(getattr(values, n), float).tolist() for n in FIELDS}
        out["speed_command_mps"] = float(self.speed(values))
        return out


def _scalars(x: Any) -> Any:
    """A scalar as a parameter field, a vector (n,) as a tuple of n: tracers as they are,
    concrete values (NumPy or JAX) as Python floats."""
    if not isinstance(x, jax.core.Tracer):
        x = np.asarray(x, float)
        return tuple(float(v) for v in x) if x.ndim else float(x)
    return tuple(x[i] for i in range(x.shape[0])) if x.ndim else x


def concrete(values: GaitValues) -> GaitValues:
    """A parameter set as NumPy floats (from device arrays)."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x, float), values)
