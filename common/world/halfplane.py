"""Half-planes over a map's bounds: the straight splits of an area that proposals are made of.

    part = clip_half_plane(box(grid.bounds), n, offset)     # the convex polygon where n·p >= offset
"""

from __future__ import annotations

import numpy as np


def box(bounds) -> np.ndarray:
    """The corners [4, 2] of bounds (x0, y0, x1, y1), counter-clockwise."""
    x0, y0, x1, y1 = bounds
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
