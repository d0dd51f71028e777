"""Half-planes over a map's bounds: the straight splits of an area that proposals are made of.

    part = clip_half_plane(box(grid.bounds, grid.resolution / 2), n, offset)   # on the map, where n·p >= offset
"""

from __future__ import annotations

import numpy as np


def box(bounds, inset: float = 0.0) -> np.ndarray:
    """The corners [4, 2] of bounds (x0, y0, x1, y1) moved ``inset`` inwards, counter-clockwise.

    A map's upper bounds are outside it (`OccupancyGrid.in_bounds` counts pixels from the lower-left
    one), so a part meant to lie on the map is cut from the bounds inset by half a pixel.
    """
    x0, y0, x1, y1 = bounds
    x0, y0, x1, y1 = x0 + inset, y0 + inset, x1 - inset, y1 - inset
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def clip_half_plane(polygon: np.ndarray, n, offset: float) -> np.ndarray:
    """Sutherland–Hodgman: the part [k, 2] of a convex polygon where n·p >= offset (empty: shape (0, 2))."""
    n = np.asarray(n, dtype=float)
    out = []
    k = len(polygon)
    for i in range(k):
        p, q = polygon[i], polygon[(i + 1) % k]
        dp, dq = float(p @ n) - offset, float(q @ n) - offset
        if dp >= 0:
            out.append(p)
        if (dp >= 0) != (dq >= 0):
            out.append(p + (q - p) * (dp / (dp - dq)))
    return np.array(out, dtype=float).reshape(-1, 2)
