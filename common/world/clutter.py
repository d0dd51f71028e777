"""Clutter: what a 2D laser sees of a real place at leg height besides walls and people.

Chair and table legs (small circles in groups), benches, bins, bollards and tree trunks. Each item
is made of exact primitives in metres — circles and convex polygons — which the simulator's laser
casts exactly and which bodies collide with (a 2D world: what is above the laser's plane, a table
top or a bench seat over slab legs, is not modelled, so a bench is a solid block). An item is
*mapped* (in the map the robot is served, as a fixed bollard is) or *unmapped* (only in the laser
and the physics, as moved furniture is). Worlds declare clutter in their TOML::

    [[clutter]]
    kind = "cafe"        # chair | table | cafe | bench | bin | bollard | tree
    x = 45.0
    y = 40.0
    theta = 0.3          # rad, optional (0): the item's heading
    mapped = false       # optional, default per kind (KINDS)
    count = 3            # optional: a row of 3 items ...
    spacing = 2.5        # ... 2.5 m apart along theta
    length = 1.2         # the kind's size keys, optional (KINDS: default, range)

    items = make_items("bench", 10.0, 4.0, theta=0.5)       # the same from code
    circles_of(items), segments_of(items)                    # [K, 3] x, y, r / [S, 4] x0, y0, x1, y1
    blocked = rasterise(items, shape, resolution, origin)    # pixels whose square touches an item

`common.world.world` puts clutter into worlds (served map, physics), checks that it blocks no
origin and cuts off no part of the world, and generates seeded layouts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from common.world.errors import MapError

CHAIR_SEAT_M = 0.42  # chairs around a cafe table: seat side ...
CHAIR_GAP_M = 0.15  # ... and their distance from the table's edge
TABLE_LEG_INSET_M = 0.05  # table legs stand this far inside the top's corners


def _circle(x: float, y: float, r: float) -> np.ndarray:
    return np.array([[x, y, r]])


def _placed(points: np.ndarray, x: float, y: float, theta: float) -> np.ndarray:
    """Local points [N, 2] (item frame) to the world frame."""
    c, s = math.cos(theta), math.sin(theta)
    return np.column_stack([x + c * points[:, 0] - s * points[:, 1], y + s * points[:, 0] + c * points[:, 1]])


def _legs(x, y, theta, half_x, half_y, r) -> np.ndarray:
    corners = np.array([[half_x, half_y], [-half_x, half_y], [-half_x, -half_y], [half_x, -half_y]])
    return np.column_stack([_placed(corners, x, y, theta), np.full(4, r)])


def _chair(x, y, theta, size, leg_r):
    half = max(size / 2 - leg_r, leg_r)
    return _legs(x, y, theta, half, half, leg_r), ()


def _table(x, y, theta, length, depth, leg_r):
    return _legs(x, y, theta, max(length / 2 - TABLE_LEG_INSET_M, leg_r), max(depth / 2 - TABLE_LEG_INSET_M, leg_r),
                 leg_r), ()


def _cafe(x, y, theta, length, depth, chairs, leg_r):
    circles = [_table(x, y, theta, length, depth, leg_r)[0]]
    # Chairs on the long sides first, then the ends, each facing the table.
    reach_y = depth / 2 + CHAIR_GAP_M + CHAIR_SEAT_M / 2
    reach_x = length / 2 + CHAIR_GAP_M + CHAIR_SEAT_M / 2
    spots = np.array([[0.0, reach_y], [0.0, -reach_y], [reach_x, 0.0], [-reach_x, 0.0]])[: int(chairs)]
    for cx, cy in _placed(spots, x, y, theta):
        circles.append(_chair(cx, cy, theta, CHAIR_SEAT_M, 0.015)[0])
    return np.concatenate(circles), ()


def _bench(x, y, theta, length, depth):
    hx, hy = length / 2, depth / 2
    return np.zeros((0, 3)), (_placed(np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]]), x, y, theta),)


def _round(x, y, theta, r):
    return _circle(x, y, r), ()


@dataclass(frozen=True)
class Kind:
    mapped: bool  # the default: fixed things are on the map, furniture that moves is not
    sizes: dict[str, tuple[float, float, float]]  # size key: (default, lo, hi) in metres (chairs: a count)
    build: Callable[..., tuple[np.ndarray, tuple[np.ndarray, ...]]]
    about: str


KINDS: dict[str, Kind] = {
    "chair": Kind(False, {"size": (0.42, 0.3, 0.7), "leg_r": (0.015, 0.008, 0.04)}, _chair,
                  "four thin legs on a square of side `size`"),
    "table": Kind(False, {"length": (0.8, 0.4, 3.0), "depth": (0.8, 0.4, 2.0), "leg_r": (0.03, 0.01, 0.08)}, _table,
                  "four legs under a length x depth top"),
    "cafe": Kind(False, {"length": (0.7, 0.4, 2.0), "depth": (0.7, 0.4, 1.5), "chairs": (4, 0, 4),
                         "leg_r": (0.025, 0.01, 0.08)}, _cafe, "a table with up to four chairs around it"),
    "bench": Kind(True, {"length": (1.8, 0.4, 6.0), "depth": (0.5, 0.2, 1.5)}, _bench, "a solid block"),
    "bin": Kind(False, {"r": (0.25, 0.1, 0.6)}, _round, "a round litter bin"),
    "bollard": Kind(True, {"r": (0.1, 0.03, 0.4)}, _round, "a post"),
    "tree": Kind(True, {"r": (0.2, 0.05, 1.0)}, _round, "a trunk"),
}
ENTRY_KEYS = {"kind", "x", "y", "theta", "mapped", "count", "spacing"}
MAX_ROW = 100


@dataclass(frozen=True, eq=False)
class ClutterItem:
    """One item: its primitives in the world frame, and whether the served map shows it."""

    kind: str
    x: float
    y: float
    theta: float
    mapped: bool
    circles: np.ndarray  # [K, 3] x, y, r
    polygons: tuple[np.ndarray, ...]  # convex, [M, 2] each, counter-clockwise or not
    label: str = ""  # where it was declared, for error messages

    def describe(self) -> str:
        where = f"{self.kind} at ({self.x:.2f}, {self.y:.2f})"
        return f"{self.label} ({where})" if self.label else where


def make_items(kind: str, x: float, y: float, theta: float = 0.0, mapped: bool | None = None, count: int = 1,
               spacing: float = 0.0, label: str = "", **sizes: float) -> list[ClutterItem]:
    """The items of one declaration (a row of ``count`` along theta); ValueError names what is wrong."""
    spec = KINDS.get(kind)
    if spec is None:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    unknown = sorted(set(sizes) - set(spec.sizes))
    if unknown:
        raise ValueError(f"unknown key(s) {', '.join(unknown)} for kind {kind!r} (sizes: {', '.join(spec.sizes) or 'none'})")
    values = {}
    for key, (default, lo, hi) in spec.sizes.items():
        value = sizes.get(key, default)
        if not (_number(value) and lo <= value <= hi):
            raise ValueError(f"{key} must be a number in [{lo}, {hi}], got {value!r}")
        values[key] = float(value)
    if not all(_number(v) for v in (x, y, theta, spacing)):
        raise ValueError("x, y, theta and spacing must be finite numbers")
    if not (isinstance(count, int) and not isinstance(count, bool) and 1 <= count <= MAX_ROW):
        raise ValueError(f"count must be a whole number in [1, {MAX_ROW}], got {count!r}")
    if not (isinstance(mapped, bool) or mapped is None):
        raise ValueError(f"mapped must be true or false, got {mapped!r}")
    items = []
    for k in range(count):
        cx, cy = x + k * spacing * math.cos(theta), y + k * spacing * math.sin(theta)
        circles, polygons = spec.build(cx, cy, theta, **values)
        items.append(ClutterItem(kind, float(cx), float(cy), float(theta), spec.mapped if mapped is None else mapped,
                                 np.asarray(circles, dtype=np.float64).reshape(-1, 3), tuple(polygons),
                                 f"{label}.{k}" if label and count > 1 else label))
    return items


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def parse_clutter(entry, where: str) -> list[ClutterItem]:
    """Items of one ``[[clutter]]`` table; MapError names ``where`` and the problem."""
    if not isinstance(entry, dict):
        raise MapError(f"{where}: must be a table")
    missing = sorted({"kind", "x", "y"} - set(entry))
    if missing:
        raise MapError(f"{where}: missing key(s) {', '.join(missing)}")
    fields = {k: entry[k] for k in ENTRY_KEYS - {"kind", "x", "y"} if k in entry}
    sizes = {k: v for k, v in entry.items() if k not in ENTRY_KEYS}
    try:
        return make_items(entry["kind"], entry["x"], entry["y"], label=where.rsplit(": ", 1)[-1], **fields, **sizes)
    except (ValueError, TypeError) as exc:
        raise MapError(f"{where}: {exc}") from None


# ----- geometry ------------------------------------------------------------------------------------

def circles_of(items) -> np.ndarray:
    """Every circle of the items, [K, 3] (x, y, r)."""
    parts = [item.circles for item in items if len(item.circles)]
    return np.concatenate(parts) if parts else np.zeros((0, 3))


def segments_of(items) -> np.ndarray:
    """Every polygon edge of the items, [S, 4] (x0, y0, x1, y1)."""
    parts = [np.column_stack([poly, np.roll(poly, -1, axis=0)]) for item in items for poly in item.polygons]
    return np.concatenate(parts) if parts else np.zeros((0, 4))


def distance_to(items, xy) -> np.ndarray:
    """Distance from each point [N, 2] to the nearest item surface (0 inside an item; inf without items)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    best = np.full(len(xy), np.inf)
    circles = circles_of(items)
    if len(circles):
        d = np.hypot(xy[:, None, 0] - circles[None, :, 0], xy[:, None, 1] - circles[None, :, 1]) - circles[None, :, 2]
        best = np.minimum(best, np.maximum(d, 0.0).min(axis=1))
    for item in items:
        for poly in item.polygons:
            best = np.minimum(best, _polygon_distance(poly, xy))
    return best


