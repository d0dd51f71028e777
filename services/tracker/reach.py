"""Where a person could have walked to: geodesic distance on the map from where they were last seen.

A coarse graph of the map (cells of `partner_reach_cell`, 8-connected, no corner cutting) whose
cells are passable when their centre's clearance is at least half a cell: then a wall of any
thickness blocks at least one of two neighbouring centres, so no path leaks through a wall,
and doorways wider than about two cells stay open. Distances are Dijkstra's from the cell of
the point last seen, computed to a limit that doubles as the time out of sight grows (a
person lost for a minute needs the field to 90 m, not the whole campus at once)::

    reach = Reachability(grid, cell=0.25)
    reach.start((12.0, 4.0))                  # the partner was last seen here
    d = reach.distance(points_xy, limit=90.0)  # [N] metres along the map (inf: farther or unreachable)
"""

from __future__ import annotations

import math

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

FIRST_LIMIT_M = 30.0


class Reachability:
    def __init__(self, grid, cell: float):
        self.cell = cell
        x0, y0, x1, y1 = grid.bounds
        self.corner = np.array([x0, y0], dtype=np.float64)
        nx, ny = max(1, int((x1 - x0) / cell)), max(1, int((y1 - y0) / cell))
        self.shape = (ny, nx)
        iy, ix = np.mgrid[0:ny, 0:nx]
        centres = np.stack([x0 + (ix + 0.5) * cell, y0 + (iy + 0.5) * cell], axis=-1).reshape(-1, 2)
        py, px = grid.world_to_pixel(centres)
        h, w = grid.shape
        inside = (py >= 0) & (py < h) & (px >= 0) & (px < w)
        clearance = np.zeros(len(centres), dtype=np.float32)
        clearance[inside] = grid.clearance[py[inside], px[inside]]
        ok = (clearance >= 0.5 * cell).reshape(ny, nx)
        self.node_of = np.full((ny, nx), -1, dtype=np.int64)
        self.node_of[ok] = np.arange(int(ok.sum()))
        rows, cols, weights = [], [], []
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            a, b = self._pairs(dy, dx, dy, dx)
            both = (a >= 0) & (b >= 0)
            if dy and dx:  # a diagonal step must not cut a corner
                via_y, _ = self._pairs(dy, dx, dy, 0, second=True)
                via_x, _ = self._pairs(dy, dx, 0, dx, second=True)
                both &= (via_y >= 0) & (via_x >= 0)
            rows.append(a[both])
            cols.append(b[both])
            weights.append(np.full(int(both.sum()), math.hypot(dx, dy) * cell))
        n = int(ok.sum())
        r, c, wt = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
        self.graph = sparse.csr_matrix((np.concatenate([wt, wt]), (np.concatenate([r, c]), np.concatenate([c, r]))),
                                       shape=(n, n))
        self.source = -1
        self.field = np.zeros(0)
        self.limit = 0.0

    def _pairs(self, dy: int, dx: int, sy: int, sx: int, second: bool = False):
        """Node ids of the cells whose (dy, dx) neighbour exists, and of the cells shifted by (sy, sx) from them."""
        ny, nx = self.shape
        rows = slice(max(0, -dy), ny - max(0, dy))
        cols = slice(max(0, -dx), nx - max(0, dx))
        shifted = self.node_of[rows.start + sy:rows.stop + sy, cols.start + sx:cols.stop + sx]
        return (shifted, None) if second else (self.node_of[rows, cols], shifted)

    def node_at(self, xy) -> int:
        """The passable cell at xy, or the nearest within one cell (-1: none)."""
        ix, iy = np.floor((np.asarray(xy, dtype=np.float64) - self.corner) / self.cell).astype(int)
        ny, nx = self.shape
        best, best_d = -1, math.inf
        for jy in range(max(0, iy - 1), min(ny, iy + 2)):
            for jx in range(max(0, ix - 1), min(nx, ix + 2)):
                node = self.node_of[jy, jx]
                d = (jy - iy) ** 2 + (jx - ix) ** 2
                if node >= 0 and d < best_d:
                    best, best_d = int(node), d
        return best

    def start(self, xy) -> bool:
        """Distances from xy from now on; False if xy is on no passable cell (then every distance is inf)."""
        self.source = self.node_at(xy)
        self.field, self.limit = np.zeros(0), 0.0
        return self.source >= 0

    def distance(self, xy: np.ndarray, limit: float) -> np.ndarray:
        """Geodesic metres from the start to each point [N] (inf beyond ``limit`` or unreachable)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if self.source < 0:
            return np.full(len(xy), np.inf)
        if limit > self.limit:
            self.limit = max(limit, 2.0 * self.limit, FIRST_LIMIT_M)
            self.field = csgraph.dijkstra(self.graph, indices=self.source, limit=self.limit)
        out = np.full(len(xy), np.inf)
        for i, p in enumerate(xy):  # few candidates per scan
            node = self.node_at(p)
            if node >= 0:
                out[i] = self.field[node]
        out[out > limit] = np.inf
        return out
