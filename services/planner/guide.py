"""Where S-RRT* samples: the free space the robot fits in, and the routes to its go-to roots.

Uniform samples over the map find rooms and doors only by luck: in a building most of them land in
rooms the path never enters, and a door's opening is a sliver of the free space. So when a plan has
go-to roots, the samples follow the route from the robot to each of them: the geodesic shortest
path over a coarse copy of the free space (``guide_cell`` cells, a cell passable when any of its
pixels admits the robot), through each cell's point with the most clearance (on a door's axis in
a door). `SRRTStar` offers the route's waypoints first (``waypoints``: each a steer step from the
last, so the robot's tree follows the route through every door), then ``guide_fraction`` of the
samples near the route and the rest uniform. The route only says where to look; the trees, their
costs (all the sources) and every collision check are S-RRT*'s own, so a person or an avoid zone
across the route is still avoided (the uniform share of the samples finds the way around).

A route comes from the go-to's cost-to-go field (Dijkstra, 8-connected, no corner cutting), which
depends only on the map and the go-to, so it is built once per go-to and kept (``RouteGuide``)::

    guide = RouteGuide(grid, r_safe=0.4, cell=0.3)
    route = guide.route(robot_xy, goal_xy)        # [K, 2] points from the robot to the goal, or None
    guide.field(goal_xy)                          # the cost-to-go [m] on the coarse cells (inf: unreachable)
    guide.waypoints(route, clear, 0.4, 1.9)       # the route shortened, in pieces of at most 1.9 m

The kernels are numba; ``geodesic.py_func`` is the same code interpreted (the tests compare both
with scipy's Dijkstra).
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np
from numba import njit

from common.world.maps import OccupancyGrid
from services.planner import kernels

# Cost-to-go fields kept per planner (one per go-to place; a go-to lives for minutes).
FIELD_CACHE_SIZE = 8
# A start off the passable cells (the robot grazing a wall) looks this many cells around for one.
START_SEARCH_CELLS = 4
# A local search between two route points that do not see each other spans their box plus this many cells.
LOCAL_WAY_PAD_CELLS = 3
SQRT2 = math.sqrt(2.0)


@njit(cache=True)
def _heap_push(keys, vals, size, key, val):
    i = size
    keys[i] = key
    vals[i] = val
    while i > 0:
        up = (i - 1) // 2
        if keys[up] <= keys[i]:
            break
        keys[up], keys[i] = keys[i], keys[up]
        vals[up], vals[i] = vals[i], vals[up]
        i = up
    return size + 1


@njit(cache=True)
def _heap_pop(keys, vals, size):
    key, val = keys[0], vals[0]
    size -= 1
    keys[0], vals[0] = keys[size], vals[size]
    i = 0
    while True:
        left = 2 * i + 1
        if left >= size:
            break
        child = left
        if left + 1 < size and keys[left + 1] < keys[left]:
            child = left + 1
        if keys[i] <= keys[child]:
            break
        keys[child], keys[i] = keys[i], keys[child]
        vals[child], vals[i] = vals[i], vals[child]
        i = child
    return key, val, size


@njit(cache=True)
def geodesic(passable, goal_iy, goal_ix):
    """Length (in cells) of the shortest 8-connected path from every cell to the goal over passable cells.

    inf where unreachable. A diagonal step needs both cells beside it passable (no corner cutting).
    """
    h, w = passable.shape
    dist = np.full((h, w), np.inf)
    if not passable[goal_iy, goal_ix]:
        return dist
    capacity = 4 * h * w + 16
    keys = np.empty(capacity)
    vals = np.empty(capacity, dtype=np.int64)
    dist[goal_iy, goal_ix] = 0.0
    size = _heap_push(keys, vals, 0, 0.0, goal_iy * w + goal_ix)
    while size > 0:
        d, idx, size = _heap_pop(keys, vals, size)
        iy, ix = idx // w, idx % w
        if d > dist[iy, ix]:
            continue
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                if dy == 0 and dx == 0:
                    continue
                ny, nx = iy + dy, ix + dx
                if ny < 0 or nx < 0 or ny >= h or nx >= w or not passable[ny, nx]:
                    continue
                step = 1.0
                if dy != 0 and dx != 0:
                    if not (passable[iy, nx] and passable[ny, ix]):
                        continue
                    step = SQRT2
                nd = d + step
                if nd < dist[ny, nx]:
                    dist[ny, nx] = nd
                    if size >= capacity:  # lazy deletion can outgrow the estimate: grow the heap
                        keys = np.concatenate((keys, np.empty(capacity)))
                        vals = np.concatenate((vals, np.empty(capacity, dtype=np.int64)))
                        capacity *= 2
                    size = _heap_push(keys, vals, size, nd, ny * w + nx)
    return dist


@njit(cache=True)
def descend(dist, passable, unit, iy, ix):
    """Cells [K, 2] (iy, ix) from (iy, ix) to the goal: each step to the neighbour the field was reached from.

    ``unit`` is a cell's side in the field's unit. The allowed steps are geodesic's (no corner
    cutting), so the cells are a shortest path.
    """
    h, w = dist.shape
    out = np.empty((h * w, 2), dtype=np.int64)
    k = 0
    out[k, 0], out[k, 1] = iy, ix
    k += 1
    while dist[iy, ix] > 0.0 and k < h * w:
        best = dist[iy, ix]
        by, bx = -1, -1
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                ny, nx = iy + dy, ix + dx
                if (dy == 0 and dx == 0) or ny < 0 or nx < 0 or ny >= h or nx >= w or not passable[ny, nx]:
                    continue
                step = unit
                if dy != 0 and dx != 0:
                    if not (passable[iy, nx] and passable[ny, ix]):
                        continue
                    step = SQRT2 * unit
                if dist[ny, nx] + step < best + 1e-9 * unit and dist[ny, nx] < dist[iy, ix]:
                    best = dist[ny, nx] + step
                    by, bx = ny, nx
        if by < 0:
            break
        iy, ix = by, bx
        out[k, 0], out[k, 1] = iy, ix
        k += 1
    return out[:k].copy()


class RouteGuide:
    """Coarse free space of one map for one clearance, with the cost-to-go fields of its go-to places."""

    def __init__(self, grid: OccupancyGrid, r_safe: float, cell: float):
        self.grid = grid
        self.factor = max(1, int(round(cell / grid.resolution)))
        self.cell = self.factor * grid.resolution
        fits = np.asarray(grid.clearance) >= r_safe
        h, w = fits.shape
        f = self.factor
        padded = np.zeros((math.ceil(h / f) * f, math.ceil(w / f) * f), dtype=bool)
        padded[:h, :w] = fits
        blocks = padded.reshape(padded.shape[0] // f, f, padded.shape[1] // f, f)
        self.passable = np.ascontiguousarray(blocks.any(axis=(1, 3)))
        # Each cell's point with the most clearance: on a door's axis when the cell holds a door.
        clear = np.zeros(padded.shape, dtype=np.float32)
        clear[:h, :w] = grid.clearance
        best = clear.reshape(blocks.shape).transpose(0, 2, 1, 3).reshape(blocks.shape[0], blocks.shape[2], f * f).argmax(axis=2)
        cy, cx = np.mgrid[0:blocks.shape[0], 0:blocks.shape[2]]
        self.best_xy = grid.pixel_center(cy * f + best // f, cx * f + best % f)
        self._fields: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()

    def cell_of(self, xy) -> tuple[int, int]:
        ox, oy = self.grid.origin
        return int(math.floor((xy[1] - oy) / self.cell)), int(math.floor((xy[0] - ox) / self.cell))

    def _passable_near(self, iy: int, ix: int, dist: np.ndarray | None = None) -> tuple[int, int] | None:
        h, w = self.passable.shape
        best, best_d = None, math.inf
        for dy in range(-START_SEARCH_CELLS, START_SEARCH_CELLS + 1):
            for dx in range(-START_SEARCH_CELLS, START_SEARCH_CELLS + 1):
                y, x = iy + dy, ix + dx
                if 0 <= y < h and 0 <= x < w and self.passable[y, x] and (dist is None or math.isfinite(dist[y, x])):
                    if dy * dy + dx * dx < best_d:
                        best, best_d = (y, x), dy * dy + dx * dx
        return best

    def field(self, goal_xy) -> np.ndarray | None:
        """The cost-to-go [m] to the goal on the coarse cells (built once per goal cell), None off the map."""
        cell = self._passable_near(*self.cell_of(goal_xy))
        if cell is None:
            return None
        if cell in self._fields:
            self._fields.move_to_end(cell)
            return self._fields[cell]
        dist = geodesic(self.passable, cell[0], cell[1]) * self.cell
        self._fields[cell] = dist
        while len(self._fields) > FIELD_CACHE_SIZE:
            self._fields.popitem(last=False)
        return dist

    def route(self, start_xy, goal_xy) -> np.ndarray | None:
        """Points [K, 2] from the start to the goal down its field (each cell's point with most clearance)."""
        dist = self.field(goal_xy)
        if dist is None:
            return None
        start = self._passable_near(*self.cell_of(start_xy), dist)
        if start is None:
            return None
        cells = descend(dist, self.passable, self.cell, start[0], start[1])
        points = self.best_xy[cells[:, 0], cells[:, 1]]
        points[0], points[-1] = start_xy, goal_xy
        return points

    def waypoints(self, route: np.ndarray, clear: np.ndarray, limit: float, step: float) -> np.ndarray:
        """The route shortened where straight lines keep ``limit`` of clearance, then cut into steps.

        Offered first to the trees, one after the other, these grow the robot's tree along the
        route (each within a steer step of the last). Where two neighbouring route points do not
        see each other (a tight turn through a door: the coarse cells' best points cut the jamb),
        the pixels between them are searched for a way (`local_way`); without one the stretch stays.
        """
        free = lambda a, b: kernels.segment_free(clear, *self.grid.origin, self.grid.resolution, *a, *b, limit)  # noqa: E731
        corners = _shortened(route, free)
        kept = [corners[0]]
        for a, b in zip(corners[:-1], corners[1:]):
            way = None if free(a, b) else self.local_way(a, b, clear, limit)
            kept.extend(_shortened(way, free)[1:] if way is not None else [b])
        corners = np.array(kept)
        out = [corners[:1]]
        for a, b in zip(corners[:-1], corners[1:]):
            pieces = max(1, math.ceil(np.linalg.norm(b - a) / step))
            out.append(a + (b - a) * (np.arange(1, pieces + 1) / pieces)[:, None])
        return np.concatenate(out)[1:]

    def local_way(self, a, b, clear: np.ndarray, limit: float) -> np.ndarray | None:
        """Pixel centres from a to b over the pixels with clearance >= limit near both (None: none there)."""
        grid = self.grid
        pad = LOCAL_WAY_PAD_CELLS * self.factor
        (ay, ax), (by, bx) = (grid.world_to_pixel(np.asarray(p, dtype=float)) for p in (a, b))
        y0, x0 = max(min(ay, by) - pad, 0), max(min(ax, bx) - pad, 0)
        y1, x1 = min(max(ay, by) + pad + 1, clear.shape[0]), min(max(ax, bx) + pad + 1, clear.shape[1])
        fits = np.ascontiguousarray(clear[y0:y1, x0:x1] >= limit)
        if not (0 <= ay - y0 < fits.shape[0] and 0 <= ax - x0 < fits.shape[1] and 0 <= by - y0 < fits.shape[0]
                and 0 <= bx - x0 < fits.shape[1]) or not (fits[ay - y0, ax - x0] and fits[by - y0, bx - x0]):
            return None
        dist = geodesic(fits, by - y0, bx - x0)
        if not math.isfinite(dist[ay - y0, ax - x0]):
            return None
        cells = descend(dist, fits, 1.0, ay - y0, ax - x0)
        way = grid.pixel_center(cells[:, 0] + y0, cells[:, 1] + x0)
        way[0], way[-1] = a, b
        return way


def _shortened(points: np.ndarray, free) -> np.ndarray:
    """Greedy line-of-sight shortcut: from each kept point, on to the furthest next point it sees."""
    kept = [0]
    while kept[-1] < len(points) - 1:
        i, j = kept[-1], kept[-1] + 1
        while j + 1 < len(points) and free(points[i], points[j + 1]):
            j += 1
        kept.append(j)
    return points[kept]
