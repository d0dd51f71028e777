"""Offline tracking of a recorded bag: ROS 1 .bag or ROS 2 folder / .mcap, via ``rosbags``.

The scans (sensor_msgs/LaserScan) go through the same `TrackerCore` as online. With an odometry
topic (nav_msgs/Odometry) the laser's pose in the odometry's fixed frame is interpolated at each
scan's stamp (header stamps; yaw unwrapped first) and tracks are in that frame (REP-105: odom);
without it they are in the laser frame, or, with ``scan_odometry``, in the frame of the first scan
with the laser's pose matched scan to scan. The odometry is taken as the laser's pose unless a
mount offset is given (`mount`).

With a map (``grid``), static removal is the live tracker's: returns on the map's blocked pixels
are background, each scan judged at its own interpolated pose. The odometry frame is the map
frame unless ``map_offset`` (the odometry frame's origin in the map: x, y, theta) says otherwise;
tracks are then in the map frame. Without a map the learnt background does static removal::

    summary = track_bag("run.bag", "/scan", odom_topic="/odom", tracks_csv="tracks.csv",
                        detections_csv="detections.csv", params=cfg["tracker"])
    summary = track_bag(..., grid=load_map("site.yaml"), map_offset=(2.0, -1.0, 0.1))

tracks.csv: ``stamp,track_id,x,y,vx,vy,partner`` (one row per confirmed track per scan; partner
0/1, the person beside the laser at the start, see `services.tracker.partner`).
detections.csv: ``stamp,kind,x,y`` with kind ``leg`` or ``person``.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.contract.keys import Keys
from common.contract.messages import LaserScan, Pose2D
from services.tracker.core import TrackerCore

TRACK_COLUMNS = ("stamp", "track_id", "x", "y", "vx", "vy", "partner")
DETECTION_COLUMNS = ("stamp", "kind", "x", "y")
# A scan farther than this from the nearest odometry message has no trustworthy pose: skipped.
MAX_ODOM_GAP_S = 0.5


class BagError(ValueError):
    """The bag cannot be read or lacks the requested topics; the text says which."""


@dataclass
class BagSummary:
    scans: int = 0
    tracked: int = 0
    skipped_no_odom: int = 0
    track_rows: int = 0
    detection_rows: int = 0
    static_returns: int = 0  # returns found to be background (on the map, or learnt)
    frame: str = "laser"
    tracker_stats: dict[str, Any] = field(default_factory=dict)


def stamp_of(header) -> float:
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


def yaw_of(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def scan_from_ros(msg) -> LaserScan:
    return LaserScan(stamp=stamp_of(msg.header), angle_min=float(msg.angle_min), angle_max=float(msg.angle_max),
                     angle_increment=float(msg.angle_increment), range_min=float(msg.range_min),
                     range_max=float(msg.range_max), ranges=np.asarray(msg.ranges, dtype=np.float32),
                     frame_id=msg.header.frame_id or "laser", time_increment=float(msg.time_increment),
                     scan_time=float(msg.scan_time))


class OdomTrack:
    """Odometry poses over time, interpolated at any stamp inside (or near) the recording."""

    def __init__(self, stamps, x, y, yaw, frame: str):
        order = np.argsort(stamps, kind="stable")
        self.t = np.asarray(stamps, dtype=float)[order]
        self.x = np.asarray(x, dtype=float)[order]
        self.y = np.asarray(y, dtype=float)[order]
        self.yaw = np.unwrap(np.asarray(yaw, dtype=float)[order])
        self.frame = frame

    def pose_at(self, stamp: float) -> tuple[float, float, float] | None:
        if len(self.t) == 0:
            return None
        i = int(np.searchsorted(self.t, stamp))
        gap = min(abs(stamp - self.t[max(i - 1, 0)]), abs(self.t[min(i, len(self.t) - 1)] - stamp))
        if gap > MAX_ODOM_GAP_S:
            return None
        return (float(np.interp(stamp, self.t, self.x)), float(np.interp(stamp, self.t, self.y)),
                float(np.interp(stamp, self.t, self.yaw)))


# The message type each topic kind must carry.
MSGTYPES = {"scan": "sensor_msgs/msg/LaserScan", "odometry": "nav_msgs/msg/Odometry"}


def _connections(reader, topic: str, kind: str):
    conns = [c for c in reader.connections if c.topic == topic]
    topics = ", ".join(sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})) or "none"
    if not conns:
        raise BagError(f"no {kind} topic {topic!r} in the bag; it has: {topics}")
    wrong = sorted({c.msgtype for c in conns if c.msgtype != MSGTYPES[kind]})
    if wrong:
        raise BagError(f"{kind} topic {topic!r} carries {', '.join(wrong)}, not {MSGTYPES[kind].replace('/msg/', '/')}")
    return conns


def read_odometry(reader, topic: str) -> OdomTrack:
    stamps, xs, ys, yaws, frame = [], [], [], [], "odom"
    for conn, _, raw in reader.messages(connections=_connections(reader, topic, "odometry")):
        msg = reader.deserialize(raw, conn.msgtype)
        stamps.append(stamp_of(msg.header))
        xs.append(msg.pose.pose.position.x)
        ys.append(msg.pose.pose.position.y)
        yaws.append(yaw_of(msg.pose.pose.orientation))
        frame = msg.header.frame_id or frame
    return OdomTrack(stamps, xs, ys, yaws, frame)


def compose(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """Pose ``b`` (given in the frame of pose ``a``) in ``a``'s parent frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


