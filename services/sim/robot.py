"""The simulated robot: a Pioneer P3-DX-like differential drive with a circular footprint.

Unicycle kinematics under velocity and acceleration limits; the commanded (v, w) is approached at
most ``max_acc`` / ``max_alpha`` per second. A move is split into sub-steps of a quarter pixel and
each sub-step is checked exactly (footprint disc vs blocked pixels, and vs every person's disc);
a sub-step that would overlap is cut back by bisection to the contact, the forward speed drops to
zero and a collision event is counted when the contact begins. Turning in place never collides
(the footprint is a circle)::

    robot = Robot(grid, clearance_px, RobotLimits.from_config(cfg["sim"]), pose=(x, y, theta))
    hit = robot.step(dt, v_cmd=0.5, w_cmd=0.2, people_xy=np.zeros((0, 2)), person_radius=0.25)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.world.maps import OccupancyGrid
from services.sim import kernels

SUBSTEP_PIXELS = 0.25  # longest sub-step, in pixels: far below any wall thickness
CONTACT_BISECTIONS = 10  # 2^-10 of a sub-step: the contact is placed within ~0.03 mm on a 0.1 m map


@dataclass(frozen=True)
class RobotLimits:
    max_v: float = 0.7
    max_w: float = 1.75
    max_acc: float = 1.0
    max_alpha: float = 3.0
    radius: float = 0.30

    @classmethod
    def from_config(cls, sim: dict[str, Any]) -> "RobotLimits":
        return cls(sim["robot_max_v"], sim["robot_max_w"], sim["robot_max_acc"], sim["robot_max_alpha"], sim["robot_radius"])


class Robot:
    def __init__(self, grid: OccupancyGrid, clearance_px: np.ndarray, limits: RobotLimits, pose):
        self.grid = grid
        self.limits = limits
        self.free = np.ascontiguousarray(grid.free)
        self.clearance_px = clearance_px
        self.origin = np.asarray(grid.origin, dtype=np.float64)
        self.x, self.y, self.theta = (float(v) for v in pose)
        self.v = 0.0
        self.w = 0.0
        self.in_contact = False
        self.collisions = 0

    @property
    def pose(self) -> tuple[float, float, float]:
        return self.x, self.y, self.theta

    def fits(self, x: float, y: float, people_xy: np.ndarray, person_radius) -> bool:
        """The footprint at (x, y) overlaps no blocked pixel and no person (or other robot: a disc of its radius)."""
        res = self.grid.resolution
        px, py = (x - self.origin[0]) / res, (y - self.origin[1]) / res
        if not kernels.circle_clear(self.free, self.clearance_px, px, py, self.limits.radius / res):
            return False
        if len(people_xy):
            gap = np.hypot(people_xy[:, 0] - x, people_xy[:, 1] - y)
            if np.any(gap < self.limits.radius + person_radius):  # person_radius: one, or one per disc
                return False
        return True

    def step(self, dt: float, v_cmd: float, w_cmd: float, people_xy: np.ndarray, person_radius) -> bool:
        """Advance dt under the command (already validated); True if a new collision began."""
        lim = self.limits
        v_goal = min(max(v_cmd, -lim.max_v), lim.max_v)
        w_goal = min(max(w_cmd, -lim.max_w), lim.max_w)
        self.v += min(max(v_goal - self.v, -lim.max_acc * dt), lim.max_acc * dt)
        self.w += min(max(w_goal - self.w, -lim.max_alpha * dt), lim.max_alpha * dt)
        n = max(1, math.ceil(abs(self.v) * dt / (SUBSTEP_PIXELS * self.grid.resolution)))
        h = dt / n
        blocked = False
        for done in range(n):
            x1, y1, th1 = self._integrate(h)
            if self.fits(x1, y1, people_xy, person_radius):
                self.x, self.y, self.theta = x1, y1, th1
                continue
            # Cut the sub-step back to the contact: largest fraction that still fits.
            lo, hi = 0.0, 1.0
            for _ in range(CONTACT_BISECTIONS):
                mid = (lo + hi) / 2
                xm, ym, _ = self._integrate(h * mid)
                if self.fits(xm, ym, people_xy, person_radius):
                    lo = mid
                else:
                    hi = mid
            self.x, self.y, _ = self._integrate(h * lo)
            # Turning is never blocked: finish the rotation of the remaining time.
            self.theta = _wrap(self.theta + self.w * h * (n - done))
            blocked = True
            break
        started = blocked and not self.in_contact
        if blocked:
            self.v = 0.0
        self.in_contact = blocked
        if started:
            self.collisions += 1
        return started

    def _integrate(self, h: float) -> tuple[float, float, float]:
        """Exact unicycle motion over h at the current (v, w) (an arc; a line when w = 0)."""
        th = self.theta
        if abs(self.w) < 1e-9:
            return self.x + self.v * h * math.cos(th), self.y + self.v * h * math.sin(th), th
        th1 = th + self.w * h
        r = self.v / self.w
        return self.x + r * (math.sin(th1) - math.sin(th)), self.y - r * (math.cos(th1) - math.cos(th)), _wrap(th1)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi
