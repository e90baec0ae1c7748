"""The bundle's tick.c: the walking tick and the loop's whole walking update, as generated C.

Both are traced from their one source with `jax.make_jaxpr` in float64 and translated by
`c_codegen`; nothing of the control law or of the safety checks is written here:

- ``hexapod_tick(carry, inputs, outputs)``: `xla_tick.tick_function`, the walking controller and
  the policy (what the xla backend compiles);
- ``hexapod_update(carry, counts, inputs, outputs, guard)`` (with safety limits): one call for
  the whole update of a walking tick in the runtime loop, so that no Python runs between its
  parts. It converts the packed encoder counts to angles (`hardware.encoder_angles`) into the
  readings at the head of ``inputs`` and computes their `safety.sensor_margin`, runs the walking
  tick, writes the current clamped (`safety.limited_current`) and its peak into ``guard``
  (`native_tick.GUARD_LAYOUT`), and copies this tick's angles into the ``previous_*`` inputs for
  the next tick. The loop sends ``guard.command`` when the margin is <= 0 and the peak within the
  limit; otherwise `safety.Supervisor` re-checks the readings one by one and names the fault.

The glue between the three generated functions is only pointer offsets and copies, computed
here from `native_tick.INPUT_LAYOUT` and `GUARD_LAYOUT`.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from hexapod_mjx import constants as C
from hexapod_mjx.export import c_codegen, xla_tick
from hexapod_mjx.layout import layout_size, layout_slices
from hexapod_mjx.runtime import hardware, safety
from hexapod_mjx.runtime.native_tick import (
    GUARD_LAYOUT,
    INPUT_LAYOUT,
    OUTPUT_LAYOUT,
)


def tick_closed_jaxpr(params: xla_tick.TickParameters) -> tuple[Any, np.ndarray]:
    """The jaxpr of `xla_tick.tick_function` in float64 (what the xla backend compiles) and the
    initial carry."""
    carry, unravel = xla_tick.initial_carry(params.ctrl)
    inputs = np.zeros(layout_size(INPUT_LAYOUT))
    with jax.enable_x64(True):
        closed = jax.make_jaxpr(xla_tick.tick_function(params, unravel))(
            jnp.asarray(carry), jnp.asarray(inputs)
        )
    return closed, np.asarray(carry, np.float64)


def readings_closed_jaxpr(robot: Any, limits: safety.SafetyLimits) -> Any:
    """The jaxpr of ``(counts (36,) int32, imu (5,)) -> (angles (36,), sensor margin ())``:
    `hardware.encoder_angles` and `safety.sensor_margin` of the readings they make with the IMU's
    gyro and roll/pitch."""
    resolution = hardware.count_resolution(robot)
    bounds = safety.sensor_bounds(limits, robot)

    def readings(counts: Any, imu: Any) -> tuple[Any, Any]:
        angles = hardware.encoder_angles(counts.astype(jnp.float64), resolution)
        return angles, safety.sensor_margin(bounds, jnp.concatenate([angles, imu]), jnp)

    n_imu = hardware.READINGS_SIZE - 2 * C.NUM_JOINTS
    with jax.enable_x64(True):
        return jax.make_jaxpr(readings)(jnp.zeros(2 * C.NUM_JOINTS, jnp.int32), jnp.zeros(n_imu, jnp.float64))


def limit_closed_jaxpr(robot: Any) -> Any:
    """The jaxpr of ``current (18,) -> (command (18,), peak ())``: `safety.limited_current`."""
    limit = float(robot.actuator.current_limit)
    with jax.enable_x64(True):
        return jax.make_jaxpr(lambda current: safety.limited_current(current, limit, jnp))(
            jnp.zeros(C.NUM_JOINTS, jnp.float64)
        )


def _update_glue(carry_size: int) -> str:
    """``hexapod_update``: the generated functions called on offsets of the loop's buffers."""
    inp, out, guard = (layout_slices(layout) for layout in (INPUT_LAYOUT, OUTPUT_LAYOUT, GUARD_LAYOUT))
    angles = inp["joint_angle"].start
    imu = inp["gyro"].start
    prev = inp["previous_joint"].start
    n_angles = 2 * C.NUM_JOINTS
    if not (
        inp["motor_angle"].start == angles + C.NUM_JOINTS
        and inp["roll_pitch"].start == imu + 3
        and inp["previous_motor"].start == prev + C.NUM_JOINTS
    ):
        raise ValueError("tick_source: INPUT_LAYOUT no longer keeps angles, IMU and previous angles packed")
    return "\n".join(
        [
            "/* The whole walking update of the runtime loop (see export.tick_source): counts -> angles",
            " * (into the readings of `inputs`) and the sensor margin, the walking tick, the clamped",
            " * command and the current peak (into `guard`), then this tick's angles as the next",
            " * tick's previous ones. Returns 0. */",
            "int hexapod_update(double *carry, const int32_t *counts, double *inputs, double *outputs,",
            "                   double *guard) {",
            f"  double carry_in[{carry_size}];",
            f"  hexapod_readings_impl(counts, inputs + {imu}, inputs + {angles}, "
            f"guard + {guard['sensor_margin'].start});",
            "  memcpy(carry_in, carry, sizeof carry_in);",
            "  hexapod_tick_impl(carry_in, inputs, carry, outputs);",
            f"  hexapod_limit_impl(outputs + {out['current'].start}, guard + {guard['command'].start}, "
            f"guard + {guard['current_peak'].start});",
            f"  memcpy(inputs + {prev}, inputs + {angles}, {n_angles} * sizeof(double));",
            "  return 0;",
            "}",
        ]
    )


