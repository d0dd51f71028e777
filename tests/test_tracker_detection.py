"""Leg and person detection on exact synthetic scans: REP-117 returns, static removal, pairing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.contract.config import load_config
from common.contract.messages import LaserScan
from services.tracker import params as _params  # noqa: F401  (declares [tracker])
from services.tracker import kernels
from services.tracker.detection import BackgroundModel, LegDetector, pair_legs, segment_scan
from services.tracker.synthetic import LEG_SPREAD, Room, legs_of, synth_scan

ROOM = Room(bounds=(0.0, 0.0, 20.0, 15.0), pillars=[(9.0, 6.0, 10.0, 7.0)])


@pytest.fixture(scope="module")
def cfg():
    return load_config(None, [], sections=["tracker"])["tracker"]


@pytest.fixture(scope="module")
def grid():
    return ROOM.grid(resolution=0.05)


def scan_of(ranges, **kw) -> LaserScan:
    ranges = np.asarray(ranges, dtype=np.float32)
    inc = 0.01
    return LaserScan(stamp=kw.get("stamp", 0.0), angle_min=0.0, angle_max=inc * (len(ranges) - 1), angle_increment=inc,
                     range_min=kw.get("range_min", 0.1), range_max=kw.get("range_max", 10.0), ranges=ranges)


def test_rep117_no_returns_are_not_points():
    scan = scan_of([0.0, np.inf, -np.inf, np.nan, 0.05, 10.5, 1.0, 10.0])
    assert scan.valid_returns().tolist() == [False, False, False, False, False, False, True, True]


def test_people_in_a_mapped_room_are_found_and_walls_are_background(cfg, grid):
    people = np.array([[4.0, 3.0, 0.0, 0.0], [6.0, 10.0, 1.0, 1.0], [14.0, 5.0, 2.0, 2.0]])
    scan = synth_scan(ROOM, (2.0, 7.5, 0.0), people, rng=np.random.default_rng(1))
    det = LegDetector(cfg).detect(scan, (2.0, 7.5, 0.0), grid)
    assert len(det.people) == 3
    d = np.hypot(*(det.people[:, None, :] - people[None, :, :2]).transpose(2, 0, 1))
    # Paired legs sit on the person; a single leg (the other one hidden) up to a leg offset + swing away.
    assert np.all(d.min(axis=1) < np.where(det.single, 0.25, 0.1)), (d, det.single)
    # Every wall and pillar return was removed as background; only leg returns remain.
    exact = synth_scan(ROOM, (2.0, 7.5, 0.0), people, noise=0.0).ranges
    leg_beams = exact < synth_scan(ROOM, (2.0, 7.5, 0.0), noise=0.0).ranges
    assert det.static_returns == det.returns - int(leg_beams.sum())


def test_map_frame_positions_follow_the_laser_pose(cfg, grid):
    person = np.array([[8.0, 9.0, 0.0, 0.0]])
    for pose in [(2.0, 7.5, 0.0), (3.0, 4.0, 1.2), (15.0, 12.0, -2.5)]:
        det = LegDetector(cfg).detect(synth_scan(ROOM, pose, person), pose, grid)
        assert len(det.people) == 1 and np.hypot(*(det.people[0] - person[0, :2])) < 0.08, (pose, det.people)


def test_a_person_hidden_but_for_one_leg_is_a_single_leg_detection(cfg, grid):
    # Looking along the line of the legs (heading across the beam): the far leg hides behind the near one.
    person = np.array([[8.0, 7.5, math.pi / 2, 0.0]])
    det = LegDetector(cfg).detect(synth_scan(ROOM, (2.0, 7.5, 0.0), person), (2.0, 7.5, 0.0), grid)
    assert len(det.legs) == 1 and det.single.tolist() == [True]
    assert np.hypot(*(det.people[0] - [8.0 - 0.5 * LEG_SPREAD, 7.5])) < 0.1


def test_far_people_with_few_beams_are_still_found_with_a_map(cfg, grid):
    person = np.array([[18.0, 3.0, 0.5, 0.0]])  # ~17 m away: 1-2 beams per leg at 0.25°
    legs = legs_of(person)
    det = LegDetector(cfg).detect(synth_scan(ROOM, (1.0, 1.0, 0.0), person), (1.0, 1.0, 0.0), grid)
    assert len(det.legs) >= 1
    assert np.min(np.hypot(*(det.legs[:, None, :] - legs[None, :, :2]).transpose(2, 0, 1))) < 0.1


def test_leg_pairing_is_nearest_first_and_bounded():
    legs = np.array([[0.0, 0.0], [0.3, 0.0], [0.9, 0.0], [5.0, 5.0]])
    people, single = pair_legs(legs, 0.8)
    # (0, 1) pair first (0.3 m); leg 2 is 0.6 m from leg 1 but leg 1 is taken, 0.9 m from leg 0: single.
    assert people.tolist() == [[0.15, 0.0], [0.9, 0.0], [5.0, 5.0]]
    assert single.tolist() == [False, True, True]
    assert pair_legs(np.zeros((0, 2)), 0.8)[0].shape == (0, 2)


def test_walls_become_learnt_background_without_a_map(cfg):
    detector = LegDetector(cfg)
    background = BackgroundModel(cfg)
    empty = Room(bounds=(0.0, 0.0, 12.0, 9.0), pillars=[(5.0, 4.0, 5.12, 4.12)])  # a leg-sized post
    rng = np.random.default_rng(3)
    legs_on_post = []
    for k in range(int(cfg["background_time"] / 0.1) + 20):
        det = detector.detect(synth_scan(empty, (1.0, 1.0, 0.5), rng=rng, stamp=0.1 * k), (1.0, 1.0, 0.5), None, background)
        legs_on_post.append(len(det.legs))
    assert legs_on_post[0] >= 1  # the post looks like a leg at first ...
    assert legs_on_post[-1] == 0 and det.static_returns == det.returns  # ... and is background once learnt


def test_garbage_ranges_never_make_nan_detections(cfg, grid):
    rng = np.random.default_rng(5)
    ranges = rng.uniform(-5, 40, 1081).astype(np.float32)
    ranges[rng.random(1081) < 0.2] = np.nan
    ranges[rng.random(1081) < 0.1] = np.inf
    ranges[rng.random(1081) < 0.1] = 0.0
    scan = LaserScan(stamp=0.0, angle_min=-2.35, angle_max=2.35, angle_increment=4.7 / 1080, range_min=0.1,
                     range_max=30.0, ranges=ranges)
    for g in (grid, None):
        det = LegDetector(cfg).detect(scan, (2.0, 7.5, 0.3), g)
        assert np.all(np.isfinite(det.people)) and np.all(np.isfinite(det.legs))


def test_static_returns_on_the_map_equal_the_map_s_clearance_lookup(grid):
    xy = np.random.default_rng(2).uniform(-3.0, 23.0, (2000, 2))  # inside and outside the map
    # Tolerances on the raster's values (multiples of pixel distances) decide by their float32 rounding.
    for tolerance in (0.0, 0.05, 0.15, 0.3, float(np.sqrt(2.0) * 0.05)):
        fast = kernels.static_on_map(grid.clearance, *map(float, grid.origin), grid.resolution, xy[:, 0], xy[:, 1],
                                     np.float32(tolerance))
        assert np.array_equal(fast, grid.clearance_at(xy) <= tolerance)


def _segment_scan_numpy(scan, laser_pose, p, grid):
    """The definition of segment_scan's cut in NumPy (map or no static removal): beams, r, x, y, starts, valid, static count."""
    ranges = np.asarray(scan.ranges, dtype=np.float64)
    valid = scan.valid_returns()
    lx, ly, lth = laser_pose
    beams = np.flatnonzero(valid & (ranges <= p["leg_max_range"]))
    world_angles = scan.angle_min + scan.angle_increment * beams + lth
    r = ranges[beams]
    x, y = lx + r * np.cos(world_angles), ly + r * np.sin(world_angles)
    static = np.zeros(beams.size, dtype=bool)
    if grid is not None:
        static = grid.clearance_at(np.stack([x, y], axis=1)) <= p["static_tolerance"]
    static_before = np.cumsum(static)[~static]
    beams, r, x, y = beams[~static], r[~static], x[~static], y[~static]
    starts = np.zeros(0, dtype=np.int64)
    if beams.size:
        gaps = np.hypot(np.diff(x), np.diff(y))
        jump = p["jump_base"] + p["jump_per_m"] * np.minimum(r[:-1], r[1:])
        starts = np.concatenate([[0], np.flatnonzero((gaps > jump) | (np.diff(static_before) > 0)) + 1])
    return beams, r, x, y, starts, valid, int(np.count_nonzero(static))


