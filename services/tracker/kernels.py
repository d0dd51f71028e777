"""Numba kernels of the tracker's per-scan segmentation (`detection.segment_scan`), 40 times a second.

The NumPy pipeline they replace made some thirty small-array calls per scan, each costing more in
dispatch than in arithmetic on ~1000 returns. Every kernel does the same IEEE operations in the
same order as that definition (no fastmath, no reassociation), so its results are bit for bit the
same (tests/test_tracker_detection.py compares them with the NumPy expressions). The beam
directions' cos and sin stay in NumPy: its SIMD versions need not round as libm does::

    ranges, valid, beams = scan_returns(scan.ranges, range_min, range_max, leg_max_range)
    static = static_on_map(grid.clearance, ox, oy, res, x, y, tolerance)
    kept, starts = cut(x, y, r, static, jump_base, jump_per_m)
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def scan_returns(ranges32, range_min, range_max, leg_max_range):
    """(ranges as float64, valid returns (REP-117, as `LaserScan.valid_returns`), beams of valid returns within leg range)."""
    n = ranges32.shape[0]
    ranges = np.empty(n)
    valid = np.empty(n, dtype=np.bool_)
    beams = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        r = np.float64(ranges32[i])
        ranges[i] = r
        ok = math.isfinite(r) and r >= range_min and r <= range_max and r > 0
        valid[i] = ok
        if ok and r <= leg_max_range:
            beams[m] = i
            m += 1
    return ranges, valid, beams[:m]


@njit(cache=True)
def static_on_map(clearance, ox, oy, res, x, y, tolerance):
    """True where a return lies within ``tolerance`` metres of a blocked map pixel (outside the map: 0 m).

    clearance is the map's float32 raster and tolerance a float32 too: NumPy compares a float32
    array with a Python float in float32 (NEP 50), and so must this.
    """
    h, w = clearance.shape
    out = np.empty(x.shape[0], dtype=np.bool_)
    for k in range(x.shape[0]):
        ix = int(math.floor((x[k] - ox) / res))
        iy = int(math.floor((y[k] - oy) / res))
        c = np.float32(clearance[iy, ix]) if 0 <= iy < h and 0 <= ix < w else np.float32(0.0)
        out[k] = c <= tolerance
    return out


@njit(cache=True)
def cut(x, y, r, static, jump_base, jump_per_m):
    """(indices of the non-static returns, the first of each segment among them).

    Consecutive kept returns break where they are farther apart than jump_base + jump_per_m *
    (the nearer range), or where a static return lies between them.
    """
    n = x.shape[0]
    kept = np.empty(n, dtype=np.int64)
    starts = np.empty(n, dtype=np.int64)
    m = 0
    s = 0
    static_between = False
    for k in range(n):
        if static[k]:
            static_between = True
            continue
        if m == 0:
            starts[s] = 0
            s += 1
        else:
            j = kept[m - 1]
            gap = math.hypot(x[k] - x[j], y[k] - y[j])
            if gap > jump_base + jump_per_m * min(r[j], r[k]) or static_between:
                starts[s] = m
                s += 1
        static_between = False
        kept[m] = k
        m += 1
    return kept[:m], starts[:s]


@njit(cache=True)
def look_through(x, y, lx, ly, lth, angle_min, increment, reach, margin, strict, size):
    """`motion.RecentScans.free_before` for one earlier scan: per point (x, y), 1 where its beams passed
    beyond, -1 where one of them ended at it (something was there), 0 where they say nothing.

    reach: that scan's ranges (no-return as inf, or as 0 with returns_only); strict: the nearest beam
    and both neighbours, else the nearest alone; "beyond" and "at" within ``margin``; a beam ending
    nearer, the point out of view, or (size, empty: not judged) beams too sparse to hit a thing that
    wide (spaced more than 3/4 of it) say nothing.
    """
    n = reach.shape[0]
    out = np.zeros(x.shape[0], dtype=np.int8)
    step = abs(increment)
    for i in range(x.shape[0]):
        dx, dy = x[i] - lx, y[i] - ly
        bearing = (math.atan2(dy, dx) - lth + math.pi) % (2 * math.pi) - math.pi  # in the laser's frame then
        beam = int(np.rint((bearing - angle_min) / increment))
        if beam < 1 or beam >= n - 1:
            continue
        distance = math.hypot(dx, dy)
        if size.shape[0] != 0 and distance * step > 0.75 * size[i]:
            continue
        through, hit = True, False
        lo, hi = (beam - 1, beam + 2) if strict else (beam, beam + 1)
        for b in range(lo, hi):
            if abs(reach[b] - distance) < margin:
                hit = True
            elif reach[b] < distance + margin:
                through = False
        out[i] = -1 if hit else (1 if through else 0)
    return out
