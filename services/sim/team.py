"""The simulator's other robots and people: a team of ``[sim] robots`` and ``[sim] people`` (issue 19).

Robot 1 (`SimCore.robot`) and the partner (person 1, driven on keys.human_cmd_vel) keep the
single-agent code path untouched (so one robot and one person behave exactly as before); people
2..P are more commanded persons (``partner-<hid>`` in the truth, each on its own
``human/<hid>/cmd_vel``, placed beside the partner), and robots 2..N live here, each with its own keys (`Keys.for_robot`), command, laser scan, pose and
odometry. Every robot is a disc of ``robot_radius``: robots collide with each other (a robot's
move is refused where it would overlap another) and each one's laser sees the others as discs::

    team = Team(core)                          # SimCore builds it from [sim] robots
    team.place(people, x, y, theta)            # at reset: robots 2..N around the origin, or why not
    team.step(dt, people_xy)                   # in SimCore.step, after robot 1
    team.discs(except_rid)                     # [k, 3] (x, y, r) of the other robots, for a laser
    team.remove("r2")                          # the robot drops out of the world (a killed robot)

Limits: passers-by and the partner give way to the robot nearest the partner only (the motion
kernel knows one robot), and the crash checkpoint (`services.sim.recovery`) holds robot 1 only.
"""

from __future__ import annotations

import math

import numpy as np

from common.contract.keys import human_ids, robot_ids
from common.contract.messages import Odometry, Pose2D
from services.sim.robot import Robot

# Where robots 2..N start, in units of robot_spacing along the origin's heading (forward, left):
# behind, to the right, behind right, behind left, in front, then further out.
SPOTS = ((-1.0, 0.0), (0.0, -1.0), (-1.0, -1.0), (-1.0, 1.0), (1.0, 0.0), (-2.0, 0.0), (0.0, -2.0),
         (-2.0, -1.0), (-2.0, 1.0), (1.0, -1.0), (1.0, 1.0), (2.0, 0.0), (-3.0, 0.0), (0.0, 2.0), (-2.0, -2.0),
         (-2.0, 2.0), (-3.0, -1.0), (-3.0, 1.0))
# Where people 2..P start, in units of partner_offset (forward, left) from the origin.
PEOPLE_SPOTS = ((-2.0, 0.0), (-2.0, 1.0), (-2.0, -1.0), (0.0, 2.0), (0.0, -2.0), (-3.0, 0.0), (2.0, 0.0), (-3.0, 1.0),
                (-3.0, -1.0), (2.0, 1.0), (2.0, -1.0), (-4.0, 0.0))
GAP = 0.05  # m between two robots' footprints at the start


