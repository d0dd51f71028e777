"""Plane geometry of the places in messages (`common.contract.messages.Shape`): polygons, vectorised with numpy.

    inside = polygon_contains(points, xy)      # bool [...] for points xy [..., 2]
    polygon_area(points)                       # m², shoelace formula
    first_self_crossing(points)                # (i, j) of two crossing edges, or None
"""

from __future__ import annotations

import numpy as np


def polygon_contains(points: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon test of the points ``xy`` [..., 2] against the closed outline ``points`` [k, 2]."""
    px, py = points[:, 0], points[:, 1]
    x, y = xy[..., 0, None], xy[..., 1, None]
    qx, qy = np.roll(px, -1), np.roll(py, -1)
    crosses = ((py > y) != (qy > y)) & (x < (qx - px) * (y - py) / np.where(qy == py, 1e-300, qy - py) + px)
    return np.count_nonzero(crosses, axis=-1) % 2 == 1


def polygon_area(points: np.ndarray) -> float:
    """Enclosed area [m²] of the closed outline (shoelace formula)."""
    x, y = points[:, 0], points[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def first_self_crossing(points: np.ndarray) -> tuple[int, int] | None:
    """The first two edges of the closed outline that cross (edge i runs from corner i to i + 1), or None.

    Edges that share a corner never count; a person's outline has at most 64 corners, so the pairs are
    checked directly.
    """
    n = len(points)
    a, b = points, np.roll(points, -1, axis=0)

    def side(p, q, r) -> float:
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])

    for i in range(n):
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue  # neighbours through the closing corner
            if side(a[j], b[j], a[i]) * side(a[j], b[j], b[i]) < 0 and side(a[i], b[i], a[j]) * side(a[i], b[i], b[j]) < 0:
                return i, j
    return None
