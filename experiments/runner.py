"""Run experiment episodes in coverage mode and record them (DESIGN.md §2.6; docs/experiments.md).

In-process (default): each episode builds fresh cores for its setup and steps them with
`LocalRunner` on sim time, deterministically (same seed, same result). Episodes run in parallel
processes; an episode whose result file exists is skipped, so an interrupted run resumes::

    plan = ExperimentPlan.from_config(cfg)                    # setups × origins × episodes, seeded
    run_plan(plan, cfg, Path("results/quick"), jobs=2)        # writes the folder below
    row, series, extras = run_episode(EpisodeSpec("plaza", "collab_l3", "A", 0, 60.0))   # one episode

The results folder::

    manifest.json                   config, seeds, git commit, versions, timings
    results.csv                     one row per episode (RESULT_FIELDS)
    episodes/<id>.csv               10 Hz time series (SERIES_FIELDS)
    episodes/<id>.json              the result row, the instructions given, each core's stats

A setup (`SETUPS`, registered by name) says which simulator setup it is, what drives the robot
(the S-RRT* planner, a baseline of `experiments.baselines`, or nothing), the participant's
level, and config overrides (ablations). ``--live`` runs the same episodes through the real
services over Zenoh (`experiments.live`).
"""

from __future__ import annotations

import concurrent.futures
import csv
import json
import logging
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from experiments import metrics

log = logging.getLogger("srs.experiment")

REPO = Path(__file__).resolve().parents[1]
ROBOT_BIT, PERSON_BIT = 1, 2  # the simulator's first-seen / explored bits (services.sim.core)
FINDERS = {0: "", ROBOT_BIT: "robot", PERSON_BIT: "person", ROBOT_BIT | PERSON_BIT: "both"}  # by first-seen bits


@dataclass(frozen=True)
class Setup:
    """What takes part in an episode of this setup."""

    name: str
    sim_setup: str  # the simulator's setup: who is in the world
    robot: str | None  # "srrt" (the SRS planner), a `experiments.baselines.BASELINES` name, or None
    level: int | None  # the virtual participant's communication level; None: no person
    overrides: tuple[str, ...] = ()  # config overrides (section.key=value) for the ablations
    partner_inference: bool = True  # the explorer infers what the partner saw from the tracks
    description: str = ""


SETUPS: dict[str, Setup] = {s.name: s for s in (
    Setup("robot_only", "robot_only", "srrt", None, description="the SRS robot alone (paper)"),
    Setup("person_only", "person_only", None, 1, description="the virtual participant alone (paper)"),
    Setup("collab_l1", "collab_l1", "srrt", 1, description="together, person sees progress + robot location (paper L1)"),
    Setup("collab_l2", "collab_l2", "srrt", 2, description="together, + robot belief and path (paper L2)"),
    Setup("collab_l3", "collab_l3", "srrt", 3, description="together, + the five instructions (paper L3)"),
    Setup("frontier", "robot_only", "frontier", None, description="baseline: robot alone, nearest frontier (explore_lite-style)"),
    Setup("nbv", "robot_only", "nbv", None, description="baseline: robot alone, greedy next-best-view"),
    Setup("robot_only_wi0", "robot_only", "srrt", None, ("explorer.w_i=0.0",),
          description="ablation: the SRS robot alone without the isolation term (w_i = 0)"),
    Setup("collab_l3_wi0", "collab_l3", "srrt", 3, ("explorer.w_i=0.0",),
          description="ablation: L3 without the isolation term (w_i = 0)"),
    Setup("collab_l1_no_inference", "collab_l1", "srrt", 1, partner_inference=False,
          description="ablation: L1, the explorer infers nothing from the partner's track"),
    Setup("collab_l3_no_inference", "collab_l3", "srrt", 3, partner_inference=False,
          description="ablation: L3, the explorer infers nothing from the partner's track"),
)}

SERIES_FIELDS = ("t", "progress", "robot_contribution", "person_contribution", "robot_explored", "person_explored",
                 "robot_x", "robot_y", "robot_theta", "person_x", "person_y", "person_theta",
                 "robot_active", "person_active", "instructions_active", "instructions")
