"""The deterministic runtime controller that drives the hexapod's hardware (NumPy only).

What was tuned in simulation runs here unchanged: the same controller source as training
(`hexapod_mjx.controllers.walking`, ``xp = numpy``, float64) and, when the bundle carries one, the
residual MLP, in a fixed-rate read -> update -> write loop, behind the safety supervisor of the
thesis's robot layer (section 6.2.3). One job per module:

* `bundle`: the exported, self-describing bundle (manifest with hashes, controller parameters,
  interface layout, policy) and its validating loader (`hexapod_mjx.export.bundle` writes it);
* `hardware`: the hardware interface (sensor buffer, enable/disable, current command) that every
  backend implements: `mujoco_backend` (C MuJoCo in-process with the sensor models),
  `udp_backend` (binary frames to a hardware process, `udp_protocol`; `hw_sim` is such a process
  serving the C MuJoCo model), `replay_backend` (a recorded log); an EtherCAT (SOEM) backend fits
  the same interface;
* `safety`: limits, the fault supervisor and its events; `bringup`: the staged start;
* `policy`: the residual MLP in NumPy; `controller`: one control tick; `tick_log`: the per-tick
  binary log; `loop`: the fixed-rate loop, real-time settings and timing statistics;
* `native_tick`: the bundle's generated C tick, compiled with the system C compiler and called
  through ctypes (``--tick-backend native``).

What runs at export time (the bundle writer, the JAX-to-C compiler, the ``xla`` tick backend)
is `hexapod_mjx.export`. No module here imports JAX or torch (a test imports each in a fresh
interpreter); ``tick_backend="xla"`` imports `hexapod_mjx.export.xla_tick`, and JAX, when a
controller is built with it.
"""
