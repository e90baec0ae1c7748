"""Brax 0.14.2 on JAX 0.10: the `jax.device_put_replicated` shim that Brax's trainers still need.

JAX 0.10.0 removed ``jax.device_put_replicated`` from the public namespace: the name is in
``jax._deprecations`` with no replacement function, so ``jax.device_put_replicated`` raises
``AttributeError: jax.device_put_replicated is deprecated; use jax.device_put instead``.
Brax 0.14.2 still calls it when it places the training state on the local devices:
``brax/training/agents/ppo/train.py`` (``ppo.train`` stops there before its first step),
``sac/train.py``, ``apg/train.py`` and ``brax/training/pmap.py`` (``replicate``).

`install()` (run on import of this module) puts back a function with the old meaning, written
with the public API as JAX's pmap migration guide suggests: the value stacked along a new
leading axis of size ``len(devices)``, sharded over a one-axis mesh of those devices (slice i on
device i), which is what Brax's ``pmap``-ed training step expects. It installs only when the
attribute is missing (``hasattr`` is False because the module ``__getattr__`` raises
AttributeError), so an older JAX, or a Brax/JAX that no longer needs it, is left untouched.

Usage: ``import hexapod_mjx.envs.brax_compat`` (or call `install()`) before ``ppo.train``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def device_put_replicated(x: Any, devices: Sequence[jax.Device]) -> Any:
    """Every leaf of `x` stacked ``len(devices)`` times along a new leading axis, slice i on
    ``devices[i]`` (the semantics of the removed ``jax.device_put_replicated``)."""
    if not isinstance(devices, Sequence) or not devices:
        raise ValueError("device_put_replicated: `devices` must be a non-empty sequence of devices")
    sharding = NamedSharding(Mesh(np.array(list(devices)), ("replica",)), PartitionSpec("replica"))

    def put(leaf: Any) -> jax.Array:
        leaf = jnp.asarray(leaf)
        return jax.device_put(jnp.broadcast_to(leaf[None], (len(devices), *leaf.shape)), sharding)

    return jax.tree_util.tree_map(put, x)


def install() -> bool:
    """Set ``jax.device_put_replicated`` to `device_put_replicated` if JAX lacks it; True when
    this call installed it."""
    if hasattr(jax, "device_put_replicated"):
        return False
    jax.device_put_replicated = device_put_replicated
    return True


install()
