"""The ``hexapod`` console command: one subcommand per entry of `COMMANDS`.

    hexapod info [--params] [--xml FILE]     (--params > docs/PARAMETERS.md regenerates that file)
    hexapod bench [--json FILE] [--batch-sizes 1,64,256,1024] [--seconds S] [--solver newton|cg]

To add a subcommand, write an ``_add_<name>_arguments(parser)`` and a ``_run_<name>(args) -> int``
and append a `Command` to `COMMANDS`. Heavy imports (jax, mujoco) happen inside the run functions,
so ``hexapod --help`` stays fast.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from hexapod_mjx.eval import commands as eval_commands
from hexapod_mjx.params import HexapodParams
from hexapod_mjx.runtime import commands as runtime_commands
from hexapod_mjx.training import train_cli, tune_cli


@dataclass(frozen=True)
class Command:
    """One ``hexapod`` subcommand.

    Attributes:
      name: the subcommand word.
      help: one-line description shown by ``hexapod --help``.
      add_arguments: adds the subcommand's options to its parser.
      run: executes the parsed arguments and returns the process exit status.
    """

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


# --- argument types ------------------------------------------------------------------------------
def batch_sizes_arg(text: str) -> tuple[int, ...]:
    """Parses ``"1,64,256"`` into (1, 64, 256); argparse reports errors under the option name."""
    parts = [p.strip() for p in text.split(",")]
    try:
        sizes = tuple(int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a comma-separated list of integers (e.g. 1,64,256,1024)"
        ) from None
    bad = [s for s in sizes if s < 1]
    if bad:
        raise argparse.ArgumentTypeError(f"{text!r}: batch sizes must be integers >= 1, got {bad[0]}")
    return sizes


def _float_arg(text: str, ok: Callable[[float], bool], allowed: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and ok(value)):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number {allowed}")
    return value


def positive_float_arg(text: str) -> float:
    """Parses a finite number > 0."""
    return _float_arg(text, lambda v: v > 0, "> 0")


def nonnegative_float_arg(text: str) -> float:
    """Parses a finite number >= 0."""
    return _float_arg(text, lambda v: v >= 0, ">= 0")


def positive_int_arg(text: str) -> int:
    """Parses an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: must be an integer >= 1")
    return value


def write_json_result(result: Any, path: str | None) -> None:
    """A command's JSON result: to stdout, and to the file `path` (``--json FILE``) if given."""
    text = json.dumps(result, indent=2) + "\n"
    sys.stdout.write(text)
    if path:
        with open(path, "w", encoding="utf-8") as f:
            f.write(text)


def unit_fraction_arg(text: str) -> float:
    """Parses a finite number in (0, 1]."""
    return _float_arg(text, lambda v: 0 < v <= 1, "in (0, 1]")


def probability_arg(text: str) -> float:
    """Parses a finite number in [0, 1) (a probability short of certainty)."""
    return _float_arg(text, lambda v: 0 <= v < 1, "in [0, 1)")


# --- info ----------------------------------------------------------------------------------------
def joint_resonances(params: HexapodParams) -> list[dict[str, float]]:
    """Undamped resonance of each joint of a leg in the air (body welded), other joints locked.

    The link-side inertia J_l is the diagonal entry of the joint-space mass matrix at the home
    pose; the rotor inertia J_m is the armature. With the rotor free (two-inertia system,
    appendix C) f = sqrt(k (1/J_l + 1/J_m)) / 2 pi; with the rotor held, f = sqrt(k / J_l) / 2 pi.

    Args:
      params: the robot.

    Returns:
      One dict per joint 1-3 with ``stiffness``, ``link_inertia``, ``rotor_inertia``,
      ``free_rotor_hz`` and ``held_rotor_hz``.
    """
    import mujoco
    import numpy as np

    from hexapod_mjx import constants as C
    from hexapod_mjx.model import build_model

    m = build_model(params.replace(sim=dict(fixed_base=True)))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key(C.HOME_KEY).id)
    mujoco.mj_forward(m, d)
    mass = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, mass)
    leg = C.LEG_NAMES[0]
    out = []
    for j in range(1, C.JOINTS_PER_LEG + 1):
        link = m.jnt_dofadr[m.joint(C.link_joint(leg, j)).id]
        rotor = m.jnt_dofadr[m.joint(C.rotor_joint(leg, j)).id]
        k = float(m.tendon_stiffness[m.tendon(C.spring_tendon(leg, j)).id])
        j_link, j_rotor = float(mass[link, link]), float(mass[rotor, rotor])
        out.append(
            dict(
                stiffness=k,
                link_inertia=j_link,
                rotor_inertia=j_rotor,
                free_rotor_hz=math.sqrt(k * (1 / j_link + 1 / j_rotor)) / (2 * math.pi),
                held_rotor_hz=math.sqrt(k / j_link) / (2 * math.pi),
            )
        )
    return out


