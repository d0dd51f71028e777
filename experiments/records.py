"""An experiment's results folder: per-episode files, the results table and the manifest (docs/experiments.md)::

    manifest.json                   config, seeds, git commit, versions, timings
    results.csv                     one row per episode (RESULT_FIELDS)
    episodes/<id>.csv               10 Hz time series (SERIES_FIELDS)
    episodes/<id>.json              the result row, the instructions given, each core's stats

Files are written to a temporary name and renamed, so nobody reads half of one; an episode's
JSON is written last: its presence means the episode is done (a resumed run skips it).
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from experiments.interaction import FIELDS as INTERACTION_FIELDS
from experiments.setups import SETUPS, EpisodeSpec, ExperimentPlan

REPO = Path(__file__).resolve().parents[1]
SERIES_FIELDS = ("t", "progress", "robot_contribution", "person_contribution", "robot_explored", "person_explored",
                 "robot_x", "robot_y", "robot_theta", "person_x", "person_y", "person_theta",
                 "robot_active", "person_active", "instructions_active", "instructions",
                 "partner_track_x", "partner_track_y", "partner_confidence")
RESULT_FIELDS = ("episode", "world", "setup", "origin", "seed", "participant_style", "theory_of_mind", "brier",
                 "brier_seen_only", "brier_isotropic", "mode", "end", "duration", "timeout", "p0",
                 "p_end", "unexplored_end", "expected_time", "physical_limit", "time_to_50", "time_to_90",
                 "object_cell", "found_time", "found_by", "robot_contribution", "person_contribution",
                 "collisions", "person_contacts", "min_robot_person_distance", "robot_idle", "person_idle",
                 "concurrent", "functional_delay", "robot_speed", "robot_speed_moving", "person_speed",
                 "person_speed_moving", "instructions_given", "robots", "agent_contributions", "wall_s", "real_time_factor",
                 "cpu_s", "real_time_factor_cpu", "live", *INTERACTION_FIELDS)
# Config that may change between invocations on the same folder without changing any result: it only
# selects which episodes run (their ids carry setup, origin and seed) or how.
RUN_ONLY_KEYS = {("experiment", k) for k in ("setups", "origins", "episodes", "seed", "jobs", "cluster",
                                             "live_startup_timeout")}


def episode_paths(out: Path, spec: EpisodeSpec) -> tuple[Path, Path]:
    folder = out / "episodes"
    return folder / f"{spec.episode_id}.csv", folder / f"{spec.episode_id}.json"


def _cell(value: Any) -> Any:
    if isinstance(value, (float, np.floating)):
        if math.isfinite(value):
            return repr(float(value))
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, (bool, np.bool_)):
        return int(value)
    return value


def write_series(path: Path, series: dict[str, np.ndarray]) -> None:
    """The time series as CSV, one column per SERIES_FIELDS (written to a temporary file, then renamed)."""
    tmp = path.with_suffix(".csv.tmp")
    n = len(series["t"])
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(SERIES_FIELDS)
        columns = [series[k] for k in SERIES_FIELDS]
        for i in range(n):
            w.writerow([_cell(c[i].item() if isinstance(c[i], np.generic) else c[i]) for c in columns])
    tmp.replace(path)


def read_series(path: Path) -> dict[str, np.ndarray]:
    """A series CSV back as arrays (floats, and the instruction events as strings)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    out: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        column = [r[j] for r in body]
        out[name] = np.asarray(column, dtype=object) if name == "instructions" else np.asarray(column, dtype=np.float64)
    return out


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def _finite_json(value: Any) -> Any:
    """JSON has no NaN / inf: they become null / the strings "inf", "-inf"."""
    if isinstance(value, dict):
        return {k: _finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_json(v) for v in value]
    if isinstance(value, (float, np.floating)) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


def write_episode(out: Path, spec: EpisodeSpec, row: dict, series: dict, extras: dict) -> None:
    series_path, result_path = episode_paths(out, spec)
    series_path.parent.mkdir(parents=True, exist_ok=True)
    write_series(series_path, series)
    tmp = result_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(_finite_json({"result": row, "spec": asdict(spec), **extras}), indent=1,
                              default=_json_default))
    tmp.replace(result_path)  # last: its presence means the episode is done (resume)