RESULT_FIELDS = ("episode", "world", "setup", "origin", "seed", "mode", "end", "duration", "timeout", "p0",
                 "p_end", "unexplored_end", "expected_time", "physical_limit", "time_to_50", "time_to_90",
                 "object_cell", "found_time", "found_by", "robot_contribution", "person_contribution",
                 "collisions", "person_contacts", "min_robot_person_distance", "robot_idle", "person_idle",
                 "concurrent", "functional_delay", "robot_speed", "robot_speed_moving", "person_speed",
                 "person_speed_moving", "instructions_given", "wall_s", "real_time_factor", "cpu_s",
                 "real_time_factor_cpu", "live")


@dataclass(frozen=True)
class EpisodeSpec:
    world: str
    setup: str
    origin: str
    seed: int
    timeout: float

    @property
    def episode_id(self) -> str:
        return f"{self.setup}__{self.origin}__s{self.seed}"


@dataclass
class ExperimentPlan:
    world: str
    setups: list[str]
    origins: list[str]
    episodes: list[EpisodeSpec] = field(default_factory=list)

    @classmethod
    def from_config(cls, exp: dict[str, Any]) -> "ExperimentPlan":
        setups = [s.strip() for s in str(exp["setups"]).split(",") if s.strip()]
        origins = [o.strip() for o in str(exp["origins"]).split(",") if o.strip()]
        unknown = [s for s in setups if s not in SETUPS]
        if unknown:
            raise ValueError(f"unknown setup(s) {', '.join(unknown)}; known: {', '.join(SETUPS)}")
        if not setups or not origins:
            raise ValueError("give at least one setup and one origin")
        episodes = [EpisodeSpec(exp["world"], s, o, int(exp["seed"]) + k, float(exp["timeout"]))
                    for s in setups for o in origins for k in range(int(exp["episodes"]))]
        return cls(exp["world"], setups, origins, episodes)


# ----- one episode, in process --------------------------------------------------------------------

def episode_config(base_config: str | None, base_overrides: list[str], spec: EpisodeSpec) -> dict:
    """The effective config of an episode: the run's config, then the setup's overrides and the per-episode seeds."""
    import argparse

    import experiments.params  # noqa: F401 - declares [experiment] (also listed in app.cli PARAM_MODULES)
    from app.cli import effective_config

    setup = SETUPS[spec.setup]
    overrides = [*base_overrides, *setup.overrides, "explorer.persist=false", f"planner.seed={spec.seed}",
                 f"sim.world={spec.world}"]
    return effective_config(argparse.Namespace(config=base_config, overrides=overrides))


def build_cores(spec: EpisodeSpec, cfg: dict, grid, search, keys, world=None) -> dict[str, Any]:
    """Fresh cores for the episode's setup, by role (sim first: it is the clock; the person last).

    grid is the served map; world (`common.world.world.World`, grid = world.map) adds its clutter to the simulator.
    """
    from services.sim.core import SimCore

    setup = SETUPS[spec.setup]
    cores: dict[str, Any] = {"sim": SimCore(grid, search, cfg["sim"], cfg["search"], keys, world=world)}
    if setup.robot is not None:
        from services.explorer.core import ExplorerCore
        from services.tracker.core import TrackerCore

        cores["tracker"] = TrackerCore(cfg["tracker"], keys, grid=grid)
        explorer = ExplorerCore(search, keys, cfg["explorer"], cfg["search"])
        if not setup.partner_inference:
            # The ablation: the explorer never hears of the partner's track (the planner still does, for personal space).
            explorer.subscriptions = [s for s in explorer.subscriptions if s.key != keys.tracker_people]
        cores["explorer"] = explorer
        if setup.robot == "srrt":
            from services.planner.core import PlannerCore

            cores["robot"] = PlannerCore(grid, search, keys, cfg["planner"])
        else:
            from experiments.baselines import BASELINES

            cores["robot"] = BASELINES[setup.robot](grid, search, keys, cfg["planner"], cfg["search"])
    if setup.level is not None:
        from services.hmi.participant import ParticipantCore

        cores["person"] = ParticipantCore(grid, search, keys, cfg["hmi"], level=setup.level, seed=spec.seed,
                                          detection_radius=cfg["search"]["human_detection_radius"])
    return cores


def object_cell(first_seen_time: np.ndarray, seed: int) -> int:
    """The object cell task mode would hide for this seed: uniform over the cells not seen at t = 0 (as `SimCore.reset`)."""
    hidden = np.flatnonzero(first_seen_time > 0.0)
    if hidden.size == 0:
        return -1
    return int(np.random.default_rng([seed, 0]).choice(hidden))


