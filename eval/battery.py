"""The evaluation battery: fixed scenarios on held-out seeds, the same for every controller.

Scenarios (`scenarios`): flat walking at several commanded speeds up to the fastest the thesis
controller walks without falling, the six leg directions (thesis 5.1), turning in place, a
mid-walk change of walking direction, pushes on the torso at random gait phases, a 1 kg
off-centre payload (the battery the thesis's 9.48 kg excludes, ch. 3), parameter shifts the
controller was not told about (spring stiffness k_s +-20 %, friction 0.4 and 1.0, actuation delay
0 and 15 ms against the nominal 9 ms of 7.1.1), rough height field and steps, and MJX against C
MuJoCo (sim-to-sim, `hexapod_mjx.eval.sim2sim`).

Every scenario that shares a model runs in one batch, one compiled program
(`eval.walk.walk_rollouts` with per-robot `PhysicsVariation` and per-tick pushes): one program
for the flat floor and one per terrain. Each robot starts from its own random pose (heading,
joints, `walk.initial_poses`) and draws its own sensor noise; the robots of a scenario are its
seeds, and every metric (`scenario_metrics`) is reported as mean, std and n over them.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hexapod_mjx import actuator
from hexapod_mjx import constants as C
from hexapod_mjx.controllers import walking
from hexapod_mjx.envs.task import TaskParams
from hexapod_mjx.eval import metrics as M
from hexapod_mjx.eval.walk import (
    ResidualPolicy,
    Segment,
    WalkSeries,
    command_schedule,
    fell,
    initial_poses,
    walk_rollouts,
)
from hexapod_mjx.params import HexapodParams, TerrainParams
from hexapod_mjx.sim import (
    HexapodSim,
    PhysicsVariation,
    roll_pitch_from_quat,
    slope_gravity,
    yaw_from_quat,
)

SEED = 8000  # held out: tests, tuning and training draw from other seeds
ROBOT_MASS = HexapodParams().total_mass  # kg, the robot as built (pushes are quoted against it)
NOMINAL_SPEED = 0.12  # m/s, the thesis controller's default command (controllers.config)
# m/s. 0.55 is the fastest command the thesis controller walked with no fall in a sweep (4 robots
# x 8 s each, 2026-12-13): it reaches about 0.47 m/s at the current limit; 0.65 walked with 0.27
# rad of pitch and 0.75 fell.
SPEEDS = (0.05, 0.12, 0.25, 0.4, 0.55)
DIRECTION_SPEED = 0.1  # m/s along each leg direction
TURN_RATE = 0.3  # rad/s, in place
# N s on the torso, as a constant force over PUSH_SECONDS: 6 N s (60 N), about 0.63 m/s to the
# 9.5 kg robot; in the same sweep 40 and 60 N left every robot standing (largest tilt 0.05 and 0.06
# rad), 80 N toppled one of four.
PUSH_IMPULSE = 6.0
PUSH_SECONDS = 0.1
PUSH_PERIOD = 3.0  # s between pushes; each falls at a random gait phase
PUSH_START = 2.0  # s, the first push (then one gait cycle of random delay)
TWIN = "sim_to_sim_mjx"  # the MJX walk that `sim_to_sim_c` repeats in C MuJoCo from the same poses
PAYLOAD_MASS = 1.0  # kg, the battery (ch. 3)
PAYLOAD_OFFSET = (0.06, 0.04, 0.0)  # m from the torso's centre of mass, torso frame: off-centre
TERRAINS = {
    "rough": TerrainParams(kind="heightfield", roughness=0.03, size=3.0),
    "steps": TerrainParams(kind="steps", roughness=0.02, size=3.0),
}

# The hard tier: conditions graded up to where the controllers fail, each scenario one push or one
# floor per robot, survival over enough robots for its 95 % interval to separate 0.5 from 0.6.
HARD_PUSH_IMPULSES = (3.0, 6.0, 9.0, 12.0, 15.0, 18.0)  # N s, one push per robot
HARD_ROUGHNESS = (0.03, 0.08, 0.12, 0.16)  # m, height field peak to peak: up to where robots stall
HARD_STEPS = (0.04, 0.06, 0.08, 0.10)  # m, the highest block
HARD_SLOPE = 10.0  # degrees, up, down and across
HARD_FRICTION = 0.3
HARD_PAYLOAD_MASS = 2.0  # kg at PAYLOAD_OFFSET
HARD_COMBINED_IMPULSE = 6.0  # N s, with the 3 cm height field and randomized physics
HARD_BATCH = 400  # robots per batch of the hard tier: about 1 GB of series for 10 s
TERRAINS.update(
    {
        f"rough_{round(h * 100)}cm": TerrainParams(kind="heightfield", roughness=h, size=3.0)
        for h in HARD_ROUGHNESS
    }
    | {f"steps_{round(h * 100)}cm": TerrainParams(kind="steps", roughness=h, size=3.0) for h in HARD_STEPS}
)


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One test condition: a command schedule on a floor, with optional physics changes.

    Attributes:
      name: key in the reports. what: one line for the reader.
      segments: the command schedule (`eval.walk.Segment`).
      terrain: ``flat`` or a key of `TERRAINS` (each terrain is one more compiled program).
      spring_scale: multiplies every SEA spring stiffness k_s.
      friction: foot-floor sliding friction (None: the model's).
      delay: actuation delay in s (None: the model's 9 ms).
      payload: kg carried at `PAYLOAD_OFFSET` (the controller is not told; 0: none).
      push_impulse: N s, horizontal pushes of `PUSH_SECONDS` (force impulse / `PUSH_SECONDS`) in
        random directions at random gait phases (`push_forces`; 0: none).
      push_period: s between pushes from `PUSH_START` on; None: one push per robot.
      slope: degrees, the floor's incline (`slope_gravity`: gravity tilted, the world is the
        floor's frame); uphill: the uphill direction, rad from each robot's start heading
        (0: it walks up, pi: down, pi/2: across with the slope rising to its left).
      randomized: each robot's physics drawn from the training ranges
        (`envs.randomize.sample_variation`, `RandomizationParams()`) instead of the nominal model.
      noise: IMU noise on (False: noise-free sensors, the sim-to-sim twin).
      feedforward: the joint controllers' feedforward (7.1.3) on; off is the thesis's
        feedback-only comparison (0.033 vs 0.010 rad, Fig. 7.5) and one more compiled program.
      tier: ``standard`` (`BatterySize.robots` each, the scenarios of a floor in one batch) or
        ``hard`` (`BatterySize.hard_robots` each, in batches of at most `HARD_BATCH` robots,
        `hard_scenarios`).
    """

    name: str
    what: str
    segments: tuple[Segment, ...]
    terrain: str = "flat"
    spring_scale: float = 1.0
    friction: float | None = None
    delay: float | None = None
    payload: float = 0.0
    push_impulse: float = 0.0
    push_period: float | None = PUSH_PERIOD
    slope: float = 0.0
    uphill: float = 0.0
    randomized: bool = False
    noise: bool = True
    feedforward: bool = True
    tier: str = "standard"

    @property
    def group(self) -> str:
        """Scenarios of one group share a model, a controller and a batch size: one program."""
        name = self.terrain if self.feedforward else f"{self.terrain}_no_feedforward"
        return name if self.tier == "standard" else f"{self.tier}_{name}"


