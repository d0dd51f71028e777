"""The simulated laser against analytic geometry, REP-117, and the numba kernel against the NumPy reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.world.maps import OccupancyGrid, load_map
from services.sim.laser import Laser, LaserSpec, apply_rep117, apply_rep117_reference, scan_reference

RES = 0.1
ROOM_W, ROOM_H = 10.0, 8.0
BLOCK = (6.0, 4.0, 7.0, 5.0)  # x0, y0, x1, y1 of a solid pillar inside the room


def box_room() -> OccupancyGrid:
    """A 10 x 8 m room (the outside of the map is the wall) with a 1 m pillar at BLOCK."""
    free = np.ones((round(ROOM_H / RES), round(ROOM_W / RES)), dtype=bool)
    x0, y0, x1, y1 = BLOCK
    free[round(y0 / RES):round(y1 / RES), round(x0 / RES):round(x1 / RES)] = False
    return OccupancyGrid(free=free, resolution=RES, origin=(0.0, 0.0), name="box")


def ray_box(ox, oy, c, s, box) -> float:
    """Distance along (c, s) from (ox, oy) to the axis-aligned box (slab method), inf if missed."""
    x0, y0, x1, y1 = box
    t_near, t_far = -math.inf, math.inf
    for o, d, lo, hi in ((ox, c, x0, x1), (oy, s, y0, y1)):
        if abs(d) < 1e-15:
            if not lo <= o <= hi:
                return math.inf
            continue
        ta, tb = sorted(((lo - o) / d, (hi - o) / d))
        t_near, t_far = max(t_near, ta), min(t_far, tb)
    return t_near if t_near <= t_far and t_near >= 0 else math.inf


def ray_room_wall(ox, oy, c, s) -> float:
    """Distance to the room's outer wall from inside."""
    ts = []
    if c > 0:
        ts.append((ROOM_W - ox) / c)
    if c < 0:
        ts.append(-ox / c)
    if s > 0:
        ts.append((ROOM_H - oy) / s)
    if s < 0:
        ts.append(-oy / s)
    return min(ts)


def ray_circle(ox, oy, c, s, cx, cy, r) -> float:
    dx, dy = cx - ox, cy - oy
    along = dx * c + dy * s
    across = dx * s - dy * c
    if across**2 > r * r or along <= 0:
        return math.inf
    return along - math.sqrt(r * r - across**2)


def analytic(pose, spec: LaserSpec, legs=()) -> np.ndarray:
    x, y, theta = pose
    out = []
    for a in theta + spec.angles():
        c, s = math.cos(a), math.sin(a)
        d = min([ray_room_wall(x, y, c, s), ray_box(x, y, c, s, BLOCK)] + [ray_circle(x, y, c, s, *leg) for leg in legs])
        out.append(d if d <= spec.range_max else math.inf)
    return np.array(out)


@pytest.mark.parametrize("pose", [(3.37, 4.21, 0.3), (8.52, 1.13, 2.9), (2.0, 6.5, -1.7), (6.5, 2.5, math.pi / 2)])
def test_ranges_match_analytic_box_room(pose):
    spec = LaserSpec(noise=0.0)
    laser = Laser(box_room(), spec)
    ranges = laser.scan(pose)
    expected = analytic(pose, spec)
    assert ranges.dtype == np.float32 and ranges.shape == (1081,)
    np.testing.assert_allclose(ranges, expected, rtol=0, atol=1e-5)


def test_leg_circle_seen_exactly_where_it_is():
    spec = LaserSpec(noise=0.0)
    laser = Laser(box_room(), spec)
    pose = (2.0, 2.0, 0.0)
    legs = np.array([[4.0, 2.5, 0.06], [4.0, 2.28, 0.06]])
    ranges = laser.scan(pose, legs)
    np.testing.assert_allclose(ranges, analytic(pose, spec, legs), rtol=0, atol=1e-5)
    # The beam straight at the first leg's centre returns its near surface.
    bearing = math.atan2(0.5, 2.0)
    i = int(round((bearing - spec.angle_min) / spec.angle_increment))
    beam = spec.angle_min + i * spec.angle_increment
    assert ranges[i] == pytest.approx(ray_circle(2.0, 2.0, math.cos(beam), math.sin(beam), 4.0, 2.5, 0.06), abs=1e-6)
    assert ranges[i] < math.hypot(2.0, 0.5) - 0.05


