"""One message must not move a service's time or end its episode: the stamp guard, the episode watch,
and the cores that use them (explorer, tracker, planner) on single hostile but valid messages."""

from __future__ import annotations

import math

import numpy as np
import pytest

import common.contract.params  # noqa: F401  (declares [search])
from common.contract.clock import CONFIRMATIONS, StampGuard
from common.contract.config import load_config
from common.contract.episodes import EpisodeWatch
from common.contract.keys import Keys
from common.contract.messages import EpisodeState, InstructionSet, Pose2D
from common.runtime.local import LocalRunner
from common.world.maps import load_map
from common.world.search_grid import SearchGrid
from services.explorer import params as _explorer_params  # noqa: F401
from services.explorer.core import ExplorerCore
from services.explorer.state import StateStore
from services.tracker import params as _tracker_params  # noqa: F401
from services.tracker.core import TrackerCore
from services.tracker.synthetic import Room, synth_scan
from tests.test_explorer_core import circle, instruction, status

KEYS = Keys()


def episode(eid: str, run: str, number: int, phase: str = "running", stamp: float = 0.0) -> EpisodeState:
    return EpisodeState(stamp=stamp, episode_id=eid, phase=phase, run_id=run, number=number)


# --- the stamp guard ---------------------------------------------------------------------------------

def test_stamp_guard_refuses_one_jump_and_follows_a_confirmed_one():
    guard = StampGuard()
    assert [guard.check(t) for t in (1.0, 1.1, 1.1, 6.0)] == ["ok"] * 4
    assert guard.check(1e9) == "refused" and guard.check(6.1) == "ok", "one leap costs one stamp"
    assert guard.check(0.0) == "refused" and guard.check(6.2) == "ok", "one step back too"
    verdicts = [guard.check(t) for t in (0.0, 0.025, 0.05, 0.075)]
    assert verdicts == ["refused"] * (CONFIRMATIONS - 1) + ["jump", "ok"], "a new run is followed at its third stamp"
    assert (guard.refused, guard.jumps) == (2 + CONFIRMATIONS - 1, 1)
    assert [guard.check(t) for t in (1e9, 2e9, 3e9, 4e9)] == ["refused"] * 4, "leaps that disagree are never believed"
    assert guard.last == 0.075


def test_the_followers_own_clock_vouches_for_a_stamp_far_ahead_but_not_beyond_it():
    guard = StampGuard()
    assert guard.check(0.0) == "ok"
    # A busy follower kept only the latest pose: 5.9 s on, while its own clock says 6.0 s.
    assert guard.check(5.9, now=6.0) == "ok"
    assert guard.check(1e9, now=12.0) == "refused", "a leap beyond the follower's clock is still one refused stamp"
    assert guard.check(3.0, now=12.0) == "refused", "nor does the clock vouch for a step back"
    assert guard.check(40.0, now=36.0) == "ok" and guard.last == 40.0, "within MAX_JUMP of the clock"


# --- the episode watch ------------------------------------------------------------------------------

def test_episode_watch_ends_an_episode_only_for_a_real_new_one():
    watch = EpisodeWatch()
    assert watch.update(episode("", "", 0, "idle")) == "ignored"
    assert watch.update(episode("r1-ep1", "r1", 1)) == "new"
    assert watch.update(episode("r1-ep1", "r1", 1)) == "same"
    assert watch.update(episode("", "r2", 0, "idle")) == "ignored", "a restarted simulator's idle state ends nothing"
    assert watch.update(episode("r9-ep3", "r9", 3)) == "ignored", "another run while ours still talks"
    assert watch.update(episode("r1-ep1", "r1", 1)) == "same"
    assert watch.update(episode("r9-ep3", "r9", 3)) == "ignored", "interleaved with ours: never taken over"
    assert watch.update(episode("r1-ep2", "r1", 2)) == "new", "the same run moved on"
    assert watch.update(episode("r1-ep1", "r1", 1)) == "ignored", "a late message of the episode before"
    assert watch.update(episode("r5-ep1", "r5", 1)) == "ignored"
    assert watch.update(episode("r5-ep1", "r5", 1)) == "new", "another run alone on the bus: ours is gone"
    assert watch.update(episode("r5-ep1", "r5", 1, "finished")) == "same" and watch.over
    assert watch.update(episode("r6-ep1", "r6", 1)) == "new", "after our episode finished, any next one"
    assert dict(watch.counters) == {"episode_idle": 2, "episode_foreign": 3, "episode_late": 1, "episodes": 4}


