"""Throughput of ``hexapod tune`` and ``hexapod train`` with one process and with N, in turns
(``hexapod bench-scaling``, `hexapod_mjx.commands.bench_scaling`).

Each repeat runs the command once with ``--processes 1`` and once with ``--processes N`` (the same
seed and settings, a fresh run directory each time) and reads the run's own per-generation
(per-iteration) clock from its history, so compilation is not counted: tune reports seconds per
generation after the first and generations per 10 minutes, train PPO env-steps/s (env stepping
and updates) after the first iteration.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def _hexapod(processes: int, argv: list[str]) -> None:
    command = [sys.executable, "-m", "hexapod_mjx.cli", "--processes", str(processes), *argv]
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)


def tune_seconds_per_generation(processes: int, generations: int, run_dir: Path) -> float:
    """Mean seconds per generation of a default ``hexapod tune`` run, generations 2 to N."""
    _hexapod(
        processes,
        ["tune", "--generations", str(generations), "--run-dir", str(run_dir), "--no-tensorboard"]
        + ["--heldout-robots", "1", "--heldout-seconds", "2.5"],
    )
    history = json.loads((run_dir / "history.json").read_text())
    clock = [r["elapsed_seconds"] for r in history]
    return (clock[-1] - clock[0]) / (len(clock) - 1)


def train_steps_per_s(processes: int, iterations: int, run_dir: Path) -> float:
    """PPO env-steps/s (collection and update) of a default ``hexapod train`` run, iterations 2
    to N (the run's own clock)."""
    _hexapod(
        processes, ["train", "--max-iterations", str(iterations), "--no-eval", "--run-dir", str(run_dir)]
    )
    history = json.loads((run_dir / "history.json").read_text())
    steps = history[-1]["env_steps"] - history[0]["env_steps"]
    return steps / (history[-1]["elapsed_s"] - history[0]["elapsed_s"])


def compare(workload: str, processes: int, generations: int, iterations: int, repeats: int) -> dict[str, Any]:
    """`repeats` pairs of runs of `workload` ("tune" or "train"), one process then `processes`;
    the result as ``hexapod bench-scaling`` prints it."""
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    rows: dict[int, list[float]] = {1: [], processes: []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(repeats):
            for n in rows:
                run_dir = Path(tmp) / f"{workload}-{n}-{r}"
                if workload == "tune":
                    rows[n].append(tune_seconds_per_generation(n, generations, run_dir))
                else:
                    rows[n].append(train_steps_per_s(n, iterations, run_dir))
    one, many = (sum(rows[n]) / len(rows[n]) for n in rows)
    result: dict[str, Any] = {"workload": workload, "processes": processes, "date": started}
    if workload == "tune":
        return result | {
            "seconds_per_generation": {str(n): [round(v, 2) for v in rows[n]] for n in rows},
            "generations_per_10_min": {"1": round(600 / one, 1), str(processes): round(600 / many, 1)},
            "scaling": round(one / many, 3),
        }
    return result | {
        "env_steps_per_s": {str(n): [round(v, 1) for v in rows[n]] for n in rows},
        "scaling": round(many / one, 3),
    }