@dataclass
class EpisodeTruth:
    """What the evaluator takes from the simulator at the end of an episode."""

    first_seen_time: np.ndarray  # per search cell, seconds from the start (+inf: never seen)
    first_seen_by: np.ndarray  # per search cell, ROBOT_BIT | PERSON_BIT of the agents that saw it first
    collisions: int = 0
    person_contacts: int = 0
    min_robot_person_distance: float = math.inf

    @classmethod
    def of(cls, sim) -> "EpisodeTruth":
        return cls(sim.first_seen_time.copy(), sim.first_seen_by.copy(),
                   int(sim.robot.collisions) if sim.robot is not None else 0,
                   int(sim.counters.get("person_contacts", 0)), float(sim.min_robot_person_distance))


class SeriesRecorder:
    """Samples the simulator's truth at a fixed rate; contributions and progress are filled in exactly at the end."""

    def __init__(self, period: float):
        self.period = period
        self.next_t = 0.0
        self.rows: dict[str, list] = {k: [] for k in ("t", "robot_explored", "person_explored", "robot", "person",
                                                      "instructions_active", "instructions")}
        self.pending_instructions: list[str] = []

    def due(self, elapsed: float) -> bool:
        return elapsed >= self.next_t - 1e-9

    def sample(self, elapsed: float, sim, active_instructions: int) -> None:
        """Sample an in-process `SimCore`."""
        n = max(1, sim.search.n_cells)
        robot = sim.robot.pose if sim.robot is not None else None
        person = None
        if sim.people is not None and sim.people.has_partner:
            person = (float(sim.people.pos[0, 0]), float(sim.people.pos[0, 1]), float(sim.people.heading[0]))
        self.append(elapsed, np.count_nonzero(sim.explored & ROBOT_BIT) / n, np.count_nonzero(sim.explored & PERSON_BIT) / n,
                    robot, person, active_instructions)

    def append(self, elapsed: float, robot_explored: float, person_explored: float, robot_pose, person_pose,
               active_instructions: int) -> None:
        """One sample: each agent's own explored fraction, poses (x, y, theta) or None when absent."""
        r = self.rows
        r["t"].append(elapsed)
        r["robot_explored"].append(robot_explored)
        r["person_explored"].append(person_explored)
        r["robot"].append(tuple(robot_pose) if robot_pose is not None else (math.nan,) * 3)
        r["person"].append(tuple(person_pose) if person_pose is not None else (math.nan,) * 3)
        r["instructions_active"].append(active_instructions)
        r["instructions"].append(";".join(self.pending_instructions))
        self.pending_instructions = []
        self.next_t += self.period

    def arrays(self) -> dict[str, np.ndarray]:
        r = self.rows
        robot = np.asarray(r["robot"], dtype=np.float64).reshape(-1, 3)
        person = np.asarray(r["person"], dtype=np.float64).reshape(-1, 3)
        return {"t": np.asarray(r["t"]), "robot_explored": np.asarray(r["robot_explored"]),
                "person_explored": np.asarray(r["person_explored"]), "robot_x": robot[:, 0], "robot_y": robot[:, 1],
                "robot_theta": robot[:, 2], "person_x": person[:, 0], "person_y": person[:, 1],
                "person_theta": person[:, 2], "instructions_active": np.asarray(r["instructions_active"]),
                "instructions": np.asarray(r["instructions"], dtype=object)}


def run_episode(spec: EpisodeSpec, base_config: str | None = None, base_overrides: list[str] | None = None,
                ) -> tuple[dict[str, Any], dict[str, np.ndarray], dict[str, Any]]:
    """Run one episode in process: (result row, time series, extras: instructions and core stats)."""
    row, series, extras, _ = simulate_episode(spec, base_config, base_overrides)
    return row, series, extras