def read_results(out: Path) -> list[dict[str, Any]]:
    """Every finished episode's result row in the folder, sorted by episode id."""
    rows = []
    for path in sorted((out / "episodes").glob("*.json")):
        row = json.loads(path.read_text())["result"]
        row = {k: (math.nan if v is None else float(v) if v in ("inf", "-inf") else v) for k, v in row.items()}
        # A field this version records and an older run did not: unknown, not an error.
        rows.append({**{k: math.nan for k in RESULT_FIELDS}, **row})
    return rows


def write_results_csv(out: Path) -> Path:
    rows = read_results(out)
    path = out / "results.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(RESULT_FIELDS)
        for row in rows:
            w.writerow([_cell(row.get(k, "")) for k in RESULT_FIELDS])
    return path


def read_results_csv(path: Path) -> list[dict[str, Any]]:
    numeric = set(RESULT_FIELDS) - {"episode", "world", "setup", "origin", "participant_style", "mode", "end", "found_by"}
    with open(path, newline="") as f:
        return [{k: (float(v) if k in numeric and v != "" else v) for k, v in row.items()} for row in csv.DictReader(f)]


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def git_commit() -> str:
    """The commit of the project's checkout; '' for an installed package."""
    return _git("rev-parse", "HEAD")


def versions() -> dict[str, str]:
    import numba
    import scipy

    return {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "numba": numba.__version__, "platform": platform.platform(), "cpus": str(os.cpu_count())}


def _comparable(config: dict) -> dict:
    return {s: {k: v for k, v in sec.items() if (s, k) not in RUN_ONLY_KEYS} for s, sec in config.items() if s != "bus"}


def write_manifest(out: Path, cfg: dict, plan: ExperimentPlan, live: bool, timings: dict[str, Any],
                   starts: dict[str, tuple[float, float, float]] | None = None) -> None:
    """manifest.json: refuses to mix results of different configs, or of other start poses, in one folder.

    ``starts`` are the origins' poses (`experiments.origins.check_origins`): the origins option only
    selects episodes, but an origin whose pose changed (given anew, or an edited sidecar) would
    make a resumed run skip episodes that started elsewhere.
    """
    path = out / "manifest.json"
    config = json.loads(json.dumps(_finite_json(cfg), default=_json_default))
    starts = {name: [float(v) for v in pose] for name, pose in (starts or {}).items()}
    if path.exists():
        old = json.loads(path.read_text())
        if old.get("live") != live or _comparable(old.get("config", {})) != _comparable(config):
            diffs = sorted(f"{s}.{k}" for s, sec in _comparable(config).items() for k, v in sec.items()
                           if _comparable(old.get("config", {})).get(s, {}).get(k) != v)
            raise ValueError(f"{out} holds results of another config (differs in {', '.join(diffs) or 'live mode'}): "
                             "use another --out")
        moved = sorted(name for name, pose in starts.items() if old.get("starts", {}).get(name, pose) != pose)
        if moved:
            raise ValueError(f"{out} holds episodes that started elsewhere from origin(s) {', '.join(moved)} "
                             f"(was {', '.join(str(old['starts'][n]) for n in moved)}): use another --out or another name")
        episodes = {e["episode_id"]: e for e in old.get("episodes", [])}
        starts = {**old.get("starts", {}), **starts}
    else:
        episodes = {}
    for spec in plan.episodes:
        episodes[spec.episode_id] = {"episode_id": spec.episode_id, **asdict(spec)}
    manifest = {"config": config, "live": live, "starts": starts,
                "episodes": sorted(episodes.values(), key=lambda e: e["episode_id"]),
                "git_commit": git_commit(), "git_dirty": bool(_git("status", "--porcelain", "--", ".")),
                "versions": versions(), "command": sys.argv, "timings": timings,
                "setups": {name: asdict(s) for name, s in SETUPS.items()}}
    out.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(manifest, indent=1, default=_json_default))
    tmp.replace(path)
