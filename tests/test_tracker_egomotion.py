"""Ego-motion without odometry: the laser's pose from its scans, and people confirmed only once they moved.

A platform drives and turns through a room with leg-sized posts and no map; one person walks.
In the laser frame every post moves with the platform. With `ScanOdometry` the posts stay put,
and with ``confirm_moves`` a track is confirmed only once its legs stood where the
recent scans saw through: the posts never are, the walking person is.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.contract.config import load_config
from common.contract.keys import Keys
from common.contract.messages import Pose2D
from services.tracker import params as _params  # noqa: F401  (declares [tracker])
from services.tracker.core import TrackerCore
from services.tracker.scanmatch import ScanOdometry
from services.tracker.synthetic import Room, synth_scan

POSTS = [(x, y, x + 0.1, y + 0.1) for x, y in ((5.0, 9.0), (5.4, 9.1), (7.0, 5.0), (11.0, 8.0), (12.0, 4.5),
                                              (9.0, 10.5), (13.5, 9.5), (4.0, 4.0))]
ROOM = Room(bounds=(0.0, 0.0, 20.0, 15.0), pillars=POSTS)
DT = 0.1  # 10 Hz, as leg_tracker's recordings


def laser_pose(t: float) -> tuple[float, float, float]:
    """Drives at 0.6 m/s while turning 0.25 rad/s, then the other way."""
    turn = 0.25 * t if t < 6 else 1.5 - 0.25 * (t - 6)
    return (2.0 + 0.6 * t * math.cos(0.2), 7.0 + 0.6 * t * math.sin(0.2), turn - 0.3)


def walker(t: float) -> np.ndarray:
    return np.array([[9.0, 2.0 + 0.8 * t, math.pi / 2, 2 * math.pi * 0.9 * t]])


def scans(seconds: float = 10.0):
    rng = np.random.default_rng(3)
    for k in range(int(seconds / DT)):
        t = k * DT
        yield t, synth_scan(ROOM, laser_pose(t), walker(t), stamp=t, beams=768, range_max=30.0, rng=rng)


def relative(a, b):
    """Pose b in the frame of pose a."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, (b[2] - a[2] + math.pi) % (2 * math.pi) - math.pi])


def test_scan_odometry_follows_a_driving_turning_laser():
    odometry = ScanOdometry()
    start = laser_pose(0.0)
    errors = []
    for t, scan in scans():
        estimate = odometry.update(scan)
        truth = relative(start, laser_pose(t))
        errors.append(np.abs(np.array(estimate) - truth))
    errors = np.array(errors)
    print("scan odometry: final error", errors[-1], "max", errors.max(axis=0))
    assert odometry.failed == 0
    # 6 m driven and 1.5 rad turned: drift of centimetres, not the metres the laser frame would show.
    assert errors[:, 0].max() < 0.1 and errors[:, 1].max() < 0.1 and errors[:, 2].max() < 0.02


def confirmed_positions(overrides: dict, ego: bool):
    params = dict(load_config(None, [], sections=["tracker"])["tracker"], **overrides)
    core = TrackerCore(params, Keys(), grid=None)
    odometry = ScanOdometry()
    start = laser_pose(0.0)
    rows = []
    for t, scan in scans():
        x, y, th = odometry.update(scan) if ego else (0.0, 0.0, 0.0)
        core.on_message(core.keys.robot_pose, Pose2D(stamp=t, x=x, y=y, theta=th, frame_id="odom"), t)
        out = core.process_scan(scan)
        for track in out.tracks:
            if track.state == "confirmed":
                # Back to the room: the estimate's frame is the first laser pose (the truth's, for the check).
                c, s = math.cos(start[2]), math.sin(start[2])
                if ego:
                    px, py = start[0] + c * track.x - s * track.y, start[1] + s * track.x + c * track.y
                else:
                    lp = laser_pose(t)
                    cl, sl = math.cos(lp[2]), math.sin(lp[2])
                    px, py = lp[0] + cl * track.x - sl * track.y, lp[1] + sl * track.x + cl * track.y
                rows.append((t, track.track_id, px, py))
    return rows


def near_posts(rows) -> int:
    centres = np.array([(0.5 * (a + c), 0.5 * (b + d)) for a, b, c, d in POSTS])
    return sum(1 for _, _, x, y in rows if np.min(np.hypot(centres[:, 0] - x, centres[:, 1] - y)) < 0.4)


@pytest.mark.parametrize("detector", ["geometric", "learned"])
def test_posts_seen_from_a_moving_platform_are_not_people_once_it_must_move(detector):
    laser_frame = confirmed_positions({"detector": detector}, ego=False)
    moving = confirmed_positions({"detector": detector, "confirm_moves": 2}, ego=True)
    on_posts = near_posts(moving)
    person = [(t, x, y) for t, _, x, y in moving if math.hypot(x - walker(t)[0, 0], y - walker(t)[0, 1]) < 0.4]
    print(f"{detector}: laser frame {len(laser_frame)} confirmed rows ({near_posts(laser_frame)} on posts); "
          f"scan odometry + motion: {len(moving)} rows, {on_posts} on posts, {len(person)} on the person")
    if detector == "geometric":
        assert near_posts(laser_frame) > 20  # the posts fool the rules, and they "move" in the laser frame
    assert on_posts == 0
    assert len(person) >= 50 and len(moving) - len(person) <= 5  # the walker, from within a second or two