@dataclasses.dataclass(frozen=True)
class BatterySize:
    """How much of the battery runs: robots (seeds) per scenario, seconds per walk, the terrain
    scenarios or not, how many of the twin's robots also walk in C MuJoCo (NumPy controller,
    one robot at a time, about 2 s of compute per simulated second), and the hard tier's robots
    per scenario and seconds per walk."""

    robots: int
    seconds: float
    terrain: bool
    sim_to_sim_robots: int
    hard_robots: int
    hard_seconds: float

    def tier(self, name: str) -> tuple[int, float]:
        """(robots per scenario, seconds per walk) of tier ``standard`` or ``hard``."""
        return (self.robots, self.seconds) if name == "standard" else (self.hard_robots, self.hard_seconds)


# 400 robots per hard scenario: the 95 % Wilson intervals of a survival of 0.5 and of 0.6 are then
# +-0.049 and +-0.048 wide, so they do not overlap (200 robots: +-0.069 and +-0.068, they would).
FULL = BatterySize(
    robots=8, seconds=10.0, terrain=True, sim_to_sim_robots=2, hard_robots=400, hard_seconds=8.0
)
QUICK = BatterySize(
    robots=2, seconds=4.0, terrain=False, sim_to_sim_robots=1, hard_robots=4, hard_seconds=4.0
)


def _walk(v: float, heading: float = 0.0, yaw_rate: float = 0.0) -> tuple[Segment, ...]:
    return (Segment(0.0, vx=v * np.cos(heading), vy=v * np.sin(heading), yaw_rate=yaw_rate),)


