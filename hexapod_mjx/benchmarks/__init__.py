"""Benchmarks that print JSON (not tests): `physics` (``hexapod bench``: C MuJoCo, ``mujoco.rollout``
and batched MJX throughput, the closed loop, the training env's step and the controller tick, and
the scaling rows over the run's processes), `runtime` (``hexapod bench-runtime``: the runtime's
tick compute time and sim-to-sim walking) and `scaling` (``hexapod tune`` and ``hexapod train``
throughput with one process and with N, `hexapod_mjx.scaleout`). Results with date, machine and
versions are recorded in docs/BENCHMARKS.md.
"""
