"""`srs report RESULTS_DIR`: the Markdown report and PNG plots of an experiment folder (and a study folder).

    from experiments.report import write_report
    path = write_report(Path("results/quick"), study=Path("study"))   # -> results/quick/report.md

Tables give mean, std and the 95 % confidence half-width (Student t) per setup × origin, E[T]
also as a Kaplan–Meier restricted mean (`experiments.stats`), and the claims as paired
comparisons with CIs and Wilcoxon tests (`experiments.claims`); plots (matplotlib, Agg backend,
written beside the report):

* ``progress_<origin>.png`` — mean explored fraction over time per setup, and below it the share
  of collaborative episodes in which both agents are active at t (the paper's Fig. 5);
* ``expected_time.png`` — E[T] bars per setup and origin with 95 % CIs and the physical limit;
* ``fluency.png`` — robot idle, person idle, concurrent activity and functional delay per setup;
* ``survey.png`` / ``instructions.png`` — with a study folder: the two 7-point answers per level
  (the paper's Fig. 6) and where and which instructions participants used.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from experiments import metrics, stats
from experiments.claims import claims_section
from experiments.interaction import report_lines as interaction_lines
from experiments.records import read_results, read_series, write_results_csv
from experiments.setups import SETUPS
from experiments.team_report import team_tables

PARTNER_DETECTABLE_M = 20.0  # the partner is detectable within this of the robot (issue 13's target range)
PARTNER_MATCH_M = 1.0  # the tracker's partner track is the partner when this close to the person
PAPER_SPEEDS = {"robot": 0.53, "person": 0.83}  # m/s: the paper's measured mean speeds
CURVE_STEP = 1.0  # s: resolution of the averaged progress curves
CONCURRENT_SMOOTH_S = 30.0  # s: moving-mean window of the concurrent-activity curve
FLUENCY = (("robot_idle", "robot idle"), ("person_idle", "person idle"), ("concurrent", "concurrent activity"),
           ("functional_delay", "functional delay"))
SURVEY_QUESTIONS = (("efficiency", "robot's plan perceived as efficient"),
                    ("changed_plans", "changed my plans because of the robot"))


def _fmt(value: float, digits: int = 1) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _stat_cell(s: dict[str, float], digits: int = 1) -> str:
    if s["n"] == 0:
        return "–"
    ci = f" ± {_fmt(s['ci95'], digits)}" if math.isfinite(s["ci95"]) else ""
    return f"{_fmt(s['mean'], digits)}{ci} (sd {_fmt(s['std'], digits)})"


def _colour(setup: str) -> str:
    """One colour per setup in every plot (tab20's strong shades first, then its light ones, in SETUPS order)."""
    import matplotlib

    order = list(SETUPS)
    index = order.index(setup) if setup in order else len(order)
    return matplotlib.colormaps["tab20"]((2 * index) % 20 + (2 * index // 20) % 2)


def _ordered(names) -> list[str]:
    order = list(SETUPS)
    return sorted(set(names), key=lambda n: order.index(n) if n in order else len(order))


def group(rows: list[dict], *fields: str) -> dict[tuple, list[dict]]:
    out: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        out[tuple(r[f] for f in fields)].append(r)
    return out


def mean_curve(series_list: list[dict[str, np.ndarray]], column: str, horizon: float) -> tuple[np.ndarray, np.ndarray]:
    """The mean of a column over episodes on a common time grid; an ended episode keeps its last value."""
    t = np.arange(0.0, horizon + CURVE_STEP / 2, CURVE_STEP)
    curves = []
    for s in series_list:
        idx = np.clip(np.searchsorted(s["t"], t, side="right") - 1, 0, len(s["t"]) - 1)
        curves.append(s[column][idx])
    return t, np.mean(curves, axis=0) if curves else np.zeros_like(t)


def concurrent_share(series_list: list[dict[str, np.ndarray]], horizon: float) -> tuple[np.ndarray, np.ndarray]:
    """Share of episode time around t (still-running episodes) in which robot and person are both active."""
    t = np.arange(0.0, horizon + CURVE_STEP / 2, CURVE_STEP)
    both = np.zeros_like(t)
    running = np.zeros_like(t)
    for s in series_list:
        idx = np.searchsorted(s["t"], t, side="right") - 1
        live = (idx >= 0) & (t <= s["t"][-1])
        flags = (s["robot_active"] > 0) & (s["person_active"] > 0)
        both[live] += flags[idx[live]]
        running[live] += 1
    # A moving mean over CONCURRENT_SMOOTH_S: one episode's flags are 0/1 and would draw a barcode.
    # No longer than the curve: np.convolve's "same" output has the longer operand's length.
    box = np.ones(max(1, min(int(round(CONCURRENT_SMOOTH_S / CURVE_STEP)), t.size)))
    both_s = np.convolve(both, box, mode="same")
    running_s = np.convolve(running, box, mode="same")
    return t, np.where(running > 0, both_s / np.maximum(running_s, 1e-12), np.nan)


# ----- plots --------------------------------------------------------------------------------------

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: Path) -> Path:
    """Lay out, write and close a figure (PNG at the report's resolution)."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_progress(out: Path, rows: list[dict], series: dict[str, dict], origin: str) -> Path:
    plt = _plt()
    here = [r for r in rows if r["origin"] == origin]
    horizon = max((r["duration"] for r in here), default=1.0)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True, gridspec_kw={"height_ratios": [3, 1.4]})
    for setup in _ordered(r["setup"] for r in here):
        chosen = [series[r["episode"]] for r in here if r["setup"] == setup and r["episode"] in series]
        if not chosen:
            continue
        t, p = mean_curve(chosen, "progress", horizon)
        top.plot(t, 100 * p, label=f"{setup} (n={len(chosen)})", color=_colour(setup))
        if SETUPS.get(setup) and SETUPS[setup].robot is not None and SETUPS[setup].level is not None:
            tc, share = concurrent_share(chosen, horizon)
            bottom.plot(tc, 100 * share, label=setup, color=_colour(setup))
    top.set_ylabel("explored area (%)")
    top.set_ylim(0, 100)
    top.set_title(f"Search progress, origin {origin}")
    top.grid(alpha=0.3)
    top.legend(loc="lower right", fontsize=8)
    bottom.set_ylabel(f"both active (%,\n{CONCURRENT_SMOOTH_S:.0f} s mean)")
    bottom.set_xlabel("time (s)")
    bottom.set_ylim(0, 100)
    bottom.grid(alpha=0.3)
    if bottom.lines:
        bottom.legend(loc="upper right", fontsize=8)
    return _save(plt, fig, out / f"progress_{origin}.png")


def plot_expected_time(out: Path, rows: list[dict]) -> Path:
    plt = _plt()
    setups = _ordered(r["setup"] for r in rows)
    origins = sorted({r["origin"] for r in rows})
    cells = group(rows, "setup", "origin")
    width = 0.8 / max(len(origins), 1)
    fig, ax = plt.subplots(figsize=(max(6, 1.4 * len(setups) + 2), 4.5))
    x = np.arange(len(setups))
    for j, origin in enumerate(origins):
        stats = [metrics.summary(r["expected_time"] for r in cells.get((s, origin), [])) for s in setups]
        limits = [metrics.summary(r["physical_limit"] for r in cells.get((s, origin), []))["mean"] for s in setups]
        offset = x - 0.4 + width * (j + 0.5)
        ax.bar(offset, [s["mean"] for s in stats], width, yerr=[0 if not math.isfinite(s["ci95"]) else s["ci95"] for s in stats],
               capsize=3, label=f"origin {origin}")
        ax.scatter(offset, limits, marker="_", s=300, color="black", zorder=3,
                   label="physical limit (A − A₀)/(4 r Σv)" if j == 0 else None)
    ax.set_xticks(x, setups, rotation=20, ha="right")
    ax.set_ylabel("E[T] (s)")
    ax.set_title("Expected time to find the object (95 % CI)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(plt, fig, out / "expected_time.png")


def plot_fluency(out: Path, rows: list[dict]) -> Path:
    plt = _plt()
    setups = _ordered(r["setup"] for r in rows)
    cells = group(rows, "setup")
    width = 0.8 / len(FLUENCY)
    fig, ax = plt.subplots(figsize=(max(6, 1.4 * len(setups) + 2), 4.5))
    x = np.arange(len(setups))
    for j, (key, label) in enumerate(FLUENCY):
        stats = [metrics.summary(r[key] for r in cells.get((s,), [])) for s in setups]
        ax.bar(x - 0.4 + width * (j + 0.5), [0 if s["n"] == 0 else s["mean"] for s in stats], width,
               yerr=[0 if not math.isfinite(s["ci95"]) else s["ci95"] for s in stats], capsize=2, label=label)
    ax.set_xticks(x, setups, rotation=20, ha="right")
    ax.set_ylabel("% of episode time")
    ax.set_ylim(0, 100)
    ax.set_title("Fluency (active = adding new explored area)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(plt, fig, out / "fluency.png")


# ----- the study folder ---------------------------------------------------------------------------

def _level_of(record: dict) -> int | None:
    level = record.get("level")
    if isinstance(level, int) and 1 <= level <= 3:
        return level
    setup = str(record.get("setup", ""))
    return int(setup[-1]) if setup.startswith("collab_l") and setup[-1] in "123" else None


def read_study(folder: Path) -> dict[str, list[dict]]:
    """Survey answers and instructions from the HMI's study records (JSON lines, see docs/experiments.md)."""
    surveys, instructions = [], []
    for path in sorted(folder.rglob("*.jsonl")):
        for line in path.read_text().splitlines():
            line = line.strip()
            if not line:
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue
            if not isinstance(record, dict):
                continue
            kind = record.get("type") or record.get("event")
            if kind == "survey" or "answers" in record:
                answers = record.get("answers", {})
                if isinstance(answers, dict):
                    surveys.append({"level": _level_of(record), "participant": record.get("participant", ""),
                                    **{q: answers.get(q) for q, _ in SURVEY_QUESTIONS}})
            elif kind == "instruction":
                inst = record.get("instruction", record)
                shape = inst.get("shape", {}) if isinstance(inst.get("shape"), dict) else {}
                x, y = shape.get("x", inst.get("x")), shape.get("y", inst.get("y"))
                if shape.get("kind") == "polygon" and shape.get("points"):
                    x, y = (float(v) for v in np.mean(np.asarray(shape["points"], dtype=float), axis=0))
                instructions.append({"level": _level_of(record), "kind": inst.get("kind", ""), "x": x, "y": y,
                                     "participant": record.get("participant", "")})
    return {"surveys": surveys, "instructions": instructions}


def plot_survey(out: Path, surveys: list[dict]) -> Path:
    plt = _plt()
    fig, axes = plt.subplots(1, len(SURVEY_QUESTIONS), figsize=(9, 3.8), sharey=True)
    for ax, (key, label) in zip(np.atleast_1d(axes), SURVEY_QUESTIONS):
        data = [[s[key] for s in surveys if s["level"] == lvl and isinstance(s[key], (int, float))] for lvl in (1, 2, 3)]
        ax.boxplot([d if d else [math.nan] for d in data], tick_labels=["L1", "L2", "L3"])
        ax.set_title(label, fontsize=9)
        ax.set_ylim(0.5, 7.5)
        ax.grid(axis="y", alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("answer (1-7)")
    return _save(plt, fig, out / "survey.png")


def plot_instructions(out: Path, instructions: list[dict], world: str | None) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 6))
    if world:
        from common.world.maps import load_map

        grid = load_map(world)
        x0, y0, x1, y1 = grid.bounds
        ax.imshow(np.where(grid.free, 1.0, 0.35), cmap="gray", origin="lower", extent=(x0, x1, y0, y1), vmin=0, vmax=1)
    kinds = sorted({i["kind"] for i in instructions})
    for kind in kinds:
        pts = np.array([[i["x"], i["y"]] for i in instructions if i["kind"] == kind and i["x"] is not None], dtype=float)
        if pts.size:
            ax.scatter(pts[:, 0], pts[:, 1], s=18, label=f"{kind} ({len(pts)})")
    ax.set_title("Where participants placed instructions")
    ax.set_aspect("equal")
    if kinds:
        ax.legend(fontsize=8)
    return _save(plt, fig, out / "instructions.png")


# ----- the report ---------------------------------------------------------------------------------

def _table(rows: list[dict], fields: list[tuple[str, str, float, int]]) -> list[str]:
    """One line per setup × origin; fields: (key, header, scale, digits)."""
    lines = ["| setup | origin | n | " + " | ".join(h for _, h, _, _ in fields) + " |",
             "|---|---|---|" + "---|" * len(fields)]
    cells = group(rows, "setup", "origin")
    for setup in _ordered(r["setup"] for r in rows):
        for origin in sorted({r["origin"] for r in rows}):
            chosen = cells.get((setup, origin))
            if not chosen:
                continue
            parts = [_stat_cell(metrics.summary(scale * r[key] for r in chosen), digits) for key, _, scale, digits in fields]
            lines.append(f"| {setup} | {origin} | {len(chosen)} | " + " | ".join(parts) + " |")
    return lines


def _survival_table(rows: list[dict], series: dict) -> list[str]:
    """E[T] as the censored mean and as the Kaplan–Meier restricted mean to the longest episode, per setup × origin."""
    lines = ["E[T] of timed-out episodes is a censored mean (cells never seen count as found at the end). The "
             "Kaplan–Meier restricted mean (RMST, `experiments/stats.py`) estimates E[min(T, τ)] over the hidden "
             "cells of the episodes, each counting once, τ the longest episode; cells an episode never saw are "
             "censored at its end, not counted as found then. Its 95 % CI: bootstrap over episodes. 'Hidden at τ' is "
             "the estimated share of hidden cells not seen by τ: what neither number can speak for.", "",
             "| setup | origin | n | timed out | censored mean E[T] (s) | RMST (s) [95 % CI] | τ (s) | hidden at τ (%) |",
             "|---|---|---|---|---|---|---|---|"]
    cells = group(rows, "setup", "origin")
    for setup in _ordered(r["setup"] for r in rows):
        for origin in sorted({r["origin"] for r in rows}):
            chosen = [r for r in cells.get((setup, origin), []) if r["episode"] in series]
            if not chosen:
                continue
            km = stats.pooled_rmst([series[r["episode"]] for r in chosen])
            ci = f" [{_fmt(km['ci95'][0])}, {_fmt(km['ci95'][1])}]" if math.isfinite(km["ci95"][0]) else ""
            timed_out = sum(r["end"] == "timeout" for r in chosen)
            lines.append(f"| {setup} | {origin} | {len(chosen)} | {timed_out} "
                         f"| {_fmt(metrics.summary(r['expected_time'] for r in chosen)['mean'])} "
                         f"| {_fmt(km['rmst'])}{ci} | {_fmt(km['tau'], 0)} | {_fmt(100 * km['hidden_at_tau'], 1)} |")
    return lines


def _partner_table(rows: list[dict], series: dict, world: str) -> list[str]:
    """Per setup: of the samples in which the tracker could see the partner (in the laser's 270° and line of
    sight, within PARTNER_DETECTABLE_M), the share with the partner identified (the tracker's partner track
    within PARTNER_MATCH_M of the person) and the share with a wrong partner (a partner track farther)."""
    from common.world.maps import load_map

    grid = load_map(world)
    lines = [f"Samples with the partner in the laser's view (270°, line of sight, within {PARTNER_DETECTABLE_M:g} m); "
             f"identified: the tracker's partner track within {PARTNER_MATCH_M:g} m of the person; wrong: farther.", "",
             "| setup | episodes | detectable samples | identified (%) | wrong partner (%) |", "|---|---|---|---|---|"]
    for setup in _ordered(r["setup"] for r in rows):
        chosen = [series[r["episode"]] for r in rows if r["setup"] == setup and r["episode"] in series
                  and "partner_track_x" in series[r["episode"]]]
        detectable = identified = wrong = 0
        for s in chosen:
            robot = np.stack([s["robot_x"], s["robot_y"]], axis=1)
            person = np.stack([s["person_x"], s["person_y"]], axis=1)
            d = np.hypot(*(person - robot).T)
            bearing = np.arctan2(person[:, 1] - robot[:, 1], person[:, 0] - robot[:, 0]) - s["robot_theta"]
            ahead = np.abs((bearing + np.pi) % (2 * np.pi) - np.pi) <= np.radians(135.0)
            near = np.isfinite(d) & (d <= PARTNER_DETECTABLE_M) & ahead
            seen = np.zeros(len(d), dtype=bool)
            if near.any():
                seen[near] = grid.line_of_sight_many(robot[near], person[near])
            error = np.hypot(s["partner_track_x"] - person[:, 0], s["partner_track_y"] - person[:, 1])
            detectable += int(seen.sum())
            identified += int((seen & (error <= PARTNER_MATCH_M)).sum())
            wrong += int((seen & np.isfinite(error) & (error > PARTNER_MATCH_M)).sum())
        if not chosen or not detectable:
            lines.append(f"| {setup} | {len(chosen)} | {detectable} | – | – |")
            continue
        lines.append(f"| {setup} | {len(chosen)} | {detectable} | {_fmt(100 * identified / detectable)} "
                     f"| {_fmt(100 * wrong / detectable)} |")
    return lines


def _partner_belief_table(rows: list[dict]) -> list[str]:
    """Collaborative setups by participant style: E[T], the robot's first-seen and idle shares, the belief's Brier.

    Brier skill against a baseline b is 1 − mean Brier / mean Brier_b over the same episodes
    (`experiments.belief_score`); "–" where the baseline was not scored (isotropic: only with theory of mind).
    """
    collab = [r for r in rows if SETUPS.get(r["setup"]) is not None and SETUPS[r["setup"]].robot is not None
              and SETUPS[r["setup"]].level is not None]
    if not collab:
        return []
    lines = ["| setup | style | n | E[T] (s) | robot first-seen (%) | robot idle (%) | Brier | Brier seen-only "
             "| Brier isotropic | skill vs seen-only | skill vs isotropic |", "|---|---|---|" + "---|" * 8]
    cells = group(collab, "setup", "participant_style")
    for setup in _ordered(r["setup"] for r in collab):
        for style in sorted({str(r["participant_style"]) for r in collab}):
            chosen = cells.get((setup, style))
            if not chosen:
                continue
            mean = {k: metrics.summary(r[k] for r in chosen)["mean"] for k in ("brier", "brier_seen_only", "brier_isotropic")}
            skill = [_fmt(1.0 - mean["brier"] / mean[b], 2) if math.isfinite(mean[b]) and mean[b] > 0 else "–"
                     for b in ("brier_seen_only", "brier_isotropic")]
            lines.append(f"| {setup} | {style} | {len(chosen)} "
                         f"| {_stat_cell(metrics.summary(r['expected_time'] for r in chosen))} "
                         f"| {_stat_cell(metrics.summary(100 * r['robot_contribution'] for r in chosen))} "
                         f"| {_stat_cell(metrics.summary(r['robot_idle'] for r in chosen))} "
                         f"| {_fmt(mean['brier'], 3)} | {_fmt(mean['brier_seen_only'], 3)} | {_fmt(mean['brier_isotropic'], 3)} "
                         f"| {skill[0]} | {skill[1]} |")
    return lines


def write_report(results: Path, study: Path | None = None) -> Path:
    """report.md and the plots in ``results``; returns the report's path."""
    results = Path(results)
    if not (results / "episodes").is_dir():
        raise FileNotFoundError(f"{results} has no episodes/ folder: run `srs experiment --out {results}` first")
    write_results_csv(results)
    rows = read_results(results)
    if not rows:
        raise FileNotFoundError(f"{results}/episodes holds no finished episode")
    manifest = json.loads((results / "manifest.json").read_text()) if (results / "manifest.json").exists() else {}
    series = {r["episode"]: read_series(results / "episodes" / f"{r['episode']}.csv") for r in rows
              if (results / "episodes" / f"{r['episode']}.csv").exists()}
    origins = sorted({r["origin"] for r in rows})
    plots = [plot_progress(results, rows, series, o) for o in origins]
    plots += [plot_expected_time(results, rows), plot_fluency(results, rows)]
    world = rows[0]["world"]
    lines = [f"# Experiment report: {results.name}", "",
             f"World **{world}**, {len(rows)} episodes, setups {', '.join(_ordered(r['setup'] for r in rows))}, "
             f"origins {', '.join(origins)}; coverage mode (DESIGN.md §2.6). "
             f"Commit `{manifest.get('git_commit', '?')[:12]}`{' (dirty tree)' if manifest.get('git_dirty') else ''}"
             f"{', live services' if manifest.get('live') else ', in-process'}. Cells: mean ± 95 % CI half-width (sd). "
             "Definitions: docs/experiments.md.", ""]
    checks = claims_section(rows, series)
    if checks:
        lines += ["## Claims and targets", "", *checks, ""]
    lines += ["## Expected time to find and progress", "",
              *_table(rows, [("expected_time", "E[T] (s)", 1, 1), ("physical_limit", "limit (s)", 1, 1),
                             ("time_to_50", "t 50 % (s)", 1, 1), ("time_to_90", "t 90 % (s)", 1, 1),
                             ("unexplored_end", "unexplored at end (%)", 100, 2), ("found_time", "object found (s)", 1, 1)]),
              "", *_survival_table(rows, series), "", "![E[T]](expected_time.png)", ""]
    for origin in origins:
        lines += [f"![progress {origin}](progress_{origin}.png)", ""]
    lines += ["## Contributions and fluency", "",
              *_table(rows, [("robot_contribution", "robot first-seen (%)", 100, 1),
                             ("person_contribution", "person first-seen (%)", 100, 1),
                             *[(k, f"{h} (%)", 1, 1) for k, h in FLUENCY]]),
              "", "![fluency](fluency.png)", "",
              "## Partner identification", "", *_partner_table(rows, series, world), ""]
    teams = team_tables(rows)
    if teams:
        lines += ["## Teams", "", *teams, ""]
    belief = _partner_belief_table(rows)
    if belief:
        lines += ["## The robot's belief of the person's search", "", *belief, ""]
    talk = interaction_lines(rows, _ordered)
    if talk:
        lines += ["## Instructions and proposals (level 3)", "", *talk, ""]
    lines += ["## Safety, speeds and run time", "",
              *_table(rows, [("collisions", "collisions", 1, 1), ("min_robot_person_distance", "min robot–person (m)", 1, 2),
                             ("robot_speed", "robot speed (m/s)", 1, 2), ("person_speed", "person speed (m/s)", 1, 2),
                             ("real_time_factor", "real-time factor", 1, 1),
                             ("real_time_factor_cpu", "per CPU s", 1, 1)]),
              ""]
    for agent in ("robot", "person"):
        s = metrics.summary(r[f"{agent}_speed"] for r in rows)
        if s["n"]:
            lines.append(f"- mean {agent} speed {s['mean']:.2f} m/s over the episode "
                         f"(while moving {metrics.summary(r[f'{agent}_speed_moving'] for r in rows)['mean']:.2f} m/s); "
                         f"the paper measured {PAPER_SPEEDS[agent]:.2f} m/s")
    ins = metrics.summary(r["instructions_given"] for r in rows if r["setup"].startswith("collab_l3"))
    if ins["n"]:
        lines.append(f"- virtual participant at level 3: {ins['mean']:.1f} instructions per episode")
    timings = manifest.get("timings", {})
    if timings.get("wall_s"):
        lines.append(f"- last invocation: {timings.get('ran', 0)} episodes in {timings['wall_s']:.0f} s wall "
                     f"with {timings.get('jobs')} jobs ({timings.get('skipped', 0)} skipped as done)")
    lines.append("")
    if study is not None:
        data = read_study(Path(study))
        lines += [f"## Study: {Path(study).name}", ""]
        if data["surveys"]:
            plots.append(plot_survey(results, data["surveys"]))
            lines += ["| level | n | " + " | ".join(label for _, label in SURVEY_QUESTIONS) + " |",
                      "|---|---|" + "---|" * len(SURVEY_QUESTIONS)]
            for level in (1, 2, 3):
                chosen = [s for s in data["surveys"] if s["level"] == level]
                parts = [_stat_cell(metrics.summary(s[q] for s in chosen if isinstance(s[q], (int, float))), 2)
                         for q, _ in SURVEY_QUESTIONS]
                lines.append(f"| L{level} | {len(chosen)} | " + " | ".join(parts) + " |")
            lines += ["", "![survey](survey.png)", ""]
        else:
            lines += ["No survey answers found in the study folder.", ""]
        if data["instructions"]:
            plots.append(plot_instructions(results, data["instructions"], world))
            counts: dict[str, int] = defaultdict(int)
            for i in data["instructions"]:
                counts[i["kind"]] += 1
            lines += ["Instructions used: " + ", ".join(f"{k} × {v}" for k, v in sorted(counts.items())), "",
                      "![instructions](instructions.png)", ""]
    path = results / "report.md"
    path.write_text("\n".join(lines))
    return path