def scenarios(size: BatterySize) -> list[Scenario]:
    """The battery's scenarios (terrain ones only when ``size.terrain``)."""
    nominal = _walk(NOMINAL_SPEED)
    out = [
        Scenario(f"speed_{v:.2f}", f"flat, forward at {v:.2f} m/s", _walk(v))
        for v in SPEEDS
        if v != NOMINAL_SPEED
    ]
    out.insert(1, Scenario("nominal", f"flat, forward at {NOMINAL_SPEED} m/s (the thesis command)", nominal))
    out += [
        Scenario(
            f"direction_{k + 1}",
            f"flat, {DIRECTION_SPEED} m/s towards leg {k + 1} ({np.degrees(a):.0f} deg)",
            _walk(DIRECTION_SPEED, a),
        )
        for k, a in enumerate(C.LEG_ANGLES)
    ]
    half = size.seconds / 2
    out += [
        Scenario(
            "turn_in_place", f"flat, turning in place at {TURN_RATE} rad/s", _walk(0.0, yaw_rate=TURN_RATE)
        ),
        Scenario(
            "heading_change",
            f"flat, {NOMINAL_SPEED} m/s forward, then sideways (+90 deg) from {half:g} s",
            (Segment(0.0, vx=NOMINAL_SPEED), Segment(half, vy=NOMINAL_SPEED)),
        ),
        Scenario(
            "push",
            f"flat, {NOMINAL_SPEED} m/s, {push_text(PUSH_IMPULSE)} pushes in random directions at "
            f"random gait phases, every {PUSH_PERIOD:g} s",
            nominal,
            push_impulse=PUSH_IMPULSE,
        ),
        Scenario("payload", payload_text(PAYLOAD_MASS), nominal, payload=PAYLOAD_MASS),
        Scenario("springs_-20%", "flat, nominal command, every k_s x 0.8", nominal, spring_scale=0.8),
        Scenario("springs_+20%", "flat, nominal command, every k_s x 1.2", nominal, spring_scale=1.2),
        Scenario("friction_0.4", "flat, nominal command, friction 0.4 (model 0.8)", nominal, friction=0.4),
        Scenario("friction_1.0", "flat, nominal command, friction 1.0", nominal, friction=1.0),
        Scenario("delay_0ms", "flat, nominal command, no actuation delay (model 9 ms)", nominal, delay=0.0),
        Scenario("delay_15ms", "flat, nominal command, 15 ms actuation delay", nominal, delay=0.015),
        Scenario(TWIN, "flat, nominal command, noise-free sensors: the MJX twin", nominal, noise=False),
    ]
    if size.terrain:
        out += [
            Scenario(
                "no_feedforward",
                "flat, nominal command, joint feedforward off (feedback only, thesis Fig. 7.5)",
                nominal,
                feedforward=False,
            ),
            Scenario(
                "rough", "rough height field, 3 cm peak to peak, nominal command", nominal, terrain="rough"
            ),
            Scenario(
                "steps", "blocks of random height up to 2 cm, nominal command", nominal, terrain="steps"
            ),
        ]
    return out + hard_scenarios(size)


def push_text(impulse: float) -> str:
    """A push as others should read it: impulse, force x duration, velocity change."""
    return (
        f"{impulse:g} N s ({impulse / PUSH_SECONDS:g} N x {PUSH_SECONDS:g} s, "
        f"{impulse / ROBOT_MASS:.2f} m/s to the {ROBOT_MASS:g} kg robot)"
    )


def payload_text(mass: float) -> str:
    return (
        f"flat, {NOMINAL_SPEED} m/s carrying {mass:g} kg {PAYLOAD_OFFSET[0] * 100:g} cm forward, "
        f"{PAYLOAD_OFFSET[1] * 100:g} cm left of centre (controller not told)"
    )


