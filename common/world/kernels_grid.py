"""Numba kernels for exact line-of-sight on an occupancy grid.

These are the hot loops behind ``OccupancyGrid.line_of_sight_many`` and the
observability graph of ``SearchGrid.obs``. They work in *pixel units*: a point
(x, y) lies in pixel (row ``floor(y)``, column ``floor(x)``), and row 0 is the
lowest y, exactly like ``OccupancyGrid.free``. ``maps.OccupancyGrid.line_of_sight``
is the pure NumPy reference with the same semantics; tests compare the two.

Semantics: a segment is clear iff every pixel it passes through is free. The
walk is Amanatides & Woo's grid traversal (exact, not sampled). Where the
segment passes exactly through a pixel corner it touches all four pixels there,
so both side pixels are tested too: a diagonal "staircase" wall of pixels that
only meet at corners therefore blocks sight. Pixels outside the grid are blocked.

Usage::

    from common.world.kernels_grid import segments_clear
    clear = segments_clear(grid.free, starts_px, ends_px)   # float64 [N, 2] each, (x, y) in pixels
"""

import math

import numpy as np
from numba import njit

# Two crossing parameters closer than this (segment length = 1) count as one
# corner crossing; far below any geometric meaning at map scales.
CORNER_TOLERANCE = 1e-9


@njit(cache=True, inline="always")
def _free_at(free, iy, ix):
    return 0 <= iy < free.shape[0] and 0 <= ix < free.shape[1] and free[iy, ix]


@njit(cache=True, inline="always")
def _crossing_parameter(boundary, start, delta):
    # Parameter t in [0, 1] at which start + t * delta reaches the boundary;
    # computed afresh (not accumulated) so the corner test is not eroded by rounding.
    if delta == 0.0:
        return math.inf
    return (boundary - start) / delta


@njit(cache=True)
def segment_clear(free, x0, y0, x1, y1):
    """True iff no blocked pixel lies on the segment (x0, y0) -> (x1, y1), in pixel units."""
    ix = int(math.floor(x0))
    iy = int(math.floor(y0))
    if not _free_at(free, iy, ix):
        return False
    dx = x1 - x0
    dy = y1 - y0
    step_x = 1 if dx > 0 else -1
    step_y = 1 if dy > 0 else -1
    remaining = abs(int(math.floor(x1)) - ix) + abs(int(math.floor(y1)) - iy)
    # Next integer boundary to cross along each axis.
    boundary_x = ix + 1 if dx > 0 else ix
    boundary_y = iy + 1 if dy > 0 else iy
    while remaining > 0:
        t_x = _crossing_parameter(boundary_x, x0, dx)
        t_y = _crossing_parameter(boundary_y, y0, dy)
        if abs(t_x - t_y) <= CORNER_TOLERANCE:
            if not _free_at(free, iy, ix + step_x) or not _free_at(free, iy + step_y, ix):
                return False
            ix += step_x
            iy += step_y
            boundary_x += step_x
            boundary_y += step_y
            remaining -= 2
        elif t_x < t_y:
            ix += step_x
            boundary_x += step_x
            remaining -= 1
        else:
            iy += step_y
            boundary_y += step_y
            remaining -= 1
        if not _free_at(free, iy, ix):
            return False
    return True


@njit(cache=True)
def segments_clear(free, starts, ends):
    """Vectorised ``segment_clear`` over matching rows of ``starts`` and ``ends`` ([N, 2], pixel units)."""
    n = starts.shape[0]
    out = np.empty(n, dtype=np.bool_)
    for k in range(n):
        out[k] = segment_clear(free, starts[k, 0], starts[k, 1], ends[k, 0], ends[k, 1])
    return out


@njit(cache=True)
def point_pairs_clear(free, points, src, dst):
    """``segment_clear(points[src[k]], points[dst[k]])`` for every k, without materialising the segments."""
    n = src.shape[0]
    out = np.empty(n, dtype=np.bool_)
    for k in range(n):
        a = src[k]
        b = dst[k]
        out[k] = segment_clear(free, points[a, 0], points[a, 1], points[b, 0], points[b, 1])
    return out