def test_rep117_too_close_and_out_of_range():
    spec = LaserSpec(noise=0.0, range_min=0.1, range_max=3.0)
    laser = Laser(box_room(), spec)
    ranges = laser.scan((0.05, 4.0, 0.0))  # 5 cm in front of the west wall, facing east
    angles = spec.angles()
    backwards = np.abs(np.abs(angles) - math.pi) < math.radians(40)  # beams towards the west wall
    sideways_far = np.abs(angles) < math.radians(30)  # east: the far wall is 10 m away
    assert np.all(np.isneginf(ranges[backwards]))
    assert np.all(np.isposinf(ranges[sideways_far]))
    finite = ranges[np.isfinite(ranges)]
    assert finite.size and finite.min() >= spec.range_min and finite.max() <= spec.range_max


def test_sensor_inside_a_leg_reads_too_close_everywhere():
    laser = Laser(box_room(), LaserSpec(noise=0.0))
    ranges = laser.scan((2.0, 2.0, 0.0), np.array([[2.01, 2.0, 0.06]]))
    assert np.all(np.isneginf(ranges))


def test_noise_is_gaussian_with_the_configured_sigma():
    spec = LaserSpec(noise=0.01)
    laser = Laser(box_room(), spec)
    pose = (3.37, 4.21, 0.3)
    noisy = laser.scan(pose, rng=np.random.default_rng(5)).astype(np.float64)
    error = noisy - analytic(pose, spec)
    assert abs(error.mean()) < 0.002
    assert 0.008 < error.std() < 0.012


@pytest.mark.parametrize("noise", [0.0, 0.01, 0.3])
def test_rep117_kernel_equals_its_numpy_definition_bit_for_bit(noise):
    rng = np.random.default_rng(3)
    distances = rng.uniform(-0.5, 35.0, 1081)  # below range_min, inside, beyond range_max after noise or not
    distances[rng.random(1081) < 0.2] = np.inf
    distances[:4] = [0.1, 30.0, np.nextafter(0.1, 0.0), np.nextafter(30.0, 40.0)]  # the limits themselves
    spec = LaserSpec(noise=noise)
    for seed in (None, 7):
        got = apply_rep117(distances, spec, None if seed is None else np.random.default_rng(seed))
        expected = apply_rep117_reference(distances, spec, None if seed is None else np.random.default_rng(seed))
        assert got.dtype == np.float32 and np.array_equal(got, expected)
    # The same draws, in the same order: the generator is left where the definition leaves it.
    a, b = np.random.default_rng(9), np.random.default_rng(9)
    apply_rep117(distances, LaserSpec(noise=0.01), a)
    apply_rep117_reference(distances, LaserSpec(noise=0.01), b)
    assert a.random() == b.random()


def random_map(seed: int) -> OccupancyGrid:
    rng = np.random.default_rng(seed)
    free = rng.random((120, 150)) > 0.03
    free[:, 70] = False  # a thin wall with a door
    free[50:60, 70] = True
    free[90:92, 20:120] = False
    return OccupancyGrid(free=free, resolution=0.05, origin=(-2.0, 1.0), name="random")


@pytest.mark.parametrize("fov, beams", [(270.0, 1081), (360.0, 360)])
def test_kernel_equals_numpy_reference(fov, beams):
    spec = LaserSpec(fov_deg=fov, beams=beams, range_max=8.0, noise=0.0)
    for grid in (random_map(1), load_map("plaza")):
        laser = Laser(grid, spec)
        rng = np.random.default_rng(7)
        free_pixels = np.argwhere(grid.free)
        for _ in range(2):
            iy, ix = free_pixels[rng.integers(len(free_pixels))]
            x, y = grid.pixel_center(iy, ix) + rng.uniform(-0.4, 0.4, 2) * grid.resolution
            pose = (float(x), float(y), float(rng.uniform(-math.pi, math.pi)))
            legs = np.column_stack([x + rng.uniform(-4, 4, 12), y + rng.uniform(-4, 4, 12), np.full(12, 0.06)])
            fast = laser.distances(pose, legs)
            slow = scan_reference(grid, spec, pose, legs)
            np.testing.assert_array_equal(np.isinf(fast), np.isinf(slow))
            both = np.isfinite(fast)
            np.testing.assert_allclose(fast[both], slow[both], rtol=0, atol=1e-9)