@pytest.mark.parametrize("seed", range(6))
def test_segment_scan_equals_its_numpy_definition_bit_for_bit(cfg, grid, seed):
    rng = np.random.default_rng(seed)
    people = [(float(rng.uniform(2, 18)), float(rng.uniform(2, 13)), float(rng.uniform(-3, 3))) for _ in range(4)]
    pose = (float(rng.uniform(3, 17)), float(rng.uniform(3, 12)), float(rng.uniform(-3, 3)))
    scans = [synth_scan(ROOM, pose, people, rng=rng)]
    garbage = rng.uniform(-5, 40, 1081).astype(np.float32)  # and returns of every kind REP-117 knows
    garbage[rng.random(1081) < 0.2] = np.nan
    garbage[rng.random(1081) < 0.1] = np.inf
    garbage[rng.random(1081) < 0.1] = 0.0
    scans.append(LaserScan(stamp=0.0, angle_min=-2.35, angle_max=2.35, angle_increment=4.7 / 1080, range_min=0.1,
                           range_max=30.0, ranges=garbage))
    for scan in scans:
        for g in (grid, None):
            cut = segment_scan(scan, pose, cfg, g)
            beams, r, x, y, starts, valid, static_count = _segment_scan_numpy(scan, pose, cfg, g)
            for got, expected in ((cut.beams, beams), (cut.r, r), (cut.x, x), (cut.y, y), (cut.starts, starts),
                                  (cut.valid, valid), (cut.ranges, np.asarray(scan.ranges, dtype=np.float64))):
                assert got.dtype == expected.dtype and np.array_equal(got, expected, equal_nan=True)
            assert cut.static_returns == static_count and cut.returns == int(valid.sum())
