"""One control tick of the runtime: bring-up stages, the thesis walking controller, the residual policy.

The walking stage calls `controllers.walking.walking_step` with ``xp = numpy`` in float64: the
same source as training, never a copy. With ``tick_backend="xla"`` it calls the same source traced
with ``xp = jax.numpy`` and compiled ahead of time (`hexapod_mjx.export.xla_tick`, imported only
then, in the constructor: no runtime module imports JAX, and this backend needs the workstation
stack). With ``tick_backend="native"`` it calls the bundle's tick.c, C generated at export from
the jaxpr of that same traced function (`export.c_codegen`), compiled and loaded here
(`native_tick`, NumPy and a C compiler, no JAX): the fastest path (8-14 us a call on a warm
cache; docs/BENCHMARKS.md). The bring-up stages stay NumPy with every backend. Everything depends
on the tick number and the readings only (no clocks, no randomness), so a replayed log repeats
the commands bit for bit.
"""

from __future__ import annotations

import numpy as np

from hexapod_mjx import constants as C
from hexapod_mjx.controllers import gait, residual, stand, walking
from hexapod_mjx.runtime.bringup import Stage, StagePoint, residual_fade, stage_at
from hexapod_mjx.runtime.bundle import Bundle
from hexapod_mjx.runtime.hardware import READINGS_SIZE, Readings, SensorBuffer, readings_views
from hexapod_mjx.runtime.policy import MlpPolicy

TICK_BACKENDS = ("numpy", "xla", "native")


def smoothstep(x: float) -> float:
    """3 x^2 - 2 x^3 on [0, 1]: zero slope at both ends (the interpolation to home)."""
    return x * x * (3.0 - 2.0 * x)


