"""The virtual participant: in-process with the real SimCore (LocalRunner), and as a process over Zenoh."""

from __future__ import annotations

import math
import subprocess
import time

import numpy as np
import pytest
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

import common.contract.params  # noqa: F401  (declares [search])
import services.hmi.params  # noqa: F401  (declares [hmi])
import services.sim.params  # noqa: F401  (declares [sim])
from common.contract.config import load_config
from common.contract.keys import Keys
from common.contract.messages import ExplorationMap, HumanCommand, Instruction, InstructionSet, Path as PlannedPath, Truth
from common.runtime import LocalRunner
from common.runtime.node import wait_for
from common.transport.bus import Bus
from common.world.map_source import search_grid_for
from common.world.maps import load_map
from services.hmi.participant import (MIN_GAIN_CELLS, ROUTE_CANDIDATES, ROUTE_SAMPLE, SEGMENT_SAMPLE, TRAVEL_OFFSET,
                                     ParticipantCore, VisibleUnexplored)
from services.hmi.view import AgentView, View
from services.sim.core import SimCore
from tests.conftest import REPO, SRS, bus_overrides

KEYS = Keys()
DT = 0.05
COVERAGE = 0.9
# The sweep bound: an agent seeing r metres around it at speed v clears at most 2·r·v m² per second.
# The 2x lives on the open courtyard (tests/test_courtyard.py); plaza's 3-4 m passages cap the
# sweep rate well below 2·r·v, so here it is the narrow-passage check: measured 1.87-2.11x (docs/hmi.md).
PLAZA_SWEEP_FACTOR = 2.4


def participant_world(name: str):
    """(grid, search grid, config) for in-process participant runs on a built-in world."""
    grid = load_map(name)
    # Scans are not needed here and cost most of a sim step: one a second is enough.
    cfg = load_config(None, ["sim.laser_hz=1.0", "sim.physics_hz=40.0"], sections=["search", "hmi", "sim"])
    return grid, search_grid_for(grid, cfg["search"]), cfg


@pytest.fixture(scope="module")
def world():
    return participant_world("plaza")


def episode(world, setup: str, origin: str = "A", seed: int = 0):
    grid, search, cfg = world
    sim = SimCore(grid, search, cfg["sim"], cfg["search"], KEYS)
    ok, why = sim.reset(origin=origin, seed=seed, setup=setup, mode="coverage", timeout=3600.0)
    assert ok, why
    return sim


def participant(world, level: int, seed: int = 0, **hmi) -> ParticipantCore:
    grid, search, cfg = world
    return ParticipantCore(grid, search, KEYS, dict(cfg["hmi"], **hmi), level=level, seed=seed,
                           detection_radius=cfg["search"]["human_detection_radius"])


def assert_alone_it_explores(world, origin: str, sweep_factor: float) -> float:
    """The person alone reaches COVERAGE within sweep_factor times the sweep bound from origin; returns the ratio."""
    grid, search, cfg = world
    sim = episode(world, "person_only", origin)
    area_left = search.area_m2 * (1.0 - sim.progress_at_start)
    bound = area_left / (2 * cfg["search"]["human_detection_radius"] * cfg["hmi"]["participant_speed"])
    person = participant(world, level=1)
    runner = LocalRunner([sim, person])
    runner.run(until=sweep_factor * bound, dt=DT, stop=lambda: sim.progress >= COVERAGE)
    ratio = runner.now / bound
    assert sim.progress >= COVERAGE, f"{sim.progress:.3f} explored after {runner.now:.0f} s = {ratio:.2f}x the bound"
    assert sim.counters["person_contacts"] == 0 and person.stats()["stuck"] == 0, person.stats()
    return ratio


@pytest.mark.parametrize("origin", ["A", "B", "C"])
def test_alone_it_explores_the_narrow_plaza_to_90_percent_within_its_sweep_factor(world, origin):
    assert_alone_it_explores(world, origin, PLAZA_SWEEP_FACTOR)


