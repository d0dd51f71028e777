"""The simulated 2D laser: exact ranges to the map, to people's legs and to clutter; REP-117 no-returns.

A Hokuyo UTM-30LX-like scanner by default (270°, 1081 beams, 0.1-30 m, sigma 0.01 m). Beam i
points at ``angle_min + i * angle_increment`` from the robot heading; a beam returns the exact
distance to the first blocked map pixel it enters (sub-pixel: the hit lies on the pixel's
boundary), to the first leg circle, or to the first clutter circle or edge it meets (clutter is
cast exactly, not its pixels: `common.world.world`), whichever is nearest. Then Gaussian noise,
then REP-117: below range_min -> -inf ("too close"), nothing within range_max -> +inf::

    laser = Laser(world.walls, LaserSpec.from_config(cfg["sim"]), world.circles(), world.segments())
    ranges = laser.scan((x, y, theta), legs=np.array([[2.0, 0.5, 0.06]]), rng=np.random.default_rng(0))
    exact = laser.distances((x, y, theta), legs)             # metres, inf = no return, no noise
    same = scan_reference(grid, laser.spec, (x, y, theta), np.vstack([legs, laser.circles]), laser.segments)

The hot loop is the numba kernel `services.sim.kernels.cast_scan`; `scan_reference` computes the
same thing independently (every axis crossing listed and sorted, every circle and edge against
every beam).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.contract.messages import LaserScan
from common.world.maps import OccupancyGrid
from services.sim import kernels

NO_LEGS = np.zeros((0, 3))
NO_SEGMENTS = np.zeros((0, 4))
NO_NOISE = np.zeros(0)


@dataclass(frozen=True)
class LaserSpec:
    fov_deg: float = 270.0
    beams: int = 1081
    range_min: float = 0.1
    range_max: float = 30.0
    noise: float = 0.01

    @classmethod
    def from_config(cls, sim: dict[str, Any]) -> "LaserSpec":
        return cls(sim["laser_fov_deg"], sim["laser_beams"], sim["laser_range_min"], sim["laser_range_max"],
                   sim["laser_noise"])

    @property
    def angle_increment(self) -> float:
        fov = math.radians(self.fov_deg)
        # A full circle must not repeat its first beam at the end.
        return fov / self.beams if self.fov_deg >= 360.0 else fov / (self.beams - 1)

    @property
    def angle_min(self) -> float:
        return -math.radians(self.fov_deg) / 2

    @property
    def angle_max(self) -> float:
        return self.angle_min + (self.beams - 1) * self.angle_increment

    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(self.beams)

    def message(self, ranges: np.ndarray, stamp: float, scan_time: float) -> LaserScan:
        return LaserScan(stamp=stamp, angle_min=self.angle_min, angle_max=self.angle_max,
                         angle_increment=self.angle_increment, range_min=self.range_min, range_max=self.range_max,
                         ranges=ranges, frame_id="laser", scan_time=scan_time)


def apply_rep117(distances: np.ndarray, spec: LaserSpec, rng: np.random.Generator | None) -> np.ndarray:
    """Noise (if rng and spec.noise > 0) then REP-117 no-returns, as float32.

    One normal draw per finite distance, in beam order, added to it; then below range_min -> -inf,
    above range_max -> +inf. `kernels.rep117` does it in one pass (a scan a step: NumPy's masks
    cost more than the arithmetic); `apply_rep117_reference` is the same in NumPy.
    """
    noise = NO_NOISE
    if rng is not None and spec.noise > 0:
        noise = rng.normal(0.0, spec.noise, kernels.finite_count(distances))
    return kernels.rep117(distances, noise, spec.range_min, spec.range_max)


class Laser:
    """A laser on a fixed map and fixed clutter (circles [K, 3], edges [S, 4], metres); `scan` is the numba path."""

    def __init__(self, grid: OccupancyGrid, spec: LaserSpec, circles: np.ndarray = NO_LEGS,
                 segments: np.ndarray = NO_SEGMENTS):
        self.grid = grid
        self.spec = spec
        self._free = np.ascontiguousarray(grid.free)
        self._clearance_px = np.ascontiguousarray(grid.clearance / grid.resolution, dtype=np.float64)
        self._origin = np.asarray(grid.origin, dtype=np.float64)
        self._out = np.empty(spec.beams)
        self.circles = np.asarray(circles, dtype=np.float64).reshape(-1, 3)
        self.segments = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        self._circles_px = self._to_px(self.circles)
        self._segments_px = np.ascontiguousarray(
            (self.segments - np.tile(self._origin, 2)) / grid.resolution, dtype=np.float64)

    def _to_px(self, circles: np.ndarray) -> np.ndarray:
        out = np.empty((len(circles), 3))
        out[:, :2] = (circles[:, :2] - self._origin) / self.grid.resolution
        out[:, 2] = circles[:, 2] / self.grid.resolution
        return out

    def distances(self, pose, legs: np.ndarray = NO_LEGS) -> np.ndarray:
        """Exact distances in metres (inf: nothing within range_max), before noise and REP-117."""
        res = self.grid.resolution
        px = (pose[0] - self._origin[0]) / res
        py = (pose[1] - self._origin[1]) / res
        circles_px = self._to_px(np.asarray(legs, dtype=np.float64).reshape(-1, 3))
        if len(self._circles_px):
            circles_px = np.concatenate([circles_px, self._circles_px])
        kernels.cast_scan(self._free, self._clearance_px, px, py, float(pose[2]), self.spec.angle_min,
                          self.spec.angle_increment, self.spec.range_max / res, circles_px, self._segments_px, self._out)
        return self._out * res

    def scan(self, pose, legs: np.ndarray = NO_LEGS, rng: np.random.Generator | None = None) -> np.ndarray:
        """Ranges as published: float32, noise from rng (None: exact), REP-117 no-returns."""
        return apply_rep117(self.distances(pose, legs), self.spec, rng)


# ----- pure NumPy reference ---------------------------------------------------------------------

def apply_rep117_reference(distances: np.ndarray, spec: LaserSpec, rng: np.random.Generator | None) -> np.ndarray:
    """`apply_rep117` in NumPy (the definition the kernel is tested against)."""
    ranges = distances.astype(np.float64, copy=True)
    if rng is not None and spec.noise > 0:
        hit = np.isfinite(ranges)
        ranges[hit] += rng.normal(0.0, spec.noise, int(np.count_nonzero(hit)))
    with np.errstate(invalid="ignore"):
        ranges[ranges < spec.range_min] = -np.inf
        ranges[ranges > spec.range_max] = np.inf
    return ranges.astype(np.float32)


def _wall_distance_reference(free: np.ndarray, px: float, py: float, c: float, s: float, t_max: float) -> float:
    """First blocked pixel along the ray in pixel units: list every crossing, test the pixels between them."""
    h, w = free.shape

    def blocked(iy: int, ix: int) -> bool:
        return not (0 <= iy < h and 0 <= ix < w and free[iy, ix])

    if blocked(math.floor(py), math.floor(px)):
        return 0.0
    x1, y1 = px + t_max * c, py + t_max * s
    fx0, fy0, fx1, fy1 = (math.floor(v) for v in (px, py, x1, y1))
    xs = np.arange(fx0 + 1, fx1 + 1) if c > 0 else np.arange(fx0, fx1, -1)
    ys = np.arange(fy0 + 1, fy1 + 1) if s > 0 else np.arange(fy0, fy1, -1)
    t_x = (xs - px) / c if xs.size and c != 0 else np.empty(0)
    t_y = (ys - py) / s if ys.size and s != 0 else np.empty(0)
    candidates: list[tuple[float, int, int]] = []
    t_all = np.sort(np.concatenate([[0.0, t_max], t_x, t_y]))
    for t_enter, t_next in zip(t_all[:-1], t_all[1:]):
        if t_next - t_enter <= 0:
            continue
        t_mid = (t_enter + t_next) / 2
        candidates.append((float(t_enter), math.floor(py + t_mid * s), math.floor(px + t_mid * c)))
    if t_x.size and t_y.size:
        gap = np.abs(t_x[:, None] - t_y[None, :])
        for i, j in zip(*np.nonzero(gap <= kernels.CORNER_TOLERANCE * np.maximum(1.0, t_x[:, None]))):
            cx, cy = int(xs[i]), int(ys[j])
            for qy, qx in ((cy - 1, cx - 1), (cy - 1, cx), (cy, cx - 1), (cy, cx)):
                candidates.append((float(t_x[i]), qy, qx))
    hits = [t for t, iy, ix in candidates if blocked(iy, ix)]
    return min(hits) if hits else math.inf


def _segment_distance_reference(segments: np.ndarray, x: float, y: float, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Nearest crossing (metres) of each beam (unit directions c, s from (x, y)) with the segments [S, 4]."""
    if len(segments) == 0:
        return np.full(len(c), np.inf)
    ax, ay = segments[None, :, 0] - x, segments[None, :, 1] - y
    ex, ey = segments[None, :, 2] - segments[None, :, 0], segments[None, :, 3] - segments[None, :, 1]
    den = c[:, None] * ey - s[:, None] * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ax * ey - ay * ex) / den
        u = (ax * s[:, None] - ay * c[:, None]) / den
    hit = (den != 0) & (t > 0) & (u >= 0) & (u <= 1)
    return np.where(hit, t, np.inf).min(axis=1)


