"""The functional hexapod environment with Brax's interface: `reset(rng) -> State`, `step(State,
action) -> State`, one robot per call (batch with `jax.vmap` or brax.envs.wrappers.training).

Each control step (``ctrl_dt`` = 4 ms): validate the action, resample the command when due,
apply or end a push (``xfrc_applied`` on the torso; its magnitude is uniform in
[0, ``push_force``] times ``info["push_scale"]``, 1 after `reset`, which a curriculum may lower
without recompiling: `rsl_rl_env.RslRlVecEnv.push_scale`), run the controller, step `HexapodSim` with
its motor currents, then observe (`task.observations`), score (`task.reward_terms` times
`RewardScales`, every scaled term logged in ``metrics``) and check the fall (`done`; the time
limit is truncation, added by the wrappers: Brax's EpisodeWrapper, the gymnasium and rsl-rl
front ends). Domain randomization (`randomize.sample_variation`) is drawn in every `reset`.

Tasks (`TaskParams.task`):

* ``residual`` (36 actions in [-1, 1]): the thesis walking controller runs as the base and the
  action adds a `walking.Residual`: foot-target offsets (18, times ``foot_offset_scale``) and
  motor currents (18, times ``current_scale``). A zero action reproduces the base controller
  exactly (tests/test_envs.py). With a gate (`TaskParams.gate_tilt`, ``gate_rate``) the action
  applied, scored and observed as the last action is the policy's times
  `residual.disturbance_gate` of the sensed gyro and roll/pitch it observed, as the runtime
  applies it (`residual.policy_correction`).
* ``plain`` (18 actions): joint reference offsets from the home pose (times ``joint_scale``),
  tracked by the thesis joint controllers (Table 7.1); no gait or body control.

Action handling (documented, flagged, never silent; `residual.sanitize_action`'s ``train``
mode): a non-finite action element is replaced by 0 and flagged in
``metrics["action_nonfinite"]``; elements outside [-1, 1] are clipped and flagged in
``metrics["action_clipped"]`` (per robot, this step). The gymnasium front end refuses such
actions with an error instead (``gym`` mode), and a deployment clips them (``deploy``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from hexapod_mjx import actuator, kinematics
from hexapod_mjx import constants as C
from hexapod_mjx.controllers import gait, joint_control, residual, walking
from hexapod_mjx.envs import closed_loop, randomize, task
from hexapod_mjx.params import TerrainParams
from hexapod_mjx.sim import HexapodSim, cast_floats, roll_pitch_from_quat, yaw_from_quat

FLAG_METRICS = ("action_nonfinite", "action_clipped")
# Physical quantities logged in ``metrics`` besides the reward terms: body-frame horizontal speed
# (m/s), mechanical motor power sum |tau phi'| (W), the electrical power drawn (W,
# `actuator.power_drawn`: the reward's electrical_power term, the cost of transport's numerator),
# and the command tracking errors the reward's tracking terms see: |v_xy - v_cmd| in the body
# frame (m/s) and |yaw rate - yaw rate command| (rad/s, world frame); and the share of the
# action applied (`residual.disturbance_gate`; 1 without a gate).
QUANTITY_METRICS = (
    "speed",
    "power_w",
    "electrical_power_w",
    "velocity_tracking_error_mps",
    "yaw_rate_tracking_error_radps",
    "residual_gate",
)


class HexapodEnv(Env):
    """The SEA hexapod locomotion task (see the module docstring).

    Args:
      task_params: the task (`task.TaskParams`).
      ctrl: the thesis controller (its `robot` is the simulated robot; the residual base).
      randomization: per-reset ranges (`randomize.RandomizationParams`), used when
        ``task_params.randomize``.
      terrain: replaces ``ctrl.robot.terrain`` (flat, heightfield, steps), or None.
      dtype: jnp.float32 (default) or jnp.float64.
      engine: the physics engine, ``"mjx"`` (default) or ``"mujoco"`` (`sim.HexapodSim`).
      threads: the ``"mujoco"`` engine's worker threads (default: this process's cores).
    """

    def __init__(
        self,
        task_params: task.TaskParams | None = None,
        ctrl: walking.WalkingController | None = None,
        randomization: randomize.RandomizationParams | None = None,
        terrain: TerrainParams | None = None,
        dtype: Any = jnp.float32,
        engine: str = "mjx",
        threads: int | None = None,
    ):
        self.task = task_params or task.TaskParams()
        ctrl = ctrl or walking.WalkingController()
        if terrain is not None:
            ctrl = dataclasses.replace(ctrl, robot=ctrl.robot.replace(terrain=terrain))
        self.ctrl = ctrl
        self.randomization = randomization or randomize.RandomizationParams()
        self.sim = HexapodSim(ctrl.robot, dtype, engine, threads)
        self.dtype = self.sim.dtype
        robot = ctrl.robot
        self.dt = robot.sim.ctrl_dt
        self.standing_height = robot.pose.standing_height
        self.foot_geoms = self.sim.foot_geoms
        self.home_joint = np.asarray(self.sim.home_qpos[self.sim.link_qpos])
        self.home_motor = np.asarray(self.sim.home_qpos[self.sim.rotor_qpos])
        leg = robot.leg
        self.joint_range = np.tile(np.array([leg.theta1_range, leg.theta2_range, leg.theta3_range]), (6, 1))
        self.home_dynamic = np.tile(robot.home_dynamic_angles(), C.NUM_LEGS)
        obs = jax.eval_shape(self.reset, jax.random.PRNGKey(0)).obs
        self._observation_size = {k: v.shape for k, v in obs.items()}

    # --- Brax Env interface ----------------------------------------------------------------------
    @property
    def observation_size(self) -> dict[str, tuple[int, ...]]:
        return self._observation_size

    @property
    def action_size(self) -> int:
        return self.task.action_size

    @property
    def backend(self) -> str:
        return self.sim.engine.name

    # --- reset -----------------------------------------------------------------------------------
    def reset(self, rng: jax.Array) -> State:
        """A new episode: fresh randomization, pose, command and push timer."""
        k_var, k_pose, k_sim, k_cmd, k_push, k_next = jax.random.split(rng, 6)
        t = self.task
        if t.randomize:
            variation = randomize.sample_variation(k_var, self.sim, self.randomization)
        else:
            variation = self.sim.nominal_variation()
        qpos = randomize.random_pose(k_pose, self.sim, t.joint_noise)
        sim_state = self.sim.init_one(k_sim, variation, qpos)
        zeros_a = jnp.zeros((self.action_size,), self.dtype)
        r = sim_state.readings
        info = {
            "controller": walking.init_walking(self.ctrl, jnp),
            "command": task.sample_command(k_cmd, t, self.dtype),
            "command_time": jnp.asarray(t.command_seconds, self.dtype),
            "push_time": jax.random.uniform(k_push, (), self.dtype, *t.push_interval),
            "push_remaining": jnp.zeros((), self.dtype),
            "push_force": jnp.zeros((3,), self.dtype),
            "push_scale": jnp.ones((), self.dtype),
            "last_action": zeros_a,
            "prev_joint": r.joint_angle,
            "prev_motor": r.motor_angle,
            "prev_feet": self.sim.foot_positions(sim_state.data),
            "rng": k_next,
            "time": jnp.zeros((), self.dtype),
        }
        obs, _ = self._observe(sim_state, info, zeros_a)
        zero = jnp.zeros((), self.dtype)
        metrics = {name: zero for name in dataclasses.asdict(t.rewards)}
        metrics.update({name: zero for name in FLAG_METRICS})
        metrics.update({name: zero for name in QUANTITY_METRICS})
        state = State(pipeline_state=sim_state, obs=obs, reward=zero, done=zero, metrics=metrics, info=info)
        return cast_floats(state, self.dtype)

    # --- step ------------------------------------------------------------------------------------
    def step(self, state: State, action: jax.Array) -> State:
        """One control step of one robot; `action` (action_size,) in [-1, 1]."""
        if action.shape != (self.action_size,):
            raise ValueError(f"action shape {action.shape}; expected ({self.action_size},)")
        return self._transition(state, action)

    def step_base(self, state: State) -> State:
        """One step of the residual task's base alone: the thesis controller with no residual
        (the action channels do not exist; ``last_action`` stays zero). `step` with a zero
        action gives the same state bit for bit (tests/test_envs.py)."""
        if self.task.task != "residual":
            raise ValueError(f"step_base: TaskParams.task = {self.task.task!r}; allowed: 'residual'")
        return self._transition(state, jnp.zeros((self.action_size,), self.dtype))

    def _transition(self, state: State, action: jax.Array) -> State:
        t = self.task
        action, nonfinite, clipped = residual.sanitize_action(action.astype(self.dtype), "train", xp=jnp)
        gate = jnp.asarray(1.0, self.dtype)
        if t.gated:  # the share the sensed disturbance lets through, from the readings the policy saw
            sensed = state.obs["state"]
            gyro, roll_pitch = (sensed[residual.OBSERVATION_SLICES[n]] for n in ("gyro", "roll_pitch"))
            gate = residual.disturbance_gate(gyro, roll_pitch, t.gate_tilt, t.gate_rate, jnp)
            action = gate * action
        info = dict(state.info)
        rng, k_cmd, k_dir, k_mag, k_push = jax.random.split(info["rng"], 5)
        # command resampling
        due = info["command_time"] <= 0.0
        info["command"] = jnp.where(due, task.sample_command(k_cmd, t, self.dtype), info["command"])
        info["command_time"] = jnp.where(due, t.command_seconds, info["command_time"]) - self.dt
        # pushes: a horizontal force on the torso for push_seconds, every push_interval
        start = (info["push_time"] <= 0.0) & (t.push_force > 0.0)
        angle = jax.random.uniform(k_dir, (), self.dtype, 0.0, 2 * jnp.pi)
        magnitude = info["push_scale"] * jax.random.uniform(k_mag, (), self.dtype, 0.0, t.push_force)
        new_force = magnitude * jnp.stack([jnp.cos(angle), jnp.sin(angle), 0.0 * angle])
        info["push_force"] = jnp.where(start, new_force, info["push_force"])
        info["push_remaining"] = jnp.where(start, t.push_seconds, info["push_remaining"])
        next_push = jax.random.uniform(k_push, (), self.dtype, *t.push_interval)
        info["push_time"] = jnp.where(info["push_time"] <= 0.0, next_push, info["push_time"]) - self.dt
        pushing = info["push_remaining"] > 0.0
        force = jnp.where(pushing, info["push_force"], 0.0)
        info["push_remaining"] = info["push_remaining"] - self.dt
        # controller and physics: one tick of the closed loop, the push held on the torso
        control = self._control(info["command"], action)
        new_sim, controller, _, _ = closed_loop.closed_loop_tick(
            self.sim, state.pipeline_state, info["controller"], control, push=force
        )
        info["controller"] = controller
        # observe, score, terminate
        obs, quantities = self._observe(new_sim, {**info, "push_force": force}, action)
        r = new_sim.readings
        true_rp = quantities["roll_pitch"]
        is_fallen = task.fallen(quantities["height"], true_rp, self.standing_height, t) | new_sim.diverged
        rotor_velocity = new_sim.data.qvel[self.sim.rotor_dof]
        act = self.ctrl.robot.actuator
        electrical_power = actuator.power_drawn(r.motor_current, rotor_velocity, act, jnp)
        terms = task.reward_terms(
            t,
            velocity_body=quantities["velocity_body"],
            yaw_rate=quantities["yaw_rate"],
            command=info["command"],
            roll_pitch=true_rp,
            height=quantities["height"],
            standing_height=self.standing_height,
            electrical_power=electrical_power,
            action=action,
            last_action=state.info["last_action"],
            foot_velocity=quantities["foot_velocity"],
            foot_contact=quantities["foot_contact"],
            joint_angle=new_sim.data.qpos[self.sim.link_qpos],
            joint_range=jnp.asarray(self.joint_range, self.dtype),
            spring_deflection=self.sim.spring_deflection(new_sim),
            fallen=is_fallen,
        )
        reward, scaled = task.scaled_reward(terms, t.rewards)
        obs_finite = jnp.all(jnp.isfinite(obs["privileged_state"]))
        done = is_fallen | ~obs_finite
        obs = jax.tree_util.tree_map(lambda x: jnp.where(obs_finite, x, 0.0), obs)
        metrics = dict(state.metrics)
        metrics.update(scaled)
        metrics["action_nonfinite"] = nonfinite.astype(self.dtype)
        metrics["action_clipped"] = clipped.astype(self.dtype)
        metrics["speed"] = jnp.linalg.norm(quantities["velocity_body"])
        motor_torque = self.sim.motor_torque(new_sim.data)
        metrics["power_w"] = jnp.sum(jnp.abs(motor_torque * rotor_velocity))
        metrics["electrical_power_w"] = electrical_power
        metrics["velocity_tracking_error_mps"] = jnp.linalg.norm(
            quantities["velocity_body"] - info["command"][:2]
        )
        metrics["yaw_rate_tracking_error_radps"] = jnp.abs(quantities["yaw_rate"] - info["command"][2])
        metrics["residual_gate"] = gate
        info.update(
            last_action=action,
            prev_joint=r.joint_angle,
            prev_motor=r.motor_angle,
            prev_feet=self.sim.foot_positions(new_sim.data),
            rng=rng,
            time=info["time"] + self.dt,
        )
        new = state.replace(
            pipeline_state=new_sim,
            obs=obs,
            reward=jnp.where(obs_finite, reward, 0.0),
            done=done.astype(self.dtype),
            metrics=metrics,
            info=info,
        )
        return cast_floats(new, self.dtype)

    # --- pieces ----------------------------------------------------------------------------------
    def _control(self, command, action) -> closed_loop.Control:
        """The task's controller for this tick and action, as the closed loop runs it: the
        walking controller with the action's residual (residual task; `step_base`'s zero action
        adds nothing), or joint references from the action (plain task)."""
        robot = self.ctrl.robot
        gait_cmd = gait.gait_command(self.ctrl.gait, command[0], command[1], command[2], xp=jnp)
        if self.task.task == "residual":
            correction = residual.residual_from_action(
                action, self.task.foot_offset_scale, self.task.current_scale
            )
            return closed_loop.walking_control(self.ctrl, gait_cmd, correction)

        def plain(controller, r):
            q_ref = jnp.asarray(self.home_dynamic, self.dtype) + self.task.joint_scale * action
            q = kinematics.dynamic_angles(r.joint_angle.reshape(C.NUM_LEGS, 3), jnp).reshape(-1)
            zeros = jnp.zeros_like(q_ref)
            joint_state, current = joint_control.joint_control_step(
                controller.joint, q_ref, q, zeros, zeros, self.ctrl.joint, self.dt, jnp, act=robot.actuator
            )
            gait_state = gait.gait_step(controller.gait, gait_cmd, self.ctrl.gait, robot, self.dt, jnp)
            return controller._replace(joint=joint_state, gait=gait_state), current, None

        return plain

    def _observe(self, sim_state, info, action) -> tuple[dict[str, jax.Array], dict[str, jax.Array]]:
        data, r = sim_state.data, sim_state.readings
        quat = data.qpos[3:7]
        yaw = yaw_from_quat(quat)
        rot = self.sim.torso_rotation(data)
        angular_world = rot @ data.qvel[3:6]  # free-joint angular velocity is in the body frame
        velocity_body = task.rotate_to_body(data.qvel[:2], yaw)
        feet = self.sim.foot_positions(data)
        foot_velocity = (feet[:, :2] - info["prev_feet"][:, :2]) / self.dt
        foot_contact = self.sim.foot_contact(data).astype(self.dtype)
        height = data.qpos[2]
        roll_pitch = roll_pitch_from_quat(quat)
        obs = task.observations(
            gyro=r.gyro,
            roll_pitch=r.roll_pitch,
            joint=r.joint_angle - self.home_joint,
            motor=r.motor_angle - self.home_motor,
            joint_rate=(r.joint_angle - info["prev_joint"]) / self.dt,
            motor_rate=(r.motor_angle - info["prev_motor"]) / self.dt,
            gait_phase=info["controller"].gait.phase,
            command=info["command"],
            last_action=action,
            base_velocity=jnp.concatenate([velocity_body, data.qvel[2:3]]),
            base_angular_velocity=data.qvel[3:6],
            height=height,
            foot_contact=foot_contact,
            spring_deflection=self.sim.spring_deflection(sim_state),
            physics=randomize.variation_features(sim_state.variation, self.sim),
            push_force=info["push_force"],
        )
        quantities = {
            "velocity_body": velocity_body,
            "yaw_rate": angular_world[2],
            "height": height,
            "roll_pitch": roll_pitch,
            "foot_velocity": foot_velocity,
            "foot_contact": foot_contact,
        }
        return obs, quantities
