"""The ``hexapod`` subcommands, one module each (``add_arguments(parser)`` and ``run(args)``),
registered in `hexapod_mjx.cli`; `args` holds the argument types and output conventions they
share, `startup` what every JAX command does first. A command module parses, refuses bad input
in one line with exit status 2, calls the library and prints; the work lives below it (eval,
training, envs, the controller, the model, the runtime and the export).
"""
