"""Numba kernels of the simulator: the laser ray cast and the footprint contact test.

All work in *pixel units* of an `OccupancyGrid` (a point (x, y) lies in pixel row ``floor(y)``,
column ``floor(x)``; row 0 is the lowest y), like `common.world.kernels_grid`. Pixels outside the grid
are blocked. `services.sim.laser` holds the pure NumPy reference the tests compare against.

Ray cast (`cast_scan`): for every beam, the exact distance to the first blocked pixel along the
ray — Amanatides & Woo's traversal, the hit at the exact parameter where the ray enters the pixel
boundary — and to the first leg circle or clutter edge (exact ray–circle and ray–segment intersections). Two accelerations keep it
well inside the 0.5 ms budget without giving up exactness:

* sphere jumps: from a pixel whose clearance (centre to nearest blocked centre) is c pixels, no
  blocked pixel lies within c - sqrt(2) of any point of it, so the walk skips ``c - JUMP_MARGIN``
  at once in open space and resumes the exact traversal near walls;
* legs (and clutter: circles and straight edges) are tested only by the beams inside their
  angular window, and the nearest hit bounds the grid walk.

Usage::

    dist = np.empty(n)
    cast_scan(grid.free, clearance_px, px, py, theta, angle_min, angle_inc, max_px, legs_px, segs_px, dist)
    ok = circle_clear(grid.free, clearance_px, cx, cy, r)      # footprint touches no blocked pixel
"""

import math

import numpy as np
from numba import njit

# Two crossing parameters closer than this count as one corner crossing (as in common.world.kernels_grid).
CORNER_TOLERANCE = 1e-9
# A jump from a pixel of clearance c is safe up to c - sqrt(2) (centre-to-centre distance minus
# half a diagonal on either side); 1.5 keeps a margin for rounding.
JUMP_MARGIN = 1.5
# Jumping pays only when it skips several pixels at once.
JUMP_MIN_CLEARANCE = 4.0


@njit(cache=True, inline="always")
def _free_at(free, iy, ix):
    return 0 <= iy < free.shape[0] and 0 <= ix < free.shape[1] and free[iy, ix]


@njit(cache=True)
def cast_ray(free, clearance_px, px, py, c, s, t_max):
    """Pixel-unit distance from (px, py) along the unit direction (c, s) to the first blocked pixel; inf if none before t_max."""
    ix = int(math.floor(px))
    iy = int(math.floor(py))
    if not _free_at(free, iy, ix):
        return 0.0
    step_x = 1 if c > 0 else -1
    step_y = 1 if s > 0 else -1
    t = 0.0
    while True:
        clearance = clearance_px[iy, ix]
        if clearance >= JUMP_MIN_CLEARANCE:
            t += clearance - JUMP_MARGIN
            if t >= t_max:
                return math.inf
            ix = int(math.floor(px + t * c))
            iy = int(math.floor(py + t * s))
            continue
        # Crossing parameters measured from the ray origin (not accumulated): exact, and the corner
        # test is not eroded by rounding.
        boundary_x = ix + 1 if c > 0 else ix
        boundary_y = iy + 1 if s > 0 else iy
        t_x = (boundary_x - px) / c if c != 0.0 else math.inf
        t_y = (boundary_y - py) / s if s != 0.0 else math.inf
        if abs(t_x - t_y) <= CORNER_TOLERANCE * max(1.0, t_x):
            t = t_x
            if t > t_max:
                return math.inf
            # Through a pixel corner: the ray touches all four pixels there.
            if not _free_at(free, iy, ix + step_x) or not _free_at(free, iy + step_y, ix):
                return t
            ix += step_x
            iy += step_y
        elif t_x < t_y:
            t = t_x
            ix += step_x
        else:
            t = t_y
            iy += step_y
        if t > t_max:
            return math.inf
        if not _free_at(free, iy, ix):
            return t