def simulate_episode(spec: EpisodeSpec, base_config: str | None = None, base_overrides: list[str] | None = None,
                     ) -> tuple[dict[str, Any], dict[str, np.ndarray], dict[str, Any], "EpisodeTruth"]:
    """`run_episode`, plus the simulator's per-cell truth it was summarised from (first-seen times and agents)."""
    from common.contract.keys import Keys
    from common.contract.messages import Instruction
    from common.runtime import LocalRunner
    from common.world.map_source import search_grid_for
    from common.world.world import load_world

    cfg = episode_config(base_config, base_overrides or [], spec)
    exp = cfg["experiment"]
    keys = Keys()
    world = load_world(spec.world, cfg["sim"]["clutter"])
    grid = world.map
    search = search_grid_for(grid, cfg["search"])
    cores = build_cores(spec, cfg, grid, search, keys, world=world)
    sim = cores["sim"]
    ok, why = sim.reset(origin=spec.origin, seed=spec.seed, setup=SETUPS[spec.setup].sim_setup, mode="coverage",
                        timeout=spec.timeout)
    if not ok:
        raise ValueError(f"episode {spec.episode_id}: the simulator refused the reset: {why}")
    runner = LocalRunner(list(cores.values()))
    recorder = SeriesRecorder(1.0 / exp["record_hz"])
    instructions: list[dict[str, Any]] = []

    def tap(key: str, msg: Any, now: float) -> None:
        if key == keys.hmi_instruction and isinstance(msg, Instruction):
            recorder.pending_instructions.append(f"{msg.kind}:{msg.op}")
            shape = msg.shape
            instructions.append({"t": sim.elapsed, "id": msg.id, "kind": msg.kind, "op": msg.op, "shape": shape.kind,
                                 "x": shape.x, "y": shape.y, "r": shape.r, "ttl_s": msg.ttl_s})

    runner.taps.append(tap)
    person = cores.get("person")

    def active_instructions() -> int:
        return len(person.manager.active()) if person is not None and SETUPS[spec.setup].level == 3 else 0

    dt = 1.0 / cfg["sim"]["physics_hz"]
    started, cpu_started = time.perf_counter(), time.process_time()
    recorder.sample(0.0, sim, active_instructions())
    while sim.phase == "running":
        runner.step(runner.now + dt)
        if recorder.due(sim.elapsed) or sim.phase != "running":
            recorder.sample(sim.elapsed, sim, active_instructions())
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu_started
    series = recorder.arrays()
    truth = EpisodeTruth.of(sim)
    row = summarise(spec, cfg, truth, series, search, instructions, wall, cpu=cpu)
    stats = {name: core.stats() for name, core in cores.items()}
    return row, series, {"instructions": instructions, "stats": stats}, truth


def summarise(spec: EpisodeSpec, cfg: dict, truth: EpisodeTruth, series: dict[str, np.ndarray], search, instructions: list,
              wall: float, live: bool = False, cpu: float = math.nan) -> dict[str, Any]:
    """The result row from the per-cell first-seen times and the sampled series (adds the exact curves to series)."""
    exp = cfg["experiment"]
    setup = SETUPS[spec.setup]
    first, by = truth.first_seen_time, truth.first_seen_by
    t = series["t"]
    duration = float(t[-1]) if t.size else 0.0
    series["progress"] = metrics.progress_at(first, t)
    series["robot_contribution"] = metrics.progress_at(first, t, (by & ROBOT_BIT) != 0)
    series["person_contribution"] = metrics.progress_at(first, t, (by & PERSON_BIT) != 0)
    has_robot, has_person = setup.robot is not None, setup.level is not None
    window = exp["activity_window"]
    robot_active = metrics.activity(t, series["robot_contribution"], window) if has_robot else None
    person_active = metrics.activity(t, series["person_contribution"], window) if has_person else None
    series["robot_active"] = robot_active.astype(int) if has_robot else np.zeros(t.size, dtype=int)
    series["person_active"] = person_active.astype(int) if has_person else np.zeros(t.size, dtype=int)
    flu = metrics.fluency(robot_active, person_active)
    p0 = float(np.mean(first <= 0.0)) if first.size else 1.0
    p_end = float(np.mean(np.isfinite(first))) if first.size else 1.0
    cell = object_cell(first, spec.seed)
    found_time = float(first[cell]) if cell >= 0 and math.isfinite(first[cell]) else math.nan
    found_by = FINDERS[int(by[cell])] if cell >= 0 else ""
    agents = ([("robot", cfg["planner"]["max_v"], cfg["search"]["robot_detection_radius"])] if has_robot else []) + \
        ([("person", cfg["hmi"]["participant_speed"], cfg["search"]["human_detection_radius"])] if has_person else [])
    limit = metrics.physical_limit(search.area_m2, p0 * search.area_m2, [r for _, _, r in agents], [v for _, v, _ in agents])
    speed = {}
    for agent in ("robot", "person"):
        present = any(name == agent for name, _, _ in agents)
        xy = np.stack([series[f"{agent}_x"], series[f"{agent}_y"]], 1)
        speed[agent] = metrics.speeds(t, xy, exp["moving_speed"]) if present else (math.nan, math.nan)
    coverage_end = p_end >= cfg["sim"]["coverage_target"] - 1e-12
    return {
        "episode": spec.episode_id, "world": spec.world, "setup": spec.setup, "origin": spec.origin, "seed": spec.seed,
        "mode": "coverage", "end": "coverage" if coverage_end else "timeout", "duration": duration,
        "timeout": spec.timeout, "p0": p0, "p_end": p_end, "unexplored_end": 1.0 - p_end,
        "expected_time": metrics.expected_time_exact(first, duration), "physical_limit": limit,
        "time_to_50": metrics.time_to(t, series["progress"], 0.5),
        "time_to_90": metrics.time_to(t, series["progress"], 0.9),
        "object_cell": cell, "found_time": found_time, "found_by": found_by,
        "robot_contribution": float(np.mean((by & ROBOT_BIT) != 0)),
        "person_contribution": float(np.mean((by & PERSON_BIT) != 0)),
        "collisions": truth.collisions, "person_contacts": truth.person_contacts,
        "min_robot_person_distance": truth.min_robot_person_distance if has_robot and has_person else math.nan,
        **flu, "robot_speed": speed["robot"][0], "robot_speed_moving": speed["robot"][1],
        "person_speed": speed["person"][0], "person_speed_moving": speed["person"][1],
        "instructions_given": sum(1 for i in instructions if i["op"] == "add"),
        "wall_s": wall, "real_time_factor": duration / wall if wall > 0 else math.nan,
        # Per CPU second of this process: what the machine can do when the episode has a core to itself.
        "cpu_s": cpu, "real_time_factor_cpu": duration / cpu if cpu > 0 else math.nan, "live": live,
    }


