"""``hexapod export``: the runtime bundle of a controller (and a residual policy), with a hashed
manifest.

    hexapod export --out DIR [--params FILE] [--policy FILE.onnx] [--residual-gain G] [--no-native-tick]

Prints the bundle's manifest as JSON; a refused input (a non-empty directory, a bad policy scale
or gain, a controller file that does not validate) is one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import json

from hexapod_mjx.commands.args import refuse, unit_fraction_arg


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``hexapod export``."""

    parser.add_argument("--out", required=True, metavar="DIR", help="the bundle directory to create")
    parser.add_argument(
        "--params",
        metavar="thesis|tuned|FILE",
        help="controller: the thesis defaults, the tuned gait or a controller file (default: the tuned "
        "gait checkpoints/tuned_gait.json when installed, else the thesis controller)",
    )
    parser.add_argument("--policy", metavar="FILE.onnx", help="residual policy exported by rsl-rl (optional)")
    parser.add_argument(
        "--residual-gain",
        type=unit_fraction_arg,
        default=None,
        metavar="G",
        help="share of the policy's residual to apply, in (0, 1] (default: the policy metadata's "
        "residual_gain, else 1)",
    )
    parser.add_argument(
        "--no-native-tick",
        action="store_true",
        help="do not write tick.c, the walking tick as generated C (`hexapod run --tick-backend native` "
        "then refuses the bundle)",
    )


def run(args: argparse.Namespace) -> int:
    """Writes the bundle and prints its manifest (exit 0; 2 when an input is refused).

    With a policy from ``hexapod train`` (its ``.json`` metadata beside the ONNX file), the action
    scales, the residual gain and, unless ``--params`` is given, the base controller come from
    that file, so the bundle runs the policy on the controller it was trained on; other ONNX files
    get the residual task's default scales. ``--residual-gain`` overrides the gain."""
    from hexapod_mjx.controllers import config
    from hexapod_mjx.export.bundle import export_bundle
    from hexapod_mjx.runtime import bundle
    from hexapod_mjx.runtime.policy import training_metadata

    try:
        trained = training_metadata(args.policy) if args.policy else None
        if args.params:
            controller = config.named_controller(args.params)
        elif trained is not None:
            controller = config.parse_controller_document(
                trained["base_controller"], "policy metadata base_controller"
            )
        else:
            controller = config.default_controller_or_thesis()
    except (ValueError, OSError) as e:
        return refuse("export", e)
    scales = None
    if trained is not None:
        scales = bundle.policy_scales_of(trained)
    elif args.policy:
        from hexapod_mjx.controllers import residual  # the scales the residual task trains with

        scales = residual.DEFAULT_SCALES
    if args.residual_gain is not None:
        if scales is None:
            return refuse("export", "--residual-gain needs --policy")
        scales = scales._replace(gain=args.residual_gain)
    try:
        out = export_bundle(
            args.out,
            controller,
            policy_onnx=args.policy,
            policy_scales=scales,
            native_tick=not args.no_native_tick,
        )
    except ValueError as e:  # a refused input (it names the field)
        return refuse("export", e)
    print(json.dumps(bundle.load_bundle(out).manifest, indent=2))
    return 0
