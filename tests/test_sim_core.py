"""The simulator core: kinematics, contact, watchdog, bad commands, determinism, episodes, control."""

from __future__ import annotations

import math

import numpy as np
import pytest

import common.contract.params  # noqa: F401  (declares [search])
import services.sim.params  # noqa: F401  (declares [sim])
from common.contract import codec
from common.contract.config import load_config
from common.contract.keys import Keys
from common.contract.messages import SEEN_BY_PERSON, SEEN_BY_ROBOT, ControlRequest, HumanCommand, LaserScan, Truth, Twist
from common.runtime import LocalRunner
from common.world.map_source import search_grid_for
from common.world.maps import OccupancyGrid, load_map
from services.sim.core import SimCore
from services.sim.truth import TruthSnapshot

KEYS = Keys()


def make_core(grid: OccupancyGrid, *overrides: str) -> SimCore:
    cfg = load_config(None, list(overrides), sections=["search", "sim"])
    return SimCore(grid, search_grid_for(grid, cfg["search"]), cfg["sim"], cfg["search"], KEYS)


def room(width=12.0, height=8.0, res=0.1) -> OccupancyGrid:
    return OccupancyGrid(free=np.ones((round(height / res), round(width / res)), dtype=bool), resolution=res,
                         origin=(0.0, 0.0), name="room")


def corridor() -> OccupancyGrid:
    """A 40 x 2 m corridor: nothing beyond 5 m ahead is seen at the start."""
    return OccupancyGrid(free=np.ones((20, 400), dtype=bool), resolution=0.1, origin=(0.0, 0.0), name="corridor")


def run(core: SimCore, seconds: float) -> None:
    for _ in range(round(seconds / core.dt)):
        core.step()


def footprint_clear(grid: OccupancyGrid, xy, radius: float) -> bool:
    """Independent check: distance from xy to every blocked pixel square (and the outside) >= radius."""
    x, y = xy
    x0, y0, x1, y1 = grid.bounds
    if min(x - x0, x1 - x, y - y0, y1 - y) < radius - 1e-9:
        return False
    reach = int(math.ceil(radius / grid.resolution)) + 1
    cy, cx = (int(v) for v in grid.world_to_pixel(np.array([x, y])))
    rows = slice(max(0, cy - reach), cy + reach + 1)
    cols = slice(max(0, cx - reach), cx + reach + 1)
    iy, ix = np.nonzero(~grid.free[rows, cols])
    lo_x = grid.origin[0] + (ix + cols.start) * grid.resolution
    lo_y = grid.origin[1] + (iy + rows.start) * grid.resolution
    qx = np.clip(x, lo_x, lo_x + grid.resolution)
    qy = np.clip(y, lo_y, lo_y + grid.resolution)
    return bool(np.all(np.hypot(qx - x, qy - y) >= radius - 1e-9))


def test_speed_and_acceleration_limits():
    core = make_core(room(), "sim.setup=\"robot_only\"")
    assert core.reset("", 2.0, 4.0, seed=0, setup="robot_only")[0]
    core.command_robot(5.0, 5.0)  # beyond the limits but not absurd: clipped
    run(core, 0.2)
    assert core.robot.v == pytest.approx(0.2, abs=1e-9)  # 1 m/s² for 0.2 s
    assert core.robot.w == pytest.approx(0.6, abs=1e-9)  # 3 rad/s² for 0.2 s
    for _ in range(80):
        core.command_robot(5.0, 5.0)
        core.step()
        assert abs(core.robot.v) <= 0.7 + 1e-12 and abs(core.robot.w) <= 1.75 + 1e-12
    assert core.robot.v == pytest.approx(0.7) and core.robot.w == pytest.approx(1.75)


def test_drive_into_a_wall_stops_at_contact_and_counts_one_collision():
    core = make_core(room())
    assert core.reset("", 6.0, 4.0, 0.0, setup="robot_only")[0]
    for _ in range(400):  # 10 s at 0.7 m/s: far more than the 5.7 m to the wall
        core.command_robot(0.7, 0.0)
        core.step()
    assert core.robot.x == pytest.approx(12.0 - 0.30, abs=1e-3)
    assert core.robot.x <= 12.0 - 0.30
    assert core.robot.v == 0.0
    assert core.robot.collisions == 1
    assert core.truth_message().collisions == 1


