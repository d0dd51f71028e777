"""Per-segment geometric features of a laser scan for the learned leg detector (numba).

A segment is a run of consecutive returns (`services.tracker.detection` cuts the scan into them).
Each segment gets the features of leg_tracker (Leigh et al., ICRA 2015, after Arras et al. 2007),
with two changes so that one model serves lasers of other angular resolutions: the point count
is divided by the beams a leg would span at that range (`count_ratio`), and the edges are
described by how far the neighbouring beams reach behind them (`edge_gap_*`)::

    features, geometry = features_of(x, y, r, beams, starts, ranges, valid, angle_increment, (laser_x, laser_y))

x, y, r: the kept returns (in any fixed frame, laser position laser_x, laser_y in it), in beam
order; beams: their beam indices into ``ranges`` / ``valid`` (the whole scan, for the edges);
starts: the first return of each segment (the last one ends where the next starts).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

FEATURES = (
    "count_ratio",          # returns / the beams a 0.12 m wide leg spans at this range
    "width",                # first to last return [m]
    "thickness",            # extent across the principal axis [m]
    "linearity",            # RMS distance to the best line [m]
    "circularity",          # RMS distance to the fitted circle [m]
    "radius",               # Kåsa fitted-circle radius [m], capped
    "boundary_length",      # sum of the gaps between consecutive returns [m]
    "boundary_regularity",  # standard deviation of those gaps [m]
    "mean_curvature",       # mean Menger curvature of consecutive triples [1/m], capped
    "mean_angle_change",    # mean turn between consecutive gaps [rad]
    "convexity",            # mean distance of the returns in front of the chord, towards the laser [m]
    "spread",               # RMS distance to the centroid [m]
    "edge_gap_near",        # the smaller of the two edges' gaps to the neighbouring beam's return [m]
    "edge_gap_far",         # the larger one (no return behind an edge: GAP_CAP)
)
N_FEATURES = len(FEATURES)

LEG_DIAMETER_M = 0.12  # for the beams a leg spans at a range
RADIUS_CAP_M = 2.0  # a straight segment's circle is "large", not infinite
CURVATURE_CAP = 100.0  # 1/m: three returns 2 cm apart in a sharp corner
GAP_CAP_M = 2.0  # a neighbour this far behind (or no return) is open background


@njit(cache=True)
def _edge_gap(edge_range, neighbour, ranges, valid):
    """How far the neighbouring beam's return lies behind the edge (negative: in front of it)."""
    if neighbour < 0 or neighbour >= ranges.shape[0] or not valid[neighbour]:
        return GAP_CAP_M
    gap = ranges[neighbour] - edge_range
    return min(max(gap, -GAP_CAP_M), GAP_CAP_M)


