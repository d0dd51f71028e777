"""`srs record` / `srs replay` / `srs map serve` as real processes on a loopback router."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from common.contract import codec
from common.contract.keys import Keys
from common.contract.messages import Clock, Heartbeat, LaserScan, MapData, Pose2D, Twist
from common.runtime.node import wait_for
from common.transport.bus import Bus
from services.bridge.record import McapRecorder, open_recording
from services.bridge.replay import mcap_samples
from tests.conftest import REPO, SRS, bus_overrides
from tests.shared_data import shared_path

KEYS = Keys()
DEMO_BAG = "laser/leg_tracker_bsd/bags/demo_stationary_simple_environment.bag"


def start(args: list[str], endpoint: str, log: Path) -> subprocess.Popen:
    with open(log, "w") as out:
        proc = subprocess.Popen([*SRS, *args, *bus_overrides(endpoint)], cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    proc.log = log
    return proc


def stop(proc: subprocess.Popen, sig=signal.SIGINT) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        return proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()


class Alive:
    """Which services are up, from their liveliness tokens."""

    def __init__(self, bus: Bus):
        self.keys: set[str] = set()
        self.lock = threading.Lock()
        bus.watch_alive(self._on)

    def _on(self, key: str, up: bool) -> None:
        with self.lock:
            (self.keys.add if up else self.keys.discard)(key)

    def wait(self, service: str, timeout: float = 15.0) -> bool:
        key = KEYS.alive(service, KEYS.rid)
        # The token comes up with the session; give its subscriptions a moment to be routed too.
        ok = wait_for(lambda: key in self.keys, timeout)
        time.sleep(0.3)
        return ok


def sample_messages() -> list[tuple[str, object]]:
    ranges = np.linspace(1.0, 3.0, 361, dtype=np.float32)
    out: list[tuple[str, object]] = []
    for i in range(8):
        t = 100.0 + 0.1 * i
        out.append((KEYS.sim_clock, Clock(stamp=t)))
        out.append((KEYS.robot_pose, Pose2D(stamp=t, x=0.1 * i, y=1.0, theta=0.2)))
        out.append((KEYS.robot_scan, LaserScan(stamp=t, angle_min=-np.pi, angle_max=np.pi, angle_increment=np.pi / 180,
                                               range_min=0.1, range_max=30.0, ranges=ranges + i)))
        out.append((KEYS.robot_cmd_vel, Twist(stamp=t, v=0.3, w=-0.1 * i)))
    return out


def read(path: Path) -> list[tuple[str, bytes, int]]:
    with open_recording(path) as samples:
        return [(s.key, s.payload, s.log_time_ns) for s in samples]


def test_record_then_replay_is_byte_identical(router_endpoint, bus_config, tmp_path):
    bus = Bus(bus_config, "test", "t1", KEYS)
    alive = Alive(bus)
    try:
        recorder = start(["record", str(tmp_path / "run.mcap")], router_endpoint, tmp_path / "record.log")
        assert alive.wait("record"), recorder.log.read_text()
        sent = []
        for key, msg in sample_messages():
            payload = codec.encode(msg)
            bus.publish_bytes(key, payload)
            sent.append((key, payload))
            if key == KEYS.robot_pose:  # a service's heartbeat is this run's process, not data: not recorded
                bus.publish(KEYS.heartbeat_for("planner", "r1"), Heartbeat(stamp=time.time(), service="planner",
                                                                          instance="r1", pid=1))
            time.sleep(0.01 if key != KEYS.robot_cmd_vel else 0.06)  # an uneven rhythm to reproduce
        time.sleep(0.3)
        assert stop(recorder) == 0, recorder.log.read_text()
        recorded = read(tmp_path / "run.mcap")
        assert [(k, p) for k, p, _ in recorded] == sent

        replayed: list[tuple[str, bytes, int]] = []
        bus.subscribe(f"{KEYS.namespace}/**", lambda k, p: replayed.append((k, p, time.time_ns())))
        replay = start(["replay", str(tmp_path / "run.mcap"), "--start-delay", "0.3"], router_endpoint,
                       tmp_path / "replay.log")
        assert replay.wait(20) == 0, replay.log.read_text()
        assert wait_for(lambda: len(replayed) >= len(sent), 2.0)
        assert [(k, p) for k, p, _ in replayed] == sent  # byte for byte, in order
        # ... and with the original rhythm: the gaps between messages (10 ms and 60 ms) are kept, typically
        # to a few ms (a loaded 2-core machine delays a single one now and then), and no drift accumulates.
        gaps_recorded = np.diff([t for _, _, t in recorded]) * 1e-9
        gaps_replayed = np.diff([t for _, _, t in replayed]) * 1e-9
        assert np.median(np.abs(gaps_recorded - gaps_replayed)) < 0.01
        assert np.max(np.abs(gaps_recorded - gaps_replayed)) < 0.1
        assert abs(gaps_replayed.sum() - gaps_recorded.sum()) < 0.05
    finally:
        bus.close()


def test_replay_leaves_out_the_heartbeats_of_a_recording_made_with_them(tmp_path):
    recorder = McapRecorder(tmp_path / "with_health.mcap")
    beat = codec.encode(Heartbeat(stamp=1.0, service="planner", instance="r1", pid=1))
    recorder.add(KEYS.sim_clock, codec.encode(Clock(stamp=1.0)), 1_000_000_000)
    recorder.add(KEYS.heartbeat_for("planner", "r1"), beat, 1_100_000_000)
    recorder.add(KEYS.sim_clock, codec.encode(Clock(stamp=1.2)), 1_200_000_000)
    recorder.close()
    assert len(read(tmp_path / "with_health.mcap")) == 3
    assert [s.key for s in mcap_samples(tmp_path / "with_health.mcap", KEYS.heartbeat)] == [KEYS.sim_clock] * 2


def test_replay_of_a_ros1_bag_publishes_scans_pose_and_clock(router_endpoint, bus_config, tmp_path):
    bag = shared_path(DEMO_BAG)
    bus = Bus(bus_config, "test", "t1", KEYS)
    got: dict[str, list] = {KEYS.robot_scan: [], KEYS.robot_pose: [], KEYS.sim_clock: []}
    for key, cls in ((KEYS.robot_scan, LaserScan), (KEYS.robot_pose, Pose2D), (KEYS.sim_clock, Clock)):
        bus.subscribe_decoded(key, cls, lambda k, m: got[k].append(m))
    replay = start(["replay", str(bag), "--rate", "3", "--pose", "1,2,0.5", "--set", "bridge.laser_x=0.1"],
                   router_endpoint, tmp_path / "replay.log")
    try:
        assert wait_for(lambda: len(got[KEYS.robot_scan]) >= 10, 20.0), replay.log.read_text()
    finally:
        stop(replay)
        bus.close()
    scans = got[KEYS.robot_scan]
    assert all(s.consistency_error() == "" and s.mount_x == 0.1 and s.frame_id == "laser" for s in scans)
    assert scans[0].stamp == pytest.approx(1403201183.698857, abs=0.2)  # the bag's own header stamps
    stamps = np.array([s.stamp for s in scans])
    assert np.all(np.diff(stamps) > 0) and np.median(np.diff(stamps)) == pytest.approx(0.1, abs=0.02)
    pose = got[KEYS.robot_pose][0]
    assert (pose.x, pose.y, pose.theta) == (1.0, 2.0, 0.5)  # the bag has no odometry: the fixed pose
    assert {c.stamp for c in got[KEYS.sim_clock]} >= set(stamps[:5])  # the clock follows the bag


def srs_has_map_serve() -> bool:
    from app.cli import build_parser

    try:
        build_parser().parse_args(["map", "serve", "plaza"])
    except SystemExit:
        return False
    return True


def test_map_serve_answers_the_map_queryable(router_endpoint, bus_config, tmp_path):
    # `srs map serve` once app.map_cli adds it; until then the same function behind a one-off parser.
    has_serve = srs_has_map_serve()
    runner = [] if has_serve else [
        "-c", "import argparse, sys; from services.bridge.map_server import add_map_serve_parser; "
              "p = argparse.ArgumentParser(); add_map_serve_parser(p.add_subparsers()); "
              "a = p.parse_args(sys.argv[1:]); sys.exit(a.func(a))"]
    argv = ([*SRS, "map"] if has_serve else [sys.executable, *runner]) + ["serve", "plaza", *bus_overrides(router_endpoint)]
    with open(tmp_path / "map.log", "w") as out:
        proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, cwd=Path(__file__).resolve().parents[1])
    bus = Bus(bus_config, "test", "t1", KEYS)
    try:
        assert wait_for(lambda: bool(bus.get(KEYS.map, MapData, timeout=0.5)), 20.0), (tmp_path / "map.log").read_text()
        from common.world.map_source import map_from_message
        from common.world.maps import load_map

        grid = map_from_message(bus.get(KEYS.map, MapData)[0])
        assert grid.content_hash == load_map("plaza").content_hash
    finally:
        bus.close()
        assert stop(proc, signal.SIGTERM) == 0, (tmp_path / "map.log").read_text()


def test_replayed_bag_through_the_tracker_yields_tracks(router_endpoint, bus_config, tmp_path):
    pytest.importorskip("services.tracker.node", reason="the tracker service (services.tracker) is not in this checkout")
    from common.contract.messages import PeopleTracks

    bag = shared_path(DEMO_BAG)
    bus = Bus(bus_config, "test", "t1", KEYS)
    alive = Alive(bus)
    tracks: list[PeopleTracks] = []
    bus.subscribe_decoded(KEYS.tracker_people, PeopleTracks, lambda _k, m: tracks.append(m))
    tracker = start(["tracker", "--no-map"], router_endpoint, tmp_path / "tracker.log")  # on the replay's Clock
    replay = None
    try:
        assert alive.wait("tracker"), tracker.log.read_text()
        replay = start(["replay", str(bag), "--rate", "3"], router_endpoint, tmp_path / "replay.log")
        assert wait_for(lambda: any(t.state == "confirmed" for m in tracks for t in m.tracks), 40.0), \
            (tracker.log.read_text(), replay.log.read_text())
    finally:
        if replay is not None:
            stop(replay)
        stop(tracker)
        bus.close()
    assert tracks[0].stamp == pytest.approx(1403201183.7, abs=1.0)  # tracks carry the bag's stamps
    confirmed = [t for m in tracks for t in m.tracks if t.state == "confirmed"]
    assert all(np.hypot(t.x, t.y) < 30.0 for t in confirmed)  # in the laser's range around the fixed pose


def test_bag_samples_map_scans_and_shift_stamps_for_loops():
    import itertools

    from common.contract.config import load_config
    from services.bridge import params as _params  # noqa: F401  (declares [bridge])
    from services.bridge.replay import bag_samples

    bag = shared_path(DEMO_BAG)
    bridge = load_config(None, ["bridge.laser_theta=0.5"], sections=["bridge"])["bridge"]

    def first(offset: float) -> list:
        return list(itertools.islice(bag_samples(bag, KEYS, bridge, "/scan", "/odom", (0.0, 0.0, 0.0), True, offset), 6))

    plain, shifted = first(0.0), first(125.0)
    assert [s.key for s in plain] == [KEYS.sim_clock, KEYS.robot_pose, KEYS.robot_scan] * 2
    assert [s.t for s in plain] == [s.t for s in shifted]  # the pace is the bag's
    scan, later = codec.decode(plain[2].payload, LaserScan), codec.decode(shifted[2].payload, LaserScan)
    assert later.stamp - scan.stamp == pytest.approx(125.0) and scan.mount_theta == 0.5
    assert codec.decode(shifted[0].payload, Clock).stamp == later.stamp
    np.testing.assert_array_equal(scan.ranges, later.ranges)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_ros2_bag_with_odometry_gives_the_pose_at_each_scan_stamp(tmp_path, storage):
    """A ROS 2 bag (written here with rosbags) with /scan and /odom: the pose comes from odometry."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from common.contract.config import load_config
    from common.contract.messages import Odometry
    from services.bridge import params as _params  # noqa: F401  (declares [bridge])
    from services.bridge import ros2
    from services.bridge.replay import bag_samples

    ros = ros2.RosTypes("jazzy")
    bag = tmp_path / "run"
    with Writer(bag, version=9, storage_plugin=getattr(StoragePlugin, storage.upper())) as writer:
        scan_c = writer.add_connection("/scan", ros2.LASER_SCAN, typestore=ros.store)
        odom_c = writer.add_connection("/odom", ros2.ODOMETRY, typestore=ros.store)
        for i in range(20):  # odometry at 20 Hz, driving +x at 0.5 m/s; scans at 10 Hz between odom stamps
            t = 50.0 + 0.05 * i
            odom = Odometry(stamp=t, x=0.5 * (t - 50.0), y=0.0, theta=0.0, v=0.5, w=0.0)
            writer.write(odom_c, int(t * 1e9), ros.serialize(ros2.odom_to_ros(ros, odom), ros2.ODOMETRY))
            if i % 2 == 1:
                scan = LaserScan(stamp=t - 0.025, angle_min=-1.0, angle_max=1.0, angle_increment=0.5, range_min=0.1,
                                 range_max=10.0, ranges=np.full(5, 2.0, np.float32))
                writer.write(scan_c, int(t * 1e9), ros.serialize(ros2.scan_to_ros(ros, scan), ros2.LASER_SCAN))
    bridge = load_config(None, [], sections=["bridge"])["bridge"]
    samples = list(bag_samples(bag, KEYS, bridge, "/scan", "/odom", (9.0, 9.0, 0.0), False))
    assert KEYS.sim_clock not in {s.key for s in samples}  # clock=False
    poses = [codec.decode(s.payload, Pose2D) for s in samples if s.key == KEYS.robot_pose]
    scans = [codec.decode(s.payload, LaserScan) for s in samples if s.key == KEYS.robot_scan]
    assert len(scans) == len(poses) == 10 and len([s for s in samples if s.key == KEYS.robot_odom]) == 20
    for pose, scan in zip(poses, scans):
        assert pose.stamp == scan.stamp
        assert pose.x == pytest.approx(0.5 * (scan.stamp - 50.0), abs=1e-6)  # interpolated, not the fixed pose
