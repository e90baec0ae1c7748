"""``hexapod info``: the robot model's summary, its parameter document, or its MJCF.

hexapod info [--params] [--xml FILE]     (--params > docs/PARAMETERS.md regenerates that file)
"""

from __future__ import annotations

import argparse
import sys

from hexapod_mjx.params import HexapodParams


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
    from hexapod_mjx.identification import joint_resonances

    for j, r in enumerate(joint_resonances(params), start=1):
        lines.append(
            f"  joint {j}                  {r['free_rotor_hz']:.1f} Hz rotor free, "
            f"{r['held_rotor_hz']:.1f} Hz rotor held (J_l {r['link_inertia']:.4g} kg m^2)"
        )
    return "\n".join(lines) + "\n"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--params",
        action="store_true",
        help="print docs/PARAMETERS.md (derived quantities and the parameter table) instead of the summary",
    )
    parser.add_argument("--xml", metavar="FILE", help="write the generated MJCF to FILE")


def run(args: argparse.Namespace) -> int:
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