@njit(cache=True)
def _cast_segments(px, py, theta, angle_min, angle_inc, segs_px, out):
    """Lower out[i] to the nearest crossing of beam i with the segments [S, 4] (x0, y0, x1, y1)."""
    n = out.shape[0]
    span = angle_inc * (n - 1)
    two_pi = 2.0 * math.pi
    for k in range(segs_px.shape[0]):
        ax = segs_px[k, 0] - px
        ay = segs_px[k, 1] - py
        ex = segs_px[k, 2] - segs_px[k, 0]
        ey = segs_px[k, 3] - segs_px[k, 1]
        # The beams between the bearings of the two ends (the shorter way round).
        rel_a = (math.atan2(ay, ax) - theta - angle_min) % two_pi
        sweep = (math.atan2(ay + ey, ax + ex) - math.atan2(ay, ax) + math.pi) % two_pi - math.pi
        lo0 = rel_a + min(0.0, sweep)
        hi0 = rel_a + max(0.0, sweep)
        for shift in (-two_pi, 0.0, two_pi):
            lo = lo0 + shift
            hi = hi0 + shift
            if hi < 0.0 or lo > span:
                continue
            i_lo = max(0, int(math.floor(lo / angle_inc)) - 1)
            i_hi = min(n - 1, int(math.ceil(hi / angle_inc)) + 1)
            for i in range(i_lo, i_hi + 1):
                a = theta + angle_min + i * angle_inc
                c = math.cos(a)
                s = math.sin(a)
                den = c * ey - s * ex
                if den == 0.0:
                    continue
                t = (ax * ey - ay * ex) / den
                u = (ax * s - ay * c) / den
                if t > 0.0 and 0.0 <= u <= 1.0 and t < out[i]:
                    out[i] = t


@njit(cache=True)
def cast_scan(free, clearance_px, px, py, theta, angle_min, angle_inc, max_px, legs_px, segs_px, out):
    """Distances (pixel units, inf = nothing within max_px) for len(out) beams.

    legs_px [K, 3] = (x, y, r): circles (people's legs, round clutter); segs_px [S, 4] = (x0, y0, x1, y1):
    straight edges (clutter polygons).
    """
    n = out.shape[0]
    for i in range(n):
        out[i] = math.inf
    span = angle_inc * (n - 1)
    for k in range(legs_px.shape[0]):
        dx = legs_px[k, 0] - px
        dy = legs_px[k, 1] - py
        r = legs_px[k, 2]
        d = math.hypot(dx, dy)
        if d - r > max_px:
            continue
        if d <= r:
            # The sensor is inside the leg: every beam is blocked at once.
            for i in range(n):
                out[i] = 0.0
            continue
        half = math.asin(r / d)
        # Bearing of the leg from the first beam, in [0, 2 pi).
        rel = (math.atan2(dy, dx) - theta - angle_min) % (2.0 * math.pi)
        for shift in (-2.0 * math.pi, 0.0, 2.0 * math.pi):
            lo = rel + shift - half
            hi = rel + shift + half
            if hi < 0.0 or lo > span:
                continue
            # One beam of slack each side; the exact test below decides.
            i_lo = max(0, int(math.floor(lo / angle_inc)))
            i_hi = min(n - 1, int(math.ceil(hi / angle_inc)))
            for i in range(i_lo, i_hi + 1):
                a = theta + angle_min + i * angle_inc
                c = math.cos(a)
                s = math.sin(a)
                along = dx * c + dy * s
                across = dx * s - dy * c
                gap = r * r - across * across
                if gap < 0.0 or along <= 0.0:
                    continue
                t = along - math.sqrt(gap)
                if t < out[i]:
                    out[i] = t
    _cast_segments(px, py, theta, angle_min, angle_inc, segs_px, out)
    for i in range(n):
        leg = out[i]
        t_max = min(max_px, leg)
        a = theta + angle_min + i * angle_inc
        wall = cast_ray(free, clearance_px, px, py, math.cos(a), math.sin(a), t_max)
        if wall < leg:
            out[i] = wall
        elif leg > max_px:
            out[i] = math.inf


@njit(cache=True)
def finite_count(values):
    """How many of the values are finite (the laser's returns, before noise)."""
    count = 0
    for v in values:
        if math.isfinite(v):
            count += 1
    return count


@njit(cache=True)
def rep117(distances, noise, range_min, range_max):
    """float32 ranges: noise[j] added to the j-th finite distance (none if noise is empty), then REP-117 no-returns."""
    out = np.empty(distances.shape[0], dtype=np.float32)
    j = 0
    for i in range(distances.shape[0]):
        r = distances[i]
        if noise.shape[0] and math.isfinite(r):
            r += noise[j]
            j += 1
        if r < range_min:
            r = -math.inf
        elif r > range_max:
            r = math.inf
        out[i] = np.float32(r)
    return out


@njit(cache=True)
def leg_circles(pos, vel, heading, phase, half_spacing, half_stride, full_speed, radius):
    """[2 N, 3] leg circles (x, y, r) of N people: `People.legs`, in the order of NumPy's expressions.

    forward f = (cos h, sin h), lateral l = (-f_y, f_x); swing = half_stride * sin(phase) *
    min(1, |v| / full_speed); the legs at pos ± (l * half_spacing + f * swing).
    """
    n = pos.shape[0]
    out = np.empty((2 * n, 3))
    for k in range(n):
        fx = math.cos(heading[k])
        fy = math.sin(heading[k])
        gait = math.hypot(vel[k, 0], vel[k, 1]) / full_speed
        if gait > 1.0:
            gait = 1.0
        swing = half_stride * math.sin(phase[k]) * gait
        dx = -fy * half_spacing + fx * swing
        dy = fx * half_spacing + fy * swing
        out[2 * k, 0] = pos[k, 0] + dx
        out[2 * k, 1] = pos[k, 1] + dy
        out[2 * k + 1, 0] = pos[k, 0] - dx
        out[2 * k + 1, 1] = pos[k, 1] - dy
        out[2 * k, 2] = radius
        out[2 * k + 1, 2] = radius
    return out


