"""Numba kernels of the virtual participant's per-tick and per-choice loops (`services.hmi.participant`).

Each replaces a few NumPy or SciPy calls on small slices (a sparse row selection, np.unique, one
linspace per waypoint), whose dispatch cost more than the work. The results are the same bit for
bit: the counts are integers (held exactly in float64), and the walk samples are NumPy's
linspace computed the same way (``i * (1 / (n - 1))``, the last exactly 1)::

    add_rows(obs.indptr, obs.indices, changed, signs, gain)        # gain += sign_j on row j of each changed j
    route_gain(obs.indptr, obs.indices, rows, unexplored)          # unexplored cells seen from any of rows
    fitting_prefix(grid.clearance, ox, oy, res, px, py, targets, SEGMENT_SAMPLE, np.float32(body))
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def add_rows(indptr, indices, rows, signs, gain):
    """gain[i] += signs[k] for every column i of row rows[k] of the CSR (indptr, indices)."""
    for k in range(rows.shape[0]):
        r = rows[k]
        for j in range(indptr[r], indptr[r + 1]):
            gain[indices[j]] += signs[k]


@njit(cache=True)
def route_gain(indptr, indices, rows, unexplored):
    """How many distinct columns of the given CSR rows are unexplored (each counted once)."""
    seen = np.zeros(unexplored.shape[0], dtype=np.bool_)
    count = 0
    for r in rows:
        for j in range(indptr[r], indptr[r + 1]):
            cell = indices[j]
            if not seen[cell]:
                seen[cell] = True
                if unexplored[cell]:
                    count += 1
    return count


@njit(cache=True)
def fitting_prefix(clearance, ox, oy, res, px, py, targets, sample, body):
    """How many of the first targets [K, 2] the straight walk from (px, py) reaches with clearance >= body.

    A walk to q is checked at max(2, ceil(|q - p| / sample) + 1) evenly spaced points, ends
    included; clearance is the map's float32 raster (0 outside) and body a float32, as NumPy
    compares them.
    """
    h, w = clearance.shape
    for k in range(targets.shape[0]):
        dx = targets[k, 0] - px
        dy = targets[k, 1] - py
        samples = max(2, int(math.ceil(math.hypot(dx, dy) / sample)) + 1)
        step = 1.0 / (samples - 1)
        for i in range(samples):
            t = 1.0 if i == samples - 1 else i * step
            ix = int(math.floor((px + t * dx - ox) / res))
            iy = int(math.floor((py + t * dy - oy) / res))
            c = clearance[iy, ix] if 0 <= iy < h and 0 <= ix < w else np.float32(0.0)
            if not c >= body:
                return k
    return targets.shape[0]
