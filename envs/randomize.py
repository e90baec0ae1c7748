"""Domain randomization: one robot's physical parameters, drawn anew at every environment reset.

`sample_variation(rng, sim, ranges)` returns a `hexapod_mjx.sim.PhysicsVariation` (friction, body
masses and inertias, torso centre of mass, SEA spring stiffness, torque constant, actuation
delay, IMU noise and encoder resolution, and the floor's incline when `RandomizationParams.slope`
allows one) that `HexapodSim.init_one` builds the robot with; the
env calls it inside `reset(rng)`, so every episode of every robot sees a new draw (not one draw
at construction). Pure and jit/vmap-safe.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from hexapod_mjx import constants as C
from hexapod_mjx.model import START_DROP, START_JOINT_SPREAD, start_pose
from hexapod_mjx.params import Validated, param
from hexapod_mjx.sim import HexapodSim, PhysicsVariation, slope_gravity


def _range(default: tuple[float, float], unit: str, lo: float, hi: float | None, why: str):
    return param(default, unit=unit, lo=lo, hi=hi, source="chosen", why=why)


@dataclass(frozen=True)
class RandomizationParams(Validated):
    """Uniform ranges (low, high) of the per-reset draws; a range (x, x) fixes the value."""

    friction: tuple[float, float] = _range((0.4, 1.25), "-", 0.01, 3.0, "foot-floor sliding friction")
    mass_scale: tuple[float, float] = _range((0.9, 1.1), "-", 0.1, 10.0, "every body's mass and inertia")
    com_offset: tuple[float, float] = _range(
        (-0.02, 0.02), "m", -0.2, 0.2, "torso centre of mass shift, each horizontal axis"
    )
    spring_scale: tuple[float, float] = _range(
        (0.8, 1.2), "-", 0.1, 10.0, "SEA spring stiffness k_s per joint (issue: +-20 %)"
    )
    torque_constant_scale: tuple[float, float] = _range((0.9, 1.1), "-", 0.1, 10.0, "motor k_t (= k_e)")
    delay: tuple[float, float] = _range((0.0, 0.015), "s", 0.0, 0.1, "actuation delay (issue: 0-15 ms)")
    noise_scale: tuple[float, float] = _range((0.5, 2.0), "-", 0.0, 100.0, "IMU noise standard deviations")
    encoder_step_scale: tuple[float, float] = _range(
        (1.0, 2.0), "-", 1.0, 100.0, "encoder resolution (2: half the counts per revolution)"
    )
    slope: tuple[float, float] = _range(
        (0.0, 0.0),
        "deg",
        0.0,
        30.0,
        "the floor's incline, uphill in a uniformly random direction (`sim.slope_gravity`: gravity "
        "tilted); (0, 0): level, and no draw (the other draws do not change with this range)",
    )
    sloped_fraction: float = param(
        1.0,
        unit="-",
        lo=0.0,
        hi=1.0,
        source="chosen",
        why="the chance that a reset draws a slope from `slope`; otherwise the floor is level",
    )

    def _check_relations(self) -> None:
        for name in (f.name for f in self.__dataclass_fields__.values() if f.name != "sloped_fraction"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"RandomizationParams.{name} = {(lo, hi)!r}; allowed: low <= high")


def sample_variation(rng: jax.Array, sim: HexapodSim, ranges: RandomizationParams) -> PhysicsVariation:
    """One robot's `PhysicsVariation`, each quantity uniform in its range (unbatched).

    Raises:
        ValueError: when `ranges.delay` exceeds the simulator's delay line
        (`ActuatorParams.max_delay`).
    """
    if ranges.delay[1] > sim.params.actuator.max_delay:
        raise ValueError(
            f"RandomizationParams.delay = {ranges.delay!r} s; allowed: high <= ActuatorParams.max_delay "
            f"= {sim.params.actuator.max_delay} s"
        )
    nominal = sim.nominal_variation()
    dtype = nominal.body_mass.dtype
    keys = iter(jax.random.split(rng, 8))

    def uniform(name: str, shape: tuple[int, ...] = ()) -> jax.Array:
        lo, hi = getattr(ranges, name)
        return jax.random.uniform(next(keys), shape, dtype, minval=lo, maxval=hi)

    mass = uniform("mass_scale", nominal.body_mass.shape)
    com = nominal.body_ipos.at[sim.torso_id, :2].add(uniform("com_offset", (2,)))
    friction = nominal.pair_friction.at[:, :2].set(uniform("friction"))  # both tangential directions
    return PhysicsVariation(
        pair_friction=friction,
        body_mass=nominal.body_mass * mass,
        body_inertia=nominal.body_inertia * mass[:, None],
        body_ipos=com,
        tendon_stiffness=nominal.tendon_stiffness * uniform("spring_scale", nominal.tendon_stiffness.shape),
        gravity=_gravity(rng, ranges.slope, ranges.sloped_fraction, nominal.gravity),
        torque_constant_scale=uniform("torque_constant_scale"),
        delay=uniform("delay"),
        noise_scale=uniform("noise_scale"),
        encoder_step_scale=uniform("encoder_step_scale"),
    )


def _gravity(rng: jax.Array, slope: tuple[float, float], fraction: float, level: jax.Array) -> jax.Array:
    """Gravity on a floor of random incline in `slope` (degrees) with probability `fraction`, else
    level, in a random uphill direction; `level` itself when the range is (0, 0) or the fraction
    0. Its keys fold out of `rng` (the eight draws of `sample_variation` stay what they were
    without a slope)."""
    if slope[1] == 0.0 or fraction == 0.0:  # low <= high, both >= 0: the range (0, 0)
        return level
    k_slope, k_uphill, k_sloped = jax.random.split(jax.random.fold_in(rng, 8), 3)
    dtype = level.dtype
    incline = jax.random.uniform(k_slope, (), dtype, minval=slope[0], maxval=slope[1])
    incline = jnp.where(jax.random.uniform(k_sloped, (), dtype) < fraction, incline, 0.0)
    uphill = jax.random.uniform(k_uphill, (), dtype, minval=-jnp.pi, maxval=jnp.pi)
    return slope_gravity(incline, uphill, jnp).astype(dtype)


def random_pose(rng: jax.Array, sim: HexapodSim, joint_noise: float = START_JOINT_SPREAD) -> jax.Array:
    """An initial qpos (nq,) of one robot (`model.start_pose`): random heading, link and motor
    angles of the home pose +-joint_noise rad (the same draw for both: springs relaxed), dropped
    from up to `model.START_DROP` (5 mm)."""
    k_yaw, k_joint, k_drop = jax.random.split(rng, 3)
    dtype = sim.dtype
    yaw = jax.random.uniform(k_yaw, (), dtype, minval=-jnp.pi, maxval=jnp.pi)
    drop = jax.random.uniform(k_drop, (), dtype, maxval=START_DROP)
    noise = jax.random.uniform(k_joint, (C.NUM_JOINTS,), dtype, minval=-joint_noise, maxval=joint_noise)
    home = jnp.asarray(sim.home_qpos, dtype)
    return start_pose(
        home, sim.link_qpos, sim.rotor_qpos, yaw, drop, noise, jnp, free_base=not sim.params.sim.fixed_base
    )


def variation_features(variation: PhysicsVariation, sim: HexapodSim) -> jax.Array:
    """The randomized parameters as a flat vector for the critic's privileged observation, each
    relative to its nominal value (1 = nominal; delay in units of 10 ms; COM offset in cm)."""
    nominal = sim.nominal_variation()
    return jnp.concatenate(
        [
            variation.pair_friction[:1, 0],
            (variation.body_mass[sim.torso_id] / nominal.body_mass[sim.torso_id])[None],
            100.0 * (variation.body_ipos[sim.torso_id, :2] - nominal.body_ipos[sim.torso_id, :2]),
            variation.tendon_stiffness / nominal.tendon_stiffness,
            jnp.stack(
                [
                    variation.torque_constant_scale,
                    variation.delay / 0.01,
                    variation.noise_scale,
                    variation.encoder_step_scale,
                ]
            ),
        ]
    )
