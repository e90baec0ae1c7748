"""Controllers of the hexapod (installed as ``hexapod_mjx.controllers``)."""
