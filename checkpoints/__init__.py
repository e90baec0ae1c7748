"""Parameter sets and policies shipped with hexapod-mjx (data; read with importlib.resources)."""