def test_a_restored_episode_gives_way_to_the_first_other_one():
    assert EpisodeWatch("r1-ep1", restored=True).update(episode("r2-ep1", "r2", 1)) == "new"
    assert EpisodeWatch("r1-ep1", restored=True).update(episode("r1-ep1", "r1", 1)) == "same"
    assert EpisodeWatch("r1-ep1", restored=True).update(episode("", "r2", 0, "idle")) == "ignored"


# --- the explorer keeps its belief ------------------------------------------------------------------

@pytest.fixture(scope="module")
def search() -> SearchGrid:
    return SearchGrid(load_map("plaza"), cell=0.5)


def test_the_explorer_keeps_its_belief_through_idle_foreign_and_late_episode_states(search, tmp_path):
    cfg = load_config(None, [], sections=["search", "explorer"])
    store = StateStore(tmp_path / "r1.npz")
    core = ExplorerCore(search, KEYS, cfg["explorer"], cfg["search"], store=store)
    runner = LocalRunner([core], encode=True)

    def send(key, msg, now):
        runner.publish(key, msg)
        runner.step(now)

    send(KEYS.episode_state, episode("r1-ep2", "r1", 2), 0.0)
    send(KEYS.robot_pose, Pose2D(stamp=0.1, x=2.0, y=2.0, theta=0.0), 0.1)
    send(KEYS.hmi_instruction, instruction("g1", "going_to", circle((21.0, 14.0), 2.0)), 0.2)
    explored, claimed = core.explored.copy(), core.claimed.copy()
    assert explored.any() and claimed.any()
    for now, hostile in enumerate([episode("", "r7", 0, "idle"), episode("r9-ep1", "r9", 1), episode("r1-ep1", "r1", 1)]):
        send(KEYS.episode_state, hostile, 1.0 + now)
        assert np.array_equal(core.explored, explored) and np.array_equal(core.claimed, claimed), hostile
        assert core.episode_id == "r1-ep2"
    assert store.load().episode_id == "r1-ep2" and store.load().explored.any(), "the state file is intact too"
    send(KEYS.episode_state, episode("r1-ep3", "r1", 3), 5.0)
    assert core.episode_id == "r1-ep3" and not core.explored.any() and not core.claimed.any()


def test_an_instruction_set_from_the_future_ends_nothing(search, tmp_path):
    cfg = load_config(None, [], sections=["search", "explorer"])
    core = ExplorerCore(search, KEYS, cfg["explorer"], cfg["search"])
    runner = LocalRunner([core], encode=True)
    runner.publish(KEYS.hmi_instruction, instruction("g1", "going_to", circle((21.0, 14.0), 2.0), stamp=1.0))
    runner.step(1.0)
    runner.publish(KEYS.hmi_instructions, InstructionSet(stamp=1e12, hid="h1", instructions=[]))
    runner.step(1.1)
    assert status(runner, "g1").state == "accepted" and core.claimed.any()
    assert core.counters["instruction_sets_from_the_future"] == 1


# --- the tracker follows its scans, not one stamp ---------------------------------------------------