def test_random_driving_never_overlaps_a_wall():
    grid = load_map("plaza")
    core = make_core(grid)
    assert core.reset("C", setup="robot_only", seed=0)[0]
    rng = np.random.default_rng(3)
    for i in range(3000):
        if i % 20 == 0:
            core.command_robot(float(rng.uniform(-0.7, 0.7)), float(rng.uniform(-1.75, 1.75)))
        core.step()
        if i % 5 == 0:
            assert footprint_clear(grid, (core.robot.x, core.robot.y), 0.30), (i, core.robot.pose)
    assert core.robot.collisions > 0  # the random walk did push into walls


def test_robot_stops_at_contact_with_the_partner():
    core = make_core(room())
    assert core.reset("", 3.0, 4.0, 0.0, setup="collab_l3")[0]
    core.people.pos[0] = (6.0, 4.0)  # the partner stands in the robot's way
    for _ in range(400):
        core.command_robot(0.7, 0.0)
        core.step()
    gap = math.dist((core.robot.x, core.robot.y), core.people.pos[0])
    assert gap >= 0.30 + 0.25 - 1e-9
    assert gap == pytest.approx(0.55, abs=2e-3)
    assert core.robot.collisions == 1
    assert core.min_robot_person_distance >= 0.55 - 1e-9


def test_watchdog_brings_robot_and_partner_to_a_stop():
    core = make_core(room())
    assert core.reset("", 3.0, 2.0, 0.0, setup="collab_l3")[0]
    core.command_robot(0.5, 0.0)
    core.command_human(0.0, 0.8)
    run(core, 0.45)
    assert core.robot.v > 0.4 and np.hypot(*core.people.vel[0]) > 0.7
    run(core, 0.1)  # the 0.5 s watchdog has fired: decelerating
    assert core.robot.v < 0.5
    run(core, 1.0)
    assert core.robot.v == 0.0 and np.all(core.people.vel[0] == 0.0)


def test_partner_speed_is_limited_and_walls_are_never_crossed():
    grid = load_map("plaza")
    core = make_core(grid)
    assert core.reset("A", setup="person_only")[0]
    for i in range(2000):
        angle = i / 150.0
        core.command_human(3.0 * math.cos(angle), 3.0 * math.sin(angle))
        core.step()
        assert np.hypot(*core.people.vel[0]) <= 1.0 + 1e-9
        if i % 10 == 0:
            assert footprint_clear(grid, core.people.pos[0], 0.25)


def test_bad_commands_are_rejected_counted_and_change_nothing():
    core = make_core(room())
    assert core.reset("", 3.0, 4.0, 0.0, setup="collab_l3")[0]
    core.on_message(KEYS.robot_cmd_vel, Twist(stamp=0.0, v=0.3, w=0.1), 0.0)
    run(core, 0.1)
    for v, w in ((math.nan, 0.0), (0.0, math.inf), (100.0, 0.0), (0.0, -50.0)):
        core.on_message(KEYS.robot_cmd_vel, Twist(stamp=0.0, v=v, w=w), 0.0)
    for vx, vy in ((math.nan, 0.0), (30.0, 0.0)):
        core.on_message(KEYS.human_cmd_vel, HumanCommand(stamp=0.0, vx=vx, vy=vy), 0.0)
    stats = core.stats()
    assert stats["bad_robot_commands"] == 4 and stats["bad_human_commands"] == 2
    assert "rejected" in stats["last_refusal"]
    run(core, 0.3)  # still obeying the last good command (within the watchdog)
    assert core.robot.v == pytest.approx(0.3) and core.robot.w == pytest.approx(0.1)
    assert all(math.isfinite(v) for v in core.robot.pose)


