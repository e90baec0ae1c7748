"""The exported runtime in the battery: a bundle run by `hexapod_mjx.runtime` on C MuJoCo.

Through the public entry points only, as ``hexapod export`` and ``hexapod run`` use them:
`export.bundle.export_bundle` writes the controller's bundle, `runtime.bundle.load_bundle` validates it,
`RuntimeController` ticks it (bring-up stages, safety supervisor, the NumPy walking controller)
and `runtime.loop.run_loop` drives the `mujoco` backend (C MuJoCo with the simulator's sensor
and actuator models) as fast as it can. The runtime walks its bundle's nominal command, so the
scenario is the battery's ``nominal`` walk; the loop reports only the torso pose, so the pose
metrics are what it gets (`battery.pose_metrics`).
"""

from __future__ import annotations

import pathlib
import tempfile

import numpy as np

from hexapod_mjx.controllers import config
from hexapod_mjx.eval import battery


def runtime_available() -> str | None:
    """None when the runtime's entry points (and the bundle writer) import, else why not."""
    try:
        from hexapod_mjx.export.bundle import export_bundle  # noqa: F401
        from hexapod_mjx.runtime import bundle, loop  # noqa: F401
        from hexapod_mjx.runtime.controller import RuntimeController  # noqa: F401
        from hexapod_mjx.runtime.mujoco_backend import MujocoHardware  # noqa: F401
    except ImportError as e:
        return f"hexapod_mjx.runtime does not import ({e})"
    return None


def runtime_nominal_walk(
    controller: config.ControllerFile, seconds: float, robots: int, seed: int
) -> dict[str, np.ndarray]:
    """Walks `robots` robots (seeds ``seed + i``: start pose and sensor noise of the backend) for
    `seconds` after the runtime's bring-up; returns `battery.pose_metrics` per robot, measured
    from one gait cycle after the bring-up's command ramp. A safety fault counts as a fall."""
    from hexapod_mjx.export.bundle import export_bundle
    from hexapod_mjx.runtime import bundle, loop
    from hexapod_mjx.runtime.bringup import Stage
    from hexapod_mjx.runtime.controller import RuntimeController
    from hexapod_mjx.runtime.mujoco_backend import MujocoHardware

    ctrl = controller.controller
    dt = ctrl.robot.sim.ctrl_dt
    bases, faults, skips = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        loaded = bundle.load_bundle(export_bundle(pathlib.Path(tmp) / "bundle", controller))
        bringup = loaded.bringup
        start = bringup.walk_start()
        ticks = int(round((start + seconds) / dt))
        for r in range(robots):
            runtime = RuntimeController(loaded)
            hardware = MujocoHardware(runtime.robot, seed=seed + r)
            hardware.open()
            try:
                result = loop.run_loop(hardware, runtime, ticks, paced=False)
            finally:
                hardware.close()
            walking = np.flatnonzero(result.stages[: result.ticks] == Stage.WALK)
            first = int(walking[0]) if walking.size else result.ticks
            skips.append(first + int(round((bringup.command_ramp_seconds + ctrl.gait.cycle_time) / dt)))
            base = np.array(result.base)
            base[result.ticks :] = base[max(result.ticks - 1, 0)]  # hold the last pose after an early end
            bases.append(base)
            faults.append(result.faults != 0 or result.end != "time")
    skip = max(skips)
    base = np.stack(bases, axis=1)
    command = np.broadcast_to(np.asarray(controller.command.velocity), (base.shape[0], 3))
    down, values = battery.pose_metrics(ctrl, base, command, skip)
    return battery.only_standing(values, ~(down | np.asarray(faults)))