# ----- files --------------------------------------------------------------------------------------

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
    numeric = set(RESULT_FIELDS) - {"episode", "world", "setup", "origin", "mode", "end", "found_by"}
    with open(path, newline="") as f:
        return [{k: (float(v) if k in numeric and v != "" else v) for k, v in row.items()} for row in csv.DictReader(f)]


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def versions() -> dict[str, str]:
    import numba
    import scipy

    return {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "numba": numba.__version__, "platform": platform.platform(), "cpus": str(os.cpu_count())}


HEARTBEAT_S = 2.0  # s between redraws of the progress bar while episodes run
LOG_LINE_PERIOD_S = 60.0  # s between "still running" lines when stderr is not a terminal
# Config that may change between invocations on the same folder without changing any result: it only
# selects which episodes run (their ids carry setup, origin and seed) or how.
RUN_ONLY_KEYS = {("experiment", k) for k in ("setups", "origins", "episodes", "seed", "jobs", "live_startup_timeout")}


def _comparable(config: dict) -> dict:
    return {s: {k: v for k, v in sec.items() if (s, k) not in RUN_ONLY_KEYS} for s, sec in config.items() if s != "bus"}


def write_manifest(out: Path, cfg: dict, plan: ExperimentPlan, live: bool, timings: dict[str, Any]) -> None:
    """manifest.json: refuses to mix results of different configs in one folder."""
    path = out / "manifest.json"
    config = json.loads(json.dumps(_finite_json(cfg), default=_json_default))
    if path.exists():
        old = json.loads(path.read_text())
        if old.get("live") != live or _comparable(old.get("config", {})) != _comparable(config):
            diffs = sorted(f"{s}.{k}" for s, sec in _comparable(config).items() for k, v in sec.items()
                           if _comparable(old.get("config", {})).get(s, {}).get(k) != v)
            raise ValueError(f"{out} holds results of another config (differs in {', '.join(diffs) or 'live mode'}): "
                             "use another --out")
        episodes = {e["episode_id"]: e for e in old.get("episodes", [])}
    else:
        episodes = {}
    for spec in plan.episodes:
        episodes[spec.episode_id] = {"episode_id": spec.episode_id, **asdict(spec)}
    manifest = {"config": config, "live": live, "episodes": sorted(episodes.values(), key=lambda e: e["episode_id"]),
                "git_commit": _git("rev-parse", "HEAD"), "git_dirty": bool(_git("status", "--porcelain", "--", ".")),
                "versions": versions(), "command": sys.argv, "timings": timings,
                "setups": {name: asdict(s) for name, s in SETUPS.items()}}
    out.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(manifest, indent=1, default=_json_default))
    tmp.replace(path)


# ----- the plan -----------------------------------------------------------------------------------

def _work(spec: EpisodeSpec, base_config: str | None, base_overrides: list[str], out: str) -> tuple[str, float, float]:
    row, series, extras = run_episode(spec, base_config, base_overrides)
    write_episode(Path(out), spec, row, series, extras)
    return spec.episode_id, row["duration"], row["wall_s"]