def hard_scenarios(size: BatterySize) -> list[Scenario]:
    """The hard tier (terrain ones only when ``size.terrain``): one push per robot at graded
    impulses, slopes, low friction, a heavy off-centre payload, rough ground and steps graded
    up to failure, and the combination of rough ground, pushes and randomized physics; every
    robot walks the nominal command for `BatterySize.hard_seconds`."""
    nominal = _walk(NOMINAL_SPEED)
    once = f"once per robot at {PUSH_START:g} s plus up to one gait cycle, random direction"
    out = [
        Scenario(
            f"hard_push_{j:g}Ns",
            f"flat, {NOMINAL_SPEED} m/s, one push of {push_text(j)}, {once}",
            nominal,
            push_impulse=j,
            push_period=None,
            tier="hard",
        )
        for j in HARD_PUSH_IMPULSES
    ]
    out += [
        Scenario(
            f"hard_slope_{way}_{HARD_SLOPE:g}deg",
            f"{HARD_SLOPE:g} deg slope, {NOMINAL_SPEED} m/s {what} (gravity tilted: metrics in the "
            "floor's frame)",
            nominal,
            slope=HARD_SLOPE,
            uphill=uphill,
            tier="hard",
        )
        for way, uphill, what in (
            ("up", 0.0, "uphill"),
            ("down", np.pi, "downhill"),
            ("across", np.pi / 2, "across, the slope rising to the left"),
        )
    ]
    out += [
        Scenario(
            f"hard_friction_{HARD_FRICTION:g}",
            f"flat, nominal command, friction {HARD_FRICTION:g} (model 0.8)",
            nominal,
            friction=HARD_FRICTION,
            tier="hard",
        ),
        Scenario(
            f"hard_payload_{HARD_PAYLOAD_MASS:g}kg",
            payload_text(HARD_PAYLOAD_MASS),
            nominal,
            payload=HARD_PAYLOAD_MASS,
            tier="hard",
        ),
    ]
    if not size.terrain:
        return out
    out += [
        Scenario(
            f"hard_rough_{round(h * 100)}cm",
            f"rough height field, {h * 100:g} cm peak to peak, nominal command",
            nominal,
            terrain=f"rough_{round(h * 100)}cm",
            tier="hard",
        )
        for h in HARD_ROUGHNESS
    ]
    out += [
        Scenario(
            f"hard_steps_{round(h * 100)}cm",
            f"blocks of random height up to {h * 100:g} cm, nominal command",
            nominal,
            terrain=f"steps_{round(h * 100)}cm",
            tier="hard",
        )
        for h in HARD_STEPS
    ]
    out.append(
        Scenario(
            "hard_combined",
            f"rough height field 3 cm peak to peak, pushes of {push_text(HARD_COMBINED_IMPULSE)} every "
            f"{PUSH_PERIOD:g} s, each robot's physics randomized (training ranges), nominal command",
            nominal,
            terrain="rough_3cm",
            push_impulse=HARD_COMBINED_IMPULSE,
            randomized=True,
            tier="hard",
        )
    )
    return out


# --- physics of a scenario -----------------------------------------------------------------------
def scenario_variation(sim: HexapodSim, scenario: Scenario) -> PhysicsVariation:
    """One robot's physics under the scenario (unbatched), from the model's nominal values.

    The payload is a point mass added to the torso: mass m + m_p, centre of mass moved to the
    mass-weighted mean, principal inertia grown by the parallel-axis terms about the new centre
    (products of inertia neglected).
    """
    v = sim.nominal_variation()
    t = sim.torso_id
    if scenario.spring_scale != 1.0:
        v = v.replace(tendon_stiffness=v.tendon_stiffness * scenario.spring_scale)
    if scenario.friction is not None:
        v = v.replace(pair_friction=v.pair_friction.at[:, :2].set(scenario.friction))
    if scenario.delay is not None:
        if not 0.0 <= scenario.delay <= sim.params.actuator.max_delay:
            raise ValueError(
                f"Scenario {scenario.name!r}: delay = {scenario.delay} s; allowed range: 0 to "
                f"ActuatorParams.max_delay = {sim.params.actuator.max_delay} s"
            )
        v = v.replace(delay=jnp.asarray(scenario.delay, v.delay.dtype))
    if not scenario.noise:
        v = v.replace(noise_scale=jnp.zeros_like(v.noise_scale))
    if scenario.payload:
        m0, mp = v.body_mass[t], scenario.payload
        offset = jnp.asarray(PAYLOAD_OFFSET, v.body_ipos.dtype)
        com = v.body_ipos[t] + mp / (m0 + mp) * offset
        d0, dp = com - v.body_ipos[t], v.body_ipos[t] + offset - com  # old centre and payload from new
        parallel = m0 * (jnp.sum(d0**2) - d0**2) + mp * (jnp.sum(dp**2) - dp**2)
        v = v.replace(
            body_mass=v.body_mass.at[t].add(mp),
            body_ipos=v.body_ipos.at[t].set(com),
            body_inertia=v.body_inertia.at[t].add(parallel),
        )
    return v


def scenario_variations(
    sim: HexapodSim, scenario: Scenario, headings: np.ndarray, seed: int
) -> PhysicsVariation:
    """The physics of a scenario's robots, (robots, ...): `scenario_variation` for every robot,
    its physics drawn from `envs.randomize.sample_variation` instead when ``randomized`` (keys
    from `seed`), gravity tilted by the slope relative to each robot's start heading (rad)."""
    robots = len(headings)
    if scenario.randomized:
        shifts = scenario.spring_scale != 1.0 or scenario.payload or not scenario.noise
        if shifts or scenario.friction is not None or scenario.delay is not None:
            raise ValueError(
                f"Scenario {scenario.name!r}: randomized physics replaces the model; allowed: no "
                "spring_scale, friction, delay, payload or noise change beside it"
            )
        from hexapod_mjx.envs.randomize import RandomizationParams, sample_variation

        keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), 2), robots)
        batch = jax.vmap(lambda k: sample_variation(k, sim, RandomizationParams()))(keys)
    else:
        one = scenario_variation(sim, scenario)
        batch = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (robots, *x.shape)), one)
    if scenario.slope:
        gravity = slope_gravity(scenario.slope, np.asarray(headings, float) + scenario.uphill)
        batch = batch.replace(gravity=jnp.asarray(gravity, batch.gravity.dtype))
    return batch


