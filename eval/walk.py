"""Closed-loop walking rollouts of the thesis controller in MJX, and their metrics (Figs. 7.7-7.8).

`walk_rollout` runs a batch of robots from randomized initial conditions under
`controllers.walking` for a command schedule, in one jitted `lax.scan`, and returns the
metrics the thesis reports (speed, roll and pitch, falls) with the time series for plots and for
the evaluation battery's metrics (`hexapod_mjx.eval.metrics`, `hexapod_mjx.eval.battery`):
foot positions and contacts, motor currents, velocities and torques, spring deflections.
Optional per-robot physics (`PhysicsVariation`) and per-tick pushes on the torso. With
``split`` the robots are split over the processes of a run (`hexapod_mjx.scaleout`,
`split_robots`): each process walks its share of the same robots and the series is gathered.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hexapod_mjx import actuator, scaleout
from hexapod_mjx.controllers import gait, residual, walking
from hexapod_mjx.envs import closed_loop
from hexapod_mjx.envs.randomize import random_pose
from hexapod_mjx.envs.task import TaskParams, fallen
from hexapod_mjx.eval import metrics as M
from hexapod_mjx.model import build_model, ground_height
from hexapod_mjx.params import HexapodParams, PoseParams, register_pytrees
from hexapod_mjx.sim import HexapodSim, PhysicsVariation, cast_floats, roll_pitch_from_quat, yaw_from_quat

register_pytrees()  # `closed_loop_scan` passes the controller to its jitted loop as a pytree


@dataclasses.dataclass(frozen=True)
class Segment:
    """A piece of the command schedule: from `start` seconds on, walk with this command."""

    start: float
    vx: float = 0.0
    vy: float = 0.0
    yaw_rate: float = 0.0
    pattern: str | None = None


class WalkSeries(NamedTuple):
    """Per-tick time series, (ticks, batch, ...), each recorded at the end of the tick."""

    base: Any  # torso position and quaternion (7,)
    joint_error: Any  # q_ref - q, dynamic angles (18,)
    height_estimate: Any  # ()
    saturated: Any  # (18,) a current limit bound the joint's command (bool)
    base_velocity: Any  # (6,) free-joint velocity: world linear (3), body-frame angular (3)
    joints: Any  # (nq - 7,) the rest of qpos (link and rotor angles): enough to render the robot
    com: Any  # (3,) centre of mass of the whole robot, world frame
    feet: Any  # (6, 3) foot centres, world frame
    foot_contact: Any  # (6,) true foot-ground contact (bool, `HexapodSim.foot_contact`)
    stance_weight: Any  # (6,) the gait's stance weight (1 stance, 0 swing)
    motor_current: Any  # (18,) current that flowed (A)
    motor_velocity: Any  # (18,) phi', joint side (rad/s)
    motor_torque: Any  # (18,) joint-side motor torque (N m)
    spring_deflection: Any  # (18,) q_sea - phi (rad)
    diverged: Any  # () the physics went non-finite (state frozen since, `SimState.diverged`)


class ResidualPolicy(NamedTuple):
    """A trained residual policy in the loop: its operation chain (`runtime.policy`, the exported
    ONNX graph with the normalizer) and its `residual.ResidualScales` (the action scales it was
    trained with, m and A, and the share of its residual applied: the metadata's
    ``residual_gain``, `residual.sanitize_action`)."""

    ops: list
    scales: residual.ResidualScales = residual.DEFAULT_SCALES


def zero_policy(policy: ResidualPolicy) -> ResidualPolicy:
    """`policy` with its output layer (the last MatMul and the Add after it) zeroed: the same
    architecture, whose action is exactly 0 for any observation when what follows maps 0 to 0
    (tanh, ELU, ReLU, identity; checked)."""
    ops = list(policy.ops)
    last = max(i for i, op in enumerate(ops) if op.kind == "MatMul")
    tail = [op.kind for op in ops[last + 1 :]]
    if any(kind not in ("Add", "Tanh", "Elu", "Relu", "Identity") for kind in tail):
        raise ValueError(
            f"zero_policy: operations {tail} after the output layer; allowed: Add and activations"
        )
    zeroed = [
        op._replace(constant=np.zeros_like(op.constant)) if i >= last and op.kind in ("MatMul", "Add") else op
        for i, op in enumerate(ops)
    ]
    return policy._replace(ops=zeroed)


def policy_step(
    policy: ResidualPolicy,
    joint: Any,
    motor: Any,
    gyro: Any,
    roll_pitch: Any,
    memory: tuple[Any, Any, Any],
    phase: Any,
    command: Any,
    home: tuple[Any, Any],
    dt: float,
    xp: Any,
) -> tuple[walking.Residual, tuple[Any, Any, Any]]:
    """One robot's residual for this tick and the policy's new memory, in namespace `xp` (the
    MJX rollouts vmap it, the C MuJoCo walk calls it with NumPy).

    The policy sees what the residual task's actor sees (`residual.sensed_observation`): encoder
    angles relative to the `home` (joint, motor) pose, their finite-difference rates against the
    last tick's readings, gyro, roll and pitch, the gait `phase`, the `command` (vx, vy, yaw rate)
    and its last action; `memory` = (last joint, last motor readings, last action). Its action
    (float32, as trained) is clipped to [-1, 1], scaled by the policy's gain (``scales.gain``) and by
    `residual.residual_from_action`:
    `residual.policy_correction`, as the runtime does.
    """
    from hexapod_mjx.runtime.policy import apply_ops

    prev_joint, prev_motor, last = memory
    correction, action, _ = residual.policy_correction(
        lambda obs: apply_ops(policy.ops, obs.astype(xp.float32), xp).astype(joint.dtype),
        joint=joint,
        motor=motor,
        gyro=gyro,
        roll_pitch=roll_pitch,
        previous_joint=prev_joint,
        previous_motor=prev_motor,
        home_joint=xp.asarray(home[0], joint.dtype),
        home_motor=xp.asarray(home[1], motor.dtype),
        dt=dt,
        gait_phase=phase,
        command=command,
        last_action=last,
        fade=1.0,
        foot_offset_scale=policy.scales.foot_offset,
        current_scale=policy.scales.current,
        residual_gain=policy.scales.gain,
        gate_tilt=policy.scales.gate_tilt,
        gate_rate=policy.scales.gate_rate,
        xp=xp,
    )
    return correction, (joint, motor, action)


def command_schedule(
    ctrl: walking.WalkingController, segments: list[Segment], ticks: int
) -> gait.GaitCommand:
    """The per-tick gait command arrays (ticks, ...) of a schedule of segments."""
    dt = ctrl.robot.sim.ctrl_dt
    t = np.arange(ticks) * dt
    starts = np.array([s.start for s in segments])
    if starts[0] > 0 or np.any(np.diff(starts) <= 0):
        raise ValueError("segments: start times must begin at 0 s and increase")
    index = np.searchsorted(starts, t, side="right") - 1
    commands = [gait.gait_command(ctrl.gait, s.vx, s.vy, s.yaw_rate, s.pattern) for s in segments]
    return gait.GaitCommand(
        *(np.stack([getattr(commands[i], f) for i in index]) for f in gait.GaitCommand._fields)
    )


def walk_rollouts(
    ctrl: walking.WalkingController,
    schedules: list[list[Segment]],
    seconds: float,
    batch: int,
    seed: int = 0,
    sim: HexapodSim | None = None,
    variation: PhysicsVariation | None = None,
    force: Any = None,
    policy: ResidualPolicy | None = None,
    progress: Callable[[float], None] | None = None,
    split: bool = False,
    poses: Any = None,
) -> tuple[list[dict], WalkSeries]:
    """Runs `batch` robots per command schedule, all schedules in one batch of
    ``batch * len(schedules)``; returns the metrics of each schedule and the whole series
    (robots of schedule i at ``i * batch : (i + 1) * batch``). See `walk_metrics` for the keys.

    Args:
      variation: the robots' `PhysicsVariation` with leading axis ``batch * len(schedules)``
        (payload, parameter shifts), or None for the nominal model.
      force: (ticks, batch * len(schedules), 3) horizontal pushes on the torso, N, or None.
      policy: a residual policy on top of `ctrl` (`closed_loop_scan`), or None.
      progress: called with the seconds simulated so far (`closed_loop_scan`), or None. With
        `split`, pass a callable on every process (None selects another program).
      split: in a run of several processes (`scaleout`), each walks its share of the robots
        (`split_robots`) and every process gets the whole series; every process must call it.
        The robots are the one-process batch's: the whole batch's start states are computed
        on every process and each takes its rows.
      poses: the start poses (batch * len(schedules), nq), or None for
        ``initial_poses(sim, batch * len(schedules), seed)`` (a caller that needs them, as the
        battery does for its slopes, computes them once and passes them).
    """
    if not schedules:
        raise ValueError("schedules: allowed: a non-empty list of segment lists")
    sim = sim or HexapodSim(ctrl.robot)
    ticks = int(round(seconds / ctrl.robot.sim.ctrl_dt))
    per = [command_schedule(ctrl, segments, ticks) for segments in schedules]
    commands = jax.tree_util.tree_map(
        lambda *c: jnp.asarray(np.concatenate([np.repeat(x[:, None], batch, axis=1) for x in c], axis=1)),
        *per,
    )
    total = batch * len(schedules)
    if force is not None and np.shape(force) != (ticks, total, 3):
        raise ValueError(
            f"force shape {np.shape(force)}; expected (ticks, robots, 3) = ({ticks}, {total}, 3)"
        )
    rng = jax.random.PRNGKey(seed)
    poses = initial_poses(sim, total, seed) if poses is None else poses
    state = sim.reset(rng, total, variation=variation, qpos=poses)
    # in the simulator's dtype, whatever x64 promotes: the closed loop returns it so (chunks feed it back)
    cstate = cast_floats(jax.vmap(lambda _: walking.init_walking(ctrl, jnp))(jnp.arange(total)), sim.dtype)
    force = None if force is None else jnp.asarray(force, sim.dtype)

    def walk(rows: np.ndarray | None) -> WalkSeries:
        def take(tree: Any, axis: int = 0) -> Any:
            if rows is None or tree is None:
                return tree
            return jax.tree_util.tree_map(lambda x: jnp.take(x, rows, axis=axis), tree)

        return closed_loop_scan(
            sim, ctrl, take(state), take(cstate), take(commands, 1), take(force, 1), policy, progress
        )

    if split and scaleout.place().world_size > 1:
        series = split_robots(walk, total)
    else:
        series = jax.tree_util.tree_map(np.asarray, walk(None))
    metrics = [
        walk_metrics(
            ctrl, segments, jax.tree_util.tree_map(lambda x, i=i: x[:, i * batch : (i + 1) * batch], series)
        )
        for i, segments in enumerate(schedules)
    ]
    return metrics, series


def split_robots(walk_share: Callable[[np.ndarray], WalkSeries], robots: int) -> WalkSeries:
    """The NumPy series (ticks, robots, ...) of a batch split over the processes of a run
    (`scaleout`): this process walks the robots `scaleout.share` gives it (a contiguous chunk,
    the last ones padded with robot ``robots - 1``), ``walk_share(indices)`` -> (ticks, share,
    ...), and the shares are all-gathered in robot order as raw bytes (bit for bit, any dtype:
    bool, float64). Every process of the run must call it; one process walks every robot."""
    rows = scaleout.share(robots)
    leaves, treedef = jax.tree_util.tree_flatten(walk_share(rows))
    per_robot = [np.ascontiguousarray(np.swapaxes(np.asarray(x), 0, 1)) for x in leaves]
    packed = np.concatenate([x.reshape(len(rows), -1).view(np.uint8) for x in per_robot], axis=1)
    whole = scaleout.gather_share(packed, robots)
    out, at = [], 0
    for x in per_robot:
        size = x[0].nbytes
        part = np.ascontiguousarray(whole[:, at : at + size]).view(x.dtype).reshape(robots, *x.shape[1:])
        out.append(np.swapaxes(part, 0, 1))
        at += size
    return jax.tree_util.tree_unflatten(treedef, out)


def initial_poses(sim: HexapodSim, robots: int, seed: int) -> jax.Array:
    """The start poses (robots, nq) of `walk_rollouts`: random heading, joints +-0.02 rad
    (`envs.randomize.random_pose`), one key per robot from `seed`."""
    keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), 1), robots)
    return jax.vmap(lambda k: random_pose(k, sim))(keys)


def walk_rollout(
    ctrl: walking.WalkingController,
    segments: list[Segment],
    seconds: float,
    batch: int,
    seed: int = 0,
    sim: HexapodSim | None = None,
    progress: Callable[[float], None] | None = None,
    split: bool = False,
) -> tuple[dict, WalkSeries]:
    """Runs the walking controller on one schedule; returns (metrics, series). `split`: the
    robots split over the processes of a run (`walk_rollouts`)."""
    metrics, series = walk_rollouts(
        ctrl, [segments], seconds, batch, seed, sim, progress=progress, split=split
    )
    return metrics[0], series


# Compiled closed loops by static structure (see `closed_loop_scan`), oldest first.
_PROGRAMS: dict[Any, Any] = {}
MAX_PROGRAMS = 8


def closed_loop_scan(
    sim: HexapodSim,
    ctrl: walking.WalkingController,
    state,
    cstate,
    commands,
    force: Any = None,
    policy: ResidualPolicy | None = None,
    progress: Callable[[float], None] | None = None,
) -> WalkSeries:
    """The controller in the loop with the simulator, one jitted `lax.scan` over the ticks.

    Args:
      sim: the simulator. ctrl: the controller (its fields may be JAX tracers).
      state: `SimState` (batch). cstate: batched `WalkingState`. commands: `GaitCommand` with
        leading axes (ticks, batch).
      force: optional (ticks, batch, 3) external force on the torso (N, world frame, through
        ``xfrc_applied`` at its centre of mass) held during each tick: pushes.
      policy: optional residual policy (`policy_step` every tick, its action added as in
        `envs.hexapod_env.HexapodEnv`).
      progress: optional; called with the seconds simulated so far: 0 once the program is
        compiled (ahead of time), then after every call of it. The ticks then run in calls of
        about a second each (`_progress_chunk`) of a program that also returns its final state,
        so XLA fuses it differently: the same ticks, equal to the single call to float32
        round-off (not bit for bit); the series comes back as NumPy arrays.

    Compiled once per structure: the controller is a pytree argument whose float parameters
    (gait, joint, body, contact and walking parameters and the robot's pose; the rest of the
    robot is static, `HexapodParams`) are traced, and so are the policy's weights, so
    controllers that differ only in their numbers (the thesis's and a tuned gait) and policies
    of one architecture share one program; the controller's treedef (the robot's model and
    terrain, the integer/string/bool settings), dtype, the policy's operation kinds and shapes
    and whether there are pushes select it (the last `MAX_PROGRAMS` are kept).
    """
    structure = None
    if policy is not None:
        kinds = tuple(
            (op.kind, None if op.constant is None else np.shape(op.constant), op.alpha) for op in policy.ops
        )
        structure = (kinds, policy.scales)
    # The standing pose only sets the model's home keyframe and reference pose, which MJX's float32
    # stepping does not see; the C engine steps in float64, where the constants MuJoCo derives
    # at the reference pose differ by round-off (1e-11) between poses, so its programs are per robot.
    model = sim.params if sim.engine.name == "mujoco" else dataclasses.replace(sim.params, pose=PoseParams())
    engine = (sim.engine.name, getattr(sim.engine, "threads", None))
    key = (
        model,
        engine,
        jnp.dtype(sim.dtype).name,
        jax.tree_util.tree_structure(ctrl),
        structure,
        force is None,
    )
    run = _PROGRAMS.get(key)
    if run is None:
        run = _closed_loop_program(sim, policy)
        while len(_PROGRAMS) >= MAX_PROGRAMS:
            _PROGRAMS.pop(next(iter(_PROGRAMS)))
        _PROGRAMS[key] = run
    weights = None if policy is None else [op.constant for op in policy.ops]
    home = (sim.home_qpos[sim.link_qpos], sim.home_qpos[sim.rotor_qpos])
    if progress is None:
        return run(ctrl, weights, home, state, cstate, None, commands, force)
    ticks = commands.velocity.shape[0]
    chunk = _progress_chunk(ticks, int(round(1.0 / ctrl.robot.sim.ctrl_dt)))
    part = lambda tree, k: jax.tree_util.tree_map(lambda x: x[k * chunk : (k + 1) * chunk], tree)  # noqa: E731
    programs: dict[bool, Any] = {}  # compiled ahead, by whether the policy's memory is an input yet
    parts, memory = [], None
    for k in range(ticks // chunk):
        args = (ctrl, weights, home, state, cstate, memory, part(commands, k), part(force, k))
        if (memory is None) not in programs:
            programs[memory is None] = run.lower(*args, with_carry=True).compile()
            if k == 0:
                progress(0.0)
        (state, cstate, memory), series = programs[memory is None](*args)
        parts.append(jax.tree_util.tree_map(np.asarray, series))
        progress((k + 1) * chunk * ctrl.robot.sim.ctrl_dt)
    return jax.tree_util.tree_map(lambda *x: np.concatenate(x), *parts)


def _closed_loop_program(sim: HexapodSim, policy_template):
    """The jitted closed loop of `closed_loop_scan` for policies shaped like `policy_template`
    (None: no policy): `envs.closed_loop.closed_loop_rollout` per robot, vmapped over the batch,
    recording the `WalkSeries`; each controller structure is its own trace of it."""

    def record(acc, tick: closed_loop.Tick):
        data, state, info = tick.state.data, tick.state, tick.info
        return acc, WalkSeries(
            base=data.qpos[:7],
            joint_error=(info.q_ref - info.q).reshape(18),
            height_estimate=info.height,
            saturated=state.readings.current_saturated | state.diverged,
            base_velocity=data.qvel[:6],
            joints=data.qpos[7:],
            com=sim.torso_subtree_com(data),
            feet=sim.foot_positions(data),
            foot_contact=sim.foot_contact(data),
            stance_weight=info.stance_weight,
            motor_current=state.readings.motor_current,
            motor_velocity=data.qvel[sim.rotor_dof],
            motor_torque=sim.motor_torque(data),
            spring_deflection=sim.spring_deflection(state),
            diverged=state.diverged,
        )

    @functools.partial(jax.jit, static_argnames="with_carry")
    def run(ctrl, weights, home, state, cstate, memory, commands, force, with_carry=False):
        dt = ctrl.robot.sim.ctrl_dt  # static: the robot's timing is treedef data
        policy = None
        if policy_template is not None:
            ops = [op._replace(constant=w) for op, w in zip(policy_template.ops, weights, strict=True)]
            template = policy_template._replace(ops=ops)

            def policy(r, memory, phase, command):
                return policy_step(
                    template,
                    r.joint_angle,
                    r.motor_angle,
                    r.gyro,
                    r.roll_pitch,
                    memory,
                    phase,
                    command,
                    home,
                    dt,
                    jnp,
                )

            if memory is None:  # the first tick: the readings before, action 0
                r = state.readings
                actions = jnp.zeros((r.joint_angle.shape[0], 2 * r.joint_angle.shape[1]), sim.dtype)
                memory = (r.joint_angle, r.motor_angle, actions)

        def one_robot(state, cstate, memory, commands, force):
            (state, cstate, memory, _), series = closed_loop.closed_loop_rollout(
                sim, ctrl, state, cstate, commands, record, pushes=force, policy=policy, memory=memory
            )
            return (state, cstate, memory), series

        carry, series = jax.vmap(one_robot, in_axes=(0, 0, 0, 1, 1), out_axes=(0, 1))(
            state, cstate, memory, commands, force
        )
        return (carry, series) if with_carry else series

    return run


def _progress_chunk(ticks: int, per_second: int) -> int:
    """Ticks per call when progress is reported: a divisor of `ticks` between half a second and
    two seconds of ticks (every call then runs the one compiled program), else all of them."""
    for chunk in sorted(
        range(max(1, per_second // 2), 2 * per_second + 1), key=lambda c: abs(c - per_second)
    ):
        if ticks % chunk == 0:
            return chunk
    return ticks


def fell(robot: HexapodParams, base: np.ndarray, roll_pitch: np.ndarray) -> np.ndarray:
    """Robots (robots,) that fell at any tick: `hexapod_mjx.envs.task.fallen` (the environments'
    termination) of the torso's height above the floor under it (`model.ground_height`: on a
    height field or steps, world z less the ground's; on the plane, world z) and its roll/pitch;
    base (ticks, robots, 7) torso poses, roll_pitch (ticks, robots, 2)."""
    height = base[..., 2]
    if robot.terrain.kind != "flat":
        height = height - ground_height(build_model(robot), base[..., :2])
    return fallen(height, roll_pitch, robot.pose.standing_height, TaskParams(), xp=np).any(axis=0)


def walk_metrics(ctrl: walking.WalkingController, segments: list[Segment], series: WalkSeries) -> dict:
    """Speed, roll/pitch statistics after the first gait cycle, yaw rate and falls.

    ``speed_mps`` is the straight-line distance over the time after the first cycle;
    ``velocity_body_mps`` the mean (vx, vy) in the robot's own, yawing frame (the commanded
    direction), both over the robots that did not fall; roll and pitch RMS pool the time series
    of those robots. A robot has fallen when `hexapod_mjx.envs.task.fallen` (the environments'
    termination) held at any tick, its height taken above the floor under it (`fell`).
    """
    dt = ctrl.robot.sim.ctrl_dt
    skip = int(round(ctrl.gait.cycle_time / dt))
    base = series.base
    roll_pitch = np.asarray(roll_pitch_from_quat(base[..., 3:7], xp=np))
    falls = fell(ctrl.robot, base, roll_pitch)
    ok = ~falls
    yaw = np.unwrap(yaw_from_quat(base[..., 3:7], xp=np), axis=0)
    duration = (base.shape[0] - skip - 1) * dt
    speed = M.average_speed(base[skip:, :, :2], dt)
    yaw_rate = (yaw[-1] - yaw[skip]) / duration
    # Mean velocity in the (yawing) body frame: the walking direction the command asked for.
    v_body = M.body_velocity(base[skip:, :, :2], yaw[skip:], dt).mean(axis=0)  # (batch, 2)
    tilt = M.tilt_statistics(roll_pitch[skip:, ok] if ok.any() else roll_pitch[skip:])
    return {
        "batch": int(base.shape[1]),
        "seconds": float(base.shape[0] * dt),
        "dtype": str(base.dtype),
        "falls": int(falls.sum()),
        "speed_mps": float(speed[ok].mean()) if ok.any() else 0.0,
        "speed_min_mps": float(speed[ok].min()) if ok.any() else 0.0,
        "yaw_rate_radps": float(yaw_rate[ok].mean()) if ok.any() else 0.0,
        "velocity_body_mps": [float(v) for v in v_body[ok].mean(axis=0)] if ok.any() else [0.0, 0.0],
        "roll_max_abs": float(tilt["roll_max_abs"].max()),
        "pitch_max_abs": float(tilt["pitch_max_abs"].max()),
        "roll_rms": float(np.sqrt(np.mean(tilt["roll_rms"] ** 2))),
        "pitch_rms": float(np.sqrt(np.mean(tilt["pitch_rms"] ** 2))),
        "height_mean": float(base[skip:, ok, 2].mean()) if ok.any() else 0.0,
        "joint_error_mae": float(np.abs(series.joint_error[skip:, ok]).mean()) if ok.any() else float("nan"),
        "saturated_fraction": float(series.saturated[skip:].any(axis=-1).mean()),
        "cost_of_transport": _cost_of_transport(ctrl, series, skip, speed, ok),
        "segments": [dataclasses.asdict(s) for s in segments],
    }


def _cost_of_transport(ctrl: walking.WalkingController, series: WalkSeries, skip: int, speed, ok) -> float:
    """Electrical cost of transport after the first cycle, mean over the robots that did not fall:
    mean electrical power drawn by the 18 motors (`actuator.power_drawn`, copper loss included)
    over m g v, with v the robot's straight-line speed."""
    if not ok.any():
        return float("nan")
    power = actuator.power_drawn(
        series.motor_current[skip:, ok], series.motor_velocity[skip:, ok], ctrl.robot.actuator
    )
    cot = actuator.cost_of_transport(power.mean(axis=0), ctrl.robot.total_mass, speed[ok])
    finite = np.isfinite(cot)
    return float(cot[finite].mean()) if finite.any() else float("nan")  # NaN: robots that stood