class Progress:
    """A plain-text progress bar with an ETA on stderr (one line per update when stderr is not a terminal)."""

    def __init__(self, total: int, stream=None, width: int = 30):
        self.total, self.done, self.width = total, 0, width
        self.stream = stream or sys.stderr
        self.started = time.monotonic()
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.last_line = self.started

    def text(self, note: str = "") -> str:
        elapsed = time.monotonic() - self.started
        filled = int(self.width * self.done / max(self.total, 1))
        eta = elapsed / self.done * (self.total - self.done) if self.done else math.nan
        eta_text = _clock(eta) if math.isfinite(eta) else "--:--"
        return (f"[{'#' * filled}{'-' * (self.width - filled)}] {self.done}/{self.total} episodes  "
                f"elapsed {_clock(elapsed)}  ETA {eta_text}  {note}")

    def heartbeat(self) -> None:
        """Redraw with the elapsed time while nothing finished (a terminal only; logs get a line a minute)."""
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + self.text("running ..."))
        elif now - self.last_line >= LOG_LINE_PERIOD_S:
            self.stream.write(self.text("running ...") + "\n")
            self.last_line = now
        else:
            return
        self.stream.flush()

    def update(self, note: str = "") -> None:
        self.done += 1
        self.last_line = time.monotonic()
        self.stream.write(("\r" if self.tty else "") + self.text(note) + ("" if self.tty else "\n"))
        if self.tty and self.done == self.total:
            self.stream.write("\n")
        self.stream.flush()


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


def run_plan(plan: ExperimentPlan, cfg: dict, out: Path, jobs: int = 0, base_config: str | None = None,
             base_overrides: list[str] | None = None, live: bool = False,
             progress_stream=None) -> dict[str, Any]:
    """Run every episode of the plan not yet in ``out``; returns {"ran", "skipped", "wall_s", "failed"}."""
    if live:
        from experiments.live import check_live

        for name in plan.setups:
            check_live(name)
    out.mkdir(parents=True, exist_ok=True)
    write_manifest(out, cfg, plan, live, {})
    # Seed-major order: an interrupted or partial run has every setup × origin at least once first.
    todo = sorted((s for s in plan.episodes if not episode_paths(out, s)[1].exists()),
                  key=lambda s: (s.seed, plan.origins.index(s.origin), plan.setups.index(s.setup)))
    skipped = len(plan.episodes) - len(todo)
    if skipped:
        log.info("%d of %d episodes already done in %s: skipped", skipped, len(plan.episodes), out)
    jobs = jobs or os.cpu_count() or 1
    bar = Progress(len(todo), progress_stream)
    started = time.monotonic()
    failed: list[str] = []
    overrides = list(base_overrides or [])
    if live:
        from experiments.live import run_live_episodes

        for spec in todo:
            try:
                run_live_episodes([spec], cfg, out, base_config, overrides)
                bar.update(spec.episode_id)
            except Exception as exc:  # noqa: BLE001 - one bad episode is reported, the others still run
                log.error("episode %s failed: %s", spec.episode_id, exc)
                failed.append(spec.episode_id)
    elif todo:
        with concurrent.futures.ProcessPoolExecutor(max_workers=min(jobs, len(todo))) as pool:
            futures = {pool.submit(_work, spec, base_config, overrides, str(out)): spec for spec in todo}
            pending = set(futures)
            while pending:
                done, pending = concurrent.futures.wait(pending, timeout=HEARTBEAT_S,
                                                        return_when=concurrent.futures.FIRST_COMPLETED)
                if not done:
                    bar.heartbeat()
                for future in done:
                    spec = futures[future]
                    try:
                        eid, sim_s, wall = future.result()
                        bar.update(f"{eid} ({sim_s:.0f} s sim, x{sim_s / max(wall, 1e-9):.0f})")
                    except Exception as exc:  # noqa: BLE001 - one bad episode is reported, the others still run
                        log.error("episode %s failed: %s", spec.episode_id, exc)
                        failed.append(spec.episode_id)
                        bar.update(f"{spec.episode_id} FAILED")
    wall = time.monotonic() - started
    write_results_csv(out)
    timings = {"ran": len(todo) - len(failed), "skipped": skipped, "failed": failed, "wall_s": wall, "jobs": jobs}
    write_manifest(out, cfg, plan, live, timings)
    return timings