def push_forces(
    scenario: Scenario, ticks: int, robots: int, dt: float, cycle_time: float, seed: int
) -> np.ndarray:
    """Horizontal pushes (ticks, robots, 3) N: from `PUSH_START` on, every ``push_period`` s (or
    once), each robot is pushed with ``push_impulse`` / `PUSH_SECONDS` for `PUSH_SECONDS` in a
    random direction at a random time within one gait cycle, so the pushes meet the gait at
    random phases; periodic pushes stop 1.5 s before the end. Zeros without ``push_impulse``."""
    force = np.zeros((ticks, robots, 3), np.float32)
    if scenario.push_impulse <= 0:
        return force
    rng = np.random.default_rng(seed)
    length = int(round(PUSH_SECONDS / dt))
    if scenario.push_period is None:
        starts = np.array([PUSH_START])
    else:
        starts = np.arange(PUSH_START, ticks * dt - 1.5, scenario.push_period)
    push = scenario.push_impulse / PUSH_SECONDS
    for start in starts:
        for r in range(robots):
            t0 = int(round((start + rng.uniform(0.0, cycle_time)) / dt))
            angle = rng.uniform(-np.pi, np.pi)
            force[t0 : t0 + length, r, :2] = push * np.array([np.cos(angle), np.sin(angle)])
    return force


# --- metrics -------------------------------------------------------------------------------------
MOBILITY_PROGRESS = 0.5  # legged_gym demotes a robot that covers less (Rudin et al. 2022)
MIN_COMMANDED_SPEED = 0.01  # m/s: below it (turning in place) progress is undefined
RATES = ("survival", "mobility")  # 0/1 per robot over every robot, summarized with Wilson intervals

METRIC_UNITS = {
    "survival": "fraction of robots that did not fall",
    "mobility": f"fraction of robots that did not fall and covered at least {MOBILITY_PROGRESS:g} of the "
    "commanded distance (progress_ratio; legged_gym's terrain-curriculum rule)",
    "progress_ratio": "distance made good along the commanded path after the first cycle over its "
    f"length (negative: backwards; n/a for commands under {MIN_COMMANDED_SPEED:g} m/s)",
    "speed_mps": "m/s, straight-line distance after the first cycle over time",
    "speed_body_lengths_per_s": "body lengths (0.30 m) per second",
    "froude": "v^2 / (g h), h the 0.295 m hip height",
    "velocity_tracking_rms_mps": "m/s, body-frame velocity vs command, one-cycle averages",
    "yaw_rate_tracking_rms_radps": "rad/s, yaw rate vs command, one-cycle averages",
    "power_mechanical_w": "W, sum |tau phi'| over the 18 motors",
    "power_electrical_w": "W, sum max(0, R I^2 + k_t n phi' I)",
    "cot_mechanical": "P_mech / (m g v)",
    "cot_electrical": "P_el / (m g v), I^2 R losses included",
    "roll_rms_rad": "rad",
    "pitch_rms_rad": "rad",
    "roll_max_abs_rad": "rad",
    "pitch_max_abs_rad": "rad",
    "height_variance_m2": "m^2, torso height over time",
    "swing_tracking_error_rad": "rad, mean |q_ref - q| of swing legs, joints 1-3",
    "swing_tracking_error_j1_rad": "rad, joint 1",
    "swing_tracking_error_j2_rad": "rad, joint 2",
    "swing_tracking_error_j3_rad": "rad, joint 3 (dynamic angle)",
    "foot_slip_mps": "m/s, mean horizontal foot speed on the ground",
    "stability_margin_min_m": "m, smallest static stability margin (negative: outside)",
    "stability_margin_mean_m": "m, mean static stability margin",
    "statically_stable_fraction": "fraction of time the margin is positive",
    "peak_current_fraction": "largest |I| / current limit (5 A)",
    "peak_spring_deflection_fraction": "largest |q - phi| / 0.2 rad deflection limit",
    "saturated_fraction": "fraction of ticks with a current limit active",
}


