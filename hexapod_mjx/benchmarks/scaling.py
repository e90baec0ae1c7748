"""Throughput of ``hexapod tune`` and ``hexapod train`` with one process and with N, in turns
(``hexapod bench-scaling``, `hexapod_mjx.commands.bench_scaling`).

Each repeat runs the command once with ``--processes 1`` and once with ``--processes N`` (the same
seed and settings, a fresh run directory each time) and reads the run's own per-generation
(per-iteration) clock from its history, so compilation is not counted: tune reports seconds per
generation after the first and generations per 10 minutes, train PPO env-steps/s (env stepping
and updates) after the first iteration.

With ``engines`` (``hexapod bench-scaling tune|train --engines``) each repeat runs the command on
both physics engines (``--engine mjx`` and ``--engine mujoco``), each with one process and with N
(the C engine's processes share the cores: `engine_mujoco.default_threads`), and reports each
engine's best configuration on all cores and ``engine_ratio_mujoco_to_mjx``, the C engine's
throughput over MJX's (generations per unit time for tune, env-steps/s for train), same run.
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


def _engine(engine: str | None) -> list[str]:
    return [] if engine is None else ["--engine", engine]


def tune_seconds_per_generation(
    processes: int, generations: int, run_dir: Path, engine: str | None = None
) -> float:
    """Mean seconds per generation of a default ``hexapod tune`` run, generations 2 to N."""
    _hexapod(
        processes,
        ["tune", "--generations", str(generations), "--run-dir", str(run_dir), "--no-tensorboard"]
        + ["--heldout-robots", "1", "--heldout-seconds", "2.5", *_engine(engine)],
    )
    history = json.loads((run_dir / "history.json").read_text())
    clock = [r["elapsed_seconds"] for r in history]
    return (clock[-1] - clock[0]) / (len(clock) - 1)


def train_steps_per_s(processes: int, iterations: int, run_dir: Path, engine: str | None = None) -> float:
    """PPO env-steps/s (collection and update) of a default ``hexapod train`` run, iterations 2
    to N (the run's own clock)."""
    _hexapod(
        processes,
        [
            "train",
            "--max-iterations",
            str(iterations),
            "--no-eval",
            "--run-dir",
            str(run_dir),
            *_engine(engine),
        ],
    )
    history = json.loads((run_dir / "history.json").read_text())
    steps = history[-1]["env_steps"] - history[0]["env_steps"]
    return steps / (history[-1]["elapsed_s"] - history[0]["elapsed_s"])


def _rows(workload: str, processes: int, generations: int, iterations: int, repeats: int, engines) -> dict:
    """{engine: {process count: [measurement per repeat]}}, the runs interleaved per repeat."""
    rows: dict[Any, dict[int, list[float]]] = {e: {1: [], processes: []} for e in engines}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(repeats):
            for engine, by_n in rows.items():
                for n, values in by_n.items():
                    run_dir = Path(tmp) / f"{workload}-{engine}-{n}-{r}"
                    if workload == "tune":
                        values.append(tune_seconds_per_generation(n, generations, run_dir, engine))
                    else:
                        values.append(train_steps_per_s(n, iterations, run_dir, engine))
    return rows


def _summary(workload: str, processes: int, rows: dict[int, list[float]]) -> dict[str, Any]:
    one, many = (sum(rows[n]) / len(rows[n]) for n in rows)
    if workload == "tune":
        return {
            "seconds_per_generation": {str(n): [round(v, 2) for v in rows[n]] for n in rows},
            "generations_per_10_min": {"1": round(600 / one, 1), str(processes): round(600 / many, 1)},
            "scaling": round(one / many, 3),
            "best_per_10_min": round(600 / min(one, many), 1),
        }
    return {
        "env_steps_per_s": {str(n): [round(v, 1) for v in rows[n]] for n in rows},
        "scaling": round(many / one, 3),
        "best_env_steps_per_s": round(max(one, many), 1),
    }


def compare(
    workload: str, processes: int, generations: int, iterations: int, repeats: int, engines: bool = False
) -> dict[str, Any]:
    """`repeats` pairs of runs of `workload` ("tune" or "train"), one process then `processes`
    (with `engines`: for each physics engine, module docstring); the result as
    ``hexapod bench-scaling`` prints it."""
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    result: dict[str, Any] = {"workload": workload, "processes": processes, "date": started}
    if not engines:
        rows = _rows(workload, processes, generations, iterations, repeats, (None,))[None]
        summary = _summary(workload, processes, rows)
        summary.pop("best_per_10_min", None)
        summary.pop("best_env_steps_per_s", None)
        return result | summary
    rows = _rows(workload, processes, generations, iterations, repeats, ("mjx", "mujoco"))
    per = {e: _summary(workload, processes, r) for e, r in rows.items()}
    key = "best_per_10_min" if workload == "tune" else "best_env_steps_per_s"
    return result | {
        "engines": per,
        "engine_ratio_mujoco_to_mjx": round(per["mujoco"][key] / per["mjx"][key], 3),
    }
