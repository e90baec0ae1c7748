"""The evaluation battery and its report: `hexapod eval --quick` end to end (what CI runs), the
HTML report opened in headless Chromium, and the battery's scenario physics.

The quick battery runs once per module in a subprocess (``MUJOCO_GL=egl`` must be set before
mujoco loads, for the GIF: the command sets it, in every process; JAX's persistent cache as in
conftest): about 1-2 minutes.
"""

from __future__ import annotations

import dataclasses
import html
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from hexapod_mjx.eval import battery, evaluate, runtime_eval
from hexapod_mjx.eval.walk import Segment
from hexapod_mjx.sim import HexapodSim, slope_gravity

CACHE = os.environ.get("HEXAPOD_JAX_CACHE", str(pathlib.Path(__file__).parent.parent / ".jax_cache"))
FIGURES = (
    "walk.png",
    "joint_tracking.png",
    "speeds.png",
    "scenarios.png",
    "push.png",
    "sim_to_sim.png",
    "frf.png",
    "survival_curve.png",
)


def _quick_eval(
    out: pathlib.Path, processes: int, controllers: str = "thesis,residual,runtime"
) -> subprocess.CompletedProcess:
    """`hexapod --processes N eval --quick`: by default the thesis controller, the shipped
    residual policy (skipped when none is shipped) and the runtime (when it imports). The tuned
    gait runs the thesis controller's code path and compiled programs, so it is left out to save
    its run time."""
    env = {  # without MUJOCO_GL: the command sets it for its processes before mujoco loads
        **{k: v for k, v in os.environ.items() if k != "MUJOCO_GL"},
        "JAX_COMPILATION_CACHE_DIR": CACHE,
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "1",
    }
    command = [sys.executable, "-m", "hexapod_mjx.cli", "--processes", str(processes), "eval", "--quick"]
    command += ["--controllers", controllers, "--out", str(out)]
    return subprocess.run(command, env=env, capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    """`hexapod eval --quick` in one process (`_quick_eval`)."""
    out = tmp_path_factory.mktemp("eval") / "report"
    run = _quick_eval(out, 1)
    assert run.returncode == 0, run.stderr[-3000:]
    paths = json.loads(run.stdout)
    print(f"hexapod eval --quick: {paths['wall_s']} s")
    return out, paths


def test_quick_report_writes_metrics_for_every_scenario(quick_report):
    out, paths = quick_report
    metrics = json.loads((out / "metrics.json").read_text())
    run = json.loads((out / "run.json").read_text())
    # controller -> scenario -> metric -> {mean, std, n}; what is not available is skipped, with why
    runtime = runtime_eval.runtime_available() is None
    residual = evaluate.residual_policy() is not None
    evaluated = ["thesis"] + (["residual"] if residual else []) + (["runtime"] if runtime else [])
    assert list(metrics) == evaluated
    assert set(run["skipped"]) == {"residual", "runtime"} - set(evaluated)
    assert all(run["skipped"].values())
    per = metrics["thesis"]
    expected = {s.name for s in battery.scenarios(battery.QUICK)} | {"sim_to_sim_c"}
    assert set(per) == expected == set(run["scenarios"])
    assert list(per) == [s.name for s in battery.scenarios(battery.QUICK)] + ["sim_to_sim_c"]  # in order
    if residual:  # the whole battery, with the policy in the MJX and the C MuJoCo loops
        assert set(metrics["residual"]) == expected
        assert metrics["residual"]["nominal"]["survival"]["mean"] == 1.0
        assert metrics["residual"]["nominal"]["speed_mps"]["mean"] == pytest.approx(
            battery.NOMINAL_SPEED, rel=0.25
        )
    tiers = {s.name: s.tier for s in battery.scenarios(battery.QUICK)}
    for scenario, values in per.items():
        assert set(values) == set(battery.METRIC_UNITS), scenario
        robots = battery.QUICK.tier(tiers[scenario])[0] if scenario in tiers else 1
        assert values["survival"]["n"] == robots
        for metric, stat in values.items():
            interval = {"ci_low", "ci_high"} if metric in battery.RATES else set()
            assert set(stat) == {"mean", "std", "n"} | interval
        low, high = values["survival"]["ci_low"], values["survival"]["ci_high"]
        assert 0.0 <= low <= values["survival"]["mean"] <= high <= 1.0
        assert values["mobility"]["mean"] <= values["survival"]["mean"]  # a mobile robot stood
    # the hard tier is hard: the largest push topples robots the smallest leaves standing
    hard = [n for n, t in tiers.items() if t == "hard"]
    assert {"hard_push_3Ns", "hard_push_18Ns", "hard_slope_up_10deg", "hard_friction_0.3"} <= set(hard)
    assert per["hard_push_18Ns"]["survival"]["mean"] < per["hard_push_3Ns"]["survival"]["mean"] == 1.0
    assert all(per[s]["survival"]["mean"] == 1.0 for s in ("nominal", "speed_0.05", "speed_0.25", "payload"))
    # the commanded speeds come out in order, each within 25 % of its command up to 0.4 m/s
    speeds = [per[s]["speed_mps"]["mean"] for s in ("speed_0.05", "nominal", "speed_0.25", "speed_0.40")]
    assert speeds == sorted(speeds)
    assert np.allclose(speeds, [0.05, 0.12, 0.25, 0.4], rtol=0.25)
    assert per["turn_in_place"]["yaw_rate_tracking_rms_radps"]["mean"] < 0.1 < battery.TURN_RATE
    # the scenario physics reaches the simulation: pushes tilt, soft springs deflect more,
    # low friction slips
    assert per["push"]["roll_max_abs_rad"]["mean"] > 2 * per["nominal"]["roll_max_abs_rad"]["mean"]
    soft, stiff = (
        per[s]["peak_spring_deflection_fraction"]["mean"] for s in ("springs_-20%", "springs_+20%")
    )
    assert soft > stiff
    assert per["friction_0.4"]["foot_slip_mps"]["mean"] > 2 * per["friction_1.0"]["foot_slip_mps"]["mean"]
    # sim-to-sim: C MuJoCo walks like its MJX twin from the same start
    mjx, c = per["sim_to_sim_mjx"], per["sim_to_sim_c"]
    assert c["speed_mps"]["mean"] == pytest.approx(mjx["speed_mps"]["mean"], rel=0.15)
    assert c["cot_electrical"]["mean"] == pytest.approx(mjx["cot_electrical"]["mean"], rel=0.15)
    if runtime:  # the exported runtime (its default controller) on C MuJoCo walks the nominal command
        nominal = metrics["runtime"]["nominal"]
        assert list(metrics["runtime"]) == ["nominal"] and nominal["survival"]["mean"] == 1.0
        assert nominal["speed_mps"]["mean"] == pytest.approx(battery.NOMINAL_SPEED, rel=0.2)
        assert nominal["pitch_max_abs_rad"]["mean"] < 0.05
    assert paths["notes"] == []  # every figure, the GIF included, was made
    for name in (*FIGURES, "walk.gif", "report.md", "report.html"):
        assert (out / name).stat().st_size > 1000, name


def test_two_processes_write_the_one_process_metrics_once(quick_report, tmp_path):
    """``hexapod --processes 2 eval --quick --controllers residual,runtime``: the controllers
    dealt out to the two processes (residual to process 0, runtime to process 1), each running
    its whole battery, the results gathered; process 0 logs and writes the report: the
    one-process run's metrics of those controllers, bit for bit (the same batches: the same
    compiled programs). The thesis controller is left out (its battery would double the run);
    the residual's battery runs the policy in the thesis controller's loop."""
    out = tmp_path / "report"
    run = _quick_eval(out, 2, "residual,runtime")
    assert run.returncode == 0, run.stderr[-3000:]
    paths = json.loads(run.stdout)
    assert paths["markdown"] == str(out / "report.md")  # process 0's document
    assert paths["notes"] == [] and (out / "walk.gif").stat().st_size > 1000  # rendered there too
    assert len(re.findall(r"\[eval\] report in", run.stderr)) == 1
    one = json.loads((quick_report[0] / "metrics.json").read_text())
    one = {name: metrics for name, metrics in one.items() if name in ("residual", "runtime")}
    assert len(one) == 2  # a controller for each process (the shipped policy; the runtime imports)
    two = json.loads((out / "metrics.json").read_text())
    assert list(two) == list(one) and two == one
    assert json.loads((out / "run.json").read_text())["evaluated"] == list(one)


def test_markdown_summary_has_the_thesis_table_and_its_figures(quick_report):
    out, _ = quick_report
    md = (out / "report.md").read_text()
    for row in (
        "largest roll while walking",
        "joint tracking error, with feedforward",
        "top speed",
        "cost of transport",
        "push recovery",
        "Push protocols beside the anchors",
        "legged_gym (push_robots)",
        "Hard tier: survival",
        "Hard tier: the survivors",
        "Hard tier: mobility",
    ):
        assert row in md
    assert "0.033" in md and "0.010" in md and "RHex 0.55" in md
    linked = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert sorted(linked) == sorted((*FIGURES, "walk.gif"))


# --- headless Chromium ---------------------------------------------------------------------------
CHECK = """<script>
window.addEventListener("load", () => {
  const images = [...document.images].map(
    i => i.complete && i.naturalWidth > 0 && i.getBoundingClientRect().height > 0);
  const tables = [...document.querySelectorAll("table")].map(
    t => t.rows.length > 1 && t.getBoundingClientRect().height > 0);
  document.body.setAttribute("data-check", JSON.stringify({images, tables}));
});
</script></body>"""


def _chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        if os.environ.get("HEXAPOD_REQUIRE_CHROMIUM") == "1":
            pytest.fail(
                "HEXAPOD_REQUIRE_CHROMIUM=1 but no chromium on PATH (Debian: apt-get install chromium)"
            )
        pytest.skip("no chromium on PATH (Debian: apt-get install chromium; .ci/run installs it)")
    return path


def open_in_chromium(page: pathlib.Path) -> tuple[dict, list[str]]:
    """Loads a copy of `page` with a checker script in headless Chromium; returns, per image and
    table, whether it rendered (loaded, non-empty, laid out), and the console messages."""
    checked = page.with_name(page.stem + "_checked.html")
    checked.write_text(page.read_text(encoding="utf-8").replace("</body>", CHECK), encoding="utf-8")
    run = subprocess.run(
        [
            _chromium(),
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--enable-logging=stderr",
            "--v=0",
            "--virtual-time-budget=10000",
            "--dump-dom",
            checked.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    found = re.search(r'data-check="([^"]*)"', run.stdout)
    assert found, "the page's load event never ran: " + run.stdout[:500]
    console = [line for line in run.stderr.splitlines() if ":CONSOLE" in line]
    return json.loads(html.unescape(found.group(1))), console


def test_html_report_renders_every_figure_and_table_in_chromium(quick_report):
    out, _ = quick_report
    check, console = open_in_chromium(out / "report.html")
    assert console == []
    assert len(check["images"]) == len(FIGURES) + 1 and all(check["images"])  # + the GIF
    assert len(check["tables"]) >= 5 and all(check["tables"])
    assert "data:image/png;base64," in (out / "report.html").read_text()  # self-contained


def test_the_chromium_check_sees_a_broken_image_and_a_script_error(tmp_path):
    page = tmp_path / "broken.html"
    page.write_text(
        "<!doctype html><html><body><table><tr><th>a</th></tr><tr><td>1</td></tr></table>"
        "<table></table><img src='data:image/png;base64,AAAA' alt='x'>"
        "<script>console.error('boom'); undefinedFunction();</script></body></html>"
    )
    check, console = open_in_chromium(page)
    assert check == {"images": [False], "tables": [True, False]}
    assert any("boom" in line for line in console) and any("undefinedFunction" in line for line in console)


# --- scenario physics (no simulation) -------------------------------------------------------------
def test_payload_and_parameter_shifts_change_the_robot_as_stated():
    sim = HexapodSim()
    nominal = sim.nominal_variation()
    t = sim.torso_id
    segments = (Segment(0.0, vx=0.1),)
    v = battery.scenario_variation(sim, battery.Scenario("p", "", segments, payload=battery.PAYLOAD_MASS))
    m0 = float(nominal.body_mass[t])
    assert float(v.body_mass[t]) == pytest.approx(m0 + battery.PAYLOAD_MASS)
    shift = np.asarray(v.body_ipos[t] - nominal.body_ipos[t])
    assert np.allclose(
        shift, np.asarray(battery.PAYLOAD_OFFSET) * battery.PAYLOAD_MASS / (m0 + 1.0), atol=1e-6
    )
    assert np.all(np.asarray(v.body_inertia[t]) >= np.asarray(nominal.body_inertia[t]))
    assert float(np.asarray(v.body_mass).sum()) == pytest.approx(
        float(np.asarray(nominal.body_mass).sum()) + 1.0
    )
    s = battery.scenario_variation(
        sim, battery.Scenario("s", "", segments, spring_scale=0.8, friction=0.4, delay=0.015, noise=False)
    )
    assert np.allclose(s.tendon_stiffness, 0.8 * nominal.tendon_stiffness)
    assert np.allclose(s.pair_friction[:, :2], 0.4) and np.allclose(
        s.pair_friction[:, 2:], nominal.pair_friction[:, 2:]
    )
    assert float(s.delay) == pytest.approx(0.015) and float(s.noise_scale) == 0.0
    with pytest.raises(ValueError, match="delay = 0.5 s; allowed range"):
        battery.scenario_variation(sim, battery.Scenario("d", "", segments, delay=0.5))


def test_pushes_meet_the_gait_at_random_phases():
    scenario = battery.Scenario("push", "", (Segment(0.0),), push_impulse=6.0)
    dt, cycle = 0.004, 1.0
    force = battery.push_forces(scenario, ticks=2500, robots=8, dt=dt, cycle_time=cycle, seed=3)
    magnitude = np.linalg.norm(force, axis=-1)
    assert np.allclose(magnitude[magnitude > 0], 60.0, rtol=1e-5) and np.all(force[..., 2] == 0)
    pushed = magnitude > 0
    starts = [np.flatnonzero(np.diff(pushed[:, r].astype(int)) == 1) + 1 for r in range(8)]
    assert all(len(s) == 3 for s in starts)  # at about 2, 5 and 8 s of 10
    assert np.all(pushed.sum(axis=0) == 3 * round(battery.PUSH_SECONDS / dt))
    phases = np.array([(s * dt / cycle) % 1.0 for s in starts]).ravel()
    assert np.ptp(phases) > 0.5  # spread over the gait cycle, not one phase
    quiet = battery.push_forces(battery.Scenario("n", "", (Segment(0.0),)), 2500, 8, dt, cycle, 3)
    assert not quiet.any()


def test_eval_options_are_checked_with_the_allowed_values(capsys):
    from hexapod_mjx import cli

    parser = cli.build_parser()
    for argv, message in (
        (
            ["--controllers", "foo"],
            "unknown controller 'foo'; allowed: a comma-separated list of thesis, tuned",
        ),
        (["--controllers", "thesis,default"], "thesis given more than once"),
        (["--dpi", "10"], "--dpi: 10: allowed range 30 to 300"),
        (["--gif-seconds", "x"], "--gif-seconds: 'x' is not a number"),
    ):
        with pytest.raises(SystemExit):
            parser.parse_args(["eval", *argv])
        assert message in capsys.readouterr().err
    args = parser.parse_args(["eval", "--controllers", "thesis, gait.json", "--quick"])
    assert args.controllers == ["thesis", "gait.json"] and args.quick
    # "default", the thesis controller's name before the names of every command were one set
    assert parser.parse_args(["eval", "--controllers", "default,tuned"]).controllers == ["thesis", "tuned"]


def test_one_push_per_robot_in_the_hard_tier_carries_its_impulse():
    scenario = battery.Scenario("p", "", (Segment(0.0),), push_impulse=12.0, push_period=None, tier="hard")
    dt = 0.004
    force = battery.push_forces(scenario, ticks=2000, robots=16, dt=dt, cycle_time=1.2, seed=5)
    impulse = np.linalg.norm(force.sum(axis=0), axis=-1) * dt  # one push each: |sum F dt|
    assert np.allclose(impulse, 12.0, rtol=1e-5)
    first = np.argmax(np.linalg.norm(force, axis=-1) > 0, axis=0) * dt
    assert np.all((first >= battery.PUSH_START) & (first <= battery.PUSH_START + 1.2 + dt))
    angles = np.arctan2(force.sum(axis=0)[:, 1], force.sum(axis=0)[:, 0])
    assert np.ptp(angles) > np.pi  # random directions


def test_a_slope_is_gravity_tilted_in_each_robots_heading():
    g = slope_gravity(10.0, np.array([0.0, np.pi / 2]))
    assert np.allclose(np.linalg.norm(g, axis=-1), 9.81)
    # 10 degrees from the floor's normal, pulling downhill: against the uphill direction
    assert np.allclose(np.degrees(np.arccos(-g[:, 2] / 9.81)), 10.0)
    assert g[0, 0] < 0 and abs(g[0, 1]) < 1e-12 and g[1, 1] < 0 and abs(g[1, 0]) < 1e-12
    sim = HexapodSim()
    up = battery.Scenario("u", "", (Segment(0.0),), slope=10.0, uphill=0.0, tier="hard")
    headings = np.array([0.3, -2.0])
    v = battery.scenario_variations(sim, up, headings, seed=1)
    h = np.stack([np.cos(headings), np.sin(headings)], axis=-1)
    downhill = np.sum(np.asarray(v.gravity)[:, :2] * h, axis=-1)  # along each robot's heading
    assert np.allclose(downhill, -9.81 * np.sin(np.radians(10)), atol=1e-5)
    assert np.allclose(v.body_mass, np.broadcast_to(sim.nominal_variation().body_mass, v.body_mass.shape))
    combined = battery.Scenario("c", "", (Segment(0.0),), randomized=True, tier="hard")
    r = battery.scenario_variations(sim, combined, headings, seed=1)
    assert not np.allclose(r.body_mass[0], r.body_mass[1])  # each robot its own physics
    with pytest.raises(ValueError, match="randomized physics replaces the model"):
        battery.scenario_variations(sim, dataclasses.replace(combined, friction=0.4), headings, seed=1)
