"""Plane geometry of the places in messages (`common.contract.messages.Shape`): polygons, vectorised with numpy.

    place_error("polygon", 0, 0, 0, points)    # '' for a place at all, else why not
    inside = polygon_contains(points, xy)      # bool [...] for points xy [..., 2]
    polygon_area(points)                       # m², shoelace formula
    first_self_crossing(points)                # (i, j) of two crossing edges, or None
"""

from __future__ import annotations

import math

import numpy as np

# A polygon needs three corners to enclose anything; more than 64 is not a place a person draws.
MIN_POLYGON_POINTS, MAX_POLYGON_POINTS = 3, 64
MAX_COORDINATE_M = 1e6  # no map is 1000 km across; beyond it products of coordinates overflow


def place_error(kind: str, x: float, y: float, r: float, points) -> str:
    """'' when this is a place at all (finite, within MAX_COORDINATE_M, r >= 0, 3 to 64 corners that do not cross),
    else why not."""
    if kind == "circle":
        if not all(math.isfinite(v) for v in (x, y, r)):
            return "the place has a coordinate that is not a number"
        if max(abs(x), abs(y), r) > MAX_COORDINATE_M:
            return f"the place lies more than {MAX_COORDINATE_M:g} m from the map's origin"
        if r < 0:
            return f"radius {r:.2f} m is negative"
        return ""
    if kind == "polygon":
        points = np.asarray(points, dtype=float)
        if points.ndim != 2 or points.shape[1] != 2 or not MIN_POLYGON_POINTS <= len(points) <= MAX_POLYGON_POINTS:
            return f"an area needs {MIN_POLYGON_POINTS} to {MAX_POLYGON_POINTS} points, got {len(points)}"
        if not np.all(np.isfinite(points)):
            return "the area has a coordinate that is not a number"
        if np.abs(points).max() > MAX_COORDINATE_M:
            return f"the area has a corner more than {MAX_COORDINATE_M:g} m from the map's origin"
        crossing = first_self_crossing(points)
        if crossing:
            return f"the area's outline crosses itself (edges {crossing[0]} and {crossing[1]}): draw its corners in order"
        return ""
    return f"unknown shape {kind!r}; use a circle or a polygon"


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
