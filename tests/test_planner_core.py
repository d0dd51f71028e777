"""The planner core stepped in-process: safety stops, instruction life cycle, inputs it rejects."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.contract.config import load_config
from common.contract.keys import Keys
from common.world.map_source import search_grid_for
from common.world.maps import OccupancyGrid, load_map
from common.contract.messages import (EpisodeState, EStop, Instruction, InstructionSet, LaserScan, PeopleTracks, PersonTrack, Pose2D,
                             RewardField, Shape)
import common.contract.params  # noqa: F401
from common.runtime import LocalRunner
from services.planner import reach
from services.planner.core import PlannerCore
from services.planner.follower import Follower, free_distance_ahead, free_distance_along
import services.planner.params  # noqa: F401

CFG = load_config(None, [])
KEYS = Keys()
START = (6.0, 1.5, 0.0)  # the plaza's south strip, facing east along it
DT = 0.05


def scan(stamp, obstacle_at=None, beams=361, behind_at=None):
    ranges = np.full(beams, np.inf, dtype=np.float32)
    if obstacle_at is not None:
        ranges[beams // 2 - 3: beams // 2 + 4] = obstacle_at  # straight ahead
    if behind_at is not None:
        ranges[:4] = ranges[-4:] = behind_at  # straight behind
    return LaserScan(stamp=stamp, angle_min=-math.pi, angle_max=math.pi, angle_increment=2 * math.pi / (beams - 1),
                     range_min=0.05, range_max=30.0, ranges=ranges)


class Rig:
    """A planner core in a LocalRunner, fed a fixed pose and scans as a simulator would."""

    def __init__(self, params=None, grid=None):
        grid = grid if grid is not None else load_map("plaza")
        self.search = search_grid_for(grid, CFG["search"])
        self.core = PlannerCore(grid, self.search, KEYS, dict(CFG["planner"], **(params or {})))
        self.runner = LocalRunner([self.core])
        self.pose = START
        self.obstacle = None
        self.behind = None
        self.feed = True
        self.drive = False  # True: the pose follows the commands (a unicycle), unless pinned
        self.pinned = False
        self.cmds = []
        self.statuses = []
        self.stats = []
        self.runner.taps.append(self._tap)

    def _tap(self, key, msg, now):
        if key == KEYS.robot_cmd_vel:
            self.cmds.append((now, msg.v, msg.w))
        elif key.startswith(KEYS.instruction_status[:-1]):
            self.statuses.append((msg.instruction_id, msg.state, msg.reason))
        elif key == KEYS.planner_stats:
            self.stats.append((now, msg.status))

    def run(self, seconds):
        for _ in range(int(round(seconds / DT))):
            now = self.runner.now + DT
            if self.drive and not self.pinned and self.cmds:
                x, y, theta = self.pose
                _, v, w = self.cmds[-1]
                self.pose = (x + v * DT * math.cos(theta), y + v * DT * math.sin(theta), theta + w * DT)
            if self.feed:
                self.runner.publish(KEYS.robot_pose, Pose2D(stamp=now, x=self.pose[0], y=self.pose[1], theta=self.pose[2]))
                self.runner.publish(KEYS.robot_scan, scan(now, self.obstacle, behind_at=self.behind))
            self.runner.step(now)

    def instruct(self, kind, x, y, r, iid, ttl=0.0):
        self.runner.publish(KEYS.hmi_instruction, Instruction(iid, "h1", kind, "add", Shape("circle", x=x, y=y, r=r),
                                                              ttl_s=ttl, stamp=self.runner.now))

    @property
    def v(self):
        return self.cmds[-1][1]

    def states(self, iid):
        return [state for i, state, _ in self.statuses if i == iid]

    def reason(self, iid):
        return [why for i, _, why in self.statuses if i == iid][-1]


@pytest.fixture
def moving():
    """A rig whose robot is driving east towards a go-to 8 m ahead."""
    rig = Rig()
    rig.instruct("go_to", 14.0, 1.5, 0.5, "g1")
    rig.run(1.5)
    assert rig.states("g1") == ["accepted"] and rig.v > 0.3
    return rig


def test_drives_towards_a_go_to_within_the_limits(moving):
    path = moving.runner.latest[KEYS.planner_path]
    assert path.valid and path.goal_kind == "go_to" and np.linalg.norm(path.points[-1] - (14.0, 1.5)) <= 0.5
    vs = np.array([v for _, v, _ in moving.cmds])
    ws = np.array([w for _, _, w in moving.cmds])
    assert vs.max() <= CFG["planner"]["max_v"] + 1e-9 and np.abs(ws).max() <= CFG["planner"]["max_w"] + 1e-9
    assert np.all(np.diff(vs) <= CFG["planner"]["max_accel"] / CFG["planner"]["control_hz"] + 1e-9)  # smooth start
    stats = moving.runner.latest[KEYS.planner_stats]
    assert stats.status == "ok" and stats.nodes == CFG["planner"]["nodes"]
    times = [t for t, _, _ in moving.cmds]
    assert np.median(np.diff(times)) <= 1.0 / CFG["planner"]["control_hz"] + 1e-9
    assert {s.sid.split("-")[0] for s in moving.runner.latest[KEYS.planner_sources].sources} == {"obstacles", "go_to"}


def test_with_an_obstacle_in_front_it_may_still_turn_on_the_spot_towards_a_path_behind():
    """A robot that stopped facing a wall must not stay latched: turning sweeps nothing for a round base."""
    rig = Rig()
    rig.obstacle = 0.3 + 0.1
    rig.instruct("go_to", START[0] - 4.0, START[1], 0.5, "behind")
    rig.run(2.0)
    assert rig.states("behind") == ["accepted"] and rig.core.last_status == "stopped: obstacle ahead"
    recent = rig.cmds[-10:]
    assert all(v == 0.0 for _, v, _ in recent), "no forward motion into the obstacle"
    assert abs(recent[-1][2]) > 0.5, "it turns (ramping up) towards the path behind it"


def test_stops_at_once_for_an_obstacle_in_front(moving):
    moving.obstacle = 0.3 + 0.1  # 0.1 m from the front
    now = moving.runner.now + DT
    moving.runner.publish(KEYS.robot_scan, scan(now, moving.obstacle))
    moving.runner.step(now)
    assert moving.cmds[-1][0] == pytest.approx(now) and moving.v == 0.0 and moving.cmds[-1][2] == 0.0
    moving.run(1.0)
    assert all(v == 0.0 for _, v, _ in moving.cmds[-10:]) and moving.core.last_status == "stopped: obstacle ahead"
    moving.obstacle = None
    moving.run(1.0)
    assert moving.v > 0.0


@pytest.mark.parametrize("stale", ["pose", "scan"])
def test_stops_when_pose_or_scan_is_stale(moving, stale):
    for _ in range(10):  # 0.5 s with only one of the two
        now = moving.runner.now + DT
        if stale == "pose":
            moving.runner.publish(KEYS.robot_scan, scan(now))
        else:
            moving.runner.publish(KEYS.robot_pose, Pose2D(stamp=now, x=START[0], y=START[1], theta=0.0))
        moving.runner.step(now)
    assert moving.v == 0.0 and moving.core.last_status == f"stopped: stale {stale}"
    moving.run(1.0)
    assert moving.v > 0.0


def test_a_latched_estop_holds_until_an_explicit_release(moving):
    moving.runner.publish(KEYS.planner_estop, EStop(stamp=moving.runner.now, latched=True, source="test", reason="button"))
    moving.run(2.0)
    assert all(v == 0.0 and w == 0.0 for _, v, w in moving.cmds[-20:])
    stats = moving.runner.latest[KEYS.planner_stats]
    assert stats.estop and stats.status == "stopped: e-stop"
    moving.runner.publish(KEYS.planner_estop, EStop(stamp=moving.runner.now, latched=False, source="test"))
    moving.run(1.0)
    assert moving.v > 0.0


def test_never_drives_into_the_partner(moving):
    partner = PersonTrack(track_id=7, x=START[0] + 0.6, y=START[1], vx=0.0, vy=0.0, partner=True, state="confirmed")
    for _ in range(20):
        moving.runner.publish(KEYS.tracker_people, PeopleTracks(stamp=moving.runner.now, tracks=[partner], partner_id=7))
        moving.run(DT)
    assert moving.v == 0.0
    assert "person-7" in {s.sid for s in moving.runner.latest[KEYS.planner_sources].sources}


def test_stops_without_a_plan_and_while_the_episode_is_paused():
    rig = Rig()
    rig.run(1.0)  # no reward, no go-to: nothing is worth driving to
    assert rig.v == 0.0 and rig.core.last_status == "stopped: no plan"
    rig.instruct("go_to", 14.0, 1.5, 0.5, "g1")
    rig.runner.publish(KEYS.episode_state, EpisodeState(stamp=rig.runner.now, episode_id="e1", phase="paused"))
    rig.run(1.0)
    assert rig.v == 0.0 and rig.core.last_status == "stopped: episode paused"


def test_go_to_completes_after_the_robot_stays_inside():
    rig = Rig()
    rig.instruct("go_to", 14.0, 1.5, 1.0, "g1")
    rig.run(0.5)
    rig.pose = (14.2, 1.5, 0.0)
    rig.run(1.5)
    assert rig.states("g1") == ["accepted"]
    rig.run(1.0)
    assert rig.states("g1") == ["accepted", "completed"] and not rig.core.instruction_book.held


def test_pass_through_is_consumed_once_the_robot_enters_it_and_avoid_can_be_cancelled():
    rig = Rig()
    rig.instruct("pass_through", 9.0, 1.5, 1.0, "p1")
    rig.instruct("avoid", 20.0, 1.5, 1.0, "a1")
    rig.run(0.5)
    assert rig.states("p1") == ["accepted"] and rig.states("a1") == ["accepted"]
    rig.pose = (7.0, 1.5, 0.0)
    rig.run(0.2)
    assert rig.states("p1") == ["accepted"]
    rig.pose = (11.0, 1.5, 0.0)  # outside again, but drove through the place since the last tick
    rig.run(0.2)
    assert rig.states("p1") == ["accepted", "completed"]
    rig.runner.publish(KEYS.hmi_instruction, Instruction("a1", "h1", "avoid", "cancel", Shape("circle", x=20, y=1.5, r=1)))
    rig.run(0.2)
    assert rig.states("a1") == ["accepted", "cancelled"]
    assert {s.sid for s in rig.core.book} == {"obstacles"}


def test_instructions_expire_and_bad_places_are_refused_with_a_reason():
    rig = Rig()
    rig.instruct("avoid", 20.0, 1.5, 1.0, "a1", ttl=0.5)
    rig.instruct("go_to", 7.0, 6.0, 0.5, "g-wall")  # inside the south-west block
    rig.instruct("go_to", 100.0, 1.5, 0.5, "g-far")
    rig.instruct("been_here", 9.0, 1.5, 1.0, "b1")  # the explorer's: not answered here
    rig.run(1.0)
    assert rig.states("a1") == ["accepted", "expired"]
    assert rig.states("g-wall") == ["unreachable"] and "free space" in rig.statuses[[s[0] for s in rig.statuses].index("g-wall")][2]
    assert rig.states("g-far") == ["unreachable"] and rig.states("b1") == []
    assert rig.reason("g-far") == reach.OUTSIDE and rig.reason("g-wall") == reach.NO_ROOM
    assert rig.core.counters["instructions_unreachable"] == 2


def closed_pocket():
    """The plaza with its north-east pocket walled off at its mouth (y = 13, x 17-25): unreachable from outside."""
    plaza = load_map("plaza")
    free = plaza.free.copy()
    (y0, x0), (y1, x1) = plaza.world_to_pixel(np.array([17.0, 12.8])), plaza.world_to_pixel(np.array([25.0, 13.2]))
    free[y0:y1 + 1, x0:x1 + 1] = False
    return OccupancyGrid(free, plaza.resolution, plaza.origin, name="plaza-closed")


def test_a_go_to_or_pass_through_the_robot_cannot_reach_is_refused_as_unreachable_at_once():
    rig = Rig(grid=closed_pocket())
    rig.run(0.1)
    rig.instruct("go_to", 21.0, 16.0, 0.5, "g-pocket")
    rig.instruct("pass_through", 21.0, 17.0, 1.0, "p-pocket")
    rig.instruct("go_to", 21.0, 11.0, 0.5, "g-mouth")  # just outside the wall: reachable
    rig.run(0.05)  # answered at the message, no planning or waiting involved
    assert rig.states("g-pocket") == ["unreachable"] and rig.reason("g-pocket") == reach.NOT_CONNECTED
    assert rig.states("p-pocket") == ["unreachable"] and rig.reason("p-pocket") == reach.NOT_CONNECTED
    assert rig.states("g-mouth") == ["accepted"]
    assert {s.sid for s in rig.core.book} == {"obstacles", "go_to-g-mouth"}
    assert rig.core.counters["instructions_unreachable"] == 2
    rig.run(1.0)
    assert rig.runner.latest[KEYS.planner_path].goal_kind == "go_to" and rig.v > 0.0


def test_an_instruction_that_arrives_before_the_first_pose_is_checked_once_the_pose_arrives():
    rig = Rig(grid=closed_pocket())
    rig.feed = False
    rig.instruct("go_to", 21.0, 16.0, 0.5, "g-pocket")
    rig.run(0.2)
    assert rig.states("g-pocket") == ["accepted"]  # the map alone allows it
    rig.feed = True
    rig.run(0.2)
    assert rig.states("g-pocket") == ["accepted", "unreachable"] and rig.reason("g-pocket") == reach.NOT_CONNECTED
    assert "go_to-g-pocket" not in rig.core.book


def test_the_instruction_set_restores_instructions_once_and_drops_what_left_it():
    rig = Rig()
    avoid = Instruction("a1", "h1", "avoid", "add", Shape("circle", x=20.0, y=1.5, r=1.0))
    for _ in range(3):  # republished as a latest value: answered once
        rig.runner.publish(KEYS.hmi_instructions, InstructionSet(stamp=rig.runner.now, hid="h1", instructions=[avoid]))
        rig.run(0.2)
    assert rig.states("a1") == ["accepted"]
    rig.runner.publish(KEYS.hmi_instructions, InstructionSet(stamp=rig.runner.now, hid="h1", instructions=[]))
    rig.run(0.2)
    assert rig.states("a1") == ["accepted", "cancelled"] and "avoid-a1" not in rig.core.book


def test_follows_the_reward_field_and_rejects_one_for_another_grid():
    rig = Rig()
    reward = np.zeros(rig.search.n_cells, dtype=np.float32)
    target = rig.search.cell_id(np.array([12.0, 1.5]))
    reward[target] = math.log(2)
    rig.runner.publish(KEYS.explorer_reward, RewardField(stamp=0.0, grid_hash="0" * 64, reward=reward, observability=reward,
                                                         isolation=reward))
    rig.run(0.5)
    assert rig.core.counters["bad_reward"] == 1 and rig.v == 0.0
    rig.runner.publish(KEYS.explorer_reward, RewardField(stamp=0.0, grid_hash=rig.search.hash, reward=reward,
                                                         observability=reward, isolation=reward))
    rig.run(1.5)
    path = rig.runner.latest[KEYS.planner_path]
    assert path.goal_kind == "search" and np.linalg.norm(path.points[-1] - rig.search.centers[target]) <= 0.75
    assert rig.v > 0.0


def test_free_distance_ahead_only_counts_returns_inside_the_robot_width():
    assert free_distance_ahead(scan(0.0, 1.3), 0.3) == pytest.approx(1.0, abs=0.01)  # beams fan out ±3°
    side = scan(0.0)
    side.ranges[90] = 0.4  # 90° to the right
    assert free_distance_ahead(side, 0.3) == math.inf


def test_free_distance_ahead_equals_its_definition_bit_for_bit():
    rng = np.random.default_rng(3)
    for trial in range(40):
        beams = int(rng.choice([361, 541, 1081]))
        ranges = rng.uniform(0.0, 12.0, beams).astype(np.float32)
        ranges[rng.random(beams) < 0.1] = rng.choice([np.inf, -np.inf, np.nan, 0.0])
        mount = rng.normal(0.0, 0.2, 3) if trial % 2 else np.zeros(3)
        msg = LaserScan(stamp=0.0, angle_min=-2.356, angle_max=2.356, angle_increment=4.712 / (beams - 1), range_min=0.05,
                        range_max=10.0, ranges=ranges, mount_x=mount[0], mount_y=mount[1], mount_theta=mount[2])
        radius = float(rng.uniform(0.2, 3.0))
        # The definition: every valid return as a point in the robot frame, the nearest ahead inside the width.
        r = ranges.astype(np.float64)[msg.valid_returns()]
        a = (msg.angle_min + msg.angle_increment * np.arange(beams) + msg.mount_theta)[msg.valid_returns()]
        pts = np.stack([msg.mount_x + r * np.cos(a), msg.mount_y + r * np.sin(a)], axis=1)
        ahead = pts[(pts[:, 0] > 0.0) & (np.abs(pts[:, 1]) <= radius)]
        expected = float(ahead[:, 0].min() - radius) if ahead.size else math.inf
        assert free_distance_ahead(msg, radius) == expected


def test_pure_pursuit_turns_on_the_spot_for_a_target_behind():
    follower = Follower(CFG["planner"])
    path = np.array([[5.0, 5.0], [3.0, 5.0]])
    (v, w), why = follower.command((5.0, 5.0, 0.0), path, None, [], 0.1)
    assert why == "turning" and v == 0.0 and w > 0.0


def test_an_arc_meets_the_returns_its_disc_sweeps_and_passes_those_beside_a_straight_drive():
    radius = 0.3
    # A bollard 1 m ahead and 0.6 m to the right: clear of the straight corridor, on a right turn's way.
    bollard = (np.array([1.0]), np.array([-0.6]))
    assert free_distance_along(bollard, radius, 0.0) == math.inf
    turn_radius = (1.0**2 + 0.6**2) / (2 * 0.6)  # the circle through the robot and the bollard, centre (0, -R)
    met = free_distance_along(bollard, radius, -1.0 / turn_radius)
    bearing = math.atan2(1.0, turn_radius - 0.6)  # the bollard's angle from the centre, from the robot's
    assert met == pytest.approx(turn_radius * bearing - radius)
    assert free_distance_along(bollard, radius, 1.0 / turn_radius) == math.inf  # a left turn leaves it
    # Returns behind the robot on the circle (more than half a turn away) do not count.
    behind = (np.array([-0.5]), np.array([0.05]))
    assert free_distance_along(behind, radius, 0.5) == math.inf
    # A tiny curvature agrees with the straight corridor.
    ahead = (np.array([2.0, 3.0]), np.array([0.1, -0.2]))
    assert free_distance_along(ahead, radius, 1e-6) == pytest.approx(free_distance_along(ahead, radius, 0.0), abs=1e-5)


def test_the_follower_slows_for_a_return_on_its_arc_that_a_straight_corridor_misses():
    follower = Follower(CFG["planner"])
    follower.v = CFG["planner"]["max_v"]
    path = np.array([[0.0, 0.0], [1.0, -0.6], [1.5, -1.5]])  # curving right, past a bollard on the curve
    clear = (np.array([10.0]), np.array([0.0]))
    bollard = (np.array([0.6]), np.array([-0.45]))  # outside the straight corridor (|y| > 0.3 m)
    (v_clear, _), why_clear = follower.command((0.0, 0.0, 0.0), path, clear, [], 0.1)
    follower.v = CFG["planner"]["max_v"]
    (v_blocked, _), why = follower.command((0.0, 0.0, 0.0), path, bollard, [], 0.1)
    assert why == "obstacle" and v_blocked < v_clear


def test_a_pinned_robot_recovers_backs_off_avoids_its_target_for_a_while_and_moves_on():
    """Pinned (the pose does not follow the commands) while driving to a go-to: after stuck_time it backs off,
    marks the target unreachable, replans elsewhere; once free it moves, and after unreachable_time it reaches the go-to."""
    p = CFG["planner"]
    rig = Rig(params={"unreachable_time": 5.0})
    rig.drive, rig.pinned = True, True
    rig.instruct("go_to", 14.0, 1.5, 0.5, "g1")
    rig.run(1.5)
    target = rig.core.target.copy()
    assert rig.v > 0.3 and rig.core.counters["recoveries"] == 0
    rig.run(p["stuck_time"] - 2.0)  # pinned since the first plan, at ~0.05 s
    assert rig.core.counters["recoveries"] == 0, "not before stuck_time without progress"
    rig.run(1.5)
    assert rig.core.counters["recoveries"] == 1
    started, status = next((t, s) for t, s in rig.stats if s.startswith("recovering"))
    assert "no progress" in status and "backing off" in status and "avoided for 5 s" in status
    assert rig.core.last_status == "recovering: backing off"
    backing = [v for t, v, _ in rig.cmds if started <= t < started + p["recovery_time"]]
    assert min(backing) == pytest.approx(-p["recovery_speed"]) and max(backing) <= 0.0
    rig.pinned = False
    rig.run(p["recovery_time"] + 0.5)
    path = rig.runner.latest[KEYS.planner_path]
    assert path.valid and np.linalg.norm(path.points[-1] - target) > p["unreachable_radius"], "the marked target is avoided"
    assert rig.stats[-1][1] == "ok"
    here = np.array(rig.pose[:2])
    assert np.linalg.norm(here - START[:2]) > 0.1  # backed off, then on again
    rig.run(2.0)
    assert np.linalg.norm(np.array(rig.pose[:2]) - here) > 0.5, "it moves on"
    rig.run(20.0)
    assert rig.states("g1") == ["accepted", "completed"] and rig.core.counters["recoveries"] == 1


def test_recovery_turns_on_the_spot_without_room_behind_and_not_while_stopped_for_another_reason():
    p = CFG["planner"]
    rig = Rig()
    rig.instruct("go_to", 14.0, 1.5, 0.5, "g1")
    rig.runner.publish(KEYS.episode_state, EpisodeState(stamp=0.0, episode_id="e1", phase="paused"))
    rig.run(p["stuck_time"] + 1.0)
    assert rig.core.counters["recoveries"] == 0, "standing still for a reason is not being stuck"
    rig.behind = 0.3 + 0.1  # a wall 0.1 m behind the robot's back: no room to back off
    rig.runner.publish(KEYS.episode_state, EpisodeState(stamp=rig.runner.now, episode_id="e1", phase="running"))
    rig.run(p["stuck_time"] + 0.5)
    assert rig.core.counters["recoveries"] == 1 and rig.core.last_status == "recovering: turning"
    recent = rig.cmds[-3:]
    assert all(v == 0.0 for _, v, _ in recent) and all(w != 0.0 for _, _, w in recent)


def test_a_laser_that_does_not_look_back_shows_no_room_to_back_off():
    from services.planner.recovery import room_around

    beams = 541
    front = LaserScan(stamp=0.0, angle_min=-math.radians(135), angle_max=math.radians(135),
                      angle_increment=math.radians(270) / (beams - 1), range_min=0.05, range_max=30.0,
                      ranges=np.full(beams, np.inf, dtype=np.float32))
    assert room_around(front, 0.3)[0] == 0.0
    assert room_around(scan(0.0), 0.3)[0] == math.inf
    assert room_around(scan(0.0, behind_at=1.0), 0.3)[0] == pytest.approx(0.7, abs=0.01)


def test_an_obstacle_stops_the_robot_while_a_5000_node_plan_grows_in_slices():
    """As the node runs it (wall-clock timer, `work` slices between messages): the scan is answered with a
    zero Twist while the plan is still growing, and the plan then finishes and is published."""
    import time

    grid = load_map("plaza")
    search = search_grid_for(grid, CFG["search"])
    core = PlannerCore(grid, search, KEYS, dict(CFG["planner"], nodes=5000, time_budget=60.0, plan_slice=0.002),
                       timer=time.perf_counter)
    core.warm_up()
    out, t = [], 0.0

    def feed(obstacle=None):
        core.on_message(KEYS.robot_pose, Pose2D(stamp=t, x=START[0], y=START[1], theta=START[2]), t)
        return core.on_message(KEYS.robot_scan, scan(t, obstacle), t)

    feed()
    core.on_message(KEYS.hmi_instruction, Instruction("g1", "h1", "go_to", "add", Shape("circle", x=14.0, y=1.5, r=0.5)), t)
    while t < 1.5:  # drive off: ticks at 10 Hz, each plan finished by slices as the node loop would
        t += 0.1
        feed()
        out += core.tick(t)
        while core.busy():
            out += core.work(t)
    assert core.follower.v > 0.3 and core.plans >= 2
    t = core.last_plan + 1.0  # the next replan is due
    feed()
    out = core.tick(t)
    assert core.busy() and not any(k == KEYS.planner_path for k, _ in out), "the plan grows in slices, not at once"
    stop = feed(obstacle=0.3 + 0.1)
    assert core.busy(), "the plan is still growing"
    assert [(k, m.v, m.w) for k, m in stop] == [(KEYS.robot_cmd_vel, 0.0, 0.0)]
    slices = 0
    while core.busy():
        out += core.work(t)
        slices += 1
    paths = [m for k, m in out if k == KEYS.planner_path]
    stats = [m for k, m in out if k == KEYS.planner_stats]
    assert slices >= 3 and len(paths) == 1 and paths[0].valid and stats[-1].nodes == 5000
    t += 0.1
    feed(obstacle=0.3 + 0.1)
    assert [m.v for k, m in core.tick(t) if k == KEYS.robot_cmd_vel] == [0.0]