def drive(core: SimCore, steps: int) -> list:
    snapshots = []
    for i in range(steps):
        core.command_robot(0.6, 0.8 * math.sin(i / 40))
        core.command_human(0.8 * math.cos(i / 60), 0.8 * math.sin(i / 60))
        out = dict(core.advance(1))
        if KEYS.robot_scan in out:
            snapshots.append(out[KEYS.robot_scan].ranges.copy())
    return snapshots


def test_same_seed_same_episode():
    grid = load_map("plaza")
    runs = []
    for seed in (4, 4, 5):
        core = make_core(grid, "sim.walkers=4")
        assert core.reset("A", seed=seed)[0]
        scans = drive(core, 400)
        runs.append((core.object_cell, core.people.pos.copy(), core.explored.copy(), core.first_seen_time.copy(), scans))
    (obj_a, pos_a, exp_a, fst_a, scans_a), (obj_b, pos_b, exp_b, fst_b, scans_b), (obj_c, pos_c, *_rest) = runs
    assert obj_a == obj_b
    np.testing.assert_array_equal(pos_a, pos_b)
    np.testing.assert_array_equal(exp_a, exp_b)
    np.testing.assert_array_equal(fst_a, fst_b)
    assert len(scans_a) == len(scans_b) == 400
    for a, b in zip(scans_a, scans_b):
        np.testing.assert_array_equal(a, b)
    assert obj_c != obj_a or not np.array_equal(pos_c, pos_a)


@pytest.mark.parametrize("setup, agent", [("robot_only", "robot"), ("person_only", "human")])
def test_task_episode_ends_when_an_agent_sees_the_object(setup, agent):
    core = make_core(corridor())
    ok, why = core.reset("", 1.0, 1.0, 0.0, seed=11, setup=setup, mode="task", timeout=120.0)
    assert ok, why
    object_xy = core.search.centers[core.object_cell]
    assert object_xy[0] > 1.0 + 5.0 - 0.5  # hidden: not visible from the start
    assert core.robot is None if setup == "person_only" else core.people.count == 0
    while core.phase == "running":
        core.command_robot(0.7, 0.0)
        core.command_human(1.0, 0.0)
        core.step()
    assert core.found and core.found_by == agent
    position = (core.robot.x, core.robot.y) if agent == "robot" else core.people.pos[0]
    assert math.dist(position, object_xy) <= 5.0 + 0.05
    assert core.found_time == pytest.approx(core.elapsed) and core.found_time < 120.0
    state = core.episode_state()
    assert state.phase == "finished" and state.found_by == agent
    assert core.first_seen_time[core.object_cell] == pytest.approx(core.found_time)


def test_coverage_episode_runs_to_the_target_and_records_first_seen_times():
    core = make_core(corridor())
    assert core.reset("", 1.0, 1.0, 0.0, setup="collab_l3", mode="coverage", timeout=200.0)[0]
    assert 0 < core.progress_at_start < 0.5
    while core.phase == "running":
        core.command_robot(0.7, 0.0)
        core.command_human(1.0, 0.0)
        core.step()
    assert core.progress >= 0.99 and core.elapsed < 200.0
    seen = np.isfinite(core.first_seen_time)
    assert seen.mean() == pytest.approx(core.progress)
    assert np.all(core.first_seen_by[seen] > 0) and np.all(core.first_seen_by[~seen] == 0)
    # Cells farther down the corridor are seen later.
    order = np.argsort(core.search.centers[seen, 0])
    assert np.all(np.diff(core.first_seen_time[seen][order][::10]) >= -1e-9)
    truth = core.truth_message()
    assert truth.human_fraction > 0.5  # the faster partner led the way
    assert truth.object_xy.size == 0