def test_it_never_walks_faster_than_its_speed_and_stays_deterministic(world):
    def run(seed):
        sim = episode(world, "collab_l3", "A")
        runner = LocalRunner([sim, participant(world, level=3, seed=seed)])
        commands, events = [], []
        runner.taps.append(lambda k, m, t: commands.append((m.vx, m.vy)) if k == KEYS.human_cmd_vel else None)
        runner.taps.append(lambda k, m, t: events.append((m.kind, m.op, m.shape.x, m.shape.y)) if k == KEYS.hmi_instruction else None)
        runner.run(until=20.0, dt=DT)
        return commands, events

    first, second = run(3), run(3)
    assert first == second
    speeds = np.hypot(*np.array(first[0]).T)
    assert speeds.max() <= 1.0 + 1e-9 and (speeds > 0.9).mean() > 0.8  # it walks, at full speed


def test_its_incremental_gain_equals_the_full_product_exactly(world):
    _, search, cfg = world
    obs = search.obs(cfg["search"]["human_detection_radius"])
    rng = np.random.default_rng(4)
    incremental = VisibleUnexplored(obs)
    unexplored = np.ones(search.n_cells, dtype=bool)
    for step in range(60):
        # Mostly a few cells explored at a time, as an agent sweeps; sometimes cells come back (a claim,
        # a view of another grid) and sometimes most of the map changes at once (a new episode).
        if step % 20 == 19:
            unexplored = rng.random(search.n_cells) < 0.7
        else:
            flip = rng.choice(search.n_cells, size=int(rng.integers(0, 40)), replace=False)
            unexplored[flip[: flip.size * 3 // 4]] = False
            unexplored[flip[flip.size * 3 // 4:]] = True
        gain = incremental.update(unexplored)
        assert np.array_equal(gain, obs @ unexplored.astype(np.float64))
    assert gain.max() > 0 and gain.min() >= 0


@pytest.mark.parametrize("cooperative", [1.0, 0.5, 1e-3])
def test_its_away_factor_and_walking_distances_equal_their_definitions(world, cooperative):
    grid, search, cfg = world
    # A short sight keeps the cut-off (~9 radii) inside plaza.
    behaviour = ParticipantCore(grid, search, KEYS, dict(cfg["hmi"], participant_cooperative=cooperative), level=2,
                                detection_radius=1.5).behaviour
    rng = np.random.default_rng(5)
    sigma2 = 2 * behaviour.radius**2
    beyond = 0
    for _ in range(5):
        start = search.centers[rng.integers(search.n_cells)]
        path = start + np.cumsum(rng.normal(0.0, 0.4, (int(rng.integers(1, 60)), 2)), axis=0)
        view = View(stamp=0.0, level=2, person=None, detection_radius=behaviour.radius,
                    robot=AgentView(*start, 0.0), joint_explored=None, progress=0.0, episode=None, path=path)
        cells = rng.random(search.n_cells) < 0.6
        away = 1.0 / (1.0 + cooperative * behaviour._near_robot(view, cells))
        # The definition: the distance to the nearest of all the points, for every cell, no cut-off.
        distance, _ = cKDTree(np.concatenate([[start], path])).query(search.centers)
        expected = 1.0 / (1.0 + cooperative * np.exp(-distance**2 / sigma2))
        assert np.array_equal(away[cells], expected[cells])
        beyond += int(np.count_nonzero(distance[cells] > behaviour.near_cutoff))
    assert beyond > 0  # the cut-off was exercised
    walker = behaviour.walker
    for cell in rng.choice(np.flatnonzero(walker.walkable), 5, replace=False):
        dist, pred = walker.from_cell(int(cell))
        undirected_dist, undirected_pred = dijkstra(walker.graph, directed=False, indices=int(cell), return_predecessors=True)
        assert np.array_equal(dist, undirected_dist) and np.array_equal(pred, undirected_pred)


def reference_candidates(behaviour, view, gain, dist):
    """The target choice's candidates by their definition: quick and near(c) on every cell."""
    away = np.ones(gain.size)
    if view.robot is not None:
        points = np.concatenate([[[view.robot.x, view.robot.y]], view.path])
        distance, _ = cKDTree(points).query(behaviour.search.centers)
        away = 1.0 / (1.0 + behaviour.cooperative * np.exp(-distance**2 / (2 * behaviour.radius**2)))
    quick = gain / (dist + TRAVEL_OFFSET) * away
    quick *= 1.0 + 1e-6 * behaviour.rng.random(quick.size)
    quick[~behaviour.walker.walkable | ~np.isfinite(dist) | (gain < MIN_GAIN_CELLS)] = 0.0
    candidates = [int(c) for c in np.argsort(-quick)[:ROUTE_CANDIDATES] if quick[c] > 0]
    if behaviour.target is not None and quick[behaviour.target] > 0 and behaviour.target not in candidates:
        candidates.append(behaviour.target)
    return candidates, away


@pytest.mark.parametrize("cooperative", [1.0, 0.5, 0.0])
def test_its_candidate_targets_are_those_of_the_full_scores(world, cooperative):
    grid, search, cfg = world
    fast, slow = (participant(world, level=2, seed=9, participant_cooperative=cooperative).behaviour for _ in range(2))
    rng = np.random.default_rng(6)
    for trial in range(12):
        # From a fresh map to one almost explored; the robot somewhere with a path; sometimes a current target.
        explored = rng.random(search.n_cells) < trial / 12
        here = int(rng.choice(np.flatnonzero(fast.walker.walkable)))
        start = search.centers[rng.integers(search.n_cells)]
        path = start + np.cumsum(rng.normal(0.0, 0.4, (int(rng.integers(1, 60)), 2)), axis=0)
        view = View(stamp=0.0, level=2, person=None, detection_radius=fast.radius, robot=AgentView(*start, 0.0),
                    joint_explored=explored, progress=0.0, episode=None, path=path)
        gain = fast.obs @ (~explored).astype(np.float64)
        dist, _ = fast.walker.from_cell(here)
        fast.target = slow.target = int(rng.choice(np.flatnonzero(fast.walker.walkable))) if trial % 3 else None
        candidates, away = fast._candidates(view, gain, dist)
        expected, expected_away = reference_candidates(slow, view, gain, dist)
        assert candidates == expected
        assert np.array_equal(away[candidates], expected_away[candidates])
        assert len(candidates) >= 1 or trial == 11


def test_a_walk_s_gain_equals_its_definition_exactly(world):
    _, search, cfg = world
    behaviour = participant(world, level=1).behaviour
    obs, rng = behaviour.obs, np.random.default_rng(6)
    for _ in range(50):
        unexplored = rng.random(search.n_cells) < rng.uniform(0.1, 0.9)
        route = [int(c) for c in rng.integers(0, search.n_cells, int(rng.integers(1, 40)))]
        rows = route[::ROUTE_SAMPLE] + [route[-1]]  # the definition: every cell seen from the sampled walk, once
        seen = np.unique(np.concatenate([obs.indices[obs.indptr[r]:obs.indptr[r + 1]] for r in rows]))
        assert behaviour._route_gain(route, unexplored) == int(np.count_nonzero(unexplored[seen]))


def test_the_walks_it_steers_along_fit_as_each_walk_checked_alone(world):
    grid, search, _ = world
    behaviour = participant(world, level=1).behaviour

    def body_fits(p, q):  # one walk at a time: the definition
        samples = max(2, int(math.ceil(np.hypot(*(q - p)) / SEGMENT_SAMPLE)) + 1)
        points = p + np.linspace(0.0, 1.0, samples)[:, None] * (q - p)
        return bool(np.all(grid.clearance_at(points) >= behaviour.body_clearance))

    rng = np.random.default_rng(8)
    prefixes = set()
    for _ in range(300):
        here = search.centers[rng.integers(search.n_cells)] + rng.uniform(-0.25, 0.25, 2)
        targets = list(here + np.cumsum(rng.normal(0.0, 0.6, (int(rng.integers(0, 6)), 2)), axis=0))
        expected = next((k for k, q in enumerate(targets) if not body_fits(here, q)), len(targets))
        assert behaviour._fitting_prefix(here, targets) == expected
        prefixes.add((expected, len(targets)))
    assert any(k < n for k, n in prefixes) and any(k == n > 0 for k, n in prefixes)  # walls met, and not


def test_at_level_1_it_sees_no_path_and_gives_no_instructions(world):
    sim = episode(world, "collab_l1", "A")
    person = participant(world, level=1)
    runner = LocalRunner([sim, person])
    runner.publish(KEYS.planner_path, PlannedPath(stamp=0.0, points=np.array([[13.0, 16.5], [13.0, 11.0]])))
    events = []
    runner.taps.append(lambda k, m, t: events.append(m) if k in (KEYS.hmi_instruction, KEYS.hmi_instructions) else None)
    runner.run(until=10.0, dt=DT)
    assert person.last_view.path is None and person.last_view.robot_explored is None and person.last_view.tools == ()
    assert events == [] and person.active_instruction_count() == 0


def test_from_level_2_it_chooses_a_target_away_from_the_robots_path(world):
    grid, search, _ = world

    def first_target(level, path=None):
        sim = episode(world, "collab_l2", "A")
        person = participant(world, level=level, participant_cooperative=1.0)
        runner = LocalRunner([sim, person])
        if path is not None:
            runner.publish(KEYS.planner_path, path)
        runner.run(until=0.3, dt=DT)
        return person.behaviour

    blind = first_target(1)
    # The robot announces it will walk exactly the way the person wanted to go.
    path = PlannedPath(stamp=0.0, points=blind.route.copy())
    seeing = first_target(2, path)
    target = search.centers[seeing.target]
    assert np.min(np.linalg.norm(path.points - target, axis=1)) > np.min(np.linalg.norm(path.points - search.centers[blind.target], axis=1)) + 2.0


def test_at_level_3_it_tells_where_it_goes_and_what_it_cleared_unseen(world):
    grid, search, _ = world
    sim = episode(world, "collab_l3", "A")
    person = participant(world, level=3, seed=1, participant_instruct_period=5.0)
    runner = LocalRunner([sim, person])
    # The robot (no planner here, it stands still) believes nothing explored: all the person clears is unseen by it.
    runner.publish(KEYS.explorer_map, ExplorationMap(stamp=0.0, grid_hash=search.hash,
                                                     explored=np.zeros(search.n_cells, np.uint8),
                                                     claimed=np.zeros(search.n_cells, np.uint8)))
    events: list[Instruction] = []
    runner.taps.append(lambda k, m, t: events.append(m) if k == KEYS.hmi_instruction else None)
    runner.run(until=40.0, dt=DT)
    added = [e for e in events if e.op == "add"]
    kinds = {e.kind for e in added}
    assert "been_here" in kinds and kinds & {"going_to", "avoid"}, kinds
    assert kinds <= {"been_here", "going_to", "avoid"}
    assert len(added) <= 40.0 / 5.0 + 1  # at most one per period
    claims = [e for e in added if e.kind != "been_here"]
    cancelled = {e.id for e in events if e.op == "cancel"}
    assert {c.id for c in claims[:-1]} <= cancelled  # a new target replaces the old claim
    latest = runner.latest[KEYS.hmi_instructions]
    assert isinstance(latest, InstructionSet) and claims[-1].id in {i.id for i in latest.instructions}
    assert person.active_instruction_count() == len(latest.instructions) >= 1  # what experiments record


def test_as_a_process_it_drives_the_avatar_of_the_simulator(tmp_path, router_endpoint, bus_config):
    procs = []
    bus = Bus(bus_config, "test", "participant", KEYS)
    try:
        for args, name in ((["sim", "--map", "plaza", "--setup", "person_only", "--mode", "coverage"], "sim"),
                           (["participant", "--level", "1", "--seed", "0", "--map", "plaza"], "participant")):
            with open(tmp_path / f"{name}.log", "w") as log:
                procs.append(subprocess.Popen([*SRS, *args, *bus_overrides(router_endpoint)], cwd=REPO, stdout=log,
                                              stderr=subprocess.STDOUT))
        truths: list[Truth] = []
        commands: list[HumanCommand] = []
        bus.subscribe_decoded(KEYS.sim_truth, Truth, lambda k, m: truths.append(m))
        bus.subscribe_decoded(KEYS.human_cmd_vel, HumanCommand, lambda k, m: commands.append(m))
        logs = lambda: "\n".join(p.read_text() for p in tmp_path.glob("*.log"))  # noqa: E731
        assert wait_for(lambda: truths and commands, 20.0), logs()
        start = truths[-1]
        time.sleep(3.0)
        end = truths[-1]
        walked = np.hypot(end.people[0].x - start.people[0].x, end.people[0].y - start.people[0].y)
        assert walked > 2.0 and end.progress > start.progress, logs()
        assert any(np.hypot(c.vx, c.vy) > 0.9 for c in commands)
        stopped_at = len(commands)
        procs[1].terminate()  # leaving, it stops the avatar itself
        assert procs[1].wait(timeout=5) == 0
        assert [(c.vx, c.vy) for c in commands[stopped_at:]][-1:] == [(0.0, 0.0)], logs()
    finally:
        bus.close()
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.wait(timeout=5)