def tick_c_source(
    params: xla_tick.TickParameters,
    parameters_sha256: str = "",
    limits: safety.SafetyLimits | None = None,
) -> str:
    """The native tick as one C99 translation unit.

    It exports ``int hexapod_tick(double *carry, const double *inputs, double *outputs)`` (the
    carry updated in place; returns 0), ``hexapod_carry_size``, ``hexapod_input_size``,
    ``hexapod_output_size``, ``hexapod_initial_carry`` (a robot standing in the home pose) and
    ``hexapod_parameters_sha256`` (what the bundle says these parameters are; may be empty); with
    `limits` also ``hexapod_update`` (module docstring) and ``hexapod_guard_size``.
    """
    closed, carry = tick_closed_jaxpr(params)
    sizes = [c_codegen.shape_of(v.aval) for v in closed.jaxpr.invars] + [
        c_codegen.shape_of(v.aval) for v in closed.jaxpr.outvars
    ]
    expected = [carry.shape, (layout_size(INPUT_LAYOUT),), carry.shape, (layout_size(OUTPUT_LAYOUT),)]
    if sizes != expected:
        raise ValueError(f"tick_source: the tick's signature is {sizes}, expected {expected}")
    unit = c_codegen.Unit()
    functions = [c_codegen.c_function(unit, closed, "hexapod_tick_impl", storage="static ")]
    if limits is not None:
        robot = params.ctrl.robot
        functions.append(
            c_codegen.c_function(
                unit, readings_closed_jaxpr(robot, limits), "hexapod_readings_impl", "static "
            )
        )
        functions.append(
            c_codegen.c_function(unit, limit_closed_jaxpr(robot), "hexapod_limit_impl", "static ")
        )
    n = carry.size
    initial = ", ".join(c_codegen.c_literal(v, np.float64) for v in carry)
    exported = [
        f"const double hexapod_initial_carry[{n}] = {{{initial}}};",
        f"const int hexapod_carry_size = {n};",
        f"const int hexapod_input_size = {expected[1][0]};",
        f"const int hexapod_output_size = {expected[3][0]};",
        f'const char hexapod_parameters_sha256[] = "{parameters_sha256}";',
        "",
        "/* One walking tick: carry (in/out), inputs -> outputs. */",
        "int hexapod_tick(double *carry, const double *inputs, double *outputs) {",
        f"  double previous[{n}];",
        "  memcpy(previous, carry, sizeof previous);",
        "  return hexapod_tick_impl(previous, inputs, carry, outputs);",
        "}",
    ]
    if limits is not None:
        exported += [f"const int hexapod_guard_size = {layout_size(GUARD_LAYOUT)};", "", _update_glue(n)]
    header = (
        "/* The walking tick of hexapod-mjx, generated by hexapod_mjx.export.tick_source from the\n"
        " * jaxprs of export.xla_tick.tick_function (the controller, the policy and every parameter\n"
        " * as constants) and of the runtime loop's encoder conversion, sensor check and clamp.\n"
        " * Do not edit: re-export the bundle. Compile without -ffast-math, with -ffp-contract=off. */"
    )
    return unit.source(header, "\n\n".join(functions) + "\n\n" + "\n".join(exported))
