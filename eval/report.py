"""The evaluation report: one self-contained HTML page, a Markdown summary and the metrics JSON.

`write_report(evaluation, out_dir)` writes into `out_dir`:

* ``report.html``: every table and figure, images embedded as base64 (readable offline, one file);
* ``report.md``: the same tables with the figures as files next to it;
* ``metrics.json``: controller -> scenario -> metric -> {mean, std, n}, survival with its 95 %
  Wilson interval (ci_low, ci_high);
* ``run.json``: what ran (battery size, seed, scenarios, controllers and skip reasons, metric
  units, timings, package versions);
* the figures (PNG) and ``walk.gif``: the nominal walk rendered offscreen (`eval.render`).

The comparison table (`reference_rows`) puts the thesis's reported figures (roll and pitch within
0.05 rad while walking, Figs. 7.7-7.8; joint tracking 0.033 rad feedback only and 0.010 rad with
feedforward, Fig. 7.5; the 0.75 m/s actuator-limited top speed and the Froude walk-run transition,
ch. 3) and anchor figures of other robots (RHex 0.55 m/s, about one body length per second;
statically walking hexapods 0.1-0.22 body lengths per second; cost of transport of the MIT
Cheetah 0.5, iSprawl 1.7, BigDog 15) beside ours.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import json
import math
import pathlib
from collections.abc import Callable
from typing import Any

from hexapod_mjx.constants import THESIS_SWING_TRACKING, THESIS_TILT_BAND
from hexapod_mjx.eval import battery, plots
from hexapod_mjx.eval.evaluate import Evaluation

KEY_METRICS = (
    "survival",
    "speed_mps",
    "velocity_tracking_rms_mps",
    "yaw_rate_tracking_rms_radps",
    "roll_max_abs_rad",
    "pitch_max_abs_rad",
    "cot_electrical",
    "swing_tracking_error_rad",
    "stability_margin_mean_m",
    "foot_slip_mps",
    "peak_current_fraction",
)

Summary = dict[str, dict[str, dict[str, float | int]]]  # scenario -> metric -> {mean, std, n}


def fmt(stat: dict[str, float | int] | None) -> str:
    """ "mean ± std", three and two significant digits; "n/a" without values."""
    if stat is None or stat["n"] == 0 or not math.isfinite(stat["mean"]):
        return "n/a"
    return f"{stat['mean']:.3g} ± {stat['std']:.2g}"


def fmt_survival(stat: dict[str, float | int] | None) -> str:
    """ "mean [low, high]" with the 95 % Wilson interval; "n/a" without robots."""
    if stat is None or stat["n"] == 0:
        return "n/a"
    return f"{stat['mean']:.2f} [{stat['ci_low']:.2f}, {stat['ci_high']:.2f}]"


def summaries(evaluation: Evaluation) -> dict[str, Summary]:
    """controller -> scenario -> metric -> {mean, std, n}: the content of ``metrics.json``."""
    return {
        name: {scenario: r.summary for scenario, r in per.items()} for name, per in evaluation.results.items()
    }


# --- the thesis and anchor comparison ------------------------------------------------------------
def _get(s: Summary, scenario: str, metric: str) -> dict | None:
    return s.get(scenario, {}).get(metric)


def _top_speed(s: Summary) -> tuple[str, dict | None]:
    """The speed scenario with the highest achieved speed among those where every robot survived."""
    best, stat = "", None
    for name in [n for n in s if n.startswith("speed_") or n == "nominal"]:
        speed, survival = _get(s, name, "speed_mps"), _get(s, name, "survival")
        if survival and survival["mean"] == 1.0 and speed and (stat is None or speed["mean"] > stat["mean"]):
            best, stat = name, speed
    return best, stat


def reference_rows(s: Summary) -> list[tuple[str, str, str, str]]:
    """(quantity, reference figure, its source, ours) rows for one controller's summary; "not
    run" where the controller's battery lacks the scenario (--quick, or the runtime's nominal walk
    only)."""
    sweep = any(n.startswith("speed_") for n in s)  # without it: no top speed, no cheapest CoT
    top_name = _top_speed(s)[0] if sweep else ""
    no_ff = _get(s, "no_feedforward", "swing_tracking_error_rad")
    cot = {n: _get(s, n, "cot_electrical") for n in s if sweep and (n.startswith("speed_") or n == "nominal")}
    cheapest = min((n for n in cot if cot[n] and cot[n]["n"]), key=lambda n: cot[n]["mean"], default="")
    return [
        (
            "largest roll while walking (rad)",
            f"within {THESIS_TILT_BAND:g}",
            "thesis ch. 8, Figs. 7.7-7.8",
            f"{fmt(_get(s, 'nominal', 'roll_max_abs_rad'))} (nominal walk)",
        ),
        (
            "largest pitch while walking (rad)",
            f"within {THESIS_TILT_BAND:g}",
            "thesis ch. 8, Figs. 7.7-7.8",
            f"{fmt(_get(s, 'nominal', 'pitch_max_abs_rad'))} (nominal walk)",
        ),
        (
            "joint tracking error, feedback only (rad)",
            f"{THESIS_SWING_TRACKING['feedback only']:.3f} mean |e|",
            "thesis Fig. 7.5 (0.5 Hz swing trajectory)",
            f"{fmt(no_ff)} (swing legs, no_feedforward)" if no_ff else "not run",
        ),
        (
            "joint tracking error, with feedforward (rad)",
            f"{THESIS_SWING_TRACKING['with feedforward']:.3f} mean |e|",
            "thesis Fig. 7.5 (0.5 Hz swing trajectory)",
            f"{fmt(_get(s, 'nominal', 'swing_tracking_error_rad'))} (swing legs, nominal walk)",
        ),
        (
            "top speed (m/s)",
            "0.75 theoretical; RHex 0.55",
            "thesis ch. 3 (actuator limits); RHex, IJRR 2001",
            f"{fmt(_get(s, top_name, 'speed_mps'))} ({top_name}, fastest with every robot standing)"
            if top_name
            else "not run",
        ),
        (
            "speed (body lengths/s)",
            "RHex about 1; static hexapods 0.1-0.22",
            "RHex, IJRR 2001; multi-DOF hexapods of that era",
            f"{fmt(_get(s, 'nominal', 'speed_body_lengths_per_s'))} nominal"
            + (f", {fmt(_get(s, top_name, 'speed_body_lengths_per_s'))} top" if top_name else ""),
        ),
        (
            "Froude number v^2 / (g h)",
            "walk-run transition about 0.4",
            "thesis ch. 3",
            f"{fmt(_get(s, top_name, 'froude'))} at top speed" if top_name else "not run",
        ),
        (
            "push recovery: survival at about 0.95 m/s of velocity change",
            "legged_gym: base velocity set to +-1 m/s in x/y every 15 s; Playground Go1: kicks of "
            "up to about 0.95 m/s",
            "legged_gym; MuJoCo Playground (push protocols table)",
            f"{fmt_survival(_get(s, ANCHOR_PUSH, 'survival'))} ({ANCHOR_PUSH}, 95 % interval)"
            if _get(s, ANCHOR_PUSH, "survival")
            else "not run",
        ),
        (
            "cost of transport (electrical, I^2 R included)",
            "MIT Cheetah 0.5, iSprawl 1.7, BigDog 15",
            "published landmarks",
            f"{fmt(_get(s, 'nominal', 'cot_electrical'))} nominal"
            + (f", {fmt(cot.get(cheapest))} lowest ({cheapest})" if cheapest else ""),
        ),
    ]


ANCHOR_PUSH = "hard_push_9Ns"  # 9 N s: 0.95 m/s to the 9.48 kg robot, Playground's largest kick


def push_protocol_rows(size: battery.BatterySize) -> list[list[str]]:
    """(protocol, push, impulse on this robot, velocity change, when, trials) of the battery's
    pushes beside legged_gym's and MuJoCo Playground's, each stated as impulse and velocity
    change of this robot (`battery.ROBOT_MASS`)."""
    m = battery.ROBOT_MASS
    hard = battery.HARD_PUSH_IMPULSES
    return [
        [
            "this battery, push",
            f"{battery.PUSH_IMPULSE / battery.PUSH_SECONDS:g} N for {battery.PUSH_SECONDS:g} s, random "
            "horizontal direction",
            f"{battery.PUSH_IMPULSE:g}",
            f"{battery.PUSH_IMPULSE / m:.2f}",
            f"every {battery.PUSH_PERIOD:g} s from {battery.PUSH_START:g} s, each at a random time "
            "within one gait cycle (random phase)",
            f"{size.robots} robots x {size.seconds:g} s",
        ],
        [
            "this battery, hard tier",
            f"{hard[0] / battery.PUSH_SECONDS:g}-{hard[-1] / battery.PUSH_SECONDS:g} N for "
            f"{battery.PUSH_SECONDS:g} s, random horizontal direction",
            ", ".join(f"{j:g}" for j in hard),
            f"{hard[0] / m:.2f}-{hard[-1] / m:.2f}",
            f"once per robot at {battery.PUSH_START:g} s plus up to one gait cycle (random phase)",
            f"{size.hard_robots} robots per impulse x {size.hard_seconds:g} s",
        ],
        [
            "legged_gym (push_robots)",
            "base velocity set to U(-1, 1) m/s in x and in y, instantaneous",
            f"up to {m:.1f} per axis ({m * 2**0.5:.1f} diagonal)",
            "up to 1 per axis",
            "every 15 s",
            "every training episode",
        ],
        [
            "MuJoCo Playground (Go1 joystick kicks)",
            "a velocity kick of the base, random direction",
            f"up to about {0.95 * m:.1f}",
            "up to about 0.95",
            "at random intervals while training",
            "every training episode",
        ],
    ]


# --- figures -------------------------------------------------------------------------------------
def write_figures(
    evaluation: Evaluation, out: pathlib.Path, dpi: int = 80, gif_seconds: float = 6.0
) -> tuple[list[tuple[str, str, str]], list[str]]:
    """Writes the figures: the scenario overview and speed plot of every controller, the rest of
    the first controller that ran the whole battery; returns [(file, title, caption)] and notes
    on figures that could not be made."""
    figures: list[tuple[str, str, str]] = []
    notes: list[str] = []

    def add(file: str, title: str, caption: str, draw: Callable[[str], None]) -> None:
        draw(str(out / file))
        figures.append((file, title, caption))

    add(
        "scenarios.png",
        "Survival and tilt per scenario",
        "Fraction of robots that did not fall, and the largest roll or pitch (mean over seeds), "
        "every scenario.",
        lambda p: plots.plot_scenarios(summaries(evaluation), p, dpi=dpi),
    )
    curves = {
        c: [
            (r.scenario.push_impulse, r.summary["survival"])
            for n, r in per.items()
            if n.startswith("hard_push_")
        ]
        for c, per in evaluation.results.items()
    }
    curves = {c: rows for c, rows in curves.items() if rows}
    if curves:
        add(
            "survival_curve.png",
            "Survival against push impulse (hard tier)",
            "Fraction of robots standing after one push of the stated impulse (0.1 s, random direction, "
            "random gait phase), with 95 % Wilson intervals; the top axis is the velocity change.",
            lambda p: plots.plot_survival_curve(curves, battery.ROBOT_MASS, p, dpi=dpi),
        )
    full = [n for n, per in evaluation.results.items() if "sim_to_sim_c" in per]  # ran the whole battery
    if not full:
        notes.append("no controller ran the whole battery: only the scenario figure is drawn")
        return figures, notes
    name = full[0]
    ctrl, res = evaluation.controllers[name], evaluation.results[name]
    nominal = res["nominal"].series

    add(
        "walk.png",
        "Body coordinates while walking",
        f"{name}, nominal walk: body height (true and estimated, eq. 6.1), roll and pitch with the thesis's "
        "0.05 rad band, and joint tracking error per joint type; robot 0 with the batch's range shaded "
        "(thesis Figs. 7.7-7.8).",
        lambda p: plots.plot_walk(ctrl, nominal, p, dpi=dpi),
    )
    add(
        "joint_tracking.png",
        "Joint tracking while walking",
        f"{name}: q_ref - q of leg 1's joints over two gait cycles, swing shaded, beside the thesis's mean "
        "errors with and without feedforward (Fig. 7.5).",
        lambda p: plots.plot_joint_tracking(ctrl, nominal, p, dpi=dpi),
    )
    speed_rows = {
        c: [
            (_commanded_speed(r.scenario), r.summary)
            for n, r in per.items()
            if n.startswith("speed_") or n == "nominal"
        ]
        for c, per in evaluation.results.items()
        if c in full
    }
    add(
        "speeds.png",
        "Speed and cost of transport",
        "Achieved against commanded forward speed and the electrical cost of transport, "
        "mean ± std over seeds.",
        lambda p: plots.plot_speeds(
            {c: sorted(r, key=lambda x: x[0]) for c, r in speed_rows.items()}, p, dpi=dpi
        ),
    )
    push = res["push"]
    add(
        "push.png",
        "Push recovery",
        f"{name}: roll and pitch of every robot of the push scenario; pushes of "
        f"{battery.push_text(battery.PUSH_IMPULSE)} shaded.",
        lambda p: plots.plot_push(ctrl, push.series, push.force, p, dpi=dpi),
    )
    add(
        "sim_to_sim.png",
        "MJX against C MuJoCo",
        f"{name}: torso travel, height, roll and pitch of the same robot from the same start, MJX (float32) "
        "and C MuJoCo (float64) with the NumPy controller, noise-free sensors.",
        lambda p: plots.plot_sim_to_sim(
            ctrl, res["sim_to_sim_mjx"].series, res["sim_to_sim_c"].series, p, dpi=dpi
        ),
    )
    add(
        "frf.png",
        "Joint frequency responses (model)",
        "Theta / T_m of joints 1-3 of a leg in the air from the two-mass model (eq. 7.1-7.3) with the "
        "simulated link inertias: the resonances the joint controllers of Table 7.1 must respect.",
        lambda p: plots.plot_joint_frf(ctrl.robot, p, dpi=dpi),
    )
    import mujoco

    from hexapod_mjx.eval import render
    from hexapod_mjx.model import build_model

    try:
        frames = render.render_frames(build_model(ctrl.robot), nominal, seconds=gif_seconds, fps=8.0)
        render.write_gif(frames, str(out / "walk.gif"), fps=8.0)
        figures.append(
            (
                "walk.gif",
                "The walk",
                f"{name}, robot 0 of the nominal walk, first {gif_seconds:g} s, rendered offscreen.",
            )
        )
    except (mujoco.FatalError, RuntimeError, ImportError) as e:  # no OpenGL context: say so in the report
        notes.append(
            f"walk.gif not rendered: {type(e).__name__}: {e} (set MUJOCO_GL=egl before mujoco loads)"
        )
    return figures, notes


def _commanded_speed(scenario: battery.Scenario) -> float:
    s = scenario.segments[0]
    return math.hypot(s.vx, s.vy)


# --- writing -------------------------------------------------------------------------------------
def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _html_table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in rows)
    table = f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
    return f'<div class="scroll">{table}</div>'


def report_tables(evaluation: Evaluation) -> list[tuple[str, str, list[str], list[list[str]]]]:
    """The report's tables as (title, caption, header, rows), in order."""
    s = summaries(evaluation)
    tables = []
    status = [[n, "evaluated", _controller_note(evaluation, n)] for n in evaluation.results]
    status += [[n, "skipped", why] for n, why in evaluation.skipped.items()]
    tables.append(
        (
            "Controllers",
            "Controllers asked for; the unavailable ones are skipped, never faked.",
            ["controller", "status", "note"],
            status,
        )
    )
    for name, per in s.items():
        tables.append(
            (
                f"Against the thesis and anchors: {name}",
                "Reference figures beside ours (mean ± std over seeds).",
                ["quantity", "reference", "source", "ours"],
                [list(r) for r in reference_rows(per)],
            )
        )
    tables.append(
        (
            "Push protocols beside the anchors",
            "Each push as impulse on this robot (N s) and velocity change (impulse / "
            f"{battery.ROBOT_MASS:g} kg), with its duration, direction, phase and trials.",
            ["protocol", "push", "impulse (N s)", "velocity change (m/s)", "when", "trials"],
            push_protocol_rows(evaluation.size),
        )
    )
    any_results = next(iter(evaluation.results.values()), {})
    tables.append(
        (
            "Scenarios",
            f"{evaluation.size.robots} robots (seeds from {evaluation.seed}) x "
            f"{evaluation.size.seconds:g} s each; metrics skip the first gait cycle.",
            ["scenario", "what"],
            [[n, r.scenario.what] for n, r in any_results.items()],
        )
    )
    hard = [n for n, r in any_results.items() if r.scenario.tier == "hard"]
    if hard:
        tables.append(
            (
                "Hard tier: survival",
                "Fraction of robots that did not fall, with its 95 % Wilson interval, "
                f"{evaluation.size.hard_robots} robots per scenario x {evaluation.size.hard_seconds:g} s "
                f"(seeds from {evaluation.seed}).",
                ["scenario", *s],
                [[sc, *(fmt_survival(s[c].get(sc, {}).get("survival")) for c in s)] for sc in hard],
            )
        )
        tables.append(
            (
                "Hard tier: mobility",
                "Fraction of robots that did not fall and covered at least "
                f"{battery.MOBILITY_PROGRESS:g} of the commanded distance (legged_gym's terrain-curriculum "
                "rule), with its 95 % Wilson interval; beside it the mean progress of the survivors. A robot "
                "that stalls on rough ground survives but is not mobile.",
                ["scenario", *(f"{c}: {m}" for c in s for m in ("mobility", "progress"))],
                [
                    [
                        sc,
                        *(
                            text
                            for c in s
                            for text in (
                                fmt_survival(s[c].get(sc, {}).get("mobility")),
                                fmt(s[c].get(sc, {}).get("progress_ratio")),
                            )
                        ),
                    ]
                    for sc in hard
                ],
            )
        )
        survivors = ("speed_mps", "velocity_tracking_rms_mps", "cot_electrical")
        tables.append(
            (
                "Hard tier: the survivors",
                "Speed, velocity tracking and electrical cost of transport of the robots that did not fall, "
                "mean ± std, per controller.",
                ["scenario", *(f"{c}: {m}" for c in s for m in survivors)],
                [[sc, *(fmt(s[c].get(sc, {}).get(m)) for c in s for m in survivors)] for sc in hard],
            )
        )
    for name, per in s.items():
        tables.append(
            (
                f"Key metrics: {name}",
                "mean ± std over the robots that did not fall (survival: over all).",
                ["scenario", *KEY_METRICS],
                [
                    [sc, *((fmt_survival if k in battery.RATES else fmt)(m.get(k)) for k in KEY_METRICS)]
                    for sc, m in per.items()
                ],
            )
        )
    if len(s) > 1:
        for metric in (
            "survival",
            "speed_mps",
            "velocity_tracking_rms_mps",
            "cot_electrical",
            "roll_max_abs_rad",
        ):
            scen = list(next(iter(s.values())))
            tables.append(
                (
                    f"Side by side: {metric}",
                    battery.METRIC_UNITS[metric],
                    ["scenario", *s],
                    [
                        [
                            sc,
                            *(
                                (fmt_survival if metric in battery.RATES else fmt)(
                                    s[c].get(sc, {}).get(metric)
                                )
                                for c in s
                            ),
                        ]
                        for sc in scen
                    ],
                )
            )
    for name, per in s.items():
        metrics = list(battery.METRIC_UNITS)
        tables.append(
            (
                f"All metrics: {name}",
                "Every metric of every scenario, mean ± std (n robots in metrics.json).",
                ["metric", "unit", *per],
                [[m, battery.METRIC_UNITS[m], *(fmt(per[sc].get(m)) for sc in per)] for m in metrics],
            )
        )
    return tables