@njit(cache=True)
def circle_clear(free, clearance_px, cx, cy, r):
    """True iff the disc (cx, cy, r) overlaps no blocked pixel (touching is allowed), in pixel units."""
    ix = int(math.floor(cx))
    iy = int(math.floor(cy))
    if not _free_at(free, iy, ix):
        return False
    # Fast path: the point is at least clearance - sqrt(2) from every blocked pixel.
    if clearance_px[iy, ix] - 1.4142135623730951 >= r:
        return True
    r2 = r * r
    for jy in range(int(math.floor(cy - r)), int(math.floor(cy + r)) + 1):
        for jx in range(int(math.floor(cx - r)), int(math.floor(cx + r)) + 1):
            if _free_at(free, jy, jx):
                continue
            qx = min(max(cx, jx), jx + 1.0)
            qy = min(max(cy, jy), jy + 1.0)
            if (qx - cx) ** 2 + (qy - cy) ** 2 < r2:
                return False
    return True


@njit(cache=True)
def circles_clear(free, clearance_px, centres_px, r):
    """``circle_clear`` for each row of centres_px [N, 2]."""
    n = centres_px.shape[0]
    out = np.empty(n, dtype=np.bool_)
    for k in range(n):
        out[k] = circle_clear(free, clearance_px, centres_px[k, 0], centres_px[k, 1], r)
    return out


@njit(cache=True)
def _refused(people_px, k, tx, ty, x, y, person_gap, robot_x, robot_y, robot_gap):
    """A step of person k from (x, y) to (tx, ty) would go deeper into the robot's or someone's disc."""
    if robot_gap > 0.0:
        d_new = math.hypot(tx - robot_x, ty - robot_y)
        if d_new < robot_gap and d_new < math.hypot(x - robot_x, y - robot_y):
            return True
    for j in range(people_px.shape[0]):
        if j == k:
            continue
        d_new = math.hypot(tx - people_px[j, 0], ty - people_px[j, 1])
        if d_new < person_gap and d_new < math.hypot(x - people_px[j, 0], y - people_px[j, 1]):
            return True
    return False


@njit(cache=True)
def move_disc(free, clearance_px, people_px, k, dx, dy, r, robot_x, robot_y, robot_gap):
    """Move person k (a disc of radius r at people_px[k], updated in place) by (dx, dy), pixel units.

    Sub-steps of at most half a pixel; each tries the full move, then each axis alone (sliding
    along a wall). A candidate is refused if the disc would overlap a blocked pixel, or come closer
    to another person while within 2 r of them, or to the robot at (robot_x, robot_y) while within
    robot_gap of it (robot_gap = 0: no robot). Returns True if a sub-step could not move at all
    (the person then stays where it stopped).
    """
    x = people_px[k, 0]
    y = people_px[k, 1]
    n = max(1, int(math.ceil(math.hypot(dx, dy) / 0.5)))
    sx = dx / n
    sy = dy / n
    stuck = False
    for _ in range(n):
        moved = False
        for option in range(3):
            cx = sx if option != 2 else 0.0
            cy = sy if option != 1 else 0.0
            if cx == 0.0 and cy == 0.0:
                continue
            tx = x + cx
            ty = y + cy
            if not circle_clear(free, clearance_px, tx, ty, r):
                continue
            if _refused(people_px, k, tx, ty, x, y, 2.0 * r, robot_x, robot_y, robot_gap):
                continue
            x = tx
            y = ty
            moved = True
            break
        if not moved:
            stuck = True
            break
    people_px[k, 0] = x
    people_px[k, 1] = y
    return stuck


@njit(cache=True)
def move_people(free, clearance_px, people_px, indices, delta_px, r, robot_x, robot_y, robot_gap, blocked):
    """``move_disc`` for each person in indices, in order, by the matching row of delta_px; blocked [len(indices)] out."""
    for m in range(indices.shape[0]):
        blocked[m] = move_disc(free, clearance_px, people_px, indices[m], delta_px[m, 0], delta_px[m, 1], r,
                               robot_x, robot_y, robot_gap)