def info_text(params: HexapodParams | None = None) -> str:
    """The ``hexapod info`` summary: masses, heights, model sizes, timing, actuator, resonances."""
    import mujoco

    from hexapod_mjx import constants as C
    from hexapod_mjx.model import build_model

    params = params or HexapodParams()
    m = build_model(params)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key(C.HOME_KEY).id)
    mujoco.mj_forward(m, d)
    body_geom = m.geom("body").id
    standing_top = float(d.geom_xpos[body_geom][2] + m.geom_size[body_geom][1])
    hip_height = float(d.xpos[m.body(C.TORSO).id][2])
    lo, hi = params.leg.theta2_range
    heights = sorted((params.robot_height(t), t) for t in (lo, hi))
    (retracted, t_retracted), (extended, t_extended) = heights
    act, sim = params.actuator, params.sim
    solver = mujoco.mjtSolver(m.opt.solver).name.removeprefix("mjSOL_").lower()
    stiffness = ", ".join(f"{k:g}" for k in act.spring_stiffness)
    lines = [
        "SEA hexapod (hexapod-mjx), default parameters" if params == HexapodParams() else "SEA hexapod",
        "",
        "mass",
        f"  total (model)            {mujoco.mj_getTotalmass(m):.2f} kg (thesis: 9.48 kg without battery)",
        f"  battery                  {params.body.battery_mass:.2f} kg",
        f"  leg module               {params.leg.mass:.2f} kg x {C.NUM_LEGS} (actuators body-mounted)",
        f"  body                     {params.body.mass:.2f} kg",
        "heights (robot top above floor, tibia vertical)",
        f"  retracted                {retracted:.2f} m (theta2 = {t_retracted:+.3f} rad)",
        f"  extended                 {extended:.2f} m (theta2 = {t_extended:+.3f} rad)",
        f"  standing (home pose)     {standing_top:.3f} m, hip plane {hip_height:.3f} m",
        "model",
        f"  nq / nv / nu             {m.nq} / {m.nv} / {m.nu}",
        f"  contact pairs            {m.npair} (feet vs floor only)",
        f"  solver                   {solver}, iterations {m.opt.iterations}, "
        f"ls_iterations {m.opt.ls_iterations}",
        f"  sim_dt / ctrl_dt         {sim.sim_dt:g} s / {sim.ctrl_dt:g} s, n_substeps {sim.n_substeps}",
        "actuator (per joint, joint side)",
        f"  torque constant k_t      {act.torque_constant:.4f} N m/A (x{act.gear_ratio:g} gear, "
        f"eta {act.gear_efficiency:g}: {act.gear_efficiency * act.gear_ratio * act.torque_constant:.3f}"
        f" N m/A at the joint)",
        f"  armature J_m             {act.armature:.4g} kg m^2",
        f"  spring stiffness k_s     {stiffness} N m/rad",
        f"  current limit            +-{act.current_limit:g} A, delay {act.delay * 1e3:g} ms",
        "joint resonance (leg in the air, other joints locked, undamped)",
    ]
    for j, r in enumerate(joint_resonances(params), start=1):
        lines.append(
            f"  joint {j}                  {r['free_rotor_hz']:.1f} Hz rotor free, "
            f"{r['held_rotor_hz']:.1f} Hz rotor held (J_l {r['link_inertia']:.4g} kg m^2)"
        )
    return "\n".join(lines) + "\n"


def _add_info_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--params",
        action="store_true",
        help="print docs/PARAMETERS.md (derived quantities and the parameter table) instead of the summary",
    )
    parser.add_argument("--xml", metavar="FILE", help="write the generated MJCF to FILE")


def _run_info(args: argparse.Namespace) -> int:
    from hexapod_mjx.model import hexapod_mjcf
    from hexapod_mjx.params import parameter_document

    params = HexapodParams()
    if args.xml:
        xml = hexapod_mjcf(params)
        with open(args.xml, "w", encoding="utf-8") as f:
            f.write(xml)
        print(f"wrote {args.xml} ({len(xml)} characters of MJCF)", file=sys.stderr)
    sys.stdout.write(parameter_document(params) if args.params else info_text(params))
    return 0


# --- bench ---------------------------------------------------------------------------------------
# Shown in --help; bench.py imports jax, so the parser does not import it (a test keeps these equal).
BENCH_DEFAULT_BATCH_SIZES = "1,64,256,1024"
BENCH_DEFAULT_SECONDS = 2.0


def _add_bench_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="also write the results to FILE")
    parser.add_argument(
        "--batch-sizes",
        type=batch_sizes_arg,
        default=None,
        metavar="N,N,...",
        help=f"MJX batch sizes, comma-separated (default: {BENCH_DEFAULT_BATCH_SIZES})",
    )
    parser.add_argument(
        "--seconds",
        type=positive_float_arg,
        default=None,
        metavar="S",
        help=f"timing window of each measurement in seconds (default: {BENCH_DEFAULT_SECONDS:g})",
    )
    parser.add_argument(
        "--solver",
        choices=("newton", "cg"),
        default=None,
        help="override SimParams.solver (default: the parameter default, newton)",
    )


