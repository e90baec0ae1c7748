"""What runs at export time, on the workstation: the bundle writer and the JAX-to-C compiler.

`hexapod_mjx.runtime` is what runs on the robot (NumPy only); this package turns what was tuned
and trained into the bundle that the runtime loads, and needs JAX. One job per module:

* `bundle`: `export_bundle`, the writer of the bundle that `runtime.bundle.load_bundle` reads;
* `xla_tick`: the walking tick and the policy traced with ``jax.numpy`` for one robot in float64
  (`tick_function`), and the ``xla`` tick backend that compiles it at startup
  (`XlaWalkingTick`; `runtime.controller` imports it only for ``tick_backend="xla"``);
* `tick_source`: the bundle's tick.c, the jaxprs of that tick and of the loop's walking update;
* `c_codegen`: a jaxpr translated, equation by equation, into C99 (its helper functions are the
  C file ``c_helpers.c`` shipped with this package); `c_storage`: shared storage for the arrays
  of a generated function.

Importing this package imports nothing; its modules import JAX.
"""