def test_one_scan_stamped_1e9_costs_one_scan_not_the_episode():
    room = Room(bounds=(0.0, 0.0, 20.0, 15.0), pillars=[])
    cfg = load_config(None, [], sections=["tracker"])["tracker"]
    core = TrackerCore(cfg, KEYS, room.grid(resolution=0.05))
    robot = (2.0, 7.5, 0.0)
    person = np.array([[5.0, 8.0, 0.0, 0.0]])
    rng = np.random.default_rng(0)

    def feed(stamp):
        core.on_message(KEYS.robot_pose, Pose2D(stamp=stamp, x=robot[0], y=robot[1], theta=robot[2]), stamp)
        return core.on_message(KEYS.robot_scan, synth_scan(room, robot, person, stamp=stamp, rng=rng), stamp)

    assert all(feed(0.05 * k) for k in range(1, 20))
    assert core.on_message(KEYS.robot_scan, synth_scan(room, robot, person, stamp=1e9, rng=rng), 1.0) == []
    out = [feed(1.0 + 0.05 * k) for k in range(1, 10)]
    assert all(out), "every real scan after it is tracked"
    assert core.stats()["dropped_out_of_sequence"] == 1
    assert any(t.state == "confirmed" for t in out[-1][0][1].tracks), "the tracks went on"
    # A restarted simulator (time back for good) is followed after three of its scans.
    back = [feed(0.05 * k) for k in range(1, 6)]
    assert [bool(o) for o in back] == [False] * (CONFIRMATIONS - 1) + [True] * (6 - CONFIRMATIONS)
    assert core.stats()["scan_time_jumps"] == 1 and math.isfinite(core.scan_stamps.last)


def test_a_tracker_busy_for_seconds_takes_the_latest_pose_and_scan_without_complaint():
    room = Room(bounds=(0.0, 0.0, 20.0, 15.0), pillars=[])
    core = TrackerCore(load_config(None, [], sections=["tracker"])["tracker"], KEYS, room.grid(resolution=0.05))
    robot, person, rng = (2.0, 7.5, 0.0), np.array([[5.0, 8.0, 0.0, 0.0]]), np.random.default_rng(0)
    for stamp, now in ((0.0, 0.0), (5.9, 6.0)):  # only the latest of the 6 s of messages was kept
        core.on_message(KEYS.robot_pose, Pose2D(stamp=stamp, x=robot[0], y=robot[1], theta=robot[2]), now)
        assert core.on_message(KEYS.robot_scan, synth_scan(room, robot, person, stamp=stamp, rng=rng), now)
    stats = core.stats()
    assert stats["dropped_out_of_sequence"] == 0 and stats["poses_out_of_sequence"] == 0


# --- the planner --------------------------------------------------------------------------------------

def test_the_planner_stops_on_a_pose_from_the_future_and_replans_after_a_clock_jump():
    from tests.test_planner_core import Rig, scan

    rig = Rig()
    rig.instruct("go_to", 14.0, 1.5, 0.5, "g1")
    rig.run(1.5)
    assert rig.v > 0.3
    now = rig.runner.now
    rig.core.on_message(KEYS.robot_pose, Pose2D(stamp=1e9, x=6.0, y=1.5, theta=0.0), now)
    assert rig.core.stop_reason(now) == "stopped: stale pose", "a pose from the future is not fresh"
    # The clock jumped back (a new simulator run): replan at the first tick on the new clock.
    plans = rig.core.plans
    rig.core.on_clock_jump(1.0)
    rig.core.on_message(KEYS.robot_pose, Pose2D(stamp=1.0, x=6.0, y=1.5, theta=0.0), 1.0)
    rig.core.on_message(KEYS.robot_scan, scan(1.0), 1.0)
    out = rig.core.tick(1.0)
    assert rig.core.plans == plans + 1 and any(key == KEYS.robot_cmd_vel for key, _ in out)
    ignored = rig.core.on_message(KEYS.episode_state, EpisodeState(stamp=1.0, episode_id="", phase="idle"), 1.0)
    assert ignored == [] and rig.core.counters["episode_states_ignored"] == 1


def test_a_huge_place_around_a_wall_is_answered_at_once():
    """A go-to centred in a wall with a 5 km radius: the free spot is searched on the map only."""
    import time

    from tests.test_planner_core import Rig

    rig = Rig()
    grid = rig.core.grid
    iy, ix = np.argwhere(~grid.free)[0]
    x, y = grid.origin[0] + (ix + 0.5) * grid.resolution, grid.origin[1] + (iy + 0.5) * grid.resolution
    started = time.perf_counter()
    rig.instruct("go_to", x, y, 5000.0, "huge")
    rig.run(0.1)
    assert rig.states("huge") and time.perf_counter() - started < 2.0
