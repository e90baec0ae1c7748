"""The equal-wall-clock table of tuning methods: each run's solution at each budget, on the same
held-out robots (``hexapod tune-table``, docs/TUNING.md).

A run's solution at a budget of M minutes is the one it recommended after the last generation
that finished within M minutes of its wall clock, compilation included (`tune.solution_at`), so
one 30-minute run also gives its 5- and 10-minute results. Every solution and the thesis
defaults are then walked on the same randomized robots from a key stream tuning never uses
(`Tuner.heldout`), on one engine, so the held-out losses compare across methods.

    hexapod tune-table checkpoints/tune-* [--minutes 5,10,30] [--heldout-robots 16] [--json FILE]
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hexapod_mjx.params import to_dict
from hexapod_mjx.sim import resolve_engine
from hexapod_mjx.training.tune import GRADIENT_METHODS, TuneConfig, Tuner, load_checkpoint, solution_at

CHUNK = 8  # candidates per held-out call (x robots): 128 rollouts at 16 robots, as gradient_quality
HELDOUT_KEYS = (
    "loss",
    "speed",
    "cost_of_transport",
    "tilt_max",
    "tilt_max_all",
    "falls",
    "saturated_fraction",
)


def method_label(config: TuneConfig) -> str:
    """The table's name of a run's method: ``grad`` / ``guided``, suffixed ``-smoothed`` for the
    smoothed-contact backward."""
    smoothed = config.method in GRADIENT_METHODS and config.backward == "smoothed"
    return config.method + ("-smoothed" if smoothed else "")


def tuning_table(
    run_dirs: Sequence[Path],
    minutes: Sequence[float],
    robots: int,
    seconds: float,
    settle_seconds: float,
    engine: str = "auto",
    log: Callable[[str], None] = lambda _msg: None,
) -> dict[str, Any]:
    """The rows (run x budget: method, seed, generations and rollouts within the budget, the
    held-out terms), the mean and spread over seeds per (budget, method), and the winner per
    budget (the lowest mean held-out loss).

    Raises:
      ValueError: a directory without a tuning run or its per-generation solutions, or runs
        tuned on different objectives (weights or rollout), whose losses do not compare.
    """
    runs = [(Path(d), load_checkpoint(Path(d))[0]) for d in run_dirs]
    objective = {(c.weights, c.rollout) for _, c in runs}
    if len(objective) != 1:
        raise ValueError(
            "the runs were tuned on different objectives (weights or rollout); their losses do not compare"
        )
    weights, rollout = objective.pop()
    evaluator = Tuner(TuneConfig(engine=engine, weights=weights, rollout=rollout))
    candidates: dict[str, np.ndarray] = {"thesis": np.asarray(evaluator.x0)}
    rows = []
    for run_dir, config in runs:
        for budget in minutes:
            u, record = solution_at(run_dir, budget)
            row: dict[str, Any] = {
                "run": run_dir.name,
                "method": method_label(config),
                "seed": config.seed,
                "budget_minutes": budget,
                "robots_per_candidate": config.seeds,
                "population": config.population,
                "grad_seeds": config.grad_seeds,
            }
            if u is not None:
                name = f"{run_dir.name}@{budget:g}"
                candidates[name] = u
                row.update(
                    candidate=name,
                    generations=record["generation"],
                    robot_rollouts=record["evaluations"],
                    elapsed_seconds=record["elapsed_seconds"],
                )
            rows.append(row)
    names = list(candidates)
    heldout: dict[str, dict[str, float]] = {}
    for i in range(0, len(names), CHUNK):
        chunk = names[i : i + CHUNK]
        log(f"held-out: candidates {i + 1}-{i + len(chunk)} of {len(names)}, {robots} robots x {seconds:g} s")
        heldout.update(evaluator.heldout({n: candidates[n] for n in chunk}, robots, seconds, settle_seconds))
    thesis = {k: heldout["thesis"][k] for k in HELDOUT_KEYS}
    for row in rows:
        # a budget no generation finished within returns the start: the thesis defaults
        got = heldout[row["candidate"]] if "candidate" in row else heldout["thesis"]
        row.update({f"heldout_{k}": got[k] for k in HELDOUT_KEYS})
    summary = []
    for budget in minutes:
        for method in dict.fromkeys(r["method"] for r in rows):
            cell = [r for r in rows if r["budget_minutes"] == budget and r["method"] == method]
            losses = np.array([r["heldout_loss"] for r in cell])
            summary.append(
                {
                    "budget_minutes": budget,
                    "method": method,
                    "seeds": len(cell),
                    "heldout_loss_mean": float(losses.mean()),
                    "heldout_loss_std": float(losses.std(ddof=1)) if len(cell) > 1 else float("nan"),
                    "heldout_speed_mean": float(np.mean([r["heldout_speed"] for r in cell])),
                    "heldout_cost_of_transport_mean": float(
                        np.mean([r["heldout_cost_of_transport"] for r in cell])
                    ),
                    "generations_mean": float(np.mean([r.get("generations", 0) for r in cell])),
                }
            )
    winner = {}
    for budget in minutes:
        cells = [s for s in summary if s["budget_minutes"] == budget]
        winner[f"{budget:g}"] = min(cells, key=lambda s: s["heldout_loss_mean"])["method"]
    return {
        "heldout_robots": robots,
        "heldout_seconds": seconds,
        "heldout_settle_seconds": settle_seconds,
        "engine": resolve_engine(engine),
        "thesis": thesis,
        "rows": rows,
        "summary": summary,
        "winner": winner,
        "rollout": to_dict(rollout),
        "weights": to_dict(weights),
    }
