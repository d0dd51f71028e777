"""Study mode: the counterbalanced schedule, and a session's records with the real simulator and participant."""

from __future__ import annotations

import csv
import json

import pytest

import common.contract.params  # noqa: F401  (declares [search])
import services.hmi.params  # noqa: F401  (declares [hmi])
import services.sim.params  # noqa: F401  (declares [sim])
from common.contract.config import load_config
from common.contract.keys import Keys
from common.contract.messages import EpisodeState, Instruction, Shape
from common.runtime import LocalRunner
from common.world.map_source import search_grid_for
from common.world.maps import load_map
from services.hmi.participant import ParticipantCore
from services.hmi.study import SEED_BASE, STUDY_ORIGINS, STUDY_SETUPS, Study, StudyPlan, williams_square
from services.sim.core import SimCore

KEYS = Keys()


def test_the_setup_orders_are_a_balanced_latin_square():
    square = williams_square(4)
    n = len(square)
    for position in range(n):
        assert sorted(row[position] for row in square) == list(range(n))  # each setup once in each position
    follows = {(row[i], row[i + 1]) for row in square for i in range(n - 1)}
    assert len(follows) == n * (n - 1)  # each setup follows each other setup exactly once
    orders = [StudyPlan(i).order for i in range(n)]
    assert all(sorted(o) == sorted(STUDY_SETUPS) for o in orders) and len({tuple(o) for o in orders}) == n


def test_a_plan_runs_every_origin_of_a_setup_with_the_same_seeds_then_asks():
    plan = StudyPlan(order_index=1)
    seen = []
    while not plan.done:
        if plan.awaiting_survey:
            plan.survey_done()
            seen.append("survey")
            continue
        seen.append(plan.current())
        plan.episode_done()
    episodes = [s for s in seen if s != "survey"]
    assert len(episodes) == len(STUDY_SETUPS) * len(STUDY_ORIGINS) and seen.count("survey") == len(STUDY_SETUPS)
    for setup in STUDY_SETUPS:
        assert [(o, s) for st, o, s in episodes if st == setup] == [(o, SEED_BASE + i) for i, o in enumerate(STUDY_ORIGINS)]


def test_a_session_records_episodes_instructions_and_answers_and_never_overwrites(tmp_path):
    grid = load_map("plaza")
    cfg = load_config(None, ["sim.laser_hz=1.0"], sections=["search", "hmi", "sim"])
    search = search_grid_for(grid, cfg["search"])
    study = Study(tmp_path, grid, search)
    state, control = study.handle({"action": "start"}, 0.0)
    assert control is None and "begin the study first" in state["message"]
    state, _ = study.handle({"action": "begin", "participant": "p 1", "age": 30, "knowledge": 4}, 0.0)
    assert not state["active"] and "participant id" in state["message"]
    state, _ = study.handle({"action": "begin", "participant": "p01", "age": 30, "knowledge": 9}, 0.0)
    assert "robotics knowledge" in state["message"]
    state, _ = study.handle({"action": "begin", "participant": "p01", "age": 30, "knowledge": 4}, 0.0)
    assert state["active"] and state["setup"] == study.plan.order[0] and state["origin"] == "A"

    sim = SimCore(grid, search, cfg["sim"], cfg["search"], KEYS)
    person = ParticipantCore(grid, search, KEYS, cfg["hmi"], level=3, seed=0)
    runner = LocalRunner([sim, person])
    runner.taps.append(lambda k, m, t: study.on_message(k, m, t) if isinstance(m, EpisodeState) else None)
    for origin in STUDY_ORIGINS:
        state, control = study.handle({"action": "start"}, runner.now)
        assert (control.op, control.origin, control.seed, control.setup, control.mode) == \
            ("reset", origin, SEED_BASE + STUDY_ORIGINS.index(origin), study.plan.order[0], "task")
        study.on_control_reply(sim.control(control))
        assert study.handle({"action": "start"}, runner.now)[1] is None  # not twice while it runs
        study.on_instruction(Instruction("h1-1", "h1", "avoid", "add", Shape("circle", x=13.0, y=11.0, r=2.0)), runner.now)
        runner.run(until=runner.now + 300.0, dt=0.1, stop=lambda: not study.pending_episode)
        assert not study.pending_episode, f"episode from {origin} did not finish"
    state, control = study.handle({"action": "start"}, runner.now)
    assert control is None and state["awaiting_survey"]
    state, _ = study.handle({"action": "answer", "efficiency": 5, "changed_plans": None}, runner.now)
    assert state["awaiting_survey"] and "from 1 to 7" in state["message"]
    state, _ = study.handle({"action": "answer", "efficiency": 5, "changed_plans": 2}, runner.now)
    assert not state["awaiting_survey"] and state["setup_number"] == 2

    session = study.session
    records = [json.loads(line) for line in (session / "records.jsonl").read_text().splitlines()]
    assert [r["type"] for r in records] == ["instruction", "episode"] * 3 + ["survey"]
    assert records[-1]["answers"] == {"efficiency": 5, "changed_plans": 2} and records[-1]["participant"] == "p01"
    with open(session / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["origin"] for r in rows] == list(STUDY_ORIGINS) and all(r["end"] == "found" for r in rows)
    assert all(r["instructions_given"] == "1" and r["found_by"] in ("human", "robot") for r in rows)
    meta = json.loads((session / "session.json").read_text())
    assert meta["setup_order"] == study.plan.order and meta["age"] == 30 and meta["knowledge"] == 4

    # A second participant gets a new folder and the next order; the first one's files are untouched.
    before = {p.name: p.read_bytes() for p in session.iterdir()}
    second = Study(tmp_path, grid, search)
    state, _ = second.handle({"action": "begin", "participant": "p01", "age": 41, "knowledge": 2}, 0.0)
    assert second.session != session and second.plan.order_index == 1
    assert {p.name: p.read_bytes() for p in session.iterdir()} == before
    with pytest.raises(FileExistsError):
        open(session / "session.json", "x")
