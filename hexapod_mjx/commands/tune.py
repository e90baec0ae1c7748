"""``hexapod tune``: tune the gait, show progress, checkpoint, and compare with the thesis defaults.

    hexapod tune --method cmaes --budget-minutes 10 --seed 0 [--json tune.json]
    hexapod tune --resume checkpoints/tune-cmaes-s0        (continues a stopped run exactly)

Each generation is checkpointed in the run directory (``checkpoints/tune-<method>-s<seed>`` by
default: ``state.npz``, ``meta.json`` with config, seeds, versions and commit, ``history.json``,
TensorBoard scalars in ``tensorboard/``). At the end the solution and the thesis defaults are
evaluated side by side on held-out randomized robots (a key stream tuning never uses), and the
solution is written as a controller file (``tuned_gait.json``) that ``hexapod walk --params``
walks.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path
from typing import Any

from hexapod_mjx import scaleout
from hexapod_mjx.commands.args import (
    add_engine_argument,
    finite_float_arg,
    positive_float_arg,
    positive_int_arg,
    refuse,
    write_json_result,
)
from hexapod_mjx.commands.progress import Progress

DEFAULT_ROOT = Path("checkpoints")


HELDOUT_SETTLE_SECONDS = 2.0  # the start of each held-out walk, not scored (`Tuner.heldout`)


def heldout_seconds_arg(text: str) -> float:
    """Parses ``--heldout-seconds``: longer than the held-out walk's unscored start, so it is
    refused before the tuning run, not after it."""
    value = positive_float_arg(text)
    if value <= HELDOUT_SETTLE_SECONDS:
        raise argparse.ArgumentTypeError(
            f"{text!r}: must be > {HELDOUT_SETTLE_SECONDS:g} s (the first {HELDOUT_SETTLE_SECONDS:g} s of "
            "each held-out walk are not scored)"
        )
    return value


def weight_arg(text: str) -> tuple[str, float]:
    """Parses ``--weight NAME=VALUE`` (the field is checked against `ObjectiveWeights` with the
    other options, so an unknown name or a value out of range names the field)."""
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=VALUE, e.g. speed_target=0.33")
    return name.strip(), finite_float_arg(value)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hexapod tune``."""
    parser.add_argument(
        "--method",
        choices=("cmaes", "es", "grad", "guided"),
        default="cmaes",
        help="guided: OpenAI-ES whose samples lean towards the pathwise gradient (guided ES)",
    )
    parser.add_argument("--budget-minutes", type=positive_float_arg, default=10.0, metavar="M")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--generations", type=int, default=0, metavar="N", help="stop after N (0: budget)")
    parser.add_argument(
        "--population", type=int, default=None, metavar="N", help="candidates (cmaes, es, guided)"
    )
    parser.add_argument("--seeds", type=int, default=None, metavar="N", help="robots per candidate")
    parser.add_argument(
        "--grad-seeds", type=int, default=None, metavar="N", help="robots per gradient (grad, guided)"
    )
    parser.add_argument(
        "--guide-alpha",
        type=finite_float_arg,
        default=None,
        metavar="A",
        help="guided: share of the sampling variance in the full space (0-1; 1 is plain ES)",
    )
    parser.add_argument(
        "--guide-subspace", type=int, default=None, metavar="K", help="guided: recent gradients leaned on"
    )
    parser.add_argument(
        "--backward",
        choices=("exact", "smoothed"),
        default="exact",
        help="grad, guided: differentiate the real contact (exact) or a softer one at the same states "
        "(smoothed: params.ContactSmoothing; the rollout itself stays the real model)",
    )
    parser.add_argument("--rollout-seconds", type=positive_float_arg, default=None, metavar="S")
    parser.add_argument(
        "--weight",
        type=weight_arg,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="an objective weight (training.objective.ObjectiveWeights: speed, cost_of_transport, "
        "tilt_rms, tilt_excess, tilt_limit, fall, tracking, speed_shortfall, speed_target, "
        "saturation, saturation_limit); repeat for several",
    )
    parser.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    add_engine_argument(parser)  # grad steps MJX: auto resolves to it, mujoco is refused
    parser.add_argument(
        "--run-dir", metavar="DIR", help="checkpoint directory (default checkpoints/tune-...)"
    )
    parser.add_argument("--resume", metavar="DIR", help="continue the run checkpointed in DIR")
    parser.add_argument("--heldout-robots", type=positive_int_arg, default=32, metavar="N")
    parser.add_argument("--heldout-seconds", type=heldout_seconds_arg, default=10.0, metavar="S")
    parser.add_argument("--no-tensorboard", action="store_true")
    parser.add_argument("--json", metavar="FILE", help="also write the summary to FILE")


def config_from_args(args: argparse.Namespace):
    """The `TuneConfig` of the command line (range errors name the option's field)."""
    import dataclasses

    from hexapod_mjx.params import from_dict, to_dict
    from hexapod_mjx.training.objective import ObjectiveWeights
    from hexapod_mjx.training.tune import TuneConfig

    fields: dict[str, Any] = dict(
        method=args.method,
        seed=args.seed,
        budget_minutes=args.budget_minutes,
        generations=args.generations,
        dtype=args.dtype,
        engine=args.engine,
        backward=args.backward,
    )
    for name in ("population", "seeds", "grad_seeds", "guide_alpha", "guide_subspace"):
        if getattr(args, name) is not None:
            fields[name] = getattr(args, name)
    if args.weight:
        weights = to_dict(ObjectiveWeights())
        weights.update(dict(args.weight))
        fields["weights"] = from_dict(ObjectiveWeights, weights, "--weight")
    config = TuneConfig(**fields)
    if args.rollout_seconds is not None:
        rollout = dataclasses.replace(config.rollout, seconds=args.rollout_seconds)
        config = dataclasses.replace(config, rollout=rollout)
    return config


class _TuneProgress(Progress):
    """Generation, objective, speed and CoT against the budget (`progress.Progress`)."""

    def __init__(self, budget_seconds: float, method: str):
        super().__init__(f"tune {method}", budget_seconds, "s of budget")
        self.best = float("inf")
        self.phase("compiling ...")

    def __call__(self, record: dict) -> None:
        self.best = min(self.best, record["loss"])
        info = (
            f"gen {record['generation']}  loss {record['loss']:.3f} (best {self.best:.3f})  "
            f"speed {record['speed']:.3f} m/s  CoT {record['cost_of_transport']:.2f}  "
            f"limit {record['saturated_fraction']:.1%}  falls {record['fallen']:.2f}"
        )
        self.update(record["elapsed_seconds"], info)


@contextlib.contextmanager
def _quiet():
    yield None


def run(args: argparse.Namespace) -> int:
    """Runs ``hexapod tune``; prints the JSON summary to stdout."""
    with contextlib.redirect_stdout(sys.stderr):
        from hexapod_mjx.training import tune

        if args.resume:
            run_dir = Path(args.resume)
            try:
                config = scaleout.from_main(lambda: tune.load_checkpoint(run_dir))[0]
            except (ValueError, OSError) as e:  # no run there, or one this version cannot read
                return refuse("tune", f"--resume {e}")
        else:
            try:
                config = config_from_args(args)
            except ValueError as e:  # a field out of range, or a combination refused
                return refuse("tune", e)
            run_dir = (
                Path(args.run_dir) if args.run_dir else DEFAULT_ROOT / f"tune-{config.method}-s{config.seed}"
            )
        if not args.resume and scaleout.from_main((run_dir / "meta.json").exists):
            return refuse("tune", f"{run_dir} already holds a run; --resume it or pick --run-dir")
        shown = scaleout.is_main()  # one progress display and one output for a run's processes
        with _TuneProgress(config.budget_minutes * 60.0, config.method) if shown else _quiet() as progress:
            result = tune.run(
                config,
                run_dir,
                resume=bool(args.resume),
                progress=progress,
                tensorboard=not args.no_tensorboard,
            )
        tuner = result.pop("tuner")
        if shown:
            print("[tune] held-out evaluation ...", file=sys.stderr, flush=True)
        heldout = tuner.heldout(
            {"thesis": tuner.x0, "tuned": result["u"]},
            args.heldout_robots,
            args.heldout_seconds,
            HELDOUT_SETTLE_SECONDS,
        )
        summary = summarize(result, heldout, tuner)
        if shown:
            tune.save_solution(run_dir / "tuned_gait.json", tuner, result["u"], summary["metadata"])
    if shown:
        write_json_result(summary, args.json)
    return 0


def summarize(result: dict, heldout: dict, tuner) -> dict:
    """The JSON summary: run facts, the tuned values, held-out thesis vs tuned and their ratios."""
    thesis, tuned = heldout["thesis"], heldout["tuned"]
    body_length = tuner.sim.params.body_length
    facts = {
        "method": result["config"]["method"],
        "seed": result["config"]["seed"],
        "generations": result["generations"],
        "evaluations": result["evaluations"],
        "wall_seconds": result["wall_seconds"],
        "final_loss": result["history"][-1]["loss"] if result["history"] else None,
    }
    comparison = {
        "speed_ratio": tuned["speed"] / thesis["speed"] if thesis["speed"] > 0 else None,
        "cost_of_transport_ratio": tuned["cost_of_transport"] / thesis["cost_of_transport"],
        "tuned_speed_body_lengths_per_s": tuned["speed"] / body_length,
        "body_length_m": body_length,
    }
    return {
        **facts,
        "values": result["values"],
        "heldout": heldout,
        "comparison": comparison,
        "config": result["config"],
        "history": result["history"],
        "metadata": {**facts, "heldout": heldout, "comparison": comparison},
    }
