"""Synthetic laser scans of walking people in a box room, for the tracker's tests and benchmark.

A room is an axis-aligned rectangle with optional rectangular pillars; each person is two leg
circles beside their position, across their heading, swinging with their gait. Beams are cast
exactly (ray-circle and slab ray-box intersections, vectorised over beams × objects), then
Gaussian range noise and REP-117 no-returns::

    room = Room(bounds=(0, 0, 20, 15), pillars=[(8, 6, 9, 7)])
    scan = synth_scan(room, laser_pose=(2, 2, 0), people=[(5, 3, 0.0, 1.0)], stamp=0.1, rng=rng)
    grid = room.grid(resolution=0.05)       # the matching OccupancyGrid for static removal

A person is (x, y, heading, gait phase); legs are `LEG_RADIUS` circles `LEG_SPREAD` apart that
swing ± `STRIDE / 2` along the heading with the gait phase (a walking person's legs alternate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from common.contract.messages import LaserScan
from common.world.maps import OccupancyGrid

LEG_RADIUS = 0.06  # an adult's lower leg, metres
LEG_SPREAD = 0.22  # between the legs' centres, across the heading
STRIDE = 0.35  # the legs' fore-and-aft swing amplitude (peak to peak) while walking


@dataclass
class Room:
    bounds: tuple[float, float, float, float]  # x0, y0, x1, y1 of the walls
    pillars: list[tuple[float, float, float, float]] = field(default_factory=list)

    def grid(self, resolution: float = 0.05, margin: float = 0.5) -> OccupancyGrid:
        x0, y0, x1, y1 = self.bounds
        ox, oy = x0 - margin, y0 - margin
        w = int(math.ceil((x1 - x0 + 2 * margin) / resolution))
        h = int(math.ceil((y1 - y0 + 2 * margin) / resolution))
        cx = ox + (np.arange(w) + 0.5) * resolution
        cy = oy + (np.arange(h) + 0.5) * resolution
        X, Y = np.meshgrid(cx, cy)
        free = (X > x0) & (X < x1) & (Y > y0) & (Y < y1)
        for px0, py0, px1, py1 in self.pillars:
            free &= ~((X >= px0) & (X <= px1) & (Y >= py0) & (Y <= py1))
        return OccupancyGrid(free=free, resolution=resolution, origin=(ox, oy), name="synthetic_room")


def legs_of(people) -> np.ndarray:
    """Leg circles [2P, 3] (x, y, r) of people given as rows (x, y, heading, gait phase)."""
    people = np.asarray(people, dtype=np.float64).reshape(-1, 4)
    x, y, heading, phase = people.T
    fx, fy = np.cos(heading), np.sin(heading)
    lx, ly = -fy, fx  # left of the heading
    swing = 0.5 * STRIDE * np.sin(phase)
    left = np.stack([x + 0.5 * LEG_SPREAD * lx + swing * fx, y + 0.5 * LEG_SPREAD * ly + swing * fy], axis=1)
    right = np.stack([x - 0.5 * LEG_SPREAD * lx - swing * fx, y - 0.5 * LEG_SPREAD * ly - swing * fy], axis=1)
    centres = np.concatenate([left, right])
    return np.column_stack([centres, np.full(len(centres), LEG_RADIUS)])


def synth_scan(room: Room, laser_pose, people=(), *, stamp: float = 0.0, beams: int = 1081, fov_deg: float = 270.0,
               range_min: float = 0.1, range_max: float = 30.0, noise: float = 0.01,
               rng: np.random.Generator | None = None) -> LaserScan:
    """An exact scan from laser_pose (x, y, theta) of the room and people's legs, with noise and REP-117."""
    lx, ly, lth = laser_pose
    inc = math.radians(fov_deg) / (beams - 1)
    angle_min = -0.5 * math.radians(fov_deg)
    a = lth + angle_min + inc * np.arange(beams)
    dx, dy = np.cos(a), np.sin(a)
    dist = _box_exit(lx, ly, dx, dy, room.bounds)
    for pillar in room.pillars:
        dist = np.minimum(dist, _box_entry(lx, ly, dx, dy, pillar))
    legs = legs_of(people)
    if len(legs):
        # Ray-circle: t² - 2 t (d·c) + |c|² - r² = 0 with c the centre relative to the laser.
        cx, cy, r = legs[:, 0] - lx, legs[:, 1] - ly, legs[:, 2]
        proj = dx[:, None] * cx[None] + dy[:, None] * cy[None]
        disc = proj ** 2 - (cx * cx + cy * cy - r * r)[None]
        with np.errstate(invalid="ignore"):
            t = proj - np.sqrt(disc)
        t = np.where((disc >= 0) & (t > 0), t, np.inf)
        dist = np.minimum(dist, t.min(axis=1))
    if rng is not None and noise > 0:
        dist = dist + rng.normal(0.0, noise, size=beams)
    ranges = np.where(dist > range_max, np.inf, np.where(dist < range_min, -np.inf, dist)).astype(np.float32)
    return LaserScan(stamp=stamp, angle_min=angle_min, angle_max=angle_min + inc * (beams - 1), angle_increment=inc,
                     range_min=range_min, range_max=range_max, ranges=ranges)


def _box_exit(x, y, dx, dy, box) -> np.ndarray:
    """Distance along each ray from inside the box to its boundary."""
    x0, y0, x1, y1 = box
    with np.errstate(divide="ignore"):
        tx = np.where(dx > 0, (x1 - x) / dx, np.where(dx < 0, (x0 - x) / dx, np.inf))
        ty = np.where(dy > 0, (y1 - y) / dy, np.where(dy < 0, (y0 - y) / dy, np.inf))
    return np.minimum(tx, ty)


def _box_entry(x, y, dx, dy, box) -> np.ndarray:
    """Distance along each ray to where it enters the box (inf if it misses), slab method."""
    x0, y0, x1, y1 = box
    with np.errstate(divide="ignore", invalid="ignore"):
        ix, iy = 1.0 / dx, 1.0 / dy
        t1, t2 = (x0 - x) * ix, (x1 - x) * ix
        t3, t4 = (y0 - y) * iy, (y1 - y) * iy
    near = np.maximum(np.minimum(t1, t2), np.minimum(t3, t4))
    far = np.minimum(np.maximum(t1, t2), np.maximum(t3, t4))
    return np.where((far >= near) & (near > 0), near, np.inf)
