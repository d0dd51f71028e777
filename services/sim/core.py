"""The simulator core: world, robot, laser, people, episodes and the ground truth (pure, no bus).

`SimCore` is the clock source of a run: its physics advances in fixed steps of 1 / physics_hz
while an episode runs, and every step publishes the Clock; the scan, pose and odometry every
``physics_hz / laser_hz`` steps; the Truth at truth_hz; the EpisodeState on every change and at
episode_state_hz. Sim time never runs backwards (a reset starts a new episode at the current
time); per-episode times (first-seen, found) are measured from the episode's start.

Batch experiments drive it directly, without a runner::

    core = SimCore(grid, search, cfg["sim"], cfg["search"], keys)
    ok, why = core.reset(origin="A", seed=3, setup="robot_only", mode="coverage")
    core.command_robot(0.5, 0.1)                 # as a Twist on keys.robot_cmd_vel would
    while core.phase == "running":
        core.advance(1)                          # one physics step; returns the messages due
    core.truth_snapshot(), core.metrics()        # what evaluators read (services.sim.truth)

Over the bus, `services.sim.node` runs it, paced by `common.runtime.pacing.SourcePacing` (``speed``
x wall time, or lockstep); with other cores in one process, `LocalRunner` calls `tick(now)`, which
advances the physics to ``now``. Control requests (`ControlRequest` on
keys.sim_control): reset, pause, resume, step (N steps while paused), speed, status; a request
that cannot be honoured gets ``ok=False`` and a message saying why, and changes nothing.

Setups: robot_only has no partner; person_only has no robot (then nothing is published on the
robot's scan, pose and odometry keys, and Truth.robot is None); collab_l1..l3 have both.
Passers-by (``walkers``) take part in every setup. With ``[sim] robots`` > 1 every setup with a
robot has a team (`services.sim.team`): robot 1 (``self.robot``, keys.rid) and robots 2..N, each on
its own keys, all seeing and bumping into each other; the truth's explored bits count them all
as the robot (SEEN_BY_ROBOT) and `metrics()` also says which agent saw each cell first.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import numpy as np

from common.contract.config import ConfigError
from common.contract.keys import Keys
from common.world.map_source import map_to_message
from common.world.clutter import distance_to
from common.world.maps import OccupancyGrid
from common.world.world import World
from common.contract.messages import (
    SEEN_BY_PERSON, SEEN_BY_ROBOT, SETUPS, Clock, ControlRequest, EpisodeState, HumanCommand, Odometry,
    PersonTruth, Pose2D, Truth, Twist,
)
from common.runtime import Core, Output, Queryable, Subscription
from services.sim.laser import Laser, LaserSpec
from services.sim.people import People
from services.sim.robot import Robot, RobotLimits
from services.sim.control import SimControl
from services.sim.team import Team
from services.sim.truth import EpisodeMetrics, TruthSnapshot

MODES = ("task", "coverage")
MAX_CATCH_UP_STEPS = 400  # a runner that calls tick() late gets at most 10 s (at 40 Hz) replayed at once
OFF_GRID_RECHECK = 0.1  # m: off the search grid, observations are recomputed after moving this far
PARTNER_PLACEMENTS = ((0.0, 1.0), (0.0, -1.0), (-1.0, 0.0), (1.0, 0.0), (-1.0, 1.0), (-1.0, -1.0))  # left, right, behind, ...


def _decimation(physics_hz: float, rate_hz: float, name: str) -> int:
    ratio = physics_hz / rate_hz
    every = max(1, round(ratio))
    if abs(ratio - every) > 1e-6 * ratio:
        raise ConfigError(f"sim.{name} = {rate_hz}: must divide sim.physics_hz = {physics_hz} a whole number of times")
    return every


class SimCore(SimControl, Core):
    name = "sim"

    def __init__(self, grid: OccupancyGrid, search, sim: dict[str, Any], search_params: dict[str, Any], keys: Keys,
                 run_id: str = "", world: World | None = None):
        # run_id makes episode ids unique across simulator runs (the node passes a random one), so a
        # service restoring its state from disk never mistakes an old run's episode for the current one.
        self.run_id = run_id
        # grid is the map served to the robot; the world (if any) adds the clutter it serves or hides.
        self.world = world if world is not None else World.bare(grid)
        if self.world.map is not grid:
            raise ValueError("SimCore: grid must be the world's served map (world.map)")
        self.grid = grid
        self.search = search
        self.cfg = dict(sim)
        self.keys = keys
        self.tick_hz = float(sim["physics_hz"])
        self.dt = 1.0 / self.tick_hz
        self.laser_every = _decimation(self.tick_hz, sim["laser_hz"], "laser_hz")
        self.truth_every = max(1, round(self.tick_hz / sim["truth_hz"]))
        self.state_every = max(1, round(self.tick_hz / sim["episode_state_hz"]))
        self.robot_radius_detect = search_params["robot_detection_radius"]
        self.human_radius_detect = search_params["human_detection_radius"]
        self.limits = RobotLimits.from_config(sim)
        self.brake_limits = dataclasses.replace(self.limits, max_acc=sim["robot_brake_acc"], max_alpha=sim["robot_brake_alpha"])
        # The commander's token (the planner's): gone means nobody drives, brake now, not after the watchdog.
        self.team = Team(self)
        self.liveliness = [keys.alive(sim["commander"], rid) for rid in self.team.ids] if sim["commander"] else []
        self.commander_alive: bool | None = None  # None: never heard of (in process, or another commander)
        self.laser = Laser(self.world.walls, LaserSpec.from_config(sim), self.world.circles(), self.world.segments())
        # Bodies collide with the physical world: the walls and every active clutter item, mapped or not.
        self.physical = self.world.physical
        self.clearance_px = np.ascontiguousarray(self.physical.clearance / grid.resolution, dtype=np.float64)
        self._main_region = grid.largest_free_region()
        self._map_message = map_to_message(grid)
        self.subscriptions = [Subscription(keys.robot_cmd_vel, Twist), Subscription(keys.human_cmd_vel, HumanCommand)]
        self.subscriptions[1:1] = [Subscription(self.team.keys[rid].robot_cmd_vel, Twist) for rid in self.team.others]
        self._team_cmd_keys = {self.team.keys[rid].robot_cmd_vel: rid for rid in self.team.others}
        self._people_cmd_keys = {self.team.human_keys[hid].human_cmd_vel: hid for hid in self.team.humans[1:]}
        self.subscriptions += [Subscription(key, HumanCommand) for key in self._people_cmd_keys]
        self.queryables = [Queryable(keys.map, None, lambda request, now: self._map_message),
                           Queryable(keys.sim_control, ControlRequest, self._answer_control)]
        self._control_ops: dict[str, Callable[[ControlRequest], tuple[bool, str]]] = {
            "reset": self._op_reset, "pause": self._op_pause, "resume": self._op_resume,
            "step": self._op_step, "speed": self._op_speed, "status": lambda request: (True, ""),
        }
        self.speed = float(sim["speed"])
        self.t = 0.0
        self._driven_until: float | None = None
        self.steps = 0
        self.counters = {"bad_robot_commands": 0, "bad_human_commands": 0, "refused_controls": 0, "resets": 0,
                         "person_contacts": 0, "commander_lost": 0, "commands_without_commander": 0,
                         "clutter_collisions": 0}
        self.last_refusal = ""
        # Episode state (set by reset).
        self.phase = "idle"
        self.episode_number = 0
        self.episode_id = ""
        self.mode = sim["mode"]
        self.setup = sim["setup"]
        self.origin_label = sim["origin"]
        self.seed = sim["seed"]
        self.timeout = sim["timeout"]
        self.t_start = 0.0
        self.robot: Robot | None = None
        self.people: People | None = None
        self.found = False
        self.found_by = ""
        self.found_time = math.nan
        self.ended = ""  # why the episode finished: found, coverage, timeout, or "aborted: <why>"
        self.object_cell = -1
        self.explored = np.zeros(search.n_cells, dtype=np.uint8)
        self.first_seen_time = np.full(search.n_cells, np.inf)
        self.first_seen_by = np.zeros(search.n_cells, dtype=np.uint8)
        self.first_seen_agents = np.zeros(search.n_cells, dtype=np.uint32)  # bit i: agent i of `agents` saw it first
        self.progress_at_start = 0.0
        self.min_robot_person_distance = math.inf
        self._seen_count = 0
        self._robot_cmd = (0.0, 0.0, -math.inf)  # v, w, sim time received
        self._human_cmd = (0.0, 0.0, -math.inf)  # vx, vy, sim time received
        self._obs_memo: dict[str, tuple] = {}  # agent -> (cell square, cell id, position) of the last observation
        self._cell_corner = (search.origin[0] - search.cell / 2, search.origin[1] - search.cell / 2)
        self._pending: dict[str, Any] = {}
        self._state_changed = False
        self._noise_rng = np.random.default_rng(0)

    # ----- episodes -----------------------------------------------------------------------------
    def reset(self, origin: str = "A", x: float = math.nan, y: float = math.nan, theta: float = 0.0, *,
              seed: int | None = None, setup: str | None = None, mode: str | None = None,
              timeout: float | None = None) -> tuple[bool, str]:
        """Start a new episode (unset arguments from [sim]); (False, why) and nothing changes if it cannot be honoured."""
        seed = self.cfg["seed"] if seed is None else seed
        setup = self.cfg["setup"] if setup is None else setup
        mode = self.cfg["mode"] if mode is None else mode
        if setup not in SETUPS:
            return False, f"unknown setup {setup!r}; expected one of {', '.join(SETUPS)}"
        if mode not in MODES:
            return False, f"unknown mode {mode!r}; expected one of {', '.join(MODES)}"
        timeout = self.cfg["timeout"] if timeout is None else timeout
        if not (math.isfinite(timeout) and timeout > 0):
            return False, f"timeout must be a positive number of seconds, got {timeout!r}"
        if not isinstance(seed, int) or seed < 0:
            return False, f"seed must be a whole number >= 0, got {seed!r}"
        if origin:
            if origin not in self.grid.origins:
                known = ", ".join(sorted(self.grid.origins)) or "none (give x, y)"
                return False, f"unknown origin {origin!r}; map {self.grid.name!r} has {known}"
            x, y, theta = self.grid.origins[origin]
        elif not (math.isfinite(x) and math.isfinite(y)):
            return False, "reset needs an origin label (A, B, C) or finite x, y"
        where = f"origin ({x:.2f}, {y:.2f})"
        if not self.grid.in_bounds(np.array([x, y])):
            x0, y0, x1, y1 = self.grid.bounds
            return False, f"{where} is outside the map (x {x0:.1f}..{x1:.1f}, y {y0:.1f}..{y1:.1f})"
        if not self.grid.is_free(np.array([x, y])):
            return False, f"{where} is inside an obstacle"
        iy, ix = self.grid.world_to_pixel(np.array([x, y]))
        if not self._main_region[iy, ix]:
            return False, f"{where} is not connected to the searched area (the map's largest free region)"
        has_robot = setup != "person_only"
        has_partner = setup != "robot_only"
        rng_world = np.random.default_rng([seed, 1])
        robot = Robot(self.physical, self.clearance_px, self.limits, (x, y, theta)) if has_robot else None
        people = People(self.physical, self.clearance_px, self.cfg, rng_world)
        if self.people is not None:
            people.share_map_data(self.people)
        if robot is not None and not robot.fits(x, y, np.zeros((0, 2)), 0.0):
            return False, f"{where} is closer to an obstacle than the robot radius {self.limits.radius:.2f} m"
        if has_partner:
            spot = self._partner_spot(people, x, y, theta, robot)
            if spot is None:
                return False, f"no room for the partner near {where}"
            people.add_partner(spot, theta)
            why = self.team.place_people(people, x, y, theta, robot)
            if why:
                return False, f"{where}: {why}"
        try:
            people.add_walkers(self.cfg["walkers"], robot_xy=(x, y) if robot else None, robot_radius=self.limits.radius)
        except ValueError as exc:
            return False, str(exc)
        self.team.clear()
        if robot is not None and self.team.others:
            why = self.team.place(people, x, y, theta, robot)
            if why:
                return False, f"{where}: {why}"
        # Accepted: replace the episode.
        self.robot, self.people = robot, people
        self.episode_number += 1
        self.counters["resets"] += 1
        self.episode_id = f"{self.run_id + '-' if self.run_id else ''}ep{self.episode_number}-{setup}-{origin or 'xy'}-s{seed}"
        self.mode, self.setup, self.origin_label, self.seed, self.timeout = mode, setup, origin, seed, timeout
        self.t_start = self.t
        self.found, self.found_by, self.found_time = False, "", math.nan
        self.ended = ""
        self.explored[:] = 0
        self.first_seen_time[:] = np.inf
        self.first_seen_by[:] = 0
        self.first_seen_agents[:] = 0
        self._seen_count = 0
        self._obs_memo.clear()
        self._robot_cmd = (0.0, 0.0, -math.inf)
        self._human_cmd = (0.0, 0.0, -math.inf)
        self._noise_rng = np.random.default_rng([seed, 2])
        self.min_robot_person_distance = math.inf
        self._observe(0.0)
        self.progress_at_start = self.progress
        self.object_cell = -1
        if mode == "task":
            hidden = np.flatnonzero(self.explored == 0)
            if hidden.size == 0:
                self._finish("nothing to hide the object in")
                return True, "everything is visible from the start: nothing to hide the object in"
            self.object_cell = int(np.random.default_rng([seed, 0]).choice(hidden))
        self.phase = "running"
        self._state_changed = True
        self._track_distance()
        self._queue_outputs(laser=True, truth=True)
        return True, f"episode {self.episode_id} started"

    def warm_up(self) -> bool:
        """Run the first episode's costly parts once on a scratch copy, before the node answers anyone.

        The first reset and steps compile (or load from numba's cache) the laser and motion
        kernels and build the map's observability rows: seconds on a clean machine, which inside
        the node's loop would stall its queries (the map, the reset itself). Nothing of this core
        changes. False if no start could be found (then the first real episode pays instead).
        """
        scratch = SimCore(self.grid, self.search, self.cfg, {"robot_detection_radius": self.robot_radius_detect,
                                                             "human_detection_radius": self.human_radius_detect},
                          self.keys)
        res = self.grid.resolution
        iy, ix = np.unravel_index(np.argmax(np.where(self._main_region, self.grid.clearance, 0.0)), self.grid.shape)
        roomiest = (self.grid.origin[0] + (ix + 0.5) * res, self.grid.origin[1] + (iy + 0.5) * res, 0.0)
        for setup in ("collab_l3", "robot_only"):
            for start in (*self.grid.origins.values(), roomiest):
                if scratch.reset("", *start, setup=setup, mode="coverage")[0]:
                    scratch.command_robot(0.5 * self.limits.max_v, 0.5 * self.limits.max_w)
                    scratch.command_human(0.5 * self.cfg["person_max_v"], 0.0)
                    scratch.advance(2 * self.laser_every)
                    return True
        return False

    def _partner_spot(self, people: People, x: float, y: float, theta: float, robot: Robot | None):
        if robot is None:
            return (x, y) if people.fits((x, y)) else None
        offset = max(self.cfg["partner_offset"], self.limits.radius + self.cfg["person_radius"] + 0.05)
        forward = np.array([math.cos(theta), math.sin(theta)])
        left = np.array([-forward[1], forward[0]])
        for along, side in PARTNER_PLACEMENTS:
            spot = np.array([x, y]) + offset * (along * forward + side * left)
            if self.grid.in_bounds(spot) and people.fits(spot, (x, y), self.limits.radius):
                return spot
        return None

    @property
    def progress(self) -> float:
        return self._seen_count / max(1, self.search.n_cells)

    @property
    def elapsed(self) -> float:
        return self.t - self.t_start

    # ----- commands -----------------------------------------------------------------------------
    def command_robot(self, v: float, w: float, rid: str = "") -> bool:
        """Set robot ``rid``'s command (default robot 1; as a Twist would); False if rejected as not finite or absurd."""
        factor = self.cfg["bad_command_factor"]
        if not (math.isfinite(v) and math.isfinite(w)) or abs(v) > factor * self.limits.max_v or \
                abs(w) > factor * self.limits.max_w:
            self.counters["bad_robot_commands"] += 1
            self.last_refusal = f"robot command v={v!r} w={w!r} rejected: not finite or beyond {factor:g}x the limits"
            return False
        if rid and rid != self.team.ids[0]:
            if self.team.alive.get(rid) is False:
                self.counters["commands_without_commander"] += 1
                return False
            self.team.command(rid, v, w, self.t)
            return True
        if self.commander_alive is False:
            # Sent before the commander died, delivered after its token went: nobody stands behind it.
            self.counters["commands_without_commander"] += 1
            return False
        self._robot_cmd = (float(v), float(w), self.t)
        if self.robot is not None:
            self.robot.limits = self.limits
        return True

    def on_liveliness(self, key: str, alive: bool, now: float) -> Output:
        """The commander's token came or went: gone, the robot brakes at once (``robot_brake_acc``)."""
        rid = key.rsplit("/", 1)[-1]
        if rid in self.team.others:
            self.team.alive[rid] = alive
            if not alive:
                self.counters["commander_lost"] += 1
                self.team.brake(rid, self.t)
            return []
        self.commander_alive = alive
        if not alive:
            self.counters["commander_lost"] += 1
            self._robot_cmd = (0.0, 0.0, self.t)
            if self.robot is not None:
                self.robot.limits = self.brake_limits
        return []

    def command_human(self, vx: float, vy: float, hid: str = "") -> bool:
        """Set the partner's (or person ``hid``'s) map-frame velocity command; False if rejected."""
        factor = self.cfg["bad_command_factor"]
        if not (math.isfinite(vx) and math.isfinite(vy)) or math.hypot(vx, vy) > factor * self.cfg["person_max_v"]:
            self.counters["bad_human_commands"] += 1
            self.last_refusal = f"human command vx={vx!r} vy={vy!r} rejected: not finite or beyond {factor:g}x the limit"
            return False
        if hid and hid != self.keys.hid:
            self.team.command_person(hid, vx, vy, self.t)
            return True
        self._human_cmd = (float(vx), float(vy), self.t)
        return True

    def on_message(self, key: str, msg: Any, now: float) -> Output:
        # Command age is measured on the simulator's own clock (the runner's `now` may differ while paused).
        if key == self.keys.robot_cmd_vel:
            self.command_robot(msg.v, msg.w)
        elif key == self.keys.human_cmd_vel:
            self.command_human(msg.vx, msg.vy)
        elif key in self._people_cmd_keys:
            self.command_human(msg.vx, msg.vy, self._people_cmd_keys[key])
        elif key in self._team_cmd_keys:
            self.command_robot(msg.v, msg.w, self._team_cmd_keys[key])
        return []

    # ----- stepping -----------------------------------------------------------------------------
    @property
    def advancing(self) -> bool:
        """Time runs while an episode runs or after it finished (the world stays live); not idle or paused."""
        return self.phase in ("running", "finished")

    @property
    def holding(self) -> bool:
        """Time stands still for a node pacing this core (`common.runtime.pacing.SourcePacing`): idle,
        paused, or finished in lockstep — spinning a finished world at full speed for nobody would only
        take the CPU from the services that drive the next episode."""
        return not self.advancing or (self.phase == "finished" and self.speed == 0)

    def tick(self, now: float) -> Output:
        """Advance the physics to ``now`` (LocalRunner path); paused or idle time is skipped, not replayed."""
        if self._driven_until is None:
            self._driven_until = now - self.dt
        due = int(math.floor((now - self._driven_until) * self.tick_hz + 1e-6))
        self._driven_until += due * self.dt
        return self.advance(min(due, MAX_CATCH_UP_STEPS)) if self.advancing else self.flush()

    def advance(self, steps: int = 1) -> Output:
        """Run ``steps`` physics steps (if time is running) and return the messages due."""
        for _ in range(steps if self.advancing else 0):
            self.step()
        return self.flush()

    def step(self, dt: float | None = None) -> None:
        """One physics step of dt (default 1 / physics_hz); messages due are queued for `flush`."""
        dt = self.dt if dt is None else dt
        self.t += dt
        self.steps += 1
        watchdog = self.cfg["watchdog"]
        people_xy = self.people.pos if self.people is not None else np.zeros((0, 2))
        if self.robot is not None:
            v, w, at = self._robot_cmd
            if self.t - at > watchdog:
                v, w = 0.0, 0.0
            obstacles, radii = people_xy, self.cfg["person_radius"]
            if self.team.robots:  # the others are discs of the robot's radius
                others = self.team.positions(self.team.ids[0])
                obstacles = np.vstack([people_xy, others])
                radii = np.concatenate([np.full(len(people_xy), radii), np.full(len(others), self.limits.radius)])
            if self.robot.step(dt, v, w, obstacles, radii) and self.world.clutter:
                self._count_clutter_contact()
        if self.team.robots:
            self.team.step(dt, people_xy)
        if self.people is not None and self.people.count:
            vx, vy, at = self._human_cmd
            if self.t - at > watchdog:
                vx, vy = 0.0, 0.0
            robot_xy = (self.robot.x, self.robot.y) if self.robot is not None else None
            if self.team.robots:  # people give way to one robot: the nearest to the partner (services.sim.team)
                robot_xy = self.team.nearest_to(self.people.pos[0])
            commands = self.team.person_commands((vx, vy)) if self.team.human_commands else (vx, vy)
            self.counters["person_contacts"] += self.people.step(dt, commands, robot_xy, self.limits.radius)
        self._track_distance()
        if self.phase == "running":
            self._observe(self.elapsed)
            self._check_end()
        self._queue_outputs(laser=self.steps % self.laser_every == 0, truth=self.steps % self.truth_every == 0)

    def _count_clutter_contact(self) -> None:
        """A collision that began at a clutter item (within a map pixel of the footprint) is also a clutter collision."""
        reach = self.limits.radius + self.grid.resolution * 1.5
        if distance_to(self.world.clutter, [(self.robot.x, self.robot.y)])[0] <= reach:
            self.counters["clutter_collisions"] += 1

    def _track_distance(self) -> None:
        if self.robot is not None and self.people is not None and self.people.count:
            d = float(np.min(np.hypot(self.people.pos[:, 0] - self.robot.x, self.people.pos[:, 1] - self.robot.y)))
            self.min_robot_person_distance = min(self.min_robot_person_distance, d)
        if self.team.robots and self.people is not None and self.people.count:
            xy = self.team.positions(self.team.ids[0])
            d = float(np.min(np.hypot(self.people.pos[:, None, 0] - xy[:, 0], self.people.pos[:, None, 1] - xy[:, 1])))
            self.min_robot_person_distance = min(self.min_robot_person_distance, d)

    def _visible(self, agent: str, xy, radius: float) -> np.ndarray | None:
        """Cells seen from xy, or None when nothing new can be seen since the last call (same cell)."""
        # The integer cell index in plain Python: this runs every step and NumPy on scalars is slow.
        square = (math.floor((xy[0] - self._cell_corner[0]) / self.search.cell),
                  math.floor((xy[1] - self._cell_corner[1]) / self.search.cell))
        memo = self._obs_memo.get(agent)
        if memo is not None:
            last_square, last_cell, last_xy = memo
            if square == last_square and last_cell >= 0:
                return None
            if last_cell < 0 and math.dist(last_xy, xy) < OFF_GRID_RECHECK:
                return None
        cell = int(self.search.cell_id(xy))
        self._obs_memo[agent] = (square, cell, (float(xy[0]), float(xy[1])))
        return self.search.visible_from(xy, radius)

    @property
    def agents(self) -> tuple[str, ...]:
        """Who can see cells, in the order of `first_seen_agents`' bits: the robot ids, then the partner's human id."""
        return (*self.team.ids, *self.team.humans)

    def _observe(self, elapsed: float) -> None:
        views = []
        if self.robot is not None:
            views.append(("robot", SEEN_BY_ROBOT, self._visible("robot", (self.robot.x, self.robot.y), self.robot_radius_detect), 0))
        for i, rid in enumerate(self.team.others, 1):
            robot = self.team.robots.get(rid)
            if robot is not None:
                views.append((rid, SEEN_BY_ROBOT, self._visible(f"robot:{rid}", (robot.x, robot.y), self.robot_radius_detect), i))
        if self.people is not None and self.people.has_partner:
            for j in range(self.people.first_walker):
                views.append(("human", SEEN_BY_PERSON, self._visible("human" if j == 0 else f"human:{j}", self.people.pos[j],
                                                                     self.human_radius_detect), len(self.team.ids) + j))
        for agent, bit, ids, index in views:
            if ids is None or ids.size == 0:
                continue
            self.explored[ids] |= bit
            new = ids[np.isinf(self.first_seen_time[ids])]
            self.first_seen_time[new] = elapsed
            # First seen by both agents in the same step: both bits.
            same = ids[self.first_seen_time[ids] == elapsed]
            self.first_seen_by[same] |= bit
            self.first_seen_agents[same] |= np.uint32(1 << index)
            self._seen_count += int(new.size)
            if self.object_cell >= 0 and not self.found and np.any(ids == self.object_cell):
                self.found, self.found_by, self.found_time = True, "robot" if bit == SEEN_BY_ROBOT else agent, elapsed

    def _check_end(self) -> None:
        if self.mode == "task" and self.found:
            self._finish("found")
        elif self.mode == "coverage" and self.progress >= self.cfg["coverage_target"]:
            self._finish("coverage")
        elif self.elapsed >= self.timeout - 1e-9:
            self._finish("timeout")

    def _finish(self, why: str) -> None:
        self.phase = "finished"
        self.ended = why
        self._state_changed = True

    def remove_robot(self, rid: str) -> bool:
        """Take robot ``rid`` out of the world (a robot killed or gone): not simulated, seen or published any more."""
        if rid == self.team.ids[0] and self.robot is not None:
            self.robot = None
            return True
        return self.team.remove(rid)

    def abort(self, why: str) -> None:
        """End the running (or paused) episode without a result: ``ended`` says "aborted: <why>"."""
        if self.phase in ("running", "paused"):
            self._finish(f"aborted: {why}")

    # ----- messages -----------------------------------------------------------------------------
    def _queue_outputs(self, laser: bool, truth: bool) -> None:
        pending = self._pending
        pending[self.keys.sim_clock] = self.clock_message()
        if laser and self.robot is not None:
            legs = self.people.legs() if self.people is not None else np.zeros((0, 3))
            if self.team.robots:
                legs = np.vstack([legs, self.team.discs(self.team.ids[0])])
            ranges = self.laser.scan(self.robot.pose, legs, self._noise_rng)
            pending[self.keys.robot_scan] = self.laser.spec.message(ranges, self.t, self.laser_every * self.dt)
            x, y, theta = self.robot.pose
            pending[self.keys.robot_pose] = Pose2D(stamp=self.t, x=x, y=y, theta=theta)
            pending[self.keys.robot_odom] = Odometry(stamp=self.t, x=x, y=y, theta=theta, v=self.robot.v, w=self.robot.w)
        if laser and self.team.robots:
            self.team.outputs(pending, self.people.legs() if self.people is not None else np.zeros((0, 3)), self._noise_rng)
        if truth:
            pending[self.keys.sim_truth] = self.truth_message()
        if self._state_changed or self.steps % self.state_every == 0:
            pending[self.keys.episode_state] = self.episode_state()
            self._state_changed = False

    def flush(self) -> Output:
        """The messages queued since the last flush, latest per key."""
        out = list(self._pending.items())
        self._pending.clear()
        return out

    def heartbeat(self) -> Output:
        """Clock and episode state while time stands still (idle, paused), for late joiners."""
        return [(self.keys.sim_clock, self.clock_message()), (self.keys.episode_state, self.episode_state())]

    def clock_message(self) -> Clock:
        paused = not self.advancing
        # Lockstep publishes speed 0 with paused False: followers must not extrapolate between
        # Clock messages (the messages.py comment says inf, but the codec rejects a non-finite speed).
        speed = 0.0 if paused else self.speed
        return Clock(stamp=self.t, speed=speed, paused=paused)

    def truth_message(self) -> Truth:
        robot = None
        if self.robot is not None:
            robot = Pose2D(stamp=self.t, x=self.robot.x, y=self.robot.y, theta=self.robot.theta)
        people = []
        if self.people is not None:
            for i, pid in enumerate(self.people.pids):
                people.append(PersonTruth(pid=pid, x=float(self.people.pos[i, 0]), y=float(self.people.pos[i, 1]),
                                          theta=float(self.people.heading[i]), vx=float(self.people.vel[i, 0]),
                                          vy=float(self.people.vel[i, 1]), is_partner=pid == "partner"))
        n = max(1, self.search.n_cells)
        object_xy = self.search.centers[self.object_cell].copy() if self.object_cell >= 0 else np.zeros(0)
        return Truth(stamp=self.t, robot=robot, people=people, grid_hash=self.search.hash, explored=self.explored.copy(),
                     progress=self.progress, robot_fraction=float(np.count_nonzero(self.explored & SEEN_BY_ROBOT)) / n,
                     human_fraction=float(np.count_nonzero(self.explored & SEEN_BY_PERSON)) / n,
                     collisions=self.robot.collisions if self.robot is not None else 0,
                     min_robot_person_distance=self.min_robot_person_distance, object_xy=object_xy)

    def truth_snapshot(self) -> TruthSnapshot:
        """The truth now, as an evaluator samples it: poses and a copy of the explored bits."""
        robot = self.robot.pose if self.robot is not None else None
        partner = None
        if self.people is not None and self.people.has_partner:
            partner = (float(self.people.pos[0, 0]), float(self.people.pos[0, 1]), float(self.people.heading[0]))
        return TruthSnapshot(self.elapsed, robot, partner, self.explored.copy())

    def metrics(self) -> EpisodeMetrics:
        """What this episode measured so far (copies: later steps do not change them)."""
        collisions = (int(self.robot.collisions) if self.robot is not None else 0) + \
            sum(int(r.collisions) for r in self.team.robots.values())
        return EpisodeMetrics(self.first_seen_time.copy(), self.first_seen_by.copy(), collisions,
                              int(self.counters["person_contacts"]), float(self.min_robot_person_distance),
                              self.agents, self.first_seen_agents.copy())

    def episode_state(self) -> EpisodeState:
        return EpisodeState(stamp=self.t, episode_id=self.episode_id, phase=self.phase, mode=self.mode,
                            setup=self.setup, origin=self.origin_label, seed=self.seed, found=self.found,
                            found_by=self.found_by, found_time=self.found_time, progress=self.progress,
                            elapsed=self.elapsed if self.phase != "idle" else 0.0, timeout=self.timeout,
                            world=self.grid.name, run_id=self.run_id, number=self.episode_number, ended=self.ended)

    def stats(self) -> dict[str, Any]:
        return {"t": self.t, "steps": self.steps, "phase": self.phase, "episode": self.episode_id,
                "robots": int(self.robot is not None) + len(self.team.robots), "clutter_items": len(self.world.clutter), "clutter_mode": self.world.mode,
                "collisions": self.robot.collisions if self.robot is not None else 0,
                "progress": self.progress, **self.counters, "last_refusal": self.last_refusal}