@njit(cache=True)
def segment_features(x, y, r, beams, starts, ranges, valid, angle_increment, laser_x, laser_y, out, geometry):
    """Fill out[S, N_FEATURES] with the features of the S segments (see FEATURES for the order) and
    geometry[S, 4] with their centroid x, y, return count and mean range."""
    n_all = x.shape[0]
    n_seg = starts.shape[0]
    inc = abs(angle_increment)
    for s in range(n_seg):
        a = starts[s]
        b = starts[s + 1] if s + 1 < n_seg else n_all  # one past the last return
        n = b - a
        mx = 0.0
        my = 0.0
        mr = 0.0
        for i in range(a, b):
            mx += x[i]
            my += y[i]
            mr += r[i]
        mx /= n
        my /= n
        mr /= n
        # Centred second moments (well conditioned far from the frame's origin).
        suu = 0.0
        svv = 0.0
        suv = 0.0
        suz = 0.0
        svz = 0.0
        sz = 0.0
        for i in range(a, b):
            u = x[i] - mx
            v = y[i] - my
            z = u * u + v * v
            suu += u * u
            svv += v * v
            suv += u * v
            suz += u * z
            svz += v * z
            sz += z
        suu /= n
        svv /= n
        suv /= n
        suz /= n
        svz /= n
        sz /= n
        half_trace = 0.5 * (suu + svv)
        disc = math.sqrt(max(0.25 * (suu - svv) ** 2 + suv * suv, 0.0))
        linearity = math.sqrt(max(half_trace - disc, 0.0))
        # Principal axis (largest eigenvector) for the thickness across it.
        if disc > 1e-15:
            ex = suv
            ey = (half_trace + disc) - suu
            if abs(ex) + abs(ey) < 1e-15:
                ex = 1.0
                ey = 0.0
        else:
            ex = 1.0
            ey = 0.0
        norm = math.hypot(ex, ey)
        ex /= norm
        ey /= norm
        lo = math.inf
        hi = -math.inf
        for i in range(a, b):
            across = -(x[i] - mx) * ey + (y[i] - my) * ex
            lo = min(lo, across)
            hi = max(hi, across)
        thickness = hi - lo
        width = math.hypot(x[b - 1] - x[a], y[b - 1] - y[a])
        # Kåsa circle fit in centred coordinates: u² + v² = 2 cu u + 2 cv v + c.
        radius = RADIUS_CAP_M
        circularity = 0.0
        det = suu * svv - suv * suv
        if n >= 3 and det > 1e-18:
            cu = 0.5 * (suz * svv - svz * suv) / det
            cv = 0.5 * (svz * suu - suz * suv) / det
            rad2 = cu * cu + cv * cv + sz
            if rad2 > 0.0:
                radius = min(math.sqrt(rad2), RADIUS_CAP_M)
                residual = 0.0
                for i in range(a, b):
                    d = math.hypot(x[i] - mx - cu, y[i] - my - cv) - math.sqrt(rad2)
                    residual += d * d
                circularity = math.sqrt(residual / n)
        # Boundary: the gaps between consecutive returns and the turns between them.
        length = 0.0
        length2 = 0.0
        for i in range(a, b - 1):
            g = math.hypot(x[i + 1] - x[i], y[i + 1] - y[i])
            length += g
            length2 += g * g
        regularity = 0.0
        if n >= 2:
            mean_gap = length / (n - 1)
            regularity = math.sqrt(max(length2 / (n - 1) - mean_gap * mean_gap, 0.0))
        curvature = 0.0
        turn = 0.0
        if n >= 3:
            for i in range(a, b - 2):
                ax = x[i + 1] - x[i]
                ay = y[i + 1] - y[i]
                bx = x[i + 2] - x[i + 1]
                by = y[i + 2] - y[i + 1]
                la = math.hypot(ax, ay)
                lb = math.hypot(bx, by)
                lc = math.hypot(x[i + 2] - x[i], y[i + 2] - y[i])
                cross = ax * by - ay * bx
                if la * lb * lc > 1e-12:
                    curvature += min(2.0 * abs(cross) / (la * lb * lc), CURVATURE_CAP)
                if la > 1e-12 and lb > 1e-12:
                    turn += abs(math.atan2(cross, ax * bx + ay * by))
            curvature /= n - 2
            turn /= n - 2
        # Convexity: mean height of the returns over the chord, positive towards the laser.
        convexity = 0.0
        if n >= 3 and width > 1e-9:
            nx = -(y[b - 1] - y[a]) / width
            ny = (x[b - 1] - x[a]) / width
            if nx * (laser_x - x[a]) + ny * (laser_y - y[a]) < 0.0:
                nx = -nx
                ny = -ny
            for i in range(a, b):
                convexity += (x[i] - x[a]) * nx + (y[i] - y[a]) * ny
            convexity /= n
        expected = LEG_DIAMETER_M / max(mr * inc, 1e-9)
        g1 = _edge_gap(r[a], beams[a] - 1, ranges, valid)
        g2 = _edge_gap(r[b - 1], beams[b - 1] + 1, ranges, valid)
        out[s, 0] = n / max(expected, 1.0)
        out[s, 1] = width
        out[s, 2] = thickness
        out[s, 3] = linearity
        out[s, 4] = circularity
        out[s, 5] = radius
        out[s, 6] = length
        out[s, 7] = regularity
        out[s, 8] = curvature
        out[s, 9] = turn
        out[s, 10] = convexity
        out[s, 11] = math.sqrt(max(sz, 0.0))
        out[s, 12] = min(g1, g2)
        out[s, 13] = max(g1, g2)
        geometry[s, 0] = mx
        geometry[s, 1] = my
        geometry[s, 2] = n
        geometry[s, 3] = mr


def features_of(x, y, r, beams, starts, ranges, valid, angle_increment, laser_xy) -> tuple[np.ndarray, np.ndarray]:
    """The [S, N_FEATURES] feature matrix of the segments and their [S, 4] centroid x, y, count, mean range."""
    out = np.empty((len(starts), N_FEATURES))
    geometry = np.empty((len(starts), 4))
    if len(starts):
        segment_features(np.ascontiguousarray(x, dtype=np.float64), np.ascontiguousarray(y, dtype=np.float64),
                         np.ascontiguousarray(r, dtype=np.float64), np.ascontiguousarray(beams, dtype=np.int64),
                         np.ascontiguousarray(starts, dtype=np.int64), np.ascontiguousarray(ranges, dtype=np.float64),
                         np.ascontiguousarray(valid), float(angle_increment), float(laser_xy[0]), float(laser_xy[1]), out,
                         geometry)
    return out, geometry