def _polygon_distance(poly: np.ndarray, xy: np.ndarray) -> np.ndarray:
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("nkj,kj->nk", xy[:, None, :] - a[None], ab) / np.maximum((ab * ab).sum(axis=1), 1e-18), 0, 1)
    nearest = a[None] + t[..., None] * ab[None]
    edge = np.hypot(*(xy[:, None, :] - nearest).transpose(2, 0, 1)).min(axis=1)
    # Inside a convex polygon: on the same side of every edge.
    cross = ab[None, :, 0] * (xy[:, None, 1] - a[None, :, 1]) - ab[None, :, 1] * (xy[:, None, 0] - a[None, :, 0])
    inside = np.all(cross >= 0, axis=1) | np.all(cross <= 0, axis=1)
    return np.where(inside, 0.0, edge)


def rasterise(items, shape: tuple[int, int], resolution: float, origin: tuple[float, float]) -> np.ndarray:
    """Pixels (row 0 = lowest y) whose square overlaps an item: bodies kept out of them never touch it."""
    h, w = shape
    blocked = np.zeros(shape, dtype=bool)
    ox, oy = origin

    def window(x0, y0, x1, y1):
        c0, c1 = max(int(math.floor((x0 - ox) / resolution)), 0), min(int(math.floor((x1 - ox) / resolution)) + 1, w)
        r0, r1 = max(int(math.floor((y0 - oy) / resolution)), 0), min(int(math.floor((y1 - oy) / resolution)) + 1, h)
        if c0 >= c1 or r0 >= r1:
            return None
        cols, rows = np.arange(c0, c1), np.arange(r0, r1)
        return slice(r0, r1), slice(c0, c1), ox + cols * resolution, oy + rows * resolution  # lower-left corners

    for cx, cy, r in circles_of(items):
        win = window(cx - r, cy - r, cx + r, cy + r)
        if win is None:
            continue
        rows, cols, px, py = win
        # Nearest point of each pixel square to the centre.
        nx = np.clip(cx, px, px + resolution)
        ny = np.clip(cy, py, py + resolution)
        blocked[rows, cols] |= (nx[None, :] - cx) ** 2 + (ny[:, None] - cy) ** 2 < r * r
    half = resolution / 2
    for item in items:
        for poly in item.polygons:
            win = window(*poly.min(axis=0), *poly.max(axis=0))
            if win is None:
                continue
            rows, cols, px, py = win
            centres_x, centres_y = np.meshgrid(px + half, py + half)
            blocked[rows, cols] |= _square_meets_polygon(centres_x, centres_y, half, poly)
    return blocked


def _square_meets_polygon(cx: np.ndarray, cy: np.ndarray, half: float, poly: np.ndarray) -> np.ndarray:
    """Separating axis test of axis-aligned squares (centres cx, cy, half side) against a convex polygon."""
    edges = np.roll(poly, -1, axis=0) - poly
    axes = np.vstack([[1.0, 0.0], [0.0, 1.0], np.column_stack([-edges[:, 1], edges[:, 0]])])
    meets = np.ones(cx.shape, dtype=bool)
    for ax, ay in axes:
        norm = math.hypot(ax, ay)
        if norm < 1e-12:
            continue
        ax, ay = ax / norm, ay / norm
        proj = poly @ np.array([ax, ay])
        centre = cx * ax + cy * ay
        reach = half * (abs(ax) + abs(ay))
        meets &= (centre + reach > proj.min()) & (centre - reach < proj.max())
    return meets
