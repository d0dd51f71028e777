"""`srs replay FILE`: publish a recording on the bus with its original timing.

Two kinds of file:
- an MCAP recording made by `srs record`: every payload goes out byte for byte on its key;
- a ROS 1 bag or ROS 2 bag (sqlite3 / mcap, read with rosbags' AnyReader): its LaserScan and Odometry
  become our `LaserScan` (with the laser mount from ``[bridge]``), `Odometry` and the robot `Pose2D`
  (from odometry, interpolated at each scan's stamp, or a fixed ``--pose`` when the bag has none),
  and a `Clock` follows the bag's time so services with ``bus.use_sim_time=true`` run on it::

    srs replay run.mcap --rate 2 --loop
    srs replay ../shared/laser/leg_tracker_bsd/bags/demo_stationary_simple_environment.bag
    srs replay robot.db3 --scan-topic /front/scan --odom-topic /wheel/odom

`samples_of(path, ...)` yields `TimedSample(t, key, payload)` (t in seconds on the file's clock);
`play(samples, publish, rate, stop)` paces them on the wall clock.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np

from common.contract.config import parse_numbers

log = logging.getLogger("srs.replay")

MCAP_MAGIC = b"\x89MCAP0\r\n"
LATE_WARNING_S = 0.5  # a replay this far behind its schedule (a slow machine at a high rate) is reported


@dataclass(frozen=True)
class TimedSample:
    t: float  # seconds on the recording's clock
    key: str
    payload: bytes


def is_srs_recording(path: Path) -> bool:
    """An MCAP file written by `srs record` (ROS 2 bags in MCAP carry the 'ros2' profile)."""
    if path.is_dir() or path.suffix != ".mcap":
        return False
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            return False
        f.seek(0)
        return make_reader(f).get_header().profile != "ros2"


def mcap_samples(path: Path, heartbeat: str = "") -> Iterator[TimedSample]:
    """The recording's samples; those matching ``heartbeat`` (a key expression) are left out: a recorded
    heartbeat is a past run's process, and replayed it would show a long-gone service alive to the launcher
    and `srs status`."""
    from common.contract.keys import key_matches
    from services.bridge.record import open_recording

    with open_recording(path) as samples:
        for s in samples:
            if heartbeat and key_matches(heartbeat, s.key):
                continue
            yield TimedSample(s.log_time_ns * 1e-9, s.key, s.payload)


def bag_samples(path: Path, keys, bridge: dict, scan_topic: str, odom_topic: str,
                fixed_pose: tuple[float, float, float], clock: bool, offset: float = 0.0) -> Iterator[TimedSample]:
    """A ROS bag's scans and odometry as our messages, in the bag's order and time; every stamp is
    shifted by ``offset`` seconds (a looping replay keeps time running forward, as the tracker and
    the clock expect)."""
    from rosbags.highlevel import AnyReader

    from common.contract import codec
    from common.contract.messages import Clock, Pose2D
    from services.bridge import ros2
    from services.bridge.poses import PoseEstimator

    mount = (bridge["laser_x"], bridge["laser_y"], bridge["laser_theta"])
    poses = PoseEstimator("odom", bridge["pose_horizon"], bridge["pose_max_extrapolation"])
    with AnyReader([path]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        if scan_topic not in topics:
            raise ValueError(f"{path}: no {scan_topic} (topics: {', '.join(sorted(topics)) or 'none'})")
        has_odom = odom_topic in topics
        if not has_odom:
            log.info("%s has no %s: the robot stays at the fixed pose %s", path.name, odom_topic, fixed_pose)
        wanted = [c for c in reader.connections if c.topic in (scan_topic, odom_topic)]
        for connection, log_time_ns, raw in reader.messages(connections=wanted):
            t = log_time_ns * 1e-9
            msg = reader.deserialize(raw, connection.msgtype)
            if connection.topic == odom_topic:
                odom = ros2.odom_from_ros(msg)
                odom.stamp += offset
                poses.add_odom(odom.stamp, odom.x, odom.y, odom.theta)
                yield TimedSample(t, keys.robot_odom, codec.encode(odom))
                continue
            scan = ros2.scan_from_ros(msg, mount)
            scan.stamp += offset
            if clock:
                yield TimedSample(t, keys.sim_clock, codec.encode(Clock(stamp=scan.stamp)))
            pose = poses.pose_at(scan.stamp) if has_odom else fixed_pose
            if pose is not None:
                yield TimedSample(t, keys.robot_pose, codec.encode(
                    Pose2D(stamp=scan.stamp, x=pose[0], y=pose[1], theta=pose[2], frame_id=bridge["map_frame"])))
            yield TimedSample(t, keys.robot_scan, codec.encode(scan))


def play(samples: Iterable[TimedSample], publish: Callable[[str, bytes], None], rate: float = 1.0,
         stop: threading.Event | None = None) -> int:
    """Publish samples at their recorded pace divided by rate; returns how many went out."""
    stop = stop or threading.Event()
    start_wall = first_t = None
    count = 0
    warned = False
    for sample in samples:
        if first_t is None:
            start_wall, first_t = time.monotonic(), sample.t
        due = start_wall + (sample.t - first_t) / rate
        wait = due - time.monotonic()
        if wait > 0 and stop.wait(wait):
            break
        if stop.is_set():
            break
        if -wait > LATE_WARNING_S and not warned:
            log.warning("replay is %.1f s behind schedule (rate %.1f too high for this machine?)", -wait, rate)
            warned = True
        publish(sample.key, sample.payload)
        count += 1
    return count


def _pose(text: str) -> tuple[float, float, float]:
    x, y, theta = parse_numbers(text, (3,), "--pose x,y,theta")
    return x, y, theta


def replay_main(args) -> int:
    from app.options import effective_config, setup_logging
    from common.runtime.node import install_stop_signals
    from common.transport.bus import Bus, BusConfig, keys_from_section

    setup_logging(args.log_level, "replay")
    cfg = effective_config(args)
    keys = keys_from_section(cfg["bus"])
    path = Path(args.file)
    if not path.exists():
        log.error("%s: no such file", path)
        return 2
    if not args.rate > 0:
        log.error("--rate %s: must be > 0", args.rate)
        return 2
    fixed_pose = _pose(args.pose)
    srs_recording = is_srs_recording(path)

    def samples(offset: float) -> Iterator[TimedSample]:
        if srs_recording:
            return mcap_samples(path, keys.heartbeat)  # byte for byte: a loop repeats the recorded stamps
        return bag_samples(path, keys, cfg["bridge"], args.scan_topic, args.odom_topic, fixed_pose,
                           not args.no_clock, offset)

    bus = Bus(BusConfig.from_section(cfg["bus"]), "replay", keys.rid, keys)
    stop = threading.Event()
    install_stop_signals(stop)
    # Give subscribers a moment to see our session before the first sample (Zenoh routes by interest).
    stop.wait(args.start_delay)
    total, offset = 0, 0.0
    try:
        while not stop.is_set():
            span: list[float] = []

            def timed(samples: Iterator[TimedSample]) -> Iterator[TimedSample]:
                for sample in samples:
                    span.append(sample.t)
                    yield sample

            n = play(timed(samples(offset)), bus.publish_bytes, args.rate, stop)
            total += n
            log.info("replayed %d messages from %s", n, path.name)
            if not args.loop or n == 0:
                break
            # The next pass continues the bag's time: one median sample gap after this pass's end.
            offset += span[-1] - span[0] + (float(np.median(np.diff(span))) if len(span) > 1 else 0.1)
    except ValueError as exc:
        log.error("%s", exc)
        return 2
    finally:
        bus.close()
    log.info("done: %d messages", total)
    return 0