def _run_bench(args: argparse.Namespace) -> int:
    params = HexapodParams()
    if args.solver is not None:
        params = params.replace(sim=dict(solver=args.solver))
    options: dict[str, Any] = {}
    if args.batch_sizes is not None:
        options["batch_sizes"] = args.batch_sizes
    if args.seconds is not None:
        options["seconds"] = args.seconds
    # stdout carries only the JSON: whatever the imports print (mujoco.mjx reports a missing
    # `warp` there) and the progress lines go to stderr.
    with contextlib.redirect_stdout(sys.stderr):
        from hexapod_mjx.bench import run_benchmark

        results = run_benchmark(
            params=params,
            log=lambda msg: print(f"[bench] {msg}", file=sys.stderr, flush=True),
            **options,
        )
    write_json_result(results, args.json)
    return 0


# --- walk ----------------------------------------------------------------------------------------
def _add_walk_arguments(parser: argparse.ArgumentParser) -> None:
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
        ctrl = dataclasses.replace(loaded.controller, gait=_walk_gait(args))
    else:
        if args.gait is not None or args.cycle_time is not None:
            raise ValueError(
                "--gait and --cycle-time change the thesis controller: use them with --params thesis"
            )
        loaded = (
            config.default_controller() if args.params == "tuned" else config.load_controller(args.params)
        )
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


def _run_walk(args: argparse.Namespace) -> int:
    with contextlib.redirect_stdout(sys.stderr):
        from hexapod_mjx.eval.walk import Segment, walk_rollout

        try:
            ctrl, command, _ = walk_controller(args)
        except (ValueError, OSError) as e:
            print(f"hexapod walk: {e}", file=sys.stderr)
            return 2
        vx, vy, yaw_rate = command.velocity
        segment = Segment(0.0, vx=vx, vy=vy, yaw_rate=yaw_rate)
        metrics, series = walk_rollout(ctrl, [segment], args.seconds, args.batch[0], args.seed)
        metrics["params"] = args.params
        if args.plot:
            from hexapod_mjx.eval.plots import plot_walk

            plot_walk(ctrl, series, args.plot)
    write_json_result(metrics, args.json)
    return 0 if metrics["falls"] == 0 else 1


def _walk_gait(args: argparse.Namespace):
    from hexapod_mjx.controllers import gait

    default = gait.GaitParams()
    pattern = args.gait or "tripod"
    cycle = args.cycle_time or max(default.cycle_time, gait.shortest_cycle_time(default, pattern))
    duty = float(gait.gait_preset(pattern)[1])
    return gait.GaitParams(pattern=pattern, duty_factor=duty, cycle_time=cycle)


COMMANDS: list[Command] = [
    Command(
        "info",
        "summarise the robot model (masses, heights, sizes, resonances)",
        _add_info_arguments,
        _run_info,
    ),
    Command(
        "bench", "benchmark C MuJoCo vs batched MJX physics throughput", _add_bench_arguments, _run_bench
    ),
    Command(
        "walk",
        "walk a batch of robots with the tuned (or the thesis) controller, print metrics",
        _add_walk_arguments,
        _run_walk,
    ),
    Command(
        "tune",
        "tune the gait by vectorized rollouts (CMA-ES, OpenAI-ES or gradients through MJX)",
        tune_cli.add_arguments,
        tune_cli.run,
    ),
    Command(
        "train",
        "train a residual PPO policy (rsl-rl) on top of the tuned gait; export it to ONNX",
        train_cli.add_arguments,
        train_cli.run,
    ),
    Command(
        "eval",
        "run the evaluation battery on controllers and write an HTML/Markdown/JSON report",
        eval_commands.add_eval_arguments,
        eval_commands.run_eval,
    ),
    Command(
        "export",
        "write a runtime bundle (controller parameters, interface, policy) with a hashed manifest",
        runtime_commands.add_export_arguments,
        runtime_commands.run_export,
    ),
    Command(
        "run",
        "run a bundle in the NumPy runtime on mujoco, udp or replay hardware",
        runtime_commands.add_run_arguments,
        runtime_commands.run_run,
    ),
    Command(
        "hw-sim",
        "serve the C MuJoCo robot on UDP as a stand-in hardware process",
        runtime_commands.add_hw_sim_arguments,
        runtime_commands.run_hw_sim,
    ),
]


def build_parser(commands: Sequence[Command] = COMMANDS) -> argparse.ArgumentParser:
    """The ``hexapod`` argument parser with one subparser per command."""
    parser = argparse.ArgumentParser(prog="hexapod", description="SEA hexapod MuJoCo/MJX toolkit.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for cmd in commands:
        p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.help)
        cmd.add_arguments(p)
        p.set_defaults(_run=cmd.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hexapod`` console script.

    Args:
      argv: arguments without the program name; defaults to ``sys.argv[1:]``.

    Returns:
      The exit status (argparse exits with 2 on bad arguments).
    """
    args = build_parser().parse_args(argv)
    run: Callable[[argparse.Namespace], Any] = args._run
    return int(run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
