"""Training scripts and optimizers (installed as ``hexapod_mjx.training``)."""