def scan_reference(grid: OccupancyGrid, spec: LaserSpec, pose, legs: np.ndarray = NO_LEGS,
                   segments: np.ndarray = NO_SEGMENTS) -> np.ndarray:
    """Exact distances in metres (inf: nothing within range_max), computed without the kernel.

    legs: every circle (people's legs and round clutter); segments: clutter edges [S, 4].
    """
    res = grid.resolution
    px = (pose[0] - grid.origin[0]) / res
    py = (pose[1] - grid.origin[1]) / res
    angles = pose[2] + spec.angles()
    c, s = np.cos(angles), np.sin(angles)
    legs = np.asarray(legs, dtype=np.float64).reshape(-1, 3)
    # Ray-circle for every beam and leg: t = along - sqrt(r^2 - across^2), the near root.
    dx = (legs[None, :, 0] - grid.origin[0]) / res - px
    dy = (legs[None, :, 1] - grid.origin[1]) / res - py
    r = legs[None, :, 2] / res
    along = dx * c[:, None] + dy * s[:, None]
    across = dx * s[:, None] - dy * c[:, None]
    gap = r**2 - across**2
    with np.errstate(invalid="ignore"):
        t_leg = np.where((gap >= 0) & (along > 0), along - np.sqrt(np.maximum(gap, 0)), np.inf)
    inside = np.hypot(dx, dy) <= r
    t_leg = np.where(inside, 0.0, t_leg)
    leg = t_leg.min(axis=1) if legs.size else np.full(spec.beams, np.inf)
    leg = np.minimum(leg, _segment_distance_reference(np.asarray(segments, dtype=np.float64).reshape(-1, 4), pose[0],
                                                      pose[1], c, s) / res)
    max_px = spec.range_max / res
    out = np.empty(spec.beams)
    for i in range(spec.beams):
        wall = _wall_distance_reference(grid.free, px, py, float(c[i]), float(s[i]), max_px)
        nearest = min(wall, leg[i])
        out[i] = nearest if nearest <= max_px else math.inf
    return out * res