class RuntimeController:
    """The controller of a bundle, ticked by the loop.

    ``readings`` (views of ``packed_readings``, `hardware.READINGS_LAYOUT`) is where the loop
    writes each tick's sensor values: with a compiled backend they are the first inputs of the
    compiled tick, so nothing is copied for it. `tick` takes these or any other `Readings`.

    Attributes after each `tick`: ``stage``, ``info`` (the walking tick's `walking.TickInfo`, or
    None before walking), ``action`` (36,) the clipped policy action (zeros without a policy),
    ``action_clipped`` (the policy asked for more than [-1, 1]), ``gait_phase``.

    Args:
      bundle: the loaded bundle.
      tick_backend: ``"numpy"`` (default); ``"xla"``: the walking stage (and the policy) as one
        function compiled here, at construction, by `export.xla_tick.XlaWalkingTick` (needs JAX:
        it is imported from the export package only then);
        ``"native"``: the same function as the bundle's generated C (tick.c, written by
        ``hexapod export``), compiled here by `native_tick.NativeWalkingTick` (needs a C compiler).
    """

    def __init__(self, bundle: Bundle, tick_backend: str = "numpy") -> None:
        if tick_backend not in TICK_BACKENDS:
            raise ValueError(
                f"RuntimeController.tick_backend = {tick_backend!r}; allowed: "
                f"{', '.join(map(repr, TICK_BACKENDS))}"
            )
        self.tick_backend = tick_backend
        self.bundle = bundle
        self.ctrl = bundle.controller.controller
        self.robot = self.ctrl.robot
        self.dt = self.robot.sim.ctrl_dt
        self.velocity = np.asarray(bundle.controller.command.velocity, dtype=float)
        self.nominal_command = gait.gait_command(self.ctrl.gait, *(1.0 * self.velocity))  # after the ramp
        self.hold = stand.home_hold_reference(self.robot)
        self.hold_gains = stand.HoldGains()
        self.state = walking.init_walking(self.ctrl, np)
        self.home_joint = np.asarray(bundle.interface["home_joint_angle"], dtype=float)
        self.home_motor = np.asarray(bundle.interface["home_motor_angle"], dtype=float)
        self.policy = None
        if bundle.policy is not None:
            layout = bundle.interface["policy"]
            self.policy = MlpPolicy(bundle.policy, layout["observation_size"], layout["action_size"])
        self.action = np.zeros(2 * C.NUM_JOINTS)
        self.action_clipped = False
        self.previous_joint = self.home_joint.copy()
        self.previous_motor = self.home_motor.copy()
        self.start_motor = self.home_motor.copy()
        self.current = np.zeros(C.NUM_JOINTS)
        self.stage = Stage.ZERO_TORQUE
        self.info: walking.TickInfo | None = None
        self.first_tick = True
        self.compiled_tick = None
        self._walk = self._walk_numpy
        if tick_backend == "xla":
            from hexapod_mjx.export import xla_tick  # export side, JAX: only for this backend

            self.compiled_tick = xla_tick.XlaWalkingTick(
                xla_tick.TickParameters.of(
                    self.ctrl,
                    self.velocity,
                    self.home_joint,
                    self.home_motor,
                    bundle.policy,
                    bundle.policy_scales,
                )
            )
        elif tick_backend == "native":
            from hexapod_mjx.runtime import native_tick

            if bundle.tick_c is None:
                raise ValueError(
                    f"RuntimeController.tick_backend = 'native': bundle {bundle.path} has no tick.c "
                    "(the generated C tick); re-export it with `hexapod export`"
                )
            self.compiled_tick = native_tick.NativeWalkingTick(bundle.tick_c)
        if self.compiled_tick is None:
            self.packed_readings = np.zeros(READINGS_SIZE)
            self.readings = readings_views(self.packed_readings)
        else:
            compiled = self.compiled_tick
            self.action = compiled.action  # a view, zeros until walking
            self.state = None  # the walking state lives in the compiled tick (its carry)
            self._walk = self._walk_compiled
            self.packed_readings, self.readings = compiled.packed_readings, compiled.readings
            # the previous tick's angles are compiled inputs too: `tick` keeps them there
            self.previous_joint = compiled.input["previous_joint"]
            self.previous_motor = compiled.input["previous_motor"]
            self.previous_joint[:], self.previous_motor[:] = self.home_joint, self.home_motor
        # the loop's whole walking update in one call (native bundles exported with it)
        self.compiled_update = None
        self.ramped = False  # `update`: walking with the command ramp and the residual fade done
        if tick_backend == "native" and self.compiled_tick.has_update:
            self.compiled_update = self.compiled_tick

    def sensor_buffer(self) -> SensorBuffer:
        """The loop's sensor frame: its gyro and roll/pitch are ``readings``' (read in place), its
        counts the compiled update's input (`compiled_update`) when there is one."""
        counts = {} if self.compiled_update is None else {"counts": self.compiled_update.counts}
        return SensorBuffer(gyro=self.readings.gyro, roll_pitch=self.readings.roll_pitch, **counts)

    @property
    def gait_phase(self) -> float:
        """The gait's global phase (after the last walking tick)."""
        if self.compiled_tick is not None:
            return self.compiled_tick.gait_phase
        return float(self.state.gait.phase)

    def _hold(self, r: Readings, motor_reference: np.ndarray, feedforward_scale: float) -> np.ndarray:
        velocity = (r.motor_angle - self.previous_motor) / self.dt
        ref = self.hold._replace(
            motor_angle=motor_reference, feedforward_torque=feedforward_scale * self.hold.feedforward_torque
        )
        return stand.hold_current(r.motor_angle, velocity, ref, self.hold_gains, self.robot)

    def _residual(self, r: Readings, command: np.ndarray, time: float) -> walking.Residual | None:
        if self.policy is None:
            return None
        scales = self.bundle.policy_scales
        correction, action, clipped = residual.policy_correction(
            self.policy,
            joint=r.joint_angle,
            motor=r.motor_angle,
            gyro=r.gyro,
            roll_pitch=r.roll_pitch,
            previous_joint=self.previous_joint,
            previous_motor=self.previous_motor,
            home_joint=self.home_joint,
            home_motor=self.home_motor,
            dt=self.dt,
            gait_phase=self.state.gait.phase,
            command=command,
            last_action=self.action,
            fade=residual_fade(time, self.bundle.bringup),
            foot_offset_scale=scales.foot_offset,
            current_scale=scales.current,
            residual_gain=scales.gain,
            gate_tilt=scales.gate_tilt,
            gate_rate=scales.gate_rate,
        )
        self.action[:], self.action_clipped = action, bool(clipped)
        return correction

    def tick(self, tick: int, r: Readings) -> np.ndarray:
        """Motor currents (18,) A for this tick's readings (before the supervisor's clamp)."""
        time = tick * self.dt
        if self.first_tick:
            self.previous_joint[:], self.previous_motor[:] = r.joint_angle, r.motor_angle
            self.first_tick = False
        point = stage_at(time, self.bundle.bringup)
        self.stage = point.stage
        if point.stage == Stage.ZERO_TORQUE:
            self.current[:] = 0.0
            self.start_motor[:] = r.motor_angle
        elif point.stage == Stage.TO_HOME:
            s = smoothstep(point.progress)
            reference = self.start_motor + s * (self.hold.motor_angle - self.start_motor)
            self.current[:] = self._hold(r, reference, s)
        elif point.stage == Stage.STAND:
            self.current[:] = self._hold(r, self.hold.motor_angle, 1.0)
        else:
            self._walk(r, point, time)
        self.previous_joint[:], self.previous_motor[:] = r.joint_angle, r.motor_angle
        return self.current

    def update(self, tick: int) -> np.ndarray | None:
        """The whole update of a walking tick in one call of the native tick's compiled update
        (`native_tick.NativeWalkingTick.update`), on the counts of `sensor_buffer`: the readings'
        angles, their sensor margin, the walking tick, the clamped command. Returns the currents
        (18,) (a view; the clamped command and the margin are in ``compiled_update.guarded``), or
        None, having done nothing, outside the walking stage, on the first tick or without a
        compiled update: then the loop converts the counts and calls `tick`."""
        compiled = self.compiled_update
        if compiled is None or self.first_tick:
            return None
        if not self.ramped:  # stage, progress and fade only rise; at WALK, 1 and 1 they stay
            time = tick * self.dt
            point = stage_at(time, self.bundle.bringup)
            if point.stage != Stage.WALK:
                return None
            fade = residual_fade(time, self.bundle.bringup)
            self.stage = point.stage
            compiled.input["command_progress"][0], compiled.input["residual_fade"][0] = point.progress, fade
            self.ramped = point.progress == 1.0 and fade == 1.0
        current = compiled.update()  # also this tick's angles into previous_joint / previous_motor
        self.action_clipped = compiled.action_clipped
        self.info = compiled.info
        return current

    def _walk_numpy(self, r: Readings, point: StagePoint, time: float) -> None:
        """The walking stage in NumPy: `walking.walking_step` with the policy's residual."""
        command_velocity = point.progress * self.velocity
        ramping = point.progress < 1.0
        command = gait.gait_command(self.ctrl.gait, *command_velocity) if ramping else self.nominal_command
        correction = self._residual(r, command_velocity, time)
        meas = walking.Measurements(r.joint_angle, r.motor_angle, r.gyro, r.roll_pitch)
        self.state, current, self.info = walking.walking_step(
            self.state, meas, command, self.ctrl, np, correction
        )
        self.current[:] = current

    def _walk_compiled(self, r: Readings, point: StagePoint, time: float) -> None:
        """The walking stage as one call of the compiled (xla or native) tick (its state stays
        inside it)."""
        compiled, values = self.compiled_tick, self.compiled_tick.input
        if r is not compiled.readings:  # readings from elsewhere than ``self.readings``
            for mine, given in zip(compiled.readings, r, strict=True):
                mine[:] = given
        values["command_progress"][0] = point.progress
        values["residual_fade"][0] = residual_fade(time, self.bundle.bringup)
        self.current[:] = compiled.step()
        self.action_clipped = compiled.action_clipped
        self.info = compiled.info
