"""Robot-only comparison explorers that replace the S-RRT* planner: nearest frontier and greedy next-best-view.

Both see what the SRS robot sees (the explorer's ExplorationMap: the same sensing, radius and
line of sight), drive with the planner's own pure-pursuit `Follower` within the same limits
([planner] max_v, max_w, accelerations) and stop for the same laser safety distance, so a
difference in E[T] comes from where they choose to go::

    core = FrontierCore(grid, search, keys, cfg["planner"], cfg["search"])      # or NextBestViewCore
    runner = LocalRunner([sim, explorer, core]); runner.run(until=600.0, dt=0.025)

* **nearest frontier** (explore_lite-style): frontier cells are unexplored walkable cells with an
  explored 8-neighbour; the goal is the nearest one by walking distance on the grid;
* **greedy next-best-view**: the goal maximises new observable cells / (travel + `NBV_TRAVEL_OFFSET`),
  new observable cells = |obs(c) ∩ unexplored| with the robot's detection radius.

A goal is chosen again when it is reached, when it stops being worth going to (the frontier cell
got explored, the view has nothing new), after a recovery, and at most every `REPLAN_PERIOD` s otherwise (NBV keeps its goal unless a new one is `SWITCH_GAIN` times better,
like the planner's selection hysteresis). The route is the Dijkstra path over walkable cells
(8-connected, no corner cutting: `services.hmi.participant.Walker`), with straight shortcuts where
the robot's body fits. A robot that makes no progress along its route recovers as the planner's
does (`services.planner.recovery`, the same ``[planner]`` parameters): after ``stuck_time`` it
backs off or turns on the spot for ``recovery_time``, the goal is not chosen for
``unreachable_time`` (cells within ``unreachable_radius`` of it), and a goal is chosen again.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from common.contract.keys import Keys
from common.contract.messages import EpisodeState, ExplorationMap, LaserScan, Path, Pose2D, Twist
from common.runtime import Core, Output, Subscription
from services.hmi.participant import Walker
from services.planner.follower import Follower, scan_xy
from services.planner.recovery import Recovery, room_around

log = logging.getLogger("srs.baseline")

REPLAN_PERIOD = 1.0  # s: the goal is re-evaluated about as often as the SRS planner replans (replan_hz = 1)
NBV_TRAVEL_OFFSET = 1.0  # m: a view right here is not infinitely better than one a step away
SWITCH_GAIN = 1.10  # NBV: a new goal must score 10 % better (the planner's selection_hysteresis)
SHORTCUT_SAMPLE = 0.1  # m: spacing of clearance checks along a shortcut
CONTROL_DT_MAX = 0.2  # s: ramp limit for the first command after a pause


class GridExplorerCore(Core):
    """Shared machinery: belief in, goal on the walkable grid, route, follower out; subclasses score goals."""

    name = "baseline"
    kind = "baseline"

    def __init__(self, grid, search, keys: Keys, planner: dict[str, Any], search_params: dict[str, Any]):
        self.grid, self.search, self.keys = grid, search, keys
        self.p = dict(planner)
        self.tick_hz = float(planner["control_hz"])
        self.follower = Follower(self.p)
        self.recovery = Recovery(self.p)
        # The route keeps the planner's clearance (robot radius + margin) from walls where the map allows.
        self.clearance = float(planner["robot_radius"]) + float(planner["clearance_margin"])
        self.walker = Walker(grid, search, self.clearance)
        self.body_clearance = float(planner["robot_radius"]) + 0.05
        self.obs = search.obs(float(search_params["robot_detection_radius"]))
        self.subscriptions = [
            Subscription(keys.robot_pose, Pose2D, latest_only=True, fetch_latest=True),
            Subscription(keys.robot_scan, LaserScan, latest_only=True),
            Subscription(keys.explorer_map, ExplorationMap, latest_only=True, fetch_latest=True),
            Subscription(keys.episode_state, EpisodeState, latest_only=True, fetch_latest=True),
        ]
        self.pose: Pose2D | None = None
        self.scan: LaserScan | None = None
        self.returns = None  # the latest scan's returns in the robot frame (the follower's arcs)
        self.explored: np.ndarray | None = None
        self.episode: EpisodeState | None = None
        self.counters = {"goals": 0, "recoveries": 0, "bad_maps": 0, "ticks": 0}
        self._reset_goal()

    def _reset_goal(self) -> None:
        self.goal: int | None = None
        # Goals reached stay out of the choice: standing at one and seeing it still score (its view is
        # taken from the robot's exact position, not the cell centre) must not hold the robot there.
        # Goals the robot got stuck on stay out for unreachable_time (`Recovery.near_blocked`).
        self.excluded = np.zeros(self.search.n_cells, dtype=bool)
        self.route: np.ndarray | None = None
        self.routes = 0  # routes chosen: a new one restarts the progress comparison
        self.next_choice = -math.inf
        self.last_tick = math.nan
        self.follower.reset()
        self.recovery.reset()

    # --- inputs ---------------------------------------------------------------------------------------
    def on_message(self, key: str, msg: Any, now: float) -> Output:
        if key == self.keys.robot_pose:
            self.pose = msg
        elif key == self.keys.robot_scan:
            self.scan = msg
            self.returns = scan_xy(msg)
        elif key == self.keys.explorer_map:
            if msg.grid_hash != self.search.hash or msg.explored.shape != (self.search.n_cells,):
                self.counters["bad_maps"] += 1
                return []
            self.explored = msg.explored != 0
        elif key == self.keys.episode_state:
            if self.episode is None or msg.episode_id != self.episode.episode_id:
                self._reset_goal()
                self.explored = None
            self.episode = msg
        return []

    # --- goal choice (subclasses) ----------------------------------------------------------------------
    def score(self, unexplored: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """Per cell, how good a goal it is (> 0 to be chosen at all)."""
        raise NotImplementedError

    def keep(self, scores: np.ndarray, best: int) -> bool:
        """Whether the current goal stays although ``best`` scores highest."""
        return False

    def worth(self, unexplored: np.ndarray, cell: int) -> bool:
        """Whether the current goal is still worth going to."""
        raise NotImplementedError

    def _choose(self, here: int, unexplored: np.ndarray) -> None:
        dist, pred = self.walker.from_cell(here)
        scores = self.score(unexplored, dist)
        scores[~self.walker.walkable | ~np.isfinite(dist) | self.excluded] = 0.0
        if len(self.recovery.blocked(self.last_tick)):
            scores[self.recovery.near_blocked(self.search.centers, self.last_tick)] = 0.0
        best = int(np.argmax(scores))
        if scores[best] <= 0:
            self.goal, self.route = None, None
            return
        if self.goal is not None and scores[self.goal] > 0 and self.keep(scores, best):
            best = self.goal
        if best != self.goal:
            self.counters["goals"] += 1
        self.goal = best
        self.route = self.search.centers[Walker.route(pred, best)]
        self.routes += 1

    def _fits(self, p: np.ndarray, q: np.ndarray) -> bool:
        samples = max(2, int(math.ceil(float(np.hypot(*(q - p))) / SHORTCUT_SAMPLE)) + 1)
        points = p + np.linspace(0.0, 1.0, samples)[:, None] * (q - p)
        return bool(np.all(self.grid.clearance_at(points) >= self.body_clearance))

    def _path_from(self, xy: np.ndarray) -> np.ndarray:
        """The route from the robot on, with its first leg cut short to the furthest waypoint the body reaches straight."""
        route = self.route
        nearest = int(np.argmin(np.linalg.norm(route - xy, axis=1)))
        route = route[nearest:]
        self.route = route
        start = 0
        for i in range(1, min(len(route), 12)):
            if not self._fits(xy, route[i]):
                break
            start = i
        return np.vstack([xy, route[start:]])

    # --- control --------------------------------------------------------------------------------------
    def _zero(self, now: float) -> Output:
        self.follower.stop()
        return [(self.keys.robot_cmd_vel, Twist(stamp=float(now), v=0.0, w=0.0))]

    def tick(self, now: float) -> Output:
        self.counters["ticks"] += 1
        dt = min(now - self.last_tick, CONTROL_DT_MAX) if math.isfinite(self.last_tick) else 1.0 / self.tick_hz
        self.last_tick = now
        running = self.episode is None or self.episode.phase == "running"
        if not running or self.pose is None or self.explored is None:
            self.recovery.idle()
            self.recovery.finish()
            return self._zero(now)
        if self.recovery.active(now):
            v, w = self.recovery.command(dt, room_around(self.scan, float(self.p["robot_radius"]))[0])
            return [(self.keys.robot_cmd_vel, Twist(stamp=float(now), v=v, w=w))]
        if self.recovery.mode:  # the manoeuvre is over: choose a goal again from here
            self.recovery.finish()
            self.follower.stop()
            self.next_choice = -math.inf
        xy = np.array([self.pose.x, self.pose.y])
        unexplored = ~self.explored
        reached = self.goal is not None and \
            float(np.hypot(*(self.search.centers[self.goal] - xy))) <= self.p["goal_tolerance"]
        stale = self.goal is not None and not self.worth(unexplored, self.goal)
        if self.goal is None or reached or stale or now >= self.next_choice:
            if reached:
                self.excluded[self.goal] = True
            if reached or stale:
                self.goal = None
            self._choose(self.walker.nearest_walkable(xy), unexplored)
            self.next_choice = now + REPLAN_PERIOD
        if self.route is None:
            self.recovery.idle()
            return self._zero(now)
        path = self._path_from(xy)
        # An obstacle inside the safety distance stops forward motion (the follower brakes to
        # sqrt(2 a (gap - safety)) = 0) but not turning on the spot, so the robot can face a way out.
        (v, w), status = self.follower.command((self.pose.x, self.pose.y, self.pose.theta), path, self.returns, [], dt)
        length = float(np.sum(np.hypot(*np.diff(path, axis=0).T)))
        if status == "arrived" or self.scan is None:
            self.recovery.idle()
        elif self.recovery.watch(now, self.routes, length):
            self.counters["recoveries"] += 1
            back, side = room_around(self.scan, float(self.p["robot_radius"]))
            goal_xy = self.search.centers[self.goal]
            mode = self.recovery.start(now, goal_xy, back, side)
            log.warning("%s: recovering: no progress for %g s, %s; goal (%.1f, %.1f) avoided for %g s", self.name,
                        self.p["stuck_time"], mode, goal_xy[0], goal_xy[1], self.p["unreachable_time"])
            self.follower.stop()
            self.goal, self.route = None, None
            v, w = self.recovery.command(dt, back)
            return [(self.keys.robot_cmd_vel, Twist(stamp=float(now), v=v, w=w))]
        return [(self.keys.robot_cmd_vel, Twist(stamp=float(now), v=v, w=w)),
                (self.keys.planner_path, Path(stamp=float(now), points=path, length_m=length, goal_kind=self.kind))]

    def stats(self) -> dict[str, Any]:
        return dict(self.counters, goal=-1 if self.goal is None else self.goal)


class FrontierCore(GridExplorerCore):
    """Nearest frontier (explore_lite-style): the closest unexplored walkable cell next to explored space."""

    name = "frontier"
    kind = "frontier"

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        ny, nx = self.search.shape
        ids = np.full((ny + 2, nx + 2), -1, dtype=np.int64)  # padded: the outside is never a neighbour
        iy, ix = np.divmod(self.search.flat, nx)
        ids[iy + 1, ix + 1] = np.arange(self.search.n_cells)
        neighbours = [ids[iy + 1 + dy, ix + 1 + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]
        self.neighbours = np.stack(neighbours, axis=1)  # [n, 8], -1 where off the grid

    def frontier(self, unexplored: np.ndarray) -> np.ndarray:
        explored_ext = np.append(~unexplored, False)  # index -1 -> False
        next_to_explored = explored_ext[self.neighbours].any(axis=1)
        return unexplored & next_to_explored

    def score(self, unexplored: np.ndarray, dist: np.ndarray) -> np.ndarray:
        front = self.frontier(unexplored) & self.walker.walkable
        if not front.any():
            # Unexplored pockets no walkable frontier cell touches (next to walls): go where they can be seen.
            front = (self.obs @ unexplored.astype(np.float64)) > 0
        return np.where(front, 1.0 / (1.0 + dist), 0.0)

    def worth(self, unexplored: np.ndarray, cell: int) -> bool:
        return bool(unexplored[cell]) or bool(self.obs[cell].indices.size and unexplored[self.obs[cell].indices].any())


class NextBestViewCore(GridExplorerCore):
    """Greedy next-best-view: most new observable cells per metre of travel."""

    name = "nbv"
    kind = "nbv"

    def score(self, unexplored: np.ndarray, dist: np.ndarray) -> np.ndarray:
        gain = self.obs @ unexplored.astype(np.float64)
        return gain / (dist + NBV_TRAVEL_OFFSET)

    def keep(self, scores: np.ndarray, best: int) -> bool:
        return scores[best] < SWITCH_GAIN * scores[self.goal]

    def worth(self, unexplored: np.ndarray, cell: int) -> bool:
        row = self.obs[cell]
        return bool(unexplored[row.indices].any())


BASELINES: dict[str, type[GridExplorerCore]] = {"frontier": FrontierCore, "nbv": NextBestViewCore}