def test_evaluators_read_the_same_truth_in_process_and_from_the_bus():
    """`truth_snapshot()` / `metrics()` are what experiments read; a Truth message carries the same snapshot."""
    core = make_core(corridor())
    assert core.reset("", 1.0, 1.0, 0.0, setup="collab_l3", mode="coverage", timeout=200.0)[0]
    for _ in range(200):
        core.command_robot(0.7, 0.0)
        core.command_human(1.0, 0.0)
        core.step()
    here = core.truth_snapshot()
    sent = codec.decode(codec.encode(core.truth_message()), Truth)
    there = TruthSnapshot.of_message(sent, core.t_start)
    assert here.elapsed == there.elapsed == pytest.approx(200 * core.dt)
    assert here.robot_pose == there.robot_pose == core.robot.pose
    assert here.partner_pose == there.partner_pose and here.partner_pose[0] > here.robot_pose[0]  # the partner leads
    assert np.array_equal(here.explored, there.explored)
    assert here.fraction(SEEN_BY_ROBOT) == sent.robot_fraction and here.fraction(SEEN_BY_PERSON) == sent.human_fraction
    measured = core.metrics()
    assert np.array_equal(measured.first_seen_time, core.first_seen_time)
    assert measured.collisions == sent.collisions and measured.min_robot_person_distance == sent.min_robot_person_distance
    seen_before = np.isfinite(measured.first_seen_time).sum()
    for _ in range(200):
        core.command_robot(0.7, 0.0)
        core.step()
    # Copies: what was read does not change as the episode goes on.
    assert np.isfinite(measured.first_seen_time).sum() == seen_before < np.isfinite(core.first_seen_time).sum()
    assert np.count_nonzero(here.explored) < np.count_nonzero(core.truth_snapshot().explored)
    alone = make_core(corridor())
    assert alone.reset("", 1.0, 1.0, 0.0, setup="person_only")[0]
    assert alone.truth_snapshot().robot_pose is None and alone.truth_snapshot().partner_pose is not None
    assert alone.metrics().collisions == 0 and alone.metrics().min_robot_person_distance == math.inf
    assert alone.reset("", 1.0, 1.0, 0.0, setup="robot_only")[0]
    assert alone.truth_snapshot().partner_pose is None and alone.truth_snapshot().robot_pose == (1.0, 1.0, 0.0)


def test_warm_up_runs_a_scratch_episode_and_leaves_the_core_untouched():
    core = make_core(load_map("plaza"), "sim.walkers=2")
    before = (core.phase, core.t, core.steps, dict(core.counters), core.episode_number, core.explored.copy())
    assert core.warm_up()
    assert (core.phase, core.t, core.steps, dict(core.counters), core.episode_number) == before[:5]
    assert np.array_equal(core.explored, before[5]) and core.flush() == []
    assert make_core(room()).warm_up()  # no named origins: the roomiest free spot
    assert core.reset("A", seed=1, setup="collab_l3")[0] and core.episode_number == 1


def test_passers_by_never_enter_walls_over_a_long_run():
    grid = load_map("plaza")
    core = make_core(grid, "sim.walkers=8", "sim.physics_hz=20.0", "sim.laser_hz=20.0")
    assert core.reset("A", seed=2, setup="robot_only", mode="coverage", timeout=10_000.0)[0]
    start = core.people.pos.copy()
    travelled = np.zeros(8)
    last = start.copy()
    for i in range(round(180.0 / core.dt)):  # three minutes of sim time
        core.command_robot(0.4, 0.3 * math.sin(i / 100))
        core.step()
        if i % 10 == 0:
            for p in core.people.pos:
                assert footprint_clear(grid, p, 0.25), (i, p)
            travelled += np.hypot(*(core.people.pos - last).T)
            last = core.people.pos.copy()
            gaps = np.hypot(core.people.pos[:, 0] - core.robot.x, core.people.pos[:, 1] - core.robot.y)
            assert gaps.min() >= 0.55 - 1e-9
            between = np.hypot(*(core.people.pos[:, None] - core.people.pos[None]).transpose(2, 0, 1))
            assert between[np.triu_indices(8, 1)].min() >= 0.5 - 1e-9  # nobody walks through anybody
    assert np.all(travelled > 30.0), travelled  # they walk, they do not stand stuck


def test_legs_stand_side_by_side_when_still_and_swing_when_walking():
    core = make_core(room())
    assert core.reset("", 3.0, 2.0, 0.0, setup="collab_l3")[0]
    legs = core.people.legs()
    heading = core.people.heading[0]
    gap = legs[0, :2] - legs[1, :2]
    assert np.hypot(*gap) == pytest.approx(0.22)
    assert abs(gap @ (math.cos(heading), math.sin(heading))) < 1e-9  # across the heading
    apart = []
    for _ in range(120):
        core.command_human(1.0, 0.0)
        core.step()
        legs = core.people.legs()
        apart.append((legs[0, 0] - legs[1, 0]))
    assert max(apart) > 0.25 and min(apart) < -0.25  # fore-aft swing in antiphase, both ways


