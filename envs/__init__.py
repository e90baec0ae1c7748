"""Environments over the hexapod simulator (installed as ``hexapod_mjx.envs``)."""
