"""Teams of robots (issue 19), part by part: keys, the simulator's team, the explorers' exact merge, the
trackers' mask of the other robots, the planners' team sources."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.contract.keys import Keys, robot_ids
from common.contract.messages import (EXPLORED_BY_ROBOT, EXPLORED_BY_TEAM, EpisodeState, LaserScan, Path, Pose2D,
                                      TeamObservations)
from common.runtime.local import LocalRunner
from common.world.map_source import search_grid_for
from common.world.maps import OccupancyGrid, load_map
from services.explorer.core import ExplorerCore
from services.planner.sources import SourceBook
from services.params import load_config
from services.planner.team import PathProximity, TeamPaths, polyline_distance
from services.sim.core import SimCore
from services.tracker.core import TrackerCore

KEYS = Keys()
R2 = KEYS.for_robot("r2")


def room(width=12.0, height=8.0, res=0.1) -> OccupancyGrid:
    return OccupancyGrid(free=np.ones((round(height / res), round(width / res)), dtype=bool), resolution=res,
                         origin=(0.0, 0.0), name="room")


def sim_core(grid, *overrides) -> SimCore:
    cfg = load_config(None, ["sim.robots=2", "sim.laser_noise=0", *overrides])
    return SimCore(grid, search_grid_for(grid, cfg["search"]), cfg["sim"], cfg["search"], KEYS)


def test_team_ids_and_keys():
    assert robot_ids("r1", 3) == ["r1", "r2", "r3"]
    assert robot_ids("r2", 3) == ["r2", "r3", "r4"] and robot_ids("scout", 2) == ["scout", "r2"]
    assert KEYS.robot_of("srs/planner/r2/path", "planner_path") == "r2"
    assert KEYS.robot_of("srs/planner/r2/tree", "planner_path") is None
    assert KEYS.robot_of("srs/planner//path", "planner_path") is None
    assert KEYS.team_observed == "srs/explorer/*/observed" and KEYS.team_poses == "srs/robot/*/pose"
    assert R2.robot_scan == "srs/robot/r2/scan" and R2.hid == KEYS.hid
    assert R2.info(R2.explorer_observed).message == "TeamObservations"


def test_two_robots_publish_on_their_keys_see_and_block_each_other():
    core = sim_core(room())
    ok, why = core.reset("", 6.0, 4.0, 0.0, setup="robot_only", mode="coverage", timeout=60)
    assert ok, why
    r2 = core.team.robots["r2"]
    assert (r2.x, r2.y) == pytest.approx((5.0, 4.0))  # behind robot 1, robot_spacing away
    out = dict(core.advance(1))
    assert {R2.robot_scan, R2.robot_pose, R2.robot_odom, KEYS.robot_scan} <= set(out)
    # Robot 2 faces robot 1 (1 m ahead): its straight-ahead beam ends on robot 1's body, 1 m - radius away.
    scan: LaserScan = out[R2.robot_scan]
    ahead = int(np.argmin(np.abs(scan.angles())))
    assert scan.ranges[ahead] == pytest.approx(1.0 - core.limits.radius, abs=0.02)
    # Driving robot 2 into robot 1: it stops at contact, once counted; robot 1 does not move.
    for _ in range(200):
        core.command_robot(0.5, 0.0, "r2")
        core.step()
    assert math.dist((r2.x, r2.y), (core.robot.x, core.robot.y)) == pytest.approx(2 * core.limits.radius, abs=0.01)
    assert r2.collisions == 1 and core.robot.pose == (6.0, 4.0, 0.0)
    assert core.metrics().collisions == 1
    # Each agent's first sightings are told apart; removing robot 2 stops its publications.
    metrics = core.metrics()
    assert metrics.agents == ("r1", "r2", "h1")
    assert np.any(metrics.first_seen_agents & 2) or np.all(metrics.first_seen_agents & 1)
    assert core.remove_robot("r2") and not core.remove_robot("r2")
    assert R2.robot_scan not in dict(core.advance(1))


def test_one_robot_is_the_single_robot_simulator():
    """[sim] robots = 1 adds no keys, no subscriptions and no placement: the references guard the rest."""
    cfg = load_config(None, [])
    grid = room()
    core = SimCore(grid, search_grid_for(grid, cfg["search"]), cfg["sim"], cfg["search"], KEYS)
    assert core.team.ids == ["r1"] and [s.key for s in core.subscriptions] == [KEYS.robot_cmd_vel, KEYS.human_cmd_vel]
    core.reset("", 6.0, 4.0, 0.0, setup="robot_only", mode="coverage", timeout=60)
    assert not core.team.robots and all("/r2/" not in k for k, _ in core.advance(1))


def test_a_team_that_does_not_fit_is_refused():
    narrow = OccupancyGrid(free=np.ones((8, 8), dtype=bool), resolution=0.1, origin=(0.0, 0.0), name="box")
    ok, why = sim_core(narrow).reset("", 0.4, 0.4, 0.0, setup="robot_only", mode="coverage", timeout=60)
    assert not ok and "no room for robot r2" in why


@pytest.fixture(scope="module")
def plaza_search():
    cfg = load_config(None, [])
    return search_grid_for(load_map("plaza"), cfg["search"])


def explorers(search, *overrides):
    cfg = load_config(None, ["explorer.persist=false", *overrides])
    return [ExplorerCore(search, keys, cfg["explorer"], cfg["search"]) for keys in (KEYS, R2)]


def episode(number=1) -> EpisodeState:
    return EpisodeState(stamp=0.0, episode_id=f"run-ep{number}", phase="running", mode="coverage", setup="robot_only",
                        origin="A", seed=0, run_id="run", number=number)


def test_explorers_merge_each_others_observations_exactly(plaza_search):
    e1, e2 = explorers(plaza_search)
    runner = LocalRunner([e1, e2], encode=True)
    runner.publish(KEYS.episode_state, episode())
    for k in range(20):  # robot 2 drives along the plaza's south side, robot 1 stands at the start
        runner.publish(R2.robot_pose, Pose2D(stamp=0.1 * k, x=2.0 + 0.5 * k, y=2.0, theta=0.0))
        runner.publish(KEYS.robot_pose, Pose2D(stamp=0.1 * k, x=13.0, y=16.5, theta=0.0))
        runner.step(0.1 * k)
    runner.step(2.5)
    runner.step(2.6)
    own2 = (e2.explored & EXPLORED_BY_ROBOT) != 0
    team1 = (e1.explored & EXPLORED_BY_TEAM) != 0
    assert own2.sum() > 100 and np.array_equal(team1, own2)  # exactly robot 2's cells, no more, no fewer
    assert np.array_equal((e2.explored & EXPLORED_BY_TEAM) != 0, (e1.explored & EXPLORED_BY_ROBOT) != 0)
    assert runner.latest[KEYS.explorer_map].contributions["team"] == pytest.approx(team1.mean())
    # Robot 2 drops off: robot 1 keeps what it last heard.
    runner.remove(e2)
    runner.step(5.0)
    assert np.array_equal((e1.explored & EXPLORED_BY_TEAM) != 0, own2)
    # Sets of another grid or another episode change nothing and are counted; a new episode forgets the team.
    bad = TeamObservations(stamp=6.0, rid="r2", grid_hash="0" * 64, n_cells=plaza_search.n_cells,
                           observed=np.full((plaza_search.n_cells + 7) // 8, 255, np.uint8), episode_id="run-ep1")
    runner.publish(R2.explorer_observed, bad)
    runner.step(5.9)  # a key is latest-only: one at a time
    runner.publish(R2.explorer_observed, TeamObservations(stamp=6.0, rid="r2", grid_hash=plaza_search.hash,
                                                          n_cells=plaza_search.n_cells, observed=bad.observed,
                                                          episode_id="run-ep0"))
    runner.publish(KEYS.for_robot("r3").explorer_observed, TeamObservations(
        stamp=6.0, rid="r2", grid_hash=plaza_search.hash, n_cells=plaza_search.n_cells, observed=bad.observed,
        episode_id="run-ep1"))  # a set under another robot's key
    runner.step(6.0)
    assert np.array_equal((e1.explored & EXPLORED_BY_TEAM) != 0, own2)
    assert e1.counters["rejected.team"] == 2 and e1.counters["team_ignored"] >= 1
    runner.publish(KEYS.episode_state, episode(2))
    runner.step(7.0)
    assert not np.any(e1.explored & EXPLORED_BY_TEAM)


def test_a_set_heard_before_its_episode_is_merged_when_the_episode_begins(plaza_search):
    e1, _ = explorers(plaza_search)
    runner = LocalRunner([e1], encode=True)
    runner.publish(KEYS.episode_state, episode(1))
    runner.step(0.0)
    early = np.zeros(plaza_search.n_cells, dtype=bool)
    early[:40] = True
    runner.publish(R2.explorer_observed, TeamObservations(stamp=0.5, rid="r2", grid_hash=plaza_search.hash,
                                                          n_cells=plaza_search.n_cells, observed=np.packbits(early),
                                                          episode_id="run-ep2"))
    runner.step(0.5)  # robot 2 is in episode 2 already; robot 1 is not: kept, not merged
    assert not np.any(e1.explored & EXPLORED_BY_TEAM) and e1.counters["team_ignored"] == 1
    runner.publish(KEYS.episode_state, episode(2))
    runner.step(1.0)
    assert np.array_equal((e1.explored & EXPLORED_BY_TEAM) != 0, early), "merged once its episode began here"
    runner.publish(KEYS.episode_state, episode(3))
    runner.step(2.0)
    assert not np.any(e1.explored & EXPLORED_BY_TEAM), "taken once: a later episode starts with nothing"


def test_without_teamwork_nothing_is_shared(plaza_search):
    e1, e2 = explorers(plaza_search, "explorer.team=false")
    runner = LocalRunner([e1, e2])
    runner.publish(KEYS.episode_state, episode())
    runner.publish(R2.robot_pose, Pose2D(stamp=0.0, x=2.0, y=2.0, theta=0.0))
    runner.step(0.0)
    runner.step(1.5)
    assert not any(k.endswith("/observed") for k in runner.latest) and not np.any(e1.explored & EXPLORED_BY_TEAM)


def test_the_tracker_never_takes_another_robot_for_a_person():
    grid = room(16.0, 10.0)
    sim = sim_core(grid, "sim.robot_spacing=1.5")
    ok, why = sim.reset("", 8.0, 5.0, math.pi, setup="robot_only", mode="coverage", timeout=60)
    assert ok, why
    cfg = load_config(None, [])
    masked, plain = TrackerCore(cfg["tracker"], KEYS, grid=grid), TrackerCore(cfg["tracker"], Keys(rid="r1"), grid=grid)
    plain.subscriptions = plain.subscriptions[:-1]  # the same tracker without the team's poses
    runner = LocalRunner([sim, masked, plain])
    r2 = sim.team.robots["r2"]
    for k in range(160):  # robot 2 drives in front of robot 1 (which faces it), like a person would
        sim.command_robot(0.4, 0.5, "r2")
        runner.step(k * sim.dt * 2)
    assert (r2.x, r2.y) != pytest.approx((9.5, 5.0))
    assert masked.counters["robot_returns_masked"] > 0
    near = [t for t in masked.tracker.tracks if math.dist((t.x[0], t.x[1]), (r2.x, r2.y)) < 1.0]
    assert not near
    assert plain.counters["robot_returns_masked"] == 0


def test_path_proximity_is_the_distance_to_the_polyline():
    points = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0]])
    xy = np.random.default_rng(0).uniform(-3, 13, (200, 2))
    # Reference: the distance to 1,000 points along each segment.
    dense = np.vstack([a + np.linspace(0, 1, 1000)[:, None] * (b - a) for a, b in zip(points[:-1], points[1:])])
    reference = np.min(np.hypot(xy[:, None, 0] - dense[:, 0], xy[:, None, 1] - dense[:, 1]), axis=1)
    assert polyline_distance(points, xy) == pytest.approx(reference, abs=0.01)
    model = PathProximity(points=points, sigma=2.0)
    d = polyline_distance(points, xy)
    assert model.magnitude(None, xy) == pytest.approx(np.where(d <= 6.0, np.exp(-d ** 2 / 8.0), 0.0))


def test_another_robots_path_repels_its_goal_and_way_and_goes_with_it():
    cfg = load_config(None, [])
    team, book = TeamPaths(KEYS, cfg["planner"]), SourceBook()
    path = Path(stamp=1.0, points=np.array([[0.0, 0.0], [10.0, 0.0]]))
    assert not team.on_path(KEYS.planner_path, path, book) and len(book) == 0  # our own path: nothing
    assert team.on_path(R2.planner_path, path, book)
    assert {s.sid for s in book} == {"team-r2-goal", "team-r2-path"}
    goal = book.get("team-r2-goal")
    assert goal.sign == "repulsive" and goal.nature == "final" and goal.policy == "sel"
    assert goal.value(np.array([[10.0, 0.0]]), 1.0)[0] == pytest.approx(cfg["planner"]["team_goal_amplitude"])
    version = book.version
    moved = Path(stamp=2.0, points=np.array([[0.0, 0.0], [0.0, 10.0]]))
    assert not team.on_path(R2.planner_path, moved, book) and book.version == version  # refreshed in place
    assert goal.value(np.array([[0.0, 10.0]]), 2.0)[0] == pytest.approx(cfg["planner"]["team_goal_amplitude"])
    assert book.get("team-r2-path").value(np.array([[30.0, 0.0]]), 2.0)[0] == pytest.approx(0.0)
    assert book.get("team-r2-path").value(np.array([[0.0, 5.0]]), 2.0)[0] == pytest.approx(cfg["planner"]["team_path_amplitude"])
    # It expires team_path_ttl after its stamp (a robot gone), and an invalid path removes it at once.
    assert goal.strength(2.0 + cfg["planner"]["team_path_ttl"] + 0.1) == 0.0
    assert team.on_path(R2.planner_path, Path(stamp=3.0, points=np.zeros((0, 2)), valid=False), book)
    assert len(book) == 0
    long = Path(stamp=4.0, points=np.c_[np.arange(100.0), np.zeros(100)])  # decimated, its end kept
    assert team.on_path(R2.planner_path, long, book)
    kept = book.get("team-r2-path").model.points
    assert len(kept) <= 24 and tuple(kept[-1]) == (99.0, 0.0) and tuple(kept[0]) == (0.0, 0.0)


def test_the_team_table_pairs_seeds_and_gives_the_ratio_and_each_agents_share():
    from experiments.team_report import team_tables

    def row(setup, seed, t90, shares=""):
        return {"setup": setup, "origin": "A", "seed": seed, "time_to_90": t90, "agent_contributions": shares}

    rows = [row("robot_only", 0, 100.0, "r1=0.9"), row("robot_only", 1, 200.0, "r1=0.9"),
            row("robots2", 0, 50.0, "r1=0.5;r2=0.4"), row("robots2", 1, 70.0, "r1=0.3;r2=0.6"), row("robots2", 2, 999.0)]
    assert team_tables(rows[:2]) == []
    line = team_tables(rows)[2]
    # Paired: seeds 0 and 1 (seed 2 has no robot_only twin); the team's own mean counts all three.
    assert line.startswith("| robots2 | A | 2 | 373.0 | 150.0 | 0.40 |") and "r1 40.0, r2 50.0" in line


def test_an_instruction_addresses_one_robot_or_every_robot():
    from common.contract.instruction_book import InstructionBook
    from common.contract.messages import Instruction, Shape

    def book(keys):
        return InstructionBook("planner", keys, accept=lambda i, now: ("src", ""))

    def go(iid, robot):
        return Instruction(iid, "h1", "go_to", "add", Shape("circle", x=5.0, y=5.0, r=1.0), stamp=0.0, robot=robot)

    r1, r2 = book(KEYS), book(R2)
    for b in (r1, r2):
        for iid, robot in (("all", ""), ("one", "r1"), ("two", "r2")):
            b.on_instruction(go(iid, robot), 0.0)
    assert set(r1.held) == {"all", "one"} and set(r2.held) == {"all", "two"}
    assert r1.counters["instructions_for_others"] == 1


def test_the_hmi_addresses_an_instruction_to_one_robot_and_its_cancel_too():
    from common.contract.messages import Shape
    from services.hmi.instructions import InstructionLimits, InstructionManager

    cfg = load_config(None, [])
    manager = InstructionManager(load_map("plaza"), KEYS, InstructionLimits.from_section(cfg["hmi"]), id_prefix="t")
    result = manager.add("avoid", Shape("circle", x=12.0, y=8.0, r=2.0), now=1.0, level=3, robot="r2")
    assert result.ok and result.instruction.robot == "r2"
    assert manager.cancel(result.instruction.id, 2.0).outputs[0][1].robot == "r2"
    refused = manager.add("avoid", Shape("circle", x=12.0, y=8.0, r=2.0), now=3.0, level=3, robot="R 2!")
    assert not refused.ok and "robot id" in refused.error
