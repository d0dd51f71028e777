"""Far people by motion against the map, and a driving robot that sees static things as static.

In-process simulator scenes (`services.tracker.scenes.scene`): campus with its clutter, the
robot standing at origin A or driving routes. docs/tracker.md lists more seeds
(bench/bench_tracker_scenes.py).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.contract.messages import LaserScan
from services.params import load_config
from services.tracker.motion import RecentScans

pytest.importorskip("motmetrics")
from services.tracker.scenes import scene  # noqa: E402

FAR = ("tracker.far_by_motion=true",)


def scan_of(ranges: np.ndarray, stamp: float) -> LaserScan:
    n = len(ranges)
    return LaserScan(stamp=stamp, angle_min=-math.pi / 2, angle_max=-math.pi / 2 + (n - 1) * math.pi / (n - 1),
                     angle_increment=math.pi / (n - 1), range_min=0.05, range_max=30.0,
                     ranges=np.asarray(ranges, dtype=np.float32))


def test_a_place_seen_through_before_is_motion_a_static_post_is_not_also_from_a_moving_laser():
    params = load_config(None, [])["tracker"]
    recent = RecentScans(params)
    n = 181  # 1 degree beams over 180 degrees, the laser looking along +x
    post = np.array([20.0, 0.0])  # always there
    walker_now = np.array([20.0, 5.0])  # there now; 0.5 and 1 s ago the beams passed it (wall at 28 m)
    assert not recent.free_before(np.array([post, walker_now]), 2.0).any()  # no earlier scans: no evidence
    for k in range(8):  # 0 to 1.75 s, the robot driving and turning
        stamp = 0.25 * k
        laser = (0.3 * k, 0.1 * k, 0.01 * k)
        ranges = np.full(n, 28.0)
        bearings = -math.pi / 2 + np.arange(n) * math.pi / (n - 1) + laser[2]
        to_post = math.atan2(post[1] - laser[1], post[0] - laser[0])
        near = np.abs(bearings - to_post) < math.radians(1.5)
        ranges[near] = math.hypot(post[0] - laser[0], post[1] - laser[1])
        recent.add(scan_of(ranges, stamp), laser)
    moved = recent.free_before(np.array([post, walker_now]), 2.0)
    assert moved.tolist() == [False, True]
    # Behind a wall at 28 m nothing was seen through.
    assert not recent.free_before(np.array([[29.0, 0.0]]), 2.0).any()


@pytest.mark.parametrize("detector", ["geometric", "learned"])
def test_a_driving_robot_tracks_nothing_on_walls_and_mapped_clutter(detector):
    row = scene("campus", clutter="mapped", walkers=0, seed=3, detector=detector, duration=60.0, drive=True,
                min_beams=1, overrides=FAR)
    print(row)
    assert row["frames"] >= 60 * 20 * 0.95 and row["sim_collisions"] == 0
    if detector == "learned":
        assert row["confirmed_tracks"] == 0
    else:  # the rules take one 2-beam piece of a wall 29 m away for a leg, for two scans
        assert row["confirmed_tracks"] <= 1 and row["false_positives"] <= 5


def test_far_people_are_tracked_to_the_lasers_range_by_motion_against_the_map():
    far = scene("campus", clutter="all", walkers=8, seed=3, detector="learned", duration=60.0, min_beams=1, overrides=FAR)
    near = scene("campus", clutter="all", walkers=8, seed=3, detector="learned", duration=60.0, min_beams=1)
    print("far", far, "\nnear", near)
    assert min(far["walking_samples_by_range"].values()) > 500  # people in every band
    assert far["recall_by_range"]["20-30"] >= 0.7 and near["recall_by_range"]["20-30"] < 0.1
    assert far["recall_by_range"]["0-10"] >= 0.95 and far["recall_by_range"]["10-20"] >= 0.9
    assert far["mota"] >= 0.85 and far["idf1"] >= 0.80
    assert far["static_tracks"] == 0  # the unmapped cafe sets, chairs and bins stay put: never a track


# The settings every issue-13 target is measured with (docs/tracker.md, tests/test_tracker_real.py).
REAL = FAR + ('tracker.partner_reacquire="reachable"', "tracker.leg_probability=0.2", "tracker.confirm_moves=2")


def test_a_driving_robot_among_unmapped_clutter_confirms_people_on_evidence_only_they_give():
    """Campus driving, its clutter on (unmapped cafe sets, chairs, bins), 8 passers-by, seed 4.

    With the low threshold of the real settings, and nothing asked of a track but N of M hits, the
    chairs a driving robot sees from new sides become people; with confirm_moves a track must have
    moved, or stood on sure legs (the detector at the old 0.5 threshold saw no more than that).
    """
    real = scene("campus", clutter="all", walkers=8, seed=4, detector="learned", duration=60.0, drive=True,
                 min_beams=1, overrides=REAL)
    eager = scene("campus", clutter="all", walkers=8, seed=4, detector="learned", duration=60.0, drive=True,
                  min_beams=1, overrides=REAL[:-1])
    print("real settings", real, "\nwithout confirm_moves", eager)
    assert real["mota"] >= 0.85 and real["idf1"] >= 0.80 and real["static_tracks"] <= 1
    assert real["recall_by_range"]["0-10"] >= 0.95 and real["sim_collisions"] == 0
    assert eager["mota"] < 0 and eager["false_positives"] > 20 * max(real["false_positives"], 10)
