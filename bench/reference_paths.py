"""The yardstick for planned paths: the grid shortest path over the pixels the robot fits in, shortened.

Independent of the planner's code (scipy's Dijkstra on the 8-connected pixel graph, diagonals
without corner cutting), then a greedy line-of-sight shortcut: from each kept point, the furthest
later point of the grid path that a straight segment reaches keeping the clearance (less one pixel:
the raster's own tolerance). The benchmark and the tests measure S-RRT* against it::

    ref = GridReference(grid, r_safe=0.35)
    dist = ref.distances_from(start)          # [H, W] metres along the grid (inf: unreachable)
    pixels = ref.pixel_path(start, goal)      # [K, 2] pixel centres of the grid shortest path
    ref.shortened_length(start, goal)         # metres, after the line-of-sight shortcut
"""

from __future__ import annotations

import math

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from common.world.maps import OccupancyGrid
from services.planner import kernels


class GridReference:
    def __init__(self, grid: OccupancyGrid, r_safe: float):
        self.grid = grid
        self.r_safe = float(r_safe)
        self.ok = np.asarray(grid.clearance) >= r_safe
        h, w = self.ok.shape
        self.idx = np.arange(h * w).reshape(h, w)
        rows, cols, weights = [], [], []
        ys, xs = np.nonzero(self.ok)
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            ty, tx = ys + dy, xs + dx
            inside = (ty < h) & (tx >= 0) & (tx < w)
            both = inside.copy()
            both[inside] = self.ok[ty[inside], tx[inside]]
            if dy and dx:  # no corner cutting: both cells beside a diagonal step must fit the robot too
                both[both] &= self.ok[ys[both], tx[both]] & self.ok[ty[both], xs[both]]
            rows.append(self.idx[ys[both], xs[both]])
            cols.append(self.idx[ty[both], tx[both]])
            weights.append(np.full(int(both.sum()), math.hypot(dx, dy) * grid.resolution))
        self.graph = sparse.coo_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
                                       shape=(h * w, h * w)).tocsr()
        self._last: tuple[int, np.ndarray, np.ndarray] | None = None
        self.clear32 = np.ascontiguousarray(grid.clearance, dtype=np.float32)

    def _pixel(self, xy) -> int:
        iy, ix = self.grid.world_to_pixel(np.asarray(xy, dtype=float))
        return int(self.idx[iy, ix])

    def _run(self, start) -> tuple[np.ndarray, np.ndarray]:
        source = self._pixel(start)
        if self._last is None or self._last[0] != source:
            dist, pred = csgraph.dijkstra(self.graph, directed=False, indices=source, return_predecessors=True)
            self._last = (source, dist, pred)
        return self._last[1], self._last[2]

    def distances_from(self, start) -> np.ndarray:
        return self._run(start)[0].reshape(self.ok.shape)

    def pixel_path(self, start, goal) -> np.ndarray | None:
        """Pixel centres from the start to the goal (the exact points at both ends), None if unreachable."""
        dist, pred = self._run(start)
        target = self._pixel(goal)
        if not math.isfinite(dist[target]):
            return None
        chain = [target]
        while pred[chain[-1]] >= 0:
            chain.append(int(pred[chain[-1]]))
        pts = self.grid.pixel_center(*np.divmod(np.array(chain[::-1]), self.ok.shape[1]))
        pts[0], pts[-1] = start, goal
        return pts

    def shortened(self, pixels: np.ndarray) -> np.ndarray:
        ox, oy = self.grid.origin
        res = self.grid.resolution
        short, i = [pixels[0]], 0
        while i < len(pixels) - 1:
            j = len(pixels) - 1
            while j > i + 1 and not kernels.segment_free(self.clear32, ox, oy, res, *pixels[i], *pixels[j], self.r_safe - res):
                j -= 1
            short.append(pixels[j])
            i = j
        return np.array(short)

    def shortened_length(self, start, goal) -> float:
        pixels = self.pixel_path(start, goal)
        if pixels is None:
            return math.inf
        short = self.shortened(pixels)
        return float(np.sum(np.linalg.norm(np.diff(short, axis=0), axis=1)))