class Team:
    """Robots 2..N of a simulator (see the module docstring)."""

    def __init__(self, core):
        self.core = core
        self.ids = robot_ids(core.keys.rid, int(core.cfg["robots"]))
        self.keys = {rid: core.keys.for_robot(rid) for rid in self.ids}
        self.robots: dict[str, Robot] = {}  # the others present in this episode, in id order
        self.commands: dict[str, tuple[float, float, float]] = {}  # v, w, sim time received
        self.removed: list[str] = []
        self.alive: dict[str, bool] = {}  # robot id -> its commander's liveliness (absent: never heard of)
        self.humans = human_ids(core.keys.hid, int(core.cfg["people"]))
        self.human_keys = {hid: core.keys.for_human(hid) for hid in self.humans}
        self.human_commands: dict[str, tuple[float, float, float]] = {}  # people 2..P: vx, vy, sim time received

    @property
    def others(self) -> list[str]:
        return self.ids[1:]

    def clear(self) -> None:
        self.robots, self.commands, self.removed = {}, {}, []

    def place(self, people, x: float, y: float, theta: float, robot1: Robot) -> str:
        """Put robots 2..N around (x, y) clear of walls, people and each other; '' or why they do not fit."""
        self.clear()
        core = self.core
        spacing, radius = core.cfg["robot_spacing"], core.limits.radius
        forward = np.array([math.cos(theta), math.sin(theta)])
        left = np.array([-forward[1], forward[0]])
        taken = [(robot1.x, robot1.y)]
        people_xy = people.pos if people is not None else np.zeros((0, 2))
        for rid in self.others:
            for along, side in SPOTS:
                spot = np.array([x, y]) + spacing * (along * forward + side * left)
                if not core.grid.in_bounds(spot):
                    continue
                iy, ix = core.grid.world_to_pixel(spot)
                if not core._main_region[iy, ix]:
                    continue
                robot = Robot(core.physical, core.clearance_px, core.limits, (spot[0], spot[1], theta))
                if not robot.fits(spot[0], spot[1], people_xy, core.cfg["person_radius"]):
                    continue
                if any(math.dist(spot, t) < 2 * radius + GAP for t in taken):
                    continue
                self.robots[rid] = robot
                self.commands[rid] = (0.0, 0.0, -math.inf)
                taken.append((spot[0], spot[1]))
                break
            else:
                return f"no room for robot {rid} within {3 * spacing:.1f} m of the origin"
        return ""

    def place_people(self, people, x: float, y: float, theta: float, robot1: Robot | None) -> str:
        """Put people 2..P beside the partner (before the walkers); '' or why they do not fit."""
        self.human_commands = {}
        core = self.core
        forward = np.array([math.cos(theta), math.sin(theta)])
        left = np.array([-forward[1], forward[0]])
        step = max(core.cfg["partner_offset"], core.limits.radius + core.cfg["person_radius"] + 0.05)
        robot_xy = (robot1.x, robot1.y) if robot1 is not None else None
        for hid in self.humans[1:]:
            # Behind the robot and further out than the partner: not boxing the robot in at its start.
            spots = (np.array([x, y]) + step * (a * forward + b * left) for a, b in PEOPLE_SPOTS)
            spot = next((p for p in spots if core.grid.in_bounds(p) and people.fits(p, robot_xy, core.limits.radius)), None)
            if spot is None:
                return f"no room for person {hid}"
            people.add_partner(spot, theta, pid=f"partner-{hid}")
            self.human_commands[hid] = (0.0, 0.0, -math.inf)
        return ""

    def command_person(self, hid: str, vx: float, vy: float, t: float) -> None:
        if hid in self.human_commands:
            self.human_commands[hid] = (float(vx), float(vy), t)

    def person_commands(self, first: tuple[float, float]) -> np.ndarray:
        """[P, 2] the commands of the partner (``first``) and of people 2..P (zero after the watchdog)."""
        core = self.core
        rows = [first]
        for hid in self.humans[1:]:
            vx, vy, at = self.human_commands.get(hid, (0.0, 0.0, -math.inf))
            rows.append((vx, vy) if core.t - at <= core.cfg["watchdog"] else (0.0, 0.0))
        return np.asarray(rows, dtype=np.float64)

    def remove(self, rid: str) -> bool:
        """Take robot ``rid`` (2..N) out of the world: it is no longer simulated, seen or published."""
        if self.robots.pop(rid, None) is None:
            return False
        self.commands.pop(rid, None)
        self.removed.append(rid)
        keys = self.keys[rid]
        for key in (keys.robot_scan, keys.robot_pose, keys.robot_odom):  # queued before it went: never sent
            self.core._pending.pop(key, None)
        return True

    def command(self, rid: str, v: float, w: float, t: float) -> None:
        if rid in self.robots:
            self.commands[rid] = (float(v), float(w), t)
            self.robots[rid].limits = self.core.limits

    def brake(self, rid: str, t: float) -> None:
        if rid in self.robots:
            self.commands[rid] = (0.0, 0.0, t)
            self.robots[rid].limits = self.core.brake_limits

    def positions(self, except_rid: str = "") -> np.ndarray:
        """[k, 2] positions of every robot present (robot 1 included) but ``except_rid``."""
        core = self.core
        xy = [(core.robot.x, core.robot.y)] if core.robot is not None and except_rid != self.ids[0] else []
        xy += [(r.x, r.y) for rid, r in self.robots.items() if rid != except_rid]
        return np.asarray(xy, dtype=np.float64).reshape(-1, 2)

    def discs(self, except_rid: str) -> np.ndarray:
        """[k, 3] rows (x, y, robot radius) of the other robots: what a laser sees of them."""
        xy = self.positions(except_rid)
        return np.hstack([xy, np.full((len(xy), 1), self.core.limits.radius)])

    def nearest_to(self, xy) -> tuple[float, float] | None:
        """The robot closest to xy (the one people give way to), None without robots."""
        robots = self.positions()
        if not len(robots):
            return None
        k = int(np.argmin(np.hypot(robots[:, 0] - xy[0], robots[:, 1] - xy[1])))
        return float(robots[k, 0]), float(robots[k, 1])

    def step(self, dt: float, people_xy: np.ndarray) -> int:
        """Move robots 2..N under their commands; returns how many new collisions began."""
        core = self.core
        started = 0
        for rid, robot in self.robots.items():
            v, w, at = self.commands[rid]
            if core.t - at > core.cfg["watchdog"]:
                v, w = 0.0, 0.0
            # The other robots are obstacles like people, of the robot's radius.
            others = self.positions(rid)
            radii = np.concatenate([np.full(len(people_xy), core.cfg["person_radius"]), np.full(len(others), core.limits.radius)])
            started += robot.step(dt, v, w, np.vstack([people_xy, others]), radii)
        return started

    def outputs(self, pending: dict, legs: np.ndarray, rng) -> None:
        """Queue each other robot's scan, pose and odometry (same stamp, as robot 1's)."""
        core = self.core
        for rid, robot in self.robots.items():
            keys = self.keys[rid]
            circles = np.vstack([legs, self.discs(rid)])
            ranges = core.laser.scan(robot.pose, circles, rng)
            pending[keys.robot_scan] = core.laser.spec.message(ranges, core.t, core.laser_every * core.dt)
            x, y, theta = robot.pose
            pending[keys.robot_pose] = Pose2D(stamp=core.t, x=x, y=y, theta=theta)
            pending[keys.robot_odom] = Odometry(stamp=core.t, x=x, y=y, theta=theta, v=robot.v, w=robot.w)

