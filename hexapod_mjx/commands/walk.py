"""``hexapod walk`` (the main job): a batch of robots walks a controller (C MuJoCo on a CPU, MJX
on an accelerator: ``--engine``); prints speed,
roll/pitch and falls as JSON and plots body height, roll, pitch and joint errors over time
(thesis Figs. 7.7-7.8).

    hexapod walk [--params tuned|thesis|FILE] [--gait tripod|wave|ripple] [--speed M/S]
        [--direction RAD] [--yaw-rate RAD/S] [--seconds S] [--batch N] [--engine auto|mjx|mujoco]
        [--json FILE] [--plot FILE]

Exit status 0 when no robot fell, 1 when one did, 2 for a refused input.

``hexapod --processes N walk`` splits the batch over N processes (`hexapod_mjx.scaleout`): each
walks its share of the same robots (`eval.walk.walk_rollouts` with ``split``), the series is
gathered, and process 0 alone prints the metrics, shows the progress and writes ``--json`` and
``--plot``: the metrics of the one-process run.
"""

from __future__ import annotations

import argparse
import time

from hexapod_mjx import scaleout
from hexapod_mjx.commands.args import (
    add_engine_argument,
    batch_sizes_arg,
    positive_float_arg,
    refuse,
    write_json_result,
)
from hexapod_mjx.commands.progress import Progress


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--params",
        default="tuned",
        metavar="tuned|thesis|FILE",
        help="controller parameters: the tuned default gait (checkpoints/tuned_gait.json), the "
        "thesis defaults, or a controller file written by `hexapod tune` (default: tuned)",
    )
    parser.add_argument(
        "--gait",
        choices=("tripod", "wave", "ripple"),
        default=None,
        help="gait preset of the thesis controller (with --params thesis; default tripod)",
    )
    parser.add_argument(
        "--cycle-time",
        type=positive_float_arg,
        default=None,
        metavar="S",
        help="gait cycle t_c (with --params thesis; default: 1 s, or the gait's shortest allowed "
        "cycle if longer: wave 1.5 s)",
    )
    parser.add_argument(
        "--speed", type=float, default=None, metavar="M/S", help="speed command (default: the set's)"
    )
    parser.add_argument(
        "--direction",
        type=float,
        default=None,
        metavar="RAD",
        help="heading in the body frame (default: the set's)",
    )
    parser.add_argument("--yaw-rate", type=float, default=None, metavar="RAD/S")
    parser.add_argument("--seconds", type=positive_float_arg, default=20.0, metavar="S")
    parser.add_argument("--batch", type=batch_sizes_arg, default=(64,), metavar="N", help="robots")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--force-distribution",
        choices=("weighted", "friction"),
        default=None,
        help="stance force sharing: eq. 4.24 weighted pseudo-inverse, or friction-cone aware "
        "(default: the set's, weighted)",
    )
    add_engine_argument(parser)
    parser.add_argument("--json", metavar="FILE", help="also write the metrics to FILE")
    parser.add_argument(
        "--plot", metavar="FILE", help="body height, roll, pitch and joint errors over time (Figs. 7.7-7.8)"
    )


def walk_controller(args: argparse.Namespace):
    """The controller file ``hexapod walk`` runs: --params with the command-line overrides.

    Raises:
      ValueError: for --gait/--cycle-time with a tuned set (a tripod parameter set), or a
        controller file that does not validate.
    """
    import dataclasses

    from hexapod_mjx.controllers import config

    if args.params == "thesis":
        loaded = config.thesis_controller()
        ctrl = dataclasses.replace(loaded.controller, gait=walk_gait(args))
    else:
        if args.gait is not None or args.cycle_time is not None:
            raise ValueError(
                "--gait and --cycle-time change the thesis controller: use them with --params thesis"
            )
        loaded = config.named_controller(args.params)
        ctrl = loaded.controller
    if args.force_distribution is not None:
        walking_params = dataclasses.replace(ctrl.walking, force_distribution=args.force_distribution)
        ctrl = dataclasses.replace(ctrl, walking=walking_params)
    c = loaded.command
    command = config.NominalCommand(
        speed=c.speed if args.speed is None else args.speed,
        direction=c.direction if args.direction is None else args.direction,
        yaw_rate=c.yaw_rate if args.yaw_rate is None else args.yaw_rate,
    )
    return config.ControllerFile(ctrl, command, loaded.metadata)


def run(args: argparse.Namespace) -> int:
    """Walks the batch; prints the metrics (exit 0; 1 when a robot fell; 2 for a refused input).

    Progress on stderr (`progress.Progress`): compiling, then the seconds simulated."""
    from hexapod_mjx.eval.walk import Segment, walk_rollout
    from hexapod_mjx.sim import HexapodSim, resolve_engine

    try:
        ctrl, command, _ = walk_controller(args)
    except (ValueError, OSError) as e:
        return refuse("walk", e)
    vx, vy, yaw_rate = command.velocity
    segment = Segment(0.0, vx=vx, vy=vy, yaw_rate=yaw_rate)
    robots = args.batch[0]
    main = scaleout.is_main()  # one progress display and one output for a run's processes
    with Progress("walk", args.seconds, "s simulated", shown=main) as progress:
        progress.phase(f"{robots} robots, controller {args.params}: compiling the closed loop ...")
        clock = {"start": time.perf_counter()}

        def simulated(seconds: float) -> None:
            now = time.perf_counter()
            if seconds == 0.0:  # compiled; the walk starts
                progress.line(f"compiled in {now - clock['start']:.1f} s; walking ...")
                clock["walking"] = now
            else:
                rate = robots * seconds / (now - clock["walking"])
                progress.update(seconds, f"{rate:.1f} robot-seconds per second")

        sim = HexapodSim(ctrl.robot, engine=resolve_engine(args.engine))
        metrics, series = walk_rollout(
            ctrl, [segment], args.seconds, robots, args.seed, sim, progress=simulated, split=True
        )
        metrics["params"] = args.params
        metrics["engine"] = sim.engine.name
        if args.plot and main:
            from hexapod_mjx.eval.plots import plot_walk

            plot_walk(ctrl, series, args.plot)
            progress.line(f"plot in {args.plot}")
    if main:
        write_json_result(metrics, args.json)
    scaleout.barrier()  # the others wait for process 0's files (torchrun stops a run at an exit 1)
    return 0 if metrics["falls"] == 0 else 1


def walk_gait(args: argparse.Namespace):
    from hexapod_mjx.controllers import gait

    default = gait.GaitParams()
    pattern = args.gait or "tripod"
    cycle = args.cycle_time or max(default.cycle_time, gait.shortest_cycle_time(default, pattern))
    duty = float(gait.gait_preset(pattern)[1])
    return gait.GaitParams(pattern=pattern, duty_factor=duty, cycle_time=cycle)
