"""The ``hexapod`` console command: the registry of its subcommands (`COMMANDS`).

Each subcommand is a module of `hexapod_mjx.commands` with ``add_arguments(parser)`` and
``run(args) -> int``; to add one, write the module and append a `Command`. The command modules
import JAX, MuJoCo and torch inside ``run``, so ``hexapod --help`` stays fast and ``hexapod run``
on the robot imports the NumPy runtime only. For the commands marked ``jax``, the registry adds
``--jax-cache``, sets ``XLA_FLAGS`` (`startup.xla_flags`: the CPU backend without its fusion
emitters) and calls `startup.start_jax` before ``run`` (MJX imported quietly, the persistent
compilation cache on). ``hexapod --processes N COMMAND`` runs the commands marked
``scales`` as N processes (`hexapod_mjx.scaleout`: one per core by default; 1 is one process).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from types import ModuleType

from hexapod_mjx import scaleout
from hexapod_mjx.commands import (
    bench,
    bench_gradients,
    bench_runtime,
    bench_scaling,
    ecat_sim,
    export,
    hw_sim,
    info,
    residual_eval,
    run,
    startup,
    train,
    tune,
    tune_table,
    walk,
)
from hexapod_mjx.commands import eval as eval_command
from hexapod_mjx.commands.args import refuse


@dataclass(frozen=True)
class Command:
    """One ``hexapod`` subcommand.

    Attributes:
      name: the subcommand word.
      help: one-line description shown by ``hexapod --help``.
      module: its module, with ``add_arguments(parser)`` and ``run(args) -> int`` (the exit status).
      jax: whether it compiles JAX programs (it then takes ``--jax-cache``).
      scales: how it splits its work over the processes of ``hexapod --processes N``
        (`hexapod_mjx.scaleout`): "jax" (the processes' JAX runtimes joined by jax.distributed),
        "torch" (torch.distributed only: rsl-rl's PPO; each process's JAX on its own), or ""
        (it runs in one process).
      every_core: whether a command that scales runs as `scaleout.default_processes` processes
        (one per core) when ``--processes`` is not given; False: one process unless asked. walk
        and eval split only when asked: every process compiles its programs again (JAX's
        persistent cache keys a CPU program by its device), and the README's ``hexapod walk``
        took 53-60 s as two processes against 37-49 s as one on 2 cores.
    """

    name: str
    help: str
    module: ModuleType
    jax: bool
    scales: str = ""
    every_core: bool = True


COMMANDS: list[Command] = [
    Command("info", "summarise the robot model (masses, heights, sizes, resonances)", info, jax=False),
    Command("bench", "benchmark C MuJoCo vs batched MJX physics throughput", bench, jax=True, scales="jax"),
    Command(
        "walk",
        "walk a batch of robots with the tuned (or the thesis) controller, print metrics",
        walk,
        jax=True,
        scales="jax",
        every_core=False,
    ),
    Command(
        "tune",
        "tune the gait by vectorized rollouts (CMA-ES, OpenAI-ES, guided ES or gradients through MJX)",
        tune,
        jax=True,
        scales="jax",
    ),
    Command(
        "tune-table",
        "compare tuning runs at equal wall clock (5, 10, ... minutes) on the same held-out robots",
        tune_table,
        jax=True,
    ),
    Command(
        "train",
        "train a residual PPO policy (rsl-rl) on top of the tuned gait; export it to ONNX",
        train,
        jax=True,
        scales="torch",
    ),
    Command(
        "residual-eval",
        "compare a residual policy (a train run or an exported policy) with its base on held-out robots",
        residual_eval,
        jax=True,
    ),
    Command(
        "eval",
        "run the evaluation battery on controllers and write an HTML/Markdown/JSON report",
        eval_command,
        jax=True,
        scales="jax",
        every_core=False,
    ),
    Command(
        "export",
        "write a runtime bundle (controller parameters, interface, policy) with a hashed manifest",
        export,
        jax=True,
    ),
    Command(
        "run", "run a bundle in the NumPy runtime on mujoco, udp, ethercat or replay hardware", run, jax=False
    ),
    Command("hw-sim", "serve the C MuJoCo robot on UDP as a stand-in hardware process", hw_sim, jax=False),
    Command(
        "ecat-sim", "simulate the robot's two EtherCAT slaves on a network interface", ecat_sim, jax=False
    ),
    Command(
        "bench-gradients",
        "benchmark gradient quality: the tuning objective's pathwise gradients against an ES reference",
        bench_gradients,
        jax=True,
    ),
    Command(
        "bench-runtime",
        "benchmark the runtime: tick compute time, sim-to-sim walking against MJX",
        bench_runtime,
        jax=False,
    ),
    Command(
        "bench-scaling",
        "benchmark tune or train with one process and with N, in turns (generations/10 min, PPO steps/s)",
        bench_scaling,
        jax=False,
    ),
]


def _processes_arg(text: str) -> int:
    try:
        return scaleout.processes_count(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: allowed range 1 to {scaleout.MAX_PROCESSES}") from None


def build_parser(commands: Sequence[Command] = COMMANDS) -> argparse.ArgumentParser:
    """The ``hexapod`` argument parser with one subparser per command."""
    parser = argparse.ArgumentParser(prog="hexapod", description="SEA hexapod MuJoCo/MJX toolkit.")
    parser.add_argument(
        "--processes",
        type=_processes_arg,
        default=None,
        metavar="N",
        help="processes of the run for walk, eval, tune, train and bench, which split their work "
        "over them (default for tune, train and bench: $HEXAPOD_PROCESSES, else one per GPU, else "
        "one per CPU core; walk and eval: 1); started through torchrun's API",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for cmd in commands:
        p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.help)
        cmd.module.add_arguments(p)
        if cmd.jax:
            startup.add_jax_cache_argument(p)
        p.set_defaults(_command=cmd)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hexapod`` console script.

    Args:
      argv: arguments without the program name; defaults to ``sys.argv[1:]``.

    Returns:
      The exit status (argparse exits with 2 on bad arguments).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    command: Command = args._command
    # before anything loads mujoco or jax, here and in the processes launched below (they inherit it)
    for key, value in getattr(command.module, "environment", dict)().items():
        os.environ.setdefault(key, value)
    if command.jax:  # before JAX starts its backend; launched processes inherit it
        os.environ["XLA_FLAGS"] = startup.xla_flags(os.environ.get("XLA_FLAGS", ""))
    place = scaleout.Place.from_environ()
    if place.world_size == 1:  # not started by torchrun: start the run's processes here
        processes = args.processes or (
            scaleout.default_processes() if command.scales and command.every_core else 1
        )
        if processes > 1 and not command.scales:
            return refuse(
                command.name, f"--processes {processes}; allowed: 1 ({command.name} runs in one process)"
            )
        if processes > 1:
            return scaleout.launch(argv, processes)
    else:  # rsl-rl's PPO (train) communicates through torch.distributed, the others through JAX
        scaleout.join(jax_collectives=command.scales == "jax")
    if command.jax:
        startup.start_jax(args.jax_cache)
    return scaleout.fail_fast(lambda: int(command.module.run(args) or 0))


if __name__ == "__main__":
    sys.exit(main())
