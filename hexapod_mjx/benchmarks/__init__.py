"""Benchmarks that print JSON (not tests): `physics` (``hexapod bench``: C MuJoCo, ``mujoco.rollout``
and batched MJX throughput, the closed loop and the controller tick) and `runtime` (``hexapod
bench-runtime``: the runtime's tick compute time and sim-to-sim walking). Results with date,
machine and versions are recorded in docs/BENCHMARKS.md.
"""