def _controller_note(evaluation: Evaluation, name: str) -> str:
    t = evaluation.timings.get(name, {})
    return f"battery in {t.get('total_s', float('nan')):.0f} s"


def run_document(evaluation: Evaluation, notes: list[str]) -> dict[str, Any]:
    """The content of ``run.json``."""
    from hexapod_mjx.provenance import installed_versions

    any_results = next(iter(evaluation.results.values()), {})
    return {
        "battery": dataclasses.asdict(evaluation.size),
        "seed": evaluation.seed,
        "scenarios": {n: r.scenario.what for n, r in any_results.items()},
        "evaluated": list(evaluation.results),
        "skipped": evaluation.skipped,
        "metric_units": battery.METRIC_UNITS,
        "timings_s": evaluation.timings,
        "notes": notes,
        "versions": installed_versions(),
    }


CSS = """
body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;font-size:12px;margin:0.5em 0}
th,td{border:1px solid #ccc;padding:2px 6px;text-align:left;white-space:nowrap}
th{background:#f0f0f0}.scroll{overflow-x:auto}
figure{margin:1.5em 0}img{max-width:100%;border:1px solid #ddd}figcaption{font-size:13px;color:#555}
"""


def write_report(
    evaluation: Evaluation, out_dir: str | pathlib.Path, dpi: int = 80, gif_seconds: float = 6.0
) -> dict:
    """Writes the report files (module docstring) into `out_dir` (created); returns
    {"html", "markdown", "metrics", "run", "figures", "notes"} with their paths.

    Raises:
        ValueError: when no controller was evaluated (nothing to report).
    """
    if not evaluation.results:
        raise ValueError(
            "write_report: no controller was evaluated (skipped: "
            + "; ".join(f"{k}: {v}" for k, v in evaluation.skipped.items())
            + ")"
        )
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures, notes = write_figures(evaluation, out, dpi, gif_seconds)
    tables = report_tables(evaluation)
    (out / "metrics.json").write_text(json.dumps(summaries(evaluation), indent=1) + "\n", encoding="utf-8")
    (out / "run.json").write_text(
        json.dumps(run_document(evaluation, notes), indent=1) + "\n", encoding="utf-8"
    )
    title = "hexapod-mjx evaluation report"
    size = evaluation.size
    intro = (
        f"Battery: {size.robots} robots per scenario, {size.seconds:g} s each, seeds from {evaluation.seed}"
        f"{'' if size.terrain else ' (--quick: no terrain or feedforward-off scenarios)'}; "
        f"controllers evaluated: {', '.join(evaluation.results)}"
        + (f"; skipped: {', '.join(evaluation.skipped)}" if evaluation.skipped else "")
        + f"; hard tier: {size.hard_robots} robots per scenario, {size.hard_seconds:g} s each"
        + ". Full numbers: metrics.json (controller -> scenario -> metric -> {mean, std, n}; survival "
        "also ci_low, ci_high: its 95 % Wilson interval)."
    )
    md = [f"# {title}", "", intro, ""]
    page = [
        f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>{title}</title>",
        f"<style>{CSS}</style></head><body>",
        f"<h1>{title}</h1>",
        f"<p>{html.escape(intro)}</p>",
    ]
    for note in notes:
        md += [f"> Note: {note}", ""]
        page.append(f"<p><b>Note:</b> {html.escape(note)}</p>")
    for heading, caption, header, rows in tables:
        md += [f"## {heading}", "", caption, "", _md_table(header, rows), ""]
        page += [
            f"<h2>{html.escape(heading)}</h2>",
            f"<p>{html.escape(caption)}</p>",
            _html_table(header, rows),
        ]
        if heading == "Scenarios":  # the figures after the controllers, the comparison and the scenarios
            md += ["## Figures", ""]
            page.append("<h2>Figures</h2>")
            for file, fig_title, fig_caption in figures:
                md += [f"### {fig_title}", "", f"![{fig_title}]({file})", "", fig_caption, ""]
                mime = "image/gif" if file.endswith(".gif") else "image/png"
                data = base64.b64encode((out / file).read_bytes()).decode("ascii")
                page.append(
                    f"<figure><img src='data:{mime};base64,{data}' alt='{html.escape(fig_title)}'>"
                    f"<figcaption><b>{html.escape(fig_title)}.</b> {html.escape(fig_caption)}"
                    "</figcaption></figure>"
                )
    page.append("</body></html>")
    (out / "report.md").write_text("\n".join(md), encoding="utf-8")
    (out / "report.html").write_text("\n".join(page) + "\n", encoding="utf-8")
    return {
        "html": str(out / "report.html"),
        "markdown": str(out / "report.md"),
        "metrics": str(out / "metrics.json"),
        "run": str(out / "run.json"),
        "figures": [str(out / f) for f, _, _ in figures],
        "notes": notes,
    }
