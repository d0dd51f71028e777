"""Obstacles the laser sees and the map does not: moved furniture, clutter, a parked trolley.

S-RRT* plans on the map's clearance raster; with ``laser_obstacles`` on, the planner also keeps
the returns of the last ``laser_obstacle_memory`` seconds that lie farther than
``laser_obstacle_tolerance`` from every blocked map pixel (so not walls) and within
``laser_obstacle_range`` of the robot, in the map frame, and lowers the raster around them::

    seen = LaserObstacles(grid, cfg["planner"])
    seen.add_scan(scan, pose, now)                 # each scan with the robot pose of its time
    planner.set_obstacles(seen.points(now))        # before each plan
    seen.blocks(path, r_safe, now)                 # a new obstacle on the current path: replan now

People's legs are returns the map does not explain too: they count as obstacles for as long as
they are remembered, which only keeps the plans off where people stand (their personal space,
`services.planner.social`, is a cost besides).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from common.contract.messages import LaserScan, Pose2D
from common.world.maps import OccupancyGrid
from services.planner.follower import scan_xy


class LaserObstacles:
    def __init__(self, grid: OccupancyGrid, params: dict):
        self.grid = grid
        self.range = params["laser_obstacle_range"]
        self.memory = params["laser_obstacle_memory"]
        self.tolerance = params["laser_obstacle_tolerance"]
        self.scans: deque[tuple[float, np.ndarray]] = deque()
        self.version = 0

    def reset(self) -> None:
        self.scans.clear()
        self.version += 1

    def add_scan(self, scan: LaserScan, pose: Pose2D, now: float) -> None:
        """Keep the scan's unexplained returns (map frame) seen from ``pose``."""
        pts = np.column_stack(scan_xy(scan))
        pts = pts[np.hypot(pts[:, 0], pts[:, 1]) <= self.range]
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        world = np.column_stack([pose.x + c * pts[:, 0] - s * pts[:, 1], pose.y + s * pts[:, 0] + c * pts[:, 1]])
        world = world[self.grid.clearance_at(world) > self.tolerance]
        # One point per map pixel is all the raster can use.
        iy, ix = self.grid.world_to_pixel(world)
        _, first = np.unique(iy * self.grid.shape[1] + ix, return_index=True)
        self.scans.append((now, world[first]))
        self._forget(now)
        self.version += 1

    def _forget(self, now: float) -> None:
        while self.scans and now - self.scans[0][0] > self.memory:
            self.scans.popleft()

    def points(self, now: float) -> np.ndarray:
        """The remembered obstacle points [N, 2] (map frame)."""
        self._forget(now)
        return np.concatenate([p for _, p in self.scans]) if self.scans else np.zeros((0, 2))

    def blocks(self, path: np.ndarray | None, clearance: float, now: float) -> bool:
        """Whether an obstacle point lies closer than ``clearance`` to the path (the part after the robot)."""
        pts = self.points(now)
        if path is None or len(path) < 2 or len(pts) == 0:
            return False
        a, b = path[:-1], path[1:]
        ab = b - a
        t = np.einsum("nkj,kj->nk", pts[:, None, :] - a[None], ab) / np.maximum((ab * ab).sum(axis=1), 1e-12)
        nearest = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
        return bool(np.any(np.hypot(*(pts[:, None, :] - nearest).transpose(2, 0, 1)) < clearance))