def test_legs_equal_their_numpy_definition_bit_for_bit():
    from services.sim.people import GAIT_FULL_SPEED

    core = make_core(room(), "sim.walkers=3")
    assert core.reset("", 3.0, 2.0, 0.0, setup="collab_l3")[0]
    people, rng = core.people, np.random.default_rng(12)
    assert people.count == 4
    for _ in range(50):
        people.heading[:] = rng.uniform(-4.0, 4.0, people.count)
        people.phase[:] = rng.uniform(0.0, 2 * math.pi, people.count)
        people.vel[:] = rng.normal(0.0, 0.6, (people.count, 2)) * rng.integers(0, 2)  # standing still too
        forward = np.stack([np.cos(people.heading), np.sin(people.heading)], axis=-1)
        lateral = np.stack([-forward[:, 1], forward[:, 0]], axis=-1)
        swing = 0.5 * people.stride_amplitude * np.sin(people.phase) * np.minimum(
            1.0, np.hypot(*people.vel.T) / GAIT_FULL_SPEED)
        offset = lateral * (people.leg_spacing / 2) + forward * swing[:, None]
        expected = np.empty((2 * people.count, 3))
        expected[0::2, :2], expected[1::2, :2], expected[:, 2] = people.pos + offset, people.pos - offset, people.leg_radius
        assert np.array_equal(people.legs(), expected)


def test_control_refuses_bad_requests_with_a_reason():
    core = make_core(load_map("plaza"))
    runner = LocalRunner([core])
    ask = lambda **kw: runner.query(KEYS.sim_control, ControlRequest(**kw))  # noqa: E731
    assert ask(op="reset", origin="A", seed=1).ok
    episode = core.episode_id
    cases = [
        (dict(op="reset", origin="Z"), "unknown origin"),
        (dict(op="reset", origin="", x=5.0, y=5.0), "inside an obstacle"),
        (dict(op="reset", origin="", x=-3.0, y=50.0), "outside the map"),
        (dict(op="reset", origin="", x=3.1, y=9.15), "robot radius"),
        (dict(op="reset", origin=""), "origin label"),
        (dict(op="step", steps=3), "pause first"),
        (dict(op="resume"), "cannot resume"),
        (dict(op="speed", speed=-1.0), "speed must be"),
    ]
    for request, reason in cases:
        reply = ask(**request)
        assert not reply.ok and reason in reply.message, (request, reply.message)
    assert core.episode_id == episode and core.phase == "running"
    assert core.stats()["refused_controls"] == len(cases)
    assert ask(op="pause").ok and core.phase == "paused"
    t = core.t
    runner.run(until=runner.now + 1.0, dt=core.dt)
    assert core.t == t  # paused: time stands still
    reply = ask(op="step", steps=5)
    assert reply.ok and core.t == pytest.approx(t + 5 * core.dt) and reply.state.phase == "paused"
    assert ask(op="resume").ok and ask(op="speed", speed=0.0).ok
    clock = core.clock_message()
    assert clock.speed == 0.0 and not clock.paused  # lockstep: no extrapolation between Clock messages
    reply = ask(op="status")
    assert reply.ok and reply.state.episode_id == episode and reply.state.world == "plaza"
    assert runner.query(KEYS.map).name == "plaza"