def track_bag(bag: str | Path, scan_topic: str, *, tracks_csv: str | Path, params: dict[str, Any],
              odom_topic: str | None = None, detections_csv: str | Path | None = None,
              mount: tuple[float, float, float] = (0.0, 0.0, 0.0), grid=None,
              map_offset: tuple[float, float, float] = (0.0, 0.0, 0.0), scan_odometry: bool = False) -> BagSummary:
    """Track people through a bag and write the CSV files; returns counts.

    grid: the map (an `OccupancyGrid`) for static removal, tracks in its frame; map_offset: the
    odometry frame (or, without odometry, the laser) in the map frame. scan_odometry: without an
    odometry topic, the laser's pose from its own scans (`services.tracker.scanmatch`): tracks are
    then in the frame of the first scan (``scan_odometry``), where static things stay put.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError

    path = Path(bag)
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    from services.tracker.scanmatch import ScanOdometry

    core = TrackerCore(params, Keys(), grid=grid)
    summary = BagSummary()
    matcher = ScanOdometry() if scan_odometry and not odom_topic else None
    try:
        with AnyReader([path]) as reader:
            odom = read_odometry(reader, odom_topic) if odom_topic else None
            summary.frame = "map" if grid is not None else odom.frame if odom is not None else \
                "scan_odometry" if matcher is not None else ""
            scan_conns = _connections(reader, scan_topic, "scan")
            with open(tracks_csv, "w", newline="") as tf, _maybe_open(detections_csv) as df:
                tracks_out = csv.writer(tf)
                tracks_out.writerow(TRACK_COLUMNS)
                dets_out = csv.writer(df) if df is not None else None
                if dets_out is not None:
                    dets_out.writerow(DETECTION_COLUMNS)
                for conn, _, raw in reader.messages(connections=scan_conns):
                    scan = scan_from_ros(reader.deserialize(raw, conn.msgtype))
                    scan.mount_x, scan.mount_y, scan.mount_theta = mount
                    summary.scans += 1
                    if odom is not None:
                        pose = odom.pose_at(scan.stamp)
                        if pose is None:
                            summary.skipped_no_odom += 1
                            continue
                    elif matcher is not None:
                        pose = matcher.update(scan)
                    else:
                        pose = (0.0, 0.0, 0.0)
                        summary.frame = summary.frame or scan.frame_id
                    if grid is not None:
                        pose = compose(map_offset, pose)
                    core.on_message(core.keys.robot_pose, Pose2D(stamp=scan.stamp, x=pose[0], y=pose[1], theta=pose[2],
                                                                 frame_id=summary.frame), scan.stamp)
                    out = core.process_scan(scan)
                    if out is None:
                        continue
                    summary.tracked += 1
                    summary.static_returns += core.last_detections.static_returns
                    stamp = f"{out.stamp:.6f}"
                    for t in out.tracks:
                        if t.state == "confirmed":
                            tracks_out.writerow([stamp, t.track_id, f"{t.x:.4f}", f"{t.y:.4f}", f"{t.vx:.4f}",
                                                 f"{t.vy:.4f}", int(t.partner)])
                            summary.track_rows += 1
                    if dets_out is not None:
                        det = core.last_detections
                        for kind, points in (("leg", det.legs), ("person", det.people)):
                            for x, y in points:
                                dets_out.writerow([stamp, kind, f"{x:.4f}", f"{y:.4f}"])
                                summary.detection_rows += 1
    except AnyReaderError as exc:
        raise BagError(f"{path}: cannot read the bag ({exc})") from None
    summary.tracker_stats = core.stats()
    return summary


class _NullContext:
    def __enter__(self):
        return None

    def __exit__(self, *exc):
        return False


def _maybe_open(path):
    return open(path, "w", newline="") if path is not None else _NullContext()