def test_beam_through_a_pixel_corner_is_stopped_by_a_diagonal_wall():
    # Two blocked pixels meeting only at the corner (10, 11): a ray squeezing through that corner
    # touches both, so the "staircase" stops it there (as line of sight does in common.world.kernels_grid).
    free = np.ones((20, 20), dtype=bool)
    free[11, 10] = False  # x 10..11, y 11..12
    free[10, 9] = False  # x 9..10, y 10..11
    grid = OccupancyGrid(free=free, resolution=1.0, origin=(0.0, 0.0))
    spec = LaserSpec(fov_deg=360.0, beams=8, range_max=20.0, noise=0.0)
    slope = (1 + math.sqrt(5)) / 2  # irrational: the ray meets no other lattice corner
    start = (10.0 - 3.0, 11.0 + 3.0 * slope)
    pose = (*start, math.atan2(-slope, 1.0) - spec.angle_min)
    fast = Laser(grid, spec).distances(pose)
    slow = scan_reference(grid, spec, pose)
    assert fast[0] == pytest.approx(3.0 * math.hypot(1.0, slope), abs=1e-9)
    assert slow[0] == pytest.approx(fast[0], abs=1e-9)


def ray_segment(ox, oy, c, s, x0, y0, x1, y1) -> float:
    """Distance along (c, s) to the segment, by the line equations (inf if missed)."""
    ex, ey = x1 - x0, y1 - y0
    den = c * ey - s * ex
    if abs(den) < 1e-15:
        return math.inf
    t = ((x0 - ox) * ey - (y0 - oy) * ex) / den
    u = ((x0 - ox) * s - (y0 - oy) * c) / den
    return t if t > 0 and 0 <= u <= 1 else math.inf


def test_clutter_edges_and_circles_are_seen_exactly():
    from common.world.clutter import make_items, segments_of

    spec = LaserSpec(noise=0.0)
    bench = make_items("bench", 4.5, 6.0, theta=0.4, length=1.8, depth=0.5)
    chair = make_items("chair", 2.0, 6.5)
    edges = segments_of(bench)
    circles = chair[0].circles
    laser = Laser(box_room(), spec, circles, edges)
    pose = (2.5, 2.5, 1.2)
    ranges = laser.scan(pose)
    expected = []
    for a in pose[2] + spec.angles():
        c, s = math.cos(a), math.sin(a)
        d = min([ray_room_wall(pose[0], pose[1], c, s), ray_box(pose[0], pose[1], c, s, BLOCK)]
                + [ray_circle(pose[0], pose[1], c, s, *leg) for leg in circles]
                + [ray_segment(pose[0], pose[1], c, s, *e) for e in edges])
        expected.append(d)
    np.testing.assert_allclose(ranges, np.array(expected), rtol=0, atol=1e-5)
    hits_bench = np.isclose(ranges, [min(ray_segment(pose[0], pose[1], math.cos(a), math.sin(a), *e) for e in edges)
                                     for a in pose[2] + spec.angles()], atol=1e-5)
    assert hits_bench.sum() > 40  # the bench is really in the scan, not only the room


@pytest.mark.parametrize("fov, beams", [(270.0, 1081), (360.0, 360)])
def test_kernel_equals_numpy_reference_with_clutter(fov, beams):
    from common.world.world import generate_clutter, world_with_clutter

    spec = LaserSpec(fov_deg=fov, beams=beams, range_max=12.0, noise=0.0)
    walls = load_map("plaza")
    world = world_with_clutter(walls, generate_clutter(walls, 3, 25), "all")
    laser = Laser(world.walls, spec, world.circles(), world.segments())
    rng = np.random.default_rng(11)
    free_pixels = np.argwhere(world.physical.free)
    for _ in range(3):
        iy, ix = free_pixels[rng.integers(len(free_pixels))]
        x, y = walls.pixel_center(iy, ix)
        pose = (float(x), float(y), float(rng.uniform(-math.pi, math.pi)))
        legs = np.column_stack([x + rng.uniform(-4, 4, 6), y + rng.uniform(-4, 4, 6), np.full(6, 0.06)])
        fast = laser.distances(pose, legs)
        slow = scan_reference(walls, spec, pose, np.vstack([legs, world.circles()]), world.segments())
        np.testing.assert_array_equal(np.isinf(fast), np.isinf(slow))
        both = np.isfinite(fast)
        np.testing.assert_allclose(fast[both], slow[both], rtol=0, atol=1e-9)
