"""The experiment runner end to end on the plaza world: protocol -> records -> report; resume; determinism; baselines.

Episodes are short (coverage mode with a timeout of a few tens of sim seconds) so the whole file
stays within a few seconds of CPU per episode; `srs experiment` / `srs report` are driven through
their own `register(subparsers)` in process.
"""

from __future__ import annotations

import argparse
import csv
import json
import math

import numpy as np
import pytest

from experiments import cli
from experiments.episode import run_episode
from experiments.records import RESULT_FIELDS, SERIES_FIELDS, read_series
from experiments.setups import EpisodeSpec

TIMEOUT = 30.0


def srs(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="srs")
    cli.register(parser.add_subparsers())
    args = parser.parse_args(list(argv))
    return args.func(args)


@pytest.fixture(scope="module")
def protocol(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    code = srs("experiment", "--world", "plaza", "--setups", "robot_only,collab_l3", "--origins", "A",
               "--episodes", "2", "--timeout", str(TIMEOUT), "--out", str(out), "--jobs", "2")
    assert code == 0
    return out


def test_tiny_protocol_writes_records_and_the_report(protocol):
    out = protocol
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["episode"] for r in rows] == ["collab_l3__A__s0", "collab_l3__A__s1", "robot_only__A__s0", "robot_only__A__s1"]
    assert set(RESULT_FIELDS) <= set(rows[0])
    for r in rows:
        assert 0.0 < float(r["p0"]) < float(r["p_end"]) <= 1.0
        assert 0.0 < float(r["expected_time"]) <= TIMEOUT
        assert r["end"] in ("coverage", "timeout")
        if r["end"] == "coverage":  # a censored E[T] (timeout) may lie below the bound for full coverage
            assert float(r["expected_time"]) >= float(r["physical_limit"])
        assert r["found_by"] in ("robot", "person", "both", "")
    collab = [r for r in rows if r["setup"] == "collab_l3"]
    assert all(float(r["person_contribution"]) > 0 and float(r["robot_contribution"]) > 0 for r in collab)
    assert all(math.isfinite(float(r["concurrent"])) for r in collab)
    series = read_series(out / "episodes" / "collab_l3__A__s0.csv")
    assert tuple(series) == SERIES_FIELDS
    assert np.allclose(np.diff(series["t"])[:-1], 0.1, atol=0.03)  # 10 Hz
    assert np.all(np.diff(series["progress"]) >= 0)
    assert np.isfinite(series["person_x"]).all() and np.isfinite(series["robot_x"]).all()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["experiment"]["world"] == "plaza" and len(manifest["episodes"]) == 4
    assert manifest["git_commit"] and "numpy" in manifest["versions"]

    study = out.parent / "study" / "p01-20261212T100000Z"
    study.mkdir(parents=True)
    records = [{"type": "survey", "participant": "p01", "setup": f"collab_l{k}", "level": k,
                "answers": {"efficiency": 2 + k, "changed_plans": 5 - k}} for k in (1, 2, 3)]
    records += [{"type": "survey", "participant": "p01", "setup": "person_only", "level": None,
                 "answers": {"efficiency": 1, "changed_plans": 1}},
                {"type": "episode", "participant": "p01", "setup": "collab_l3", "level": 3, "p_end": 0.5},
                {"type": "instruction", "participant": "p01", "setup": "collab_l3", "level": 3,
                 "instruction": {"id": "i1", "kind": "avoid", "shape": {"kind": "circle", "x": 10.0, "y": 8.0, "r": 2.0}}},
                {"type": "instruction", "participant": "p01", "setup": "collab_l3", "level": 3,
                 "instruction": {"id": "i2", "kind": "been_here",
                                 "shape": {"kind": "polygon", "x": 0, "y": 0, "r": 0, "points": [[4, 4], [8, 4], [8, 8]]}}}]
    (study / "records.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    assert srs("report", str(out), "--study", str(out.parent / "study")) == 0
    report = (out / "report.md").read_text()
    assert "| collab_l3 | A | 2 |" in report and "E[T]" in report
    assert "| L2 | 1 | 4.00 (sd 0.00) | 3.00 (sd 0.00) |" in report
    assert "avoid × 1" in report and "been_here × 1" in report
    # The partner identification table: collab_l3 has a partner the tracker could see, robot_only none.
    assert "## Partner identification" in report
    partner_row = next(line for line in report.splitlines() if line.startswith("| collab_l3 | 2 |"))
    detectable, identified, wrong = partner_row.split("|")[3:6]
    assert int(detectable) > 0 and 0.0 <= float(identified) <= 100.0 and 0.0 <= float(wrong) <= 100.0
    assert "| robot_only | 2 | 0 | – | – |" in report
    assert np.all((series["partner_confidence"] >= 0) & (series["partner_confidence"] <= 1))
    # The belief of the person's search, per collaborative setup and participant style (seen-only here: no ToM).
    assert "## The robot's belief of the person's search" in report and "| collab_l3 | greedy | 2 |" in report
    assert all(r["participant_style"] == "greedy" and math.isfinite(float(r["brier"])) for r in collab)
    assert all(float(r["brier"]) == float(r["brier_seen_only"]) for r in collab)
    for png in ("progress_A.png", "expected_time.png", "fluency.png", "survey.png", "instructions.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_resume_skips_done_episodes(protocol, capsys):
    out = protocol
    before = {p.name: p.stat().st_mtime_ns for p in (out / "episodes").iterdir()}
    assert srs("experiment", "--world", "plaza", "--setups", "robot_only,collab_l3", "--origins", "A",
               "--episodes", "2", "--timeout", str(TIMEOUT), "--out", str(out), "--jobs", "2") == 0
    assert "0 episodes run, 4 skipped" in capsys.readouterr().out
    assert {p.name: p.stat().st_mtime_ns for p in (out / "episodes").iterdir()} == before
    # Another config in the same folder is refused, not mixed in.
    assert srs("experiment", "--world", "plaza", "--setups", "robot_only", "--origins", "A", "--episodes", "1",
               "--timeout", str(TIMEOUT), "--out", str(out), "--set", "explorer.w_i=0.5") == 2
    assert "explorer.w_i" in capsys.readouterr().err


def test_same_seed_same_results_in_process():
    spec = EpisodeSpec("plaza", "collab_l3", "B", 3, 20.0)
    a, series_a, extras_a = run_episode(spec)
    b, series_b, extras_b = run_episode(spec)
    timing = {"wall_s", "real_time_factor", "cpu_s", "real_time_factor_cpu"}
    assert {k: v for k, v in a.items() if k not in timing} == {k: v for k, v in b.items() if k not in timing}
    for name in SERIES_FIELDS:
        # NaN (no partner track at that sample) equals NaN here
        assert np.array_equal(series_a[name], series_b[name], equal_nan=series_a[name].dtype.kind == "f"), name
    assert extras_a["instructions"] == extras_b["instructions"]


@pytest.mark.parametrize("setup", ["frontier", "nbv"])
def test_baselines_drive_the_robot_and_explore(setup):
    row, series, extras = run_episode(EpisodeSpec("plaza", setup, "A", 0, 25.0))
    assert row["p_end"] > row["p0"] + 0.1
    assert row["robot_speed"] > 0.3 and row["collisions"] == 0
    assert extras["stats"]["robot"]["goals"] >= 1


def test_ablation_without_partner_inference_keeps_the_explorer_deaf_to_the_tracks():
    with_inference = run_episode(EpisodeSpec("plaza", "collab_l1", "A", 0, 10.0))[2]["stats"]
    without = run_episode(EpisodeSpec("plaza", "collab_l1_no_inference", "A", 0, 10.0))[2]["stats"]
    assert with_inference["explorer"].get("received.people", 0) > 0
    assert without["explorer"].get("received.people", 0) == 0
    assert without["robot"]["plans"] >= 1  # the planner still plans (and sees the tracks for personal space)


def test_every_setup_runs_live_with_the_config_it_runs_in_process(tmp_path):
    """Ablations are configuration: each live service gets, from its command line, the config of the in-process episode."""
    from app.cli import build_parser, effective_config
    from experiments.live import live_overrides, live_plan
    from experiments.setups import SETUPS, episode_config

    parser = build_parser()
    run_config = tmp_path / "run.toml"
    run_config.write_text("[tracker]\nleg_pair_distance = 0.6\n[experiment]\nrecord_hz = 5.0\n")
    run_overrides = ["experiment.live_speed=2.0", "planner.nodes=1500"]
    for name, setup in SETUPS.items():
        spec = EpisodeSpec("plaza", name, "B", 3, 10.0)
        in_process = episode_config(str(run_config), run_overrides, spec)
        assert in_process["tracker"]["leg_pair_distance"] == 0.6
        plan = live_plan(spec, "tcp/127.0.0.1:1", str(run_config))
        services = {s.name: s.argv for s in plan.services}
        assert ("explorer" in services) == (setup.robot is not None) and ("participant" in services) == bool(setup.level)
        assert ("planner" in services) == (setup.robot == "srrt")
        if setup.robot not in (None, "srrt"):  # a baseline drives the robot in the planner's place
            assert services["baseline"][services["baseline"].index("--kind") + 1] == setup.robot
        overrides = live_overrides(spec, in_process["experiment"], run_overrides)
        for service in plan.services:
            argv = service.argv[service.argv.index("app.cli") + 1:] + [a for o in overrides for a in ("--set", o)]
            live = effective_config(parser.parse_args(argv))
            for section in ("search", "tracker", "explorer", "planner", "hmi"):
                expected = dict(in_process[section])
                if section == "hmi" and service.name.startswith("participant-"):  # a team's person 2..P (deploy.team)
                    expected["person"] = f"partner-{service.name.split('-', 1)[1]}"
                assert live[section] == expected, (name, service.name, section)
            assert live["sim"] == {**in_process["sim"], "speed": 2.0}, (name, service.name)
            assert live["explorer"]["partner_inference"] is not name.endswith("_no_inference")
            assert live["explorer"]["w_i"] == (0.0 if name.endswith("_wi0") else 0.2)


def test_frontier_cells_are_unexplored_cells_next_to_explored_ones():
    from common.contract.keys import Keys
    from common.world.map_source import search_grid_for
    from common.world.maps import load_map
    from experiments.baselines import FrontierCore
    from services.params import load_config

    cfg = load_config(None, [])
    grid = load_map("plaza")
    search = search_grid_for(grid, cfg["search"])
    core = FrontierCore(grid, search, Keys(), cfg["planner"], cfg["search"])
    explored = np.zeros(search.n_cells, dtype=bool)
    centre = int(np.argmin(np.linalg.norm(search.centers - search.centers.mean(axis=0), axis=1)))
    explored[centre] = True
    front = core.frontier(~explored)
    neighbours = np.flatnonzero(np.max(np.abs(search.centers - search.centers[centre]), axis=1) <= search.cell * 1.01)
    assert set(np.flatnonzero(front)) == set(neighbours) - {centre}
    assert not core.frontier(np.zeros(search.n_cells, dtype=bool)).any()  # all explored: no frontier


def test_progress_is_a_bar_on_a_terminal_and_a_line_a_minute_in_a_log(monkeypatch):
    import io
    import time

    from experiments import runner

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    log = io.StringIO()
    bar = runner.Progress(3, log)
    for k in range(3):
        bar.heartbeat()
        bar.update(f"robot_only__A__s{k} (30 s sim, x12)")
    bar.close()
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue() and len(lines) == 2  # the start and the end: less than a minute passed
    assert lines[0].endswith("0/3 episodes  elapsed 00:00  ETA ?")
    assert "] 3/3 episodes  elapsed 00:00  ETA 00:00, robot_only__A__s2 (30 s sim, x12)" in lines[1]

    monkeypatch.setattr(runner, "LOG_LINE_PERIOD_S", 0.05)  # "a minute", shortened
    log = io.StringIO()
    bar = runner.Progress(2, log)
    time.sleep(0.1)
    bar.heartbeat()  # nothing finished, a period passed: a line with the elapsed time
    bar.heartbeat()  # at once again: none
    bar.close()
    assert len(log.getvalue().splitlines()) == 3

    terminal = Terminal()
    bar = runner.Progress(2, terminal)
    bar.update("a")
    time.sleep(0.6)
    bar.update("b")
    bar.close()
    assert terminal.getvalue().count("\r") >= 2 and terminal.getvalue().endswith("2/2 episodes  elapsed 00:00  ETA 00:00, b\n")
def test_a_pinned_baseline_recovers_like_the_planner_and_avoids_its_goal_for_a_while():
    from common.contract.config import load_config
    from common.contract.keys import Keys
    from common.contract.messages import ExplorationMap, LaserScan, Pose2D
    import common.contract.params  # noqa: F401
    from common.runtime import LocalRunner
    from common.world.map_source import search_grid_for
    from common.world.maps import load_map
    from experiments.baselines import FrontierCore
    import services.planner.params  # noqa: F401

    cfg = load_config(None, [])
    p = cfg["planner"]
    keys = Keys()
    grid = load_map("plaza")
    search = search_grid_for(grid, cfg["search"])
    core = FrontierCore(grid, search, keys, p, cfg["search"])
    runner = LocalRunner([core])
    cmds = []
    runner.taps.append(lambda key, msg, now: cmds.append((now, msg.v, msg.w)) if key == keys.robot_cmd_vel else None)
    explored = (np.linalg.norm(search.centers - (6.0, 1.5), axis=1) < 3.0).astype(np.uint8)
    runner.publish(keys.explorer_map, ExplorationMap(stamp=0.0, grid_hash=search.hash, explored=explored,
                                                     claimed=np.zeros(search.n_cells, dtype=np.uint8)))
    dt = 0.05
    for k in range(int((p["stuck_time"] + 1.0) / dt)):  # pinned at (6, 1.5): the pose never follows the commands
        now = (k + 1) * dt
        runner.publish(keys.robot_pose, Pose2D(stamp=now, x=6.0, y=1.5, theta=0.0))
        runner.publish(keys.robot_scan, LaserScan(stamp=now, angle_min=-math.pi, angle_max=math.pi, angle_increment=math.pi / 180,
                                                  range_min=0.05, range_max=30.0, ranges=np.full(361, np.inf, dtype=np.float32)))
        runner.step(now)
        if k == 10:
            first = core.goal
    assert core.counters["recoveries"] == 1 and first is not None
    assert min(v for _, v, _ in cmds) == pytest.approx(-p["recovery_speed"]), "it backs off"
    blocked = core.recovery.blocked(runner.now)
    assert np.allclose(blocked, [search.centers[first]])
    assert core.recovery.near_blocked(search.centers[first], runner.now).all()