def test_rates_in_a_local_runner():
    core = make_core(load_map("plaza"))
    runner = LocalRunner([core], encode=True)
    counts: dict[str, int] = {}
    runner.taps.append(lambda key, msg, now: counts.__setitem__(key, counts.get(key, 0) + 1))
    assert core.reset("A", seed=0)[0]
    runner.run(until=2.0, dt=1 / 40)
    assert 79 <= counts[KEYS.robot_scan] <= 81 and 79 <= counts[KEYS.sim_clock] <= 81
    assert 19 <= counts[KEYS.sim_truth] <= 21
    assert 2 <= counts[KEYS.episode_state] <= 4
    scan = runner.latest[KEYS.robot_scan]
    assert isinstance(scan, LaserScan) and scan.consistency_error() == "" and len(scan.ranges) == 1081
    truth = runner.latest[KEYS.sim_truth]
    assert [p.is_partner for p in truth.people] == [True] and truth.grid_hash == core.search.hash
    assert truth.object_xy.shape == (2,)


def test_person_only_publishes_nothing_robot_related():
    core = make_core(load_map("plaza"))
    assert core.reset("B", setup="person_only")[0]
    out = dict(core.advance(40))
    assert KEYS.robot_scan not in out and KEYS.robot_pose not in out and KEYS.robot_odom not in out
    assert out[KEYS.sim_truth].robot is None
    for key, msg in out.items():  # everything survives the wire codec
        assert codec.decode(codec.encode(msg), type(msg)) is not None, key


def test_control_reset_at_a_pose_takes_its_heading():
    core = make_core(load_map("plaza"))
    x, y, _ = core.grid.origins["A"]
    reply = LocalRunner([core]).query(KEYS.sim_control, ControlRequest(op="reset", origin="", x=x, y=y, theta=1.25))
    assert reply.ok, reply.message
    assert (core.robot.x, core.robot.y, core.robot.theta) == pytest.approx((x, y, 1.25))


def make_world_core(world, *overrides: str) -> SimCore:
    cfg = load_config(None, list(overrides), sections=["search", "sim"])
    return SimCore(world.map, search_grid_for(world.map, cfg["search"]), cfg["sim"], cfg["search"], KEYS, world=world)


def test_the_robot_collides_with_unmapped_clutter_that_the_served_map_does_not_show():
    from common.world.clutter import distance_to, make_items
    from common.world.world import world_with_clutter

    world = world_with_clutter(room(), make_items("bin", 9.0, 4.0, r=0.25), "all")
    core = make_world_core(world)
    assert core.grid.is_free(np.array([9.0, 4.0]))  # not on the map the robot is served ...
    assert core.reset("", 6.0, 4.0, 0.0, setup="robot_only")[0]
    scan = dict(core.flush())[KEYS.robot_scan]
    assert scan.ranges[540] == pytest.approx(9.0 - 0.25 - 6.0, abs=0.05)  # ... but in the laser, dead ahead
    for _ in range(200):
        core.command_robot(0.7, 0.0)
        core.step()
    assert core.robot.v == 0.0 and core.robot.collisions == 1 and core.counters["clutter_collisions"] == 1
    gap = distance_to(world.clutter, [(core.robot.x, core.robot.y)])[0] - 0.30
    assert 0.0 <= gap <= 0.1 + 1e-9  # stopped at the bin's pixels, never inside the bin
    assert core.stats()["clutter_items"] == 1


def test_walkers_and_the_robot_never_enter_clutter_and_walk_round_it():
    from common.world.clutter import distance_to
    from common.world.world import load_world

    world = load_world("plaza", "all")
    core = make_world_core(world, "sim.walkers=8", "sim.physics_hz=20.0", "sim.laser_hz=20.0")
    assert core.reset("A", seed=4, setup="robot_only", mode="coverage", timeout=10_000.0)[0]
    last, travelled = core.people.pos.copy(), np.zeros(8)
    rng = np.random.default_rng(5)
    for i in range(round(120.0 / core.dt)):
        if i % 20 == 0:
            core.command_robot(float(rng.uniform(0.0, 0.7)), float(rng.uniform(-1.0, 1.0)))
        core.step()
        if i % 10 == 0:
            assert distance_to(world.clutter, core.people.pos).min() >= 0.25 - 1e-9
            assert distance_to(world.clutter, [(core.robot.x, core.robot.y)])[0] >= 0.30 - 1e-9
            travelled += np.hypot(*(core.people.pos - last).T)
            last = core.people.pos.copy()
    assert np.all(travelled > 20.0), travelled
