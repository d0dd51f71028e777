"""The behaviour the paper is about: the robot alone searches (sim + explorer + planner in one process),
and drives to a go-to through the doors of a building (sim + planner), and recovers when a person blocks its way.

`robot_alone` is the harness (also used by `tests/test_courtyard.py`, where the issue's 2x
requirement is checked on an open world). Here it runs on the plaza as the narrow-passage check.
The sweep bound (A - A0) / (2 r v_max) assumes a 2r = 10 m wide strip seen per metre driven; the
plaza is made of 3-4 m wide passages: its outer ring alone is ~96 m (~137 s at 0.7 m/s) against a
bound of ~65 s, so twice the bound leaves almost no room for any tour. Measured with the default
parameters (docs/planner.md), S-RRT* reaches 90 % at 2.02-2.34 times the bound from origins A, B
and C, so the plaza test asks for 2.5 times and that the robot is never still for more than 5 s
while reward is left, and never collides. A planner that wanders, dithers or stalls fails it.
Cores are stepped deterministically with `LocalRunner`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.contract.config import load_config
from common.contract.keys import Keys
from common.contract.messages import HumanCommand, Instruction, Shape
import common.contract.params  # noqa: F401
from common.runtime import LocalRunner
from common.world.indoor import generate_indoor
from common.world.map_source import search_grid_for
from common.world.maps import load_map
from common.world.world import load_world
from services.explorer.core import ExplorerCore
import services.explorer.params  # noqa: F401
from services.planner.core import PlannerCore
import services.planner.params  # noqa: F401
from services.sim.core import SimCore
import services.sim.params  # noqa: F401

KEYS = Keys()
DT = 0.05
STILL_LIMIT_S = 5.0
COVERAGE = 0.90
PLAZA_BOUND_FACTOR = 2.5  # see the module docstring: 2 leaves almost no room for any tour of the plaza


@dataclass
class RobotRun:
    """What one robot-alone episode did, in the terms of the requirement."""
    progress: float  # explored share when the run stopped
    time_s: float  # sim time when it stopped (reached COVERAGE or ran out of time)
    bound_s: float  # the sweep bound (A - A0) / (2 r v_max)
    longest_still_s: float  # longest stand-still while the explorer still offered reward
    collisions: int
    planner_stats: dict

    @property
    def ratio(self) -> float:
        return self.time_s / self.bound_s

    def failure(self, bound_factor: float) -> str | None:
        """Why the run misses the requirement at `bound_factor` times the bound, or None."""
        if self.progress < COVERAGE:
            return (f"{self.progress:.1%} after {self.time_s:.0f} s = {self.ratio:.2f}x the sweep bound "
                    f"{self.bound_s:.0f} s (allowed {bound_factor}x); planner {self.planner_stats}")
        if self.longest_still_s > STILL_LIMIT_S:
            return f"stood still {self.longest_still_s:.1f} s with reward left"
        if self.collisions:
            return f"{self.collisions} collisions"
        return None


def robot_alone(world: str, origin: str, bound_factor: float, overrides: tuple[str, ...] = (), extra_clutter=()) -> RobotRun:
    """Run the robot alone on `world` from `origin` until COVERAGE or `bound_factor` times the bound.

    overrides: config, e.g. sim.clutter; extra_clutter: more clutter items (`common.world.world.generate_clutter`).
    """
    cfg = load_config(None, ["sim.laser_hz=20.0", "sim.laser_beams=541", "explorer.persist=false", *overrides])
    world_ = load_world(world, cfg["sim"]["clutter"], extra=extra_clutter)
    grid = world_.map
    search = search_grid_for(grid, cfg["search"])
    sim = SimCore(grid, search, cfg["sim"], cfg["search"], KEYS, world=world_)
    ok, why = sim.reset(origin=origin, seed=0, setup="robot_only", mode="coverage", timeout=1000.0)
    assert ok, why
    explorer = ExplorerCore(search, KEYS, cfg["explorer"], cfg["search"])
    planner = PlannerCore(grid, search, KEYS, cfg["planner"])
    runner = LocalRunner([sim, explorer, planner])
    runner.step(DT)
    area = search.area_m2
    seen0 = sim.progress * area
    r, v_max = cfg["search"]["robot_detection_radius"], cfg["planner"]["max_v"]
    bound = (area - seen0) / (2 * r * v_max)
    still_since, longest_still = runner.now, 0.0
    last = (sim.robot.x, sim.robot.y, sim.robot.theta)
    while sim.progress < COVERAGE and runner.now < bound_factor * bound:
        runner.step(runner.now + DT)
        pose = (sim.robot.x, sim.robot.y, sim.robot.theta)
        moved = math.hypot(pose[0] - last[0], pose[1] - last[1]) > 0.01 * DT or abs(pose[2] - last[2]) > 0.02 * DT
        last = pose
        reward = runner.latest.get(KEYS.explorer_reward)
        reward_left = reward is not None and float(np.max(reward.reward)) > 0.0
        if moved or not reward_left:
            still_since = runner.now
        longest_still = max(longest_still, runner.now - still_since)
    return RobotRun(sim.progress, runner.now, bound, longest_still, sim.robot.collisions,
                    {**planner.stats(), "clutter_collisions": sim.counters["clutter_collisions"]})


def test_robot_alone_covers_the_plaza_within_a_small_multiple_of_the_sweep_bound():
    run = robot_alone("plaza", "A", PLAZA_BOUND_FACTOR)
    assert run.failure(PLAZA_BOUND_FACTOR) is None, run.failure(PLAZA_BOUND_FACTOR)


def test_the_robot_drives_to_a_go_to_through_the_doors_of_a_building():
    """A suite of rooms (a maze of doors): the go-to is in the far corner room, ~60 m and ~18 doors away."""
    from bench.reference_paths import GridReference

    cfg = load_config(None, ["sim.laser_hz=20.0", "sim.laser_beams=541"])
    layout = generate_indoor(3, style="suites")
    grid = layout.grid()
    search = search_grid_for(grid, cfg["search"])
    sim = SimCore(grid, search, cfg["sim"], cfg["search"], KEYS)
    ok, why = sim.reset(origin="A", seed=0, setup="robot_only", mode="coverage", timeout=1000.0)
    assert ok, why
    planner = PlannerCore(grid, search, KEYS, cfg["planner"])
    runner = LocalRunner([sim, planner])
    states = []
    runner.taps.append(lambda key, msg, now: states.append(msg.state) if key == KEYS.instruction_status_for("g1") else None)
    runner.step(DT)
    start, goal = np.array(grid.origins["A"][:2]), np.array(grid.origins["B"][:2])
    ref = GridReference(grid, planner.planner.r_safe)
    shortest = ref.shortened_length(start, goal)
    assert shortest >= 50.0 and len(layout.doors_crossed(ref.pixel_path(start, goal))) >= 10
    runner.publish(KEYS.hmi_instruction, Instruction("g1", "h1", "go_to", "add", Shape("circle", x=goal[0], y=goal[1], r=1.0),
                                                     stamp=runner.now))
    driven, last, still, longest_still = 0.0, start, 0.0, 0.0
    while "completed" not in states and runner.now < 4 * shortest / cfg["planner"]["max_v"]:
        runner.step(runner.now + DT)
        here = np.array([sim.robot.x, sim.robot.y])
        step = float(np.linalg.norm(here - last))
        driven, last = driven + step, here
        still = still + DT if step < 1e-3 else 0.0
        longest_still = max(longest_still, still)
    assert states[:1] == ["accepted"] and "completed" in states, (states, here, planner.stats())
    assert sim.robot.collisions == 0 and longest_still <= STILL_LIMIT_S
    assert driven <= 1.25 * shortest, (driven, shortest)


def test_robot_alone_among_unmapped_clutter_plans_round_it_never_stalls_and_never_hits_it():
    """plaza with its clutter on and 12 more unmapped items (a layout the tests own, not a training one).

    The served map shows only the mapped items; the planner sees the others through the laser
    (planner.laser_obstacles). Without that it stops in front of the first chair on its path for
    good (measured: 21 % after 3 times the bound, standing 106 s). Clutter makes the tours longer:
    90 % takes ~4.8 times the bound here against ~2.3 without clutter (docs/planner.md).
    """
    from common.world.world import TRAINING_SEEDS, generate_clutter

    seed = 5
    assert seed not in TRAINING_SEEDS
    walls = load_world("plaza").walls
    extra = generate_clutter(walls, seed, 12, among=load_world("plaza", "all").clutter)
    run = robot_alone("plaza", "A", 3.0, ('sim.clutter="all"', "planner.laser_obstacles=true"), extra)
    print(f"progress {run.progress:.3f} after {run.ratio:.2f}x the bound; longest still {run.longest_still_s:.1f} s; "
          f"planner {run.planner_stats}")
    assert run.collisions == 0 and run.planner_stats["clutter_collisions"] == 0
    assert run.longest_still_s <= STILL_LIMIT_S
    assert run.progress >= 0.7


def test_a_robot_blocked_by_a_person_recovers_and_reaches_its_goal_once_the_way_opens():
    """The partner stands in the plaza's south strip between the robot and its go-to (the planner has no people
    tracker here: it sees the person only in the laser, so its paths run through her and the robot stops before
    her). After stuck_time the robot recovers (the sim's 270 degree laser does not look back, so it turns on the
    spot rather than backing off) and avoids its target; once she steps aside into the gap between the blocks, it
    drives on and completes the go-to."""
    cfg = load_config(None, ["sim.laser_hz=20.0", "sim.laser_beams=541", "planner.unreachable_time=10.0"])
    p = cfg["planner"]
    grid = load_map("plaza")
    search = search_grid_for(grid, cfg["search"])
    sim = SimCore(grid, search, cfg["sim"], cfg["search"], KEYS)
    ok, why = sim.reset(origin="C", seed=0, setup="collab_l3", mode="coverage", timeout=1000.0)
    assert ok, why
    planner = PlannerCore(grid, search, KEYS, cfg["planner"])
    runner = LocalRunner([sim, planner])
    states, statuses = [], []
    runner.taps.append(lambda key, msg, now: states.append(msg.state) if key == KEYS.instruction_status_for("g1") else None)
    runner.taps.append(lambda key, msg, now: statuses.append((now, msg.status)) if key == KEYS.planner_stats else None)

    def walk_partner_to(xy, limit_s):
        """The partner walks (HumanCommand, as the gamepad would) to xy; the robot keeps its own course meanwhile."""
        end = runner.now + limit_s
        while runner.now < end:
            gap = np.asarray(xy) - sim.people.pos[0]
            if np.linalg.norm(gap) < 0.05:
                break
            vx, vy = gap * min(1.0, 0.8 / max(np.linalg.norm(gap), 1e-9))
            runner.publish(KEYS.human_cmd_vel, HumanCommand(stamp=runner.now, vx=float(vx), vy=float(vy)))
            runner.step(runner.now + DT)
        runner.publish(KEYS.human_cmd_vel, HumanCommand(stamp=runner.now, vx=0.0, vy=0.0))

    runner.step(DT)
    walk_partner_to((12.5, 1.5), 30.0)
    assert np.linalg.norm(sim.people.pos[0] - (12.5, 1.5)) < 0.1
    goal = (20.0, 1.5)
    runner.publish(KEYS.hmi_instruction, Instruction("g1", "h1", "go_to", "add", Shape("circle", x=goal[0], y=goal[1], r=0.5),
                                                     stamp=runner.now))
    while planner.counters["recoveries"] == 0 and runner.now < 60.0:
        runner.step(runner.now + DT)
    assert planner.counters["recoveries"] >= 1, planner.stats()
    assert sim.robot.x < 12.5 and any(s.startswith("recovering: no progress") and "turning" in s for _, s in statuses)
    stuck_at = runner.now
    for _ in range(int(p["recovery_time"] / DT)):
        runner.step(runner.now + DT)
    assert np.linalg.norm(sim.people.pos[0] - (12.5, 1.5)) < 0.1  # she stayed put: no contact, no push
    walk_partner_to((13.0, 6.0), 15.0)  # the way opens
    while "completed" not in states and runner.now < stuck_at + 60.0:
        runner.step(runner.now + DT)
    assert states[:1] == ["accepted"] and "completed" in states, (states, (sim.robot.x, sim.robot.y), planner.stats())
    assert sim.robot.collisions == 0 and sim.counters["person_contacts"] == 0