def pose_metrics(
    ctrl: walking.WalkingController, base: np.ndarray, command: np.ndarray, skip: int
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The metrics that need only the torso pose (ticks, robots, 7): (fallen per robot, {survival,
    mobility and progress, speed and its body-length and Froude forms, velocity and yaw-rate
    tracking, tilt, height variance}) after `skip` ticks; command (ticks, 3) is the commanded
    (vx, vy, yaw_rate) in the robot's frame.

    Progress is the distance made good along the commanded path over its length
    (`metrics.progress_ratio`; NaN under `MIN_COMMANDED_SPEED`); a robot is mobile when it did not
    fall and its progress is at least `MOBILITY_PROGRESS` (or undefined), the threshold of
    legged_gym's terrain curriculum."""
    robot = ctrl.robot
    dt = robot.sim.ctrl_dt
    cycle = int(round(ctrl.gait.cycle_time / dt))
    roll_pitch = roll_pitch_from_quat(base[..., 3:7], xp=np)
    down = fell(robot, base, roll_pitch)
    s = slice(skip, None)
    xy = base[s, :, :2]
    yaw = np.unwrap(yaw_from_quat(base[s, :, 3:7], xp=np), axis=0)
    speed = M.average_speed(xy, dt)
    window = min(cycle, xy.shape[0] - 1)  # one gait cycle: the stride's own sway is no error
    v_body = M.moving_average(M.body_velocity(xy, yaw, dt), window)
    v_cmd = M.moving_average(command[s][1:, None, :2], window)
    yaw_rate = M.moving_average(np.diff(yaw, axis=0) / dt, window)
    yaw_cmd = M.moving_average(command[s][1:, None, 2], window)
    tilt = M.tilt_statistics(roll_pitch[s])
    progress = M.progress_ratio(xy, yaw, np.asarray(command[s][1:, None, :2], float), dt, MIN_COMMANDED_SPEED)
    return down, {
        "survival": (~down).astype(float),
        "mobility": (~down & ~(progress < MOBILITY_PROGRESS)).astype(float),
        "progress_ratio": progress,
        "speed_mps": speed,
        "speed_body_lengths_per_s": M.body_lengths_per_second(speed, 2 * robot.body.radius),
        "froude": M.froude_number(speed, robot.pose.standing_height),
        "velocity_tracking_rms_mps": M.tracking_rms(v_body, v_cmd),
        "yaw_rate_tracking_rms_radps": M.tracking_rms(yaw_rate, yaw_cmd),
        "roll_rms_rad": tilt["roll_rms"],
        "pitch_rms_rad": tilt["pitch_rms"],
        "roll_max_abs_rad": tilt["roll_max_abs"],
        "pitch_max_abs_rad": tilt["pitch_max_abs"],
        "height_variance_m2": base[s, :, 2].var(axis=0),
    }


def only_standing(values: dict[str, np.ndarray], ok: np.ndarray) -> dict[str, np.ndarray]:
    """The rates (`RATES`) 0 for the robots that fell (not ``ok``), every other metric NaN for
    them: the summaries are over the robots that walked on."""
    return {k: (v * ok if k in RATES else np.where(ok, v, np.nan)) for k, v in values.items()}


def scenario_metrics(
    ctrl: walking.WalkingController,
    series: WalkSeries,
    command: np.ndarray,
    mass: np.ndarray,
    gravity: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """The battery's metrics, one value per robot, from one scenario's series.

    Args:
      ctrl: the controller (its robot, gait cycle). series: NumPy `WalkSeries` (ticks, robots).
      command: (ticks, 3) commanded (vx, vy, yaw_rate). mass: (robots,) each robot's true mass.
      gravity: (robots, 3) each robot's gravity (`PhysicsVariation.gravity`), None for -g z. On a
        slope positions, speeds and tilt are the floor frame's and the stability margin projects
        the centre of mass and the feet along gravity (`metrics.project_along`).

    Returns:
      {metric: (robots,)} keyed as `METRIC_UNITS`. The first gait cycle is skipped. A robot that
      fell (`walk.fell`: `envs.task.fallen` at any tick, its height above the floor under it) or
      whose physics diverged has survival 0 and NaN for every other metric (`only_standing`).
    """
    robot = ctrl.robot
    dt = robot.sim.ctrl_dt
    skip = int(round(ctrl.gait.cycle_time / dt))
    down, pose = pose_metrics(ctrl, series.base, command, skip)
    ok = ~(down | series.diverged.any(axis=0))
    s = slice(skip, None)
    speed = pose["speed_mps"]
    act = robot.actuator
    p_mech = M.mechanical_power(series.motor_torque[s], series.motor_velocity[s]).mean(axis=0)
    p_el = actuator.power_drawn(series.motor_current[s], series.motor_velocity[s], act).mean(axis=0)
    swing = M.swing_tracking_error(series.joint_error[s], series.stance_weight[s])
    every = slice(skip, None, 5)  # the support polygon every 20 ms
    g = np.array([0.0, 0.0, -1.0]) if gravity is None else np.asarray(gravity)[None, :]
    margin = M.static_stability_margin(
        M.project_along(series.com[every], g),
        M.project_along(series.feet[every], g[..., None, :]),
        series.foot_contact[every],
    )
    out = {
        **pose,
        "power_mechanical_w": p_mech,
        "power_electrical_w": p_el,
        "cot_mechanical": actuator.cost_of_transport(p_mech, mass, speed),
        "cot_electrical": actuator.cost_of_transport(p_el, mass, speed),
        "swing_tracking_error_rad": swing.mean(axis=-1),
        **{f"swing_tracking_error_j{j + 1}_rad": swing[:, j] for j in range(3)},
        "foot_slip_mps": M.foot_slip_speed(series.feet[s, :, :, :2], series.foot_contact[s], dt),
        "stability_margin_min_m": np.where(np.isnan(margin), np.inf, margin).min(axis=0),
        "stability_margin_mean_m": np.nanmean(margin, axis=0),
        "statically_stable_fraction": np.mean(margin > 0, axis=0),
        "peak_current_fraction": M.peak_fraction(series.motor_current[s], act.current_limit),
        "peak_spring_deflection_fraction": M.peak_fraction(
            series.spring_deflection[s], TaskParams().spring_deflection_limit
        ),
        "saturated_fraction": series.saturated[s].any(axis=-1).mean(axis=0),
    }
    return only_standing({k: out[k] for k in METRIC_UNITS}, ok)


def summarize_metrics(values: dict[str, np.ndarray]) -> dict[str, dict[str, float | int]]:
    """{metric: {mean, std, n}} of per-robot metrics (`metrics.summarize`), the rates (survival,
    mobility) with their 95 % Wilson intervals (`metrics.summarize_survival`)."""
    return {k: (M.summarize_survival(v) if k in RATES else M.summarize(v)) for k, v in values.items()}


# --- running -------------------------------------------------------------------------------------
class ScenarioResult(NamedTuple):
    """What the report needs of one scenario: the summaries, and its series and pushes (ticks,
    robots, 3) when kept for plots (`KEEP_SERIES`)."""

    scenario: Scenario
    summary: dict[str, dict[str, float | int]]
    series: WalkSeries | None
    force: np.ndarray | None = None


KEEP_SERIES = ("nominal", "push", "heading_change", TWIN)


def run_group(
    ctrl: walking.WalkingController,
    group: list[Scenario],
    size: BatterySize,
    seed: int,
    log: Callable[[str], None] = lambda _: None,
    policy: ResidualPolicy | None = None,
    engine: str = "mjx",
) -> dict[str, ScenarioResult]:
    """Runs scenarios that share one floor in one batch (one compiled program); `policy`: a
    residual policy on top of `ctrl` (`eval.walk.closed_loop_scan`); `engine`: the simulator's
    (`sim.HexapodSim`)."""
    terrain, name = group[0].terrain, group[0].group
    if any(s.group != name for s in group):
        raise ValueError("run_group: every scenario of a group must share its terrain and controller")
    robot = ctrl.robot if terrain == "flat" else ctrl.robot.replace(terrain=TERRAINS[terrain])
    joint = dataclasses.replace(ctrl.joint, feedforward=ctrl.joint.feedforward and group[0].feedforward)
    ctrl = dataclasses.replace(ctrl, robot=robot, joint=joint)
    sim = HexapodSim(robot, engine=engine)
    n, seconds = size.tier(group[0].tier)
    dt = robot.sim.ctrl_dt
    ticks = int(round(seconds / dt))
    poses = initial_poses(sim, n * len(group), seed)
    headings = np.asarray(yaw_from_quat(poses[:, 3:7]))  # the slopes are set from them
    per_scenario = [
        scenario_variations(sim, s, headings[i * n : (i + 1) * n], seed + i) for i, s in enumerate(group)
    ]
    variation = jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *per_scenario)
    force = np.concatenate(
        [push_forces(s, ticks, n, dt, ctrl.gait.cycle_time, seed + i) for i, s in enumerate(group)], axis=1
    )
    start = time.perf_counter()
    _, series = walk_rollouts(
        ctrl,
        [list(s.segments) for s in group],
        seconds,
        n,
        seed,
        sim,
        variation=variation,
        force=force if force.any() else None,
        policy=policy,
        poses=poses,
    )
    log(
        f"{name}: {', '.join(s.name for s in group) if len(group) < 3 else f'{len(group)} scenarios'} "
        f"x {n} robots x {seconds:g} s in {time.perf_counter() - start:.1f} s"
    )
    mass = np.asarray(variation.body_mass).sum(axis=-1)
    gravity = np.asarray(variation.gravity)
    out = {}
    for i, s in enumerate(group):
        rows = slice(i * n, (i + 1) * n)
        part = jax.tree_util.tree_map(lambda x, rows=rows: x[:, rows], series)
        command = np.asarray(command_schedule(ctrl, list(s.segments), ticks).velocity)
        values = scenario_metrics(ctrl, part, command, mass[rows], gravity[rows])
        summary = summarize_metrics(values)
        keep = s.name in KEEP_SERIES
        forces = force[:, i * n : (i + 1) * n] if keep else None
        out[s.name] = ScenarioResult(s, summary, part if keep else None, forces)
    return out


def twin_poses(sim: HexapodSim, group: list[Scenario], size: BatterySize, seed: int) -> np.ndarray:
    """The start poses of the sim-to-sim twin's robots in the flat batch (robots, nq)."""
    index = [s.name for s in group].index(TWIN)
    poses = np.asarray(initial_poses(sim, size.robots * len(group), seed))
    return poses[index * size.robots : (index + 1) * size.robots]


def run_battery(
    ctrl: walking.WalkingController,
    size: BatterySize,
    seed: int = SEED,
    log: Callable[[str], None] = lambda _: None,
    policy: ResidualPolicy | None = None,
    engine: str = "mjx",
) -> tuple[dict[str, ScenarioResult], dict[str, Any]]:
    """Every scenario of `scenarios(size)` for one controller (with a residual `policy` on top,
    or None), grouped by floor, plus the C MuJoCo sim-to-sim walk; returns {scenario: result}
    and the timings (s) of each part."""
    from hexapod_mjx.eval import sim2sim

    timings: dict[str, Any] = {}
    groups: dict[str, list[Scenario]] = {}
    for s in scenarios(size):
        groups.setdefault(s.group, []).append(s)
    results: dict[str, ScenarioResult] = {}
    # the sim-to-sim twin is MJX's walk whatever engine runs the battery: on another engine it
    # runs alone, on MJX, and its start poses are those of that one-scenario group
    twin_group = [s for s in groups["flat"] if s.name == TWIN]
    if engine != "mjx":
        groups["flat"] = [s for s in groups["flat"] if s.name != TWIN]
        start = time.perf_counter()
        results.update(run_group(ctrl, twin_group, size, seed, log, policy, engine="mjx"))
        timings["twin_mjx_s"] = time.perf_counter() - start
    else:
        twin_group = groups["flat"]
    for name, group in groups.items():
        start = time.perf_counter()
        # the hard tier in batches of at most HARD_BATCH robots (their series are held at once),
        # one after another on the same compiled program
        per = len(group) if group[0].tier == "standard" else max(1, HARD_BATCH // size.hard_robots)
        batches = [group[i : i + per] for i in range(0, len(group), per)]
        for batch in batches:
            results.update(run_group(ctrl, batch, size, seed, log, policy, engine))
        timings[f"group_{name}_s"] = time.perf_counter() - start
    start = time.perf_counter()
    twin = next(s for s in twin_group if s.name == TWIN).segments
    poses = twin_poses(HexapodSim(ctrl.robot), twin_group, size, seed)[: size.sim_to_sim_robots]
    series = sim2sim.c_mujoco_walk(ctrl, list(twin), size.seconds, poses, policy)
    ticks = series.base.shape[0]
    command = np.asarray(command_schedule(ctrl, list(twin), ticks).velocity)
    mass = np.full(len(poses), ctrl.robot.total_mass)
    values = scenario_metrics(ctrl, series, command, mass)
    c_scenario = Scenario(
        "sim_to_sim_c",
        "flat, nominal command, noise-free sensors: C MuJoCo and the NumPy controller from the "
        "MJX twin's start poses",
        twin,
        noise=False,
    )
    timings["sim_to_sim_c_s"] = time.perf_counter() - start
    log(f"sim-to-sim: C MuJoCo {len(poses)} robots x {size.seconds:g} s in {timings['sim_to_sim_c_s']:.1f} s")
    ordered = {s.name: results[s.name] for s in scenarios(size)}  # the battery's order, the twin too
    ordered["sim_to_sim_c"] = ScenarioResult(c_scenario, summarize_metrics(values), series)
    return ordered, timings
