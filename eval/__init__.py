"""Evaluation and reports (installed as ``hexapod_mjx.eval``)."""
