"""Which controllers the battery evaluates, and running it for each (``hexapod eval``).

Controller names (``hexapod eval``'s `CONTROLLERS`, checked by its `controllers_arg`):
the names every command reads (`config.NAMED_CONTROLLERS`: ``thesis``, ``tuned``, a file) and
the two only an evaluation has (``residual``, ``runtime``):

* ``thesis``: the thesis's controller with its default parameters (`config.thesis_controller`);
* ``tuned``: the tuned gait shipped in ``checkpoints/tuned_gait.json`` (`config.default_controller`);
  skipped with a note while that file does not exist;
* ``residual``: the residual policy shipped in ``checkpoints/residual_policy.{json,npz}``
  (``hexapod train``'s export) on top of the base controller it was trained on (the tuned gait),
  run inside the same MJX rollouts and the C MuJoCo sim-to-sim walk (`eval.walk.policy_step`);
  skipped with a note while none is shipped;
* ``runtime``: the exported NumPy runtime (`eval.runtime_eval`: the runtime's default controller
  exported as a bundle and run by its loop on C MuJoCo), the nominal walk with the pose metrics;
  skipped with a note when `hexapod_mjx.runtime` does not import;
* a path ending in ``.json``: any controller file (`config.load_controller`).

A controller that is not available is never replaced by another: it is listed with its reason.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any, NamedTuple

from hexapod_mjx import scaleout
from hexapod_mjx.controllers import config, residual, walking
from hexapod_mjx.eval import battery, walk


class Evaluation(NamedTuple):
    """Everything the report shows: per evaluated controller its parameters and scenario
    results, the skipped controllers with their reasons, the battery size, seed and timings."""

    controllers: dict[str, walking.WalkingController]  # the base controller for residual
    results: dict[str, dict[str, battery.ScenarioResult]]
    skipped: dict[str, str]
    size: battery.BatterySize
    seed: int
    timings: dict[str, Any]


def resolve_controller(name: str) -> tuple[walking.WalkingController | None, str]:
    """(controller, note) for a name of `CONTROLLERS` or a controller file; (None, reason) when
    it is not available."""
    if name == "thesis":
        return config.thesis_controller().controller, "the thesis controller, default parameters"
    if name == "tuned":
        try:
            loaded = config.default_controller()
        except FileNotFoundError:
            return None, (
                f"skipped: checkpoints/{config.DEFAULT_FILE} does not exist yet "
                "(no tuned gait has been shipped)"
            )
        return (
            loaded.controller,
            f"checkpoints/{config.DEFAULT_FILE} ({loaded.metadata.get('name', 'tuned gait')})",
        )
    if name == "residual":
        found = residual_policy()
        if found is None:
            return None, (
                f"skipped: checkpoints/{RESIDUAL_POLICY}.json does not exist yet "
                "(no residual policy has been shipped)"
            )
        base, _, doc = found
        training = doc.get("training", {})
        return base.controller, (
            f"checkpoints/{RESIDUAL_POLICY}.json: PPO residual ({training.get('iterations', '?')} "
            f"iterations, {training.get('env_steps', 0) / 1e6:.1f} M steps) on "
            f"{doc.get('base_controller_name', 'its base controller')}"
        )
    if name == "runtime":
        from hexapod_mjx.eval import runtime_eval

        missing = runtime_eval.runtime_available()
        if missing:
            return None, f"skipped: {missing}"
        which = _runtime_controller_file().metadata.get("name", "tuned gait")
        return _runtime_controller_file().controller, (
            f"the exported NumPy runtime ({which}, the runtime's default) on C MuJoCo through "
            "hexapod_mjx.runtime's export, loader, controller and loop: nominal walk, pose metrics"
        )
    return config.named_controller(name).controller, f"controller file {name}"


def evaluate(
    names: list[str],
    size: battery.BatterySize,
    seed: int = battery.SEED,
    log: Callable[[str], None] = lambda _: None,
    split: bool = False,
    engine: str = "mjx",
) -> Evaluation:
    """Runs the battery for every available controller of `names`, in order, the batch
    simulator on `engine` (`sim.HexapodSim`; the runtime controller runs its own C MuJoCo).

    `split`: in a run of several processes (``hexapod --processes N eval``, `scaleout`) every
    process calls it and the available controllers are dealt out in turn, the k-th to process
    k mod N, which runs its whole battery (the same batches, so the same compiled programs and
    results as in one process); the results are then gathered, so every process returns the
    one-process run's evaluation (timings aside).

    When the residual policy is among them, the other MJX controllers run with its zero policy
    (`walk.zero_policy`: the same network with a zero output layer, so their action is exactly
    0 and the walk is the base controller's, bit for bit): every MJX controller then runs the
    same compiled programs (`walk.closed_loop_scan` traces the controller's numbers and the
    policy's weights), one compilation per floor instead of one per controller and floor.
    """
    controllers: dict[str, walking.WalkingController] = {}
    results: dict[str, dict[str, battery.ScenarioResult]] = {}
    skipped: dict[str, str] = {}
    timings: dict[str, Any] = {}
    found = residual_policy() if "residual" in names else None
    shared = None if found is None else walk.zero_policy(found[1])
    where = scaleout.place()
    dealt = 0
    for name in names:
        ctrl, note = resolve_controller(name)
        if ctrl is None:
            skipped[name] = note
            log(f"{name}: {note}")
            continue
        controllers[name] = ctrl
        dealt += 1
        if split and (dealt - 1) % where.world_size != where.rank:
            continue  # another process's
        log(f"{name}: {note}")
        start = time.perf_counter()
        if name == "runtime":
            results[name], parts = _run_runtime(size, seed, log)
        else:
            policy = found[1] if name == "residual" else shared
            results[name], parts = battery.run_battery(ctrl, size, seed, log, policy, engine)
        timings[name] = {**parts, "total_s": time.perf_counter() - start}
    if split and where.world_size > 1:
        scaleout.barrier()  # the processes that finish first wait without CPU
        everyone: tuple[dict, dict] = ({}, {})
        for share in scaleout.gather_objects((results, timings)):
            everyone[0].update(share[0])
            everyone[1].update(share[1])
        results = {n: everyone[0][n] for n in controllers}  # in the order of `names`
        timings = {n: everyone[1][n] for n in controllers}
    return Evaluation(controllers, results, skipped, size, seed, timings)


RESIDUAL_POLICY = "residual_policy"  # checkpoints/residual_policy.{json,npz,onnx}


def residual_policy(
    path: str | None = None,
) -> tuple[config.ControllerFile, walk.ResidualPolicy, dict[str, Any]] | None:
    """(base controller file, policy, metadata) of a policy exported by ``hexapod train``:
    `path` is its ``policy.json`` (the ``policy.npz`` beside it holds the operations); default
    the shipped ``checkpoints/residual_policy.json``. None when the default is not shipped."""
    import json
    import pathlib
    from importlib import resources

    from hexapod_mjx.runtime.bundle import check_policy_scales, policy_scales_of
    from hexapod_mjx.runtime.policy import load_ops

    if path is None:
        meta = pathlib.Path(str(resources.files("hexapod_mjx.checkpoints") / f"{RESIDUAL_POLICY}.json"))
        if not meta.is_file():
            return None
    else:
        meta = pathlib.Path(path)
    doc = json.loads(meta.read_text(encoding="utf-8"))
    scales = policy_scales_of(doc)
    check_policy_scales(scales, str(meta))
    ops = load_ops(meta.with_suffix(".npz"))
    base = config.parse_controller_document(doc["base_controller"], f"{meta}: base_controller")
    return base, walk.ResidualPolicy(ops, residual.ResidualScales(*scales)), doc


def _runtime_controller_file() -> config.ControllerFile:
    """The runtime's default controller (`config.default_controller_or_thesis`: the tuned gait
    when it ships, else the thesis controller) with the battery's nominal command."""
    return config.default_controller_or_thesis()._replace(
        command=config.NominalCommand(speed=battery.NOMINAL_SPEED)
    )


def _run_runtime(
    size: battery.BatterySize, seed: int, log: Callable[[str], None]
) -> tuple[dict[str, battery.ScenarioResult], dict[str, Any]]:
    """The runtime's nominal walk: `size.sim_to_sim_robots` robots (one process, C MuJoCo)."""
    from hexapod_mjx.eval import runtime_eval

    start = time.perf_counter()
    controller = _runtime_controller_file()
    values = runtime_eval.runtime_nominal_walk(controller, size.seconds, size.sim_to_sim_robots, seed)
    scenario = next(s for s in battery.scenarios(size) if s.name == "nominal")
    scenario = dataclasses.replace(scenario, what=f"{scenario.what}, run by the exported runtime on C MuJoCo")
    summary = battery.summarize_metrics(values)
    elapsed = time.perf_counter() - start
    log(f"runtime: {size.sim_to_sim_robots} robots x {size.seconds:g} s (after bring-up) in {elapsed:.1f} s")
    return {"nominal": battery.ScenarioResult(scenario, summary, None)}, {"runtime_s": elapsed}
