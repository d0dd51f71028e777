"""`srs track` on bags written here (ROS 1 and ROS 2, rosbags), and `srs tracker` as a process on Zenoh."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from common.contract import codec
from common.contract.keys import Keys
from common.contract.messages import PeopleTracks, Pose2D
from common.transport.bus import Bus
from common.world.map_source import map_to_message
from services.tracker.synthetic import Room, synth_scan
from tests.conftest import REPO, SRS, bus_overrides

ROOM = Room(bounds=(0.0, 0.0, 20.0, 15.0))
DT = 0.05
PERSON_START, PERSON_V = np.array([8.0, 4.0]), np.array([0.0, 0.6])
T0 = 100.0  # bag stamps start here (seconds)


def robot_pose(t: float) -> tuple[float, float, float]:
    """The robot drives forward while turning gently (the odometry frame is the room's frame here)."""
    return (2.0 + 0.3 * t, 7.0 + 0.05 * t, 0.1 * t - 0.3)


def person(t: float) -> np.ndarray:
    xy = PERSON_START + PERSON_V * t
    return np.array([[xy[0], xy[1], math.pi / 2, 2 * math.pi * 0.9 * t]])


def write_bag(path: Path, version: int, duration: float = 4.0, storage: str = "sqlite3", room: Room = ROOM,
              odom_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
    """A bag with /scan (sensor_msgs/LaserScan) at 20 Hz and /odom (nav_msgs/Odometry) at 50 Hz.

    version 1: a ROS 1 .bag file; version 2: a ROS 2 bag folder with ``storage`` sqlite3 or mcap.
    odom_origin: where the odometry frame's origin lies in the room (the odometry is relative to it).
    """
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]

    def header(t: float, frame: str):
        stamp = Time(sec=int(t), nanosec=int(round((t - int(t)) * 1e9)))
        return Header(seq=0, stamp=stamp, frame_id=frame) if version == 1 else Header(stamp=stamp, frame_id=frame)

    def odom(t: float):  # t from the start; stamps are T0 + t
        ox, oy, oth = odom_origin
        rx, ry, yaw = robot_pose(t)
        c, s = math.cos(oth), math.sin(oth)
        x, y, yaw = c * (rx - ox) + s * (ry - oy), -s * (rx - ox) + c * (ry - oy), yaw - oth
        pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                           orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))
        zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        return T["nav_msgs/msg/Odometry"](
            header=header(T0 + t, "odom"), child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero),
                                                             covariance=np.zeros(36)))

    rng = np.random.default_rng(0)
    events = [(k * 0.02, "odom") for k in range(int(duration / 0.02) + 1)] + [(0.01 + k * DT, "scan") for k in range(int(duration / DT))]
    events.sort()
    if version == 1:
        from rosbags.rosbag1 import Writer
        writer = Writer(path)
        serialize = ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer
        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3)
        serialize = ts.serialize_cdr
    with writer:
        c_odom = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        c_scan = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        for t, kind in events:
            if kind == "odom":
                writer.write(c_odom, int((T0 + t) * 1e9), serialize(odom(t), "nav_msgs/msg/Odometry"))
            else:
                s = synth_scan(room, robot_pose(t), person(t), stamp=T0 + t, rng=rng)
                msg = T["sensor_msgs/msg/LaserScan"](
                    header=header(T0 + t, "laser"), angle_min=s.angle_min, angle_max=s.angle_max,
                    angle_increment=s.angle_increment, time_increment=0.0, scan_time=DT, range_min=s.range_min,
                    range_max=s.range_max, ranges=s.ranges, intensities=np.zeros(0, dtype=np.float32))
                writer.write(c_scan, int((T0 + t) * 1e9), serialize(msg, "sensor_msgs/msg/LaserScan"))


def read_csv(path: Path) -> tuple[list[str], list[dict]]:
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames), list(reader)


def srs(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([*SRS, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("kind", ["ros1", "ros2_sqlite3", "ros2_mcap_file"])
def test_srs_track_round_trip_on_a_written_bag_in_the_odom_frame(tmp_path, kind):
    if kind == "ros1":
        bag = tmp_path / "run.bag"
        write_bag(bag, 1)
    else:
        write_bag(tmp_path / "run_ros2", 2, storage=kind.split("_")[1])
        bag = tmp_path / "run_ros2"
        if kind == "ros2_mcap_file":
            bag = next(bag.glob("*.mcap"))  # a bare .mcap file reads too
    tracks, dets = tmp_path / "tracks.csv", tmp_path / "detections.csv"
    done = srs("track", str(bag), "--scan-topic", "/scan", "--odom-topic", "/odom", "--out", str(tracks),
               "--detections", str(dets))
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["scans"] == 80 and summary["tracked"] == 80 and summary["frame"] == "odom"
    columns, rows = read_csv(tracks)
    assert columns == ["stamp", "track_id", "x", "y", "vx", "vy", "partner"]
    assert len(rows) > 40 and {r["track_id"] for r in rows} == {rows[0]["track_id"]}
    for r in rows[-10:]:  # the person, in the odometry frame (= the room's), while the robot drives and turns
        t = float(r["stamp"]) - T0
        truth = PERSON_START + PERSON_V * t
        assert math.hypot(float(r["x"]) - truth[0], float(r["y"]) - truth[1]) < 0.2
        assert math.hypot(float(r["vx"]) - PERSON_V[0], float(r["vy"]) - PERSON_V[1]) < 0.3
        assert r["partner"] in ("0", "1")
    columns, det_rows = read_csv(dets)
    assert columns == ["stamp", "kind", "x", "y"]
    assert {r["kind"] for r in det_rows} == {"leg", "person"}


def test_srs_track_without_odometry_is_in_the_laser_frame_and_bad_topics_are_errors(tmp_path):
    bag = tmp_path / "run.bag"
    write_bag(bag, 1, duration=3.0)
    tracks = tmp_path / "tracks.csv"
    done = srs("track", str(bag), "--scan-topic", "/scan", "--out", str(tracks))
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["frame"] == "laser"
    _, rows = read_csv(tracks)
    r = rows[-1]
    t = float(r["stamp"]) - T0
    x, y, yaw = robot_pose(t)
    dx, dy = PERSON_START + PERSON_V * t - (x, y)
    expected = (math.cos(yaw) * dx + math.sin(yaw) * dy, -math.sin(yaw) * dx + math.cos(yaw) * dy)
    assert math.hypot(float(r["x"]) - expected[0], float(r["y"]) - expected[1]) < 0.25



def test_srs_track_with_a_map_removes_static_posts_and_tracks_in_the_map_frame(tmp_path, capsys):
    """Leg-sized posts on the map, the robot driving and turning: only the person is tracked, in map coordinates.

    The odometry frame starts 1 m along, 0.5 m up and turned 0.2 rad in the map (--map-offset).
    """
    from app.cli import main
    from common.world.maps import save_map_server

    posts = [(x, y, x + 0.12, y + 0.12) for x, y in ((5.0, 9.0), (5.4, 9.1), (7.0, 5.0), (11.0, 8.0), (12.0, 4.5))]
    room = Room(bounds=ROOM.bounds, pillars=posts)
    offset = (1.0, 0.5, 0.2)
    bag = tmp_path / "run.bag"
    write_bag(bag, 1, room=room, odom_origin=offset)
    save_map_server(room.grid(resolution=0.05), tmp_path / "room.yaml")
    tracks, dets = tmp_path / "tracks.csv", tmp_path / "detections.csv"
    assert main(["track", str(bag), "--scan-topic", "/scan", "--odom-topic", "/odom", "--out", str(tracks),
                 "--detections", str(dets), "--map", str(tmp_path / "room.yaml"), "--map-offset", "1,0.5,0.2"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frame"] == "map" and summary["tracked"] == 80 and summary["static_returns"] > 80 * 500
    _, rows = read_csv(tracks)
    assert len(rows) > 40 and len({r["track_id"] for r in rows}) == 1  # the person, never a post
    for r in rows[-10:]:
        truth = PERSON_START + PERSON_V * (float(r["stamp"]) - T0)
        assert math.hypot(float(r["x"]) - truth[0], float(r["y"]) - truth[1]) < 0.2
    _, det_rows = read_csv(dets)  # no leg is ever found on a post: its returns are the map's
    centres = np.array([(0.5 * (a + c), 0.5 * (b + d)) for a, b, c, d in posts])
    legs = np.array([(float(r["x"]), float(r["y"])) for r in det_rows if r["kind"] == "leg"])
    assert np.min(np.hypot(*(legs[:, None] - centres[None]).transpose(2, 0, 1))) > 0.3

    broken = tmp_path / "broken.yaml"
    broken.write_text("image: missing.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    for spec in (str(broken), str(tmp_path / "absent.yaml"), "no_such_world"):
        assert main(["track", str(bag), "--scan-topic", "/scan", "--out", str(tracks), "--map", spec]) == 2
        err = capsys.readouterr().err
        assert "--map" in err and "does not load" in err
    assert main(["track", str(bag), "--scan-topic", "/scan", "--out", str(tracks), "--map-offset", "1,nan,0"]) == 2
    assert "--map-offset" in capsys.readouterr().err


def test_srs_track_names_what_is_wrong_with_the_bag(tmp_path, capsys):
    from app.cli import main  # in-process: the same command, without a process start per error

    bag = tmp_path / "run.bag"
    write_bag(bag, 1, duration=0.5)
    tracks = tmp_path / "tracks.csv"
    assert main(["track", str(bag), "--scan-topic", "/nope", "--out", str(tracks)]) == 1
    err = capsys.readouterr().err
    assert "no scan topic '/nope'" in err and "/scan (sensor_msgs/msg/LaserScan)" in err
    assert main(["track", str(bag), "--scan-topic", "/scan", "--odom-topic", "/scan", "--out", str(tracks)]) == 1
    assert "not nav_msgs/Odometry" in capsys.readouterr().err
    assert main(["track", str(tmp_path / "absent.bag"), "--scan-topic", "/scan", "--out", str(tracks)]) == 1
    assert "no such bag" in capsys.readouterr().err
    assert main(["track", str(bag), "--scan-topic", "/scan", "--out", str(tracks), "--laser-mount", "1,2"]) == 2
    assert "expected X,Y,THETA (three finite numbers)" in capsys.readouterr().err


def test_srs_tracker_node_fetches_the_map_and_tracks_over_zenoh(tmp_path, router_endpoint, bus_config):
    keys = Keys()
    # The map server's part (the simulator's, or `srs map serve`): answer the map queryable.
    map_server = Bus(bus_config, "map", "test", keys)
    map_bytes = codec.encode(map_to_message(ROOM.grid(resolution=0.05)))
    map_server.serve(keys.map, lambda payload: map_bytes)
    log = tmp_path / "tracker.log"
    with log.open("w") as log_file:
        node = subprocess.Popen([*SRS, "tracker", *bus_overrides(router_endpoint), "--set", "bus.use_sim_time=false"],
                                cwd=REPO, stdout=subprocess.DEVNULL, stderr=log_file)
    bus = Bus(bus_config, "test", "cli", keys)
    got: list[PeopleTracks] = []
    try:
        bus.subscribe_decoded(keys.tracker_people, PeopleTracks, lambda k, m: got.append(m))
        deadline = time.monotonic() + 20.0
        while not any(k.endswith("/tracker/r1") for k in bus.alive(timeout=0.5)):
            assert time.monotonic() < deadline and node.poll() is None, log.read_text()
        rng = np.random.default_rng(0)
        for k in range(30):
            t = k * DT
            bus.publish(keys.robot_pose, Pose2D(stamp=t, x=2.0, y=7.0, theta=0.0))
            time.sleep(0.005)
            bus.publish(keys.robot_scan, synth_scan(ROOM, (2.0, 7.0, 0.0), person(t), stamp=t, rng=rng))
            time.sleep(0.03)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not (got and any(tr.state == "confirmed" for tr in got[-1].tracks)):
            time.sleep(0.05)
    finally:
        bus.close()
        map_server.close()
        node.terminate()
        node.wait(timeout=10)
    assert node.returncode == 0, log.read_text()
    assert "map synthetic_room" in log.read_text() and "stopped" in log.read_text()
    assert len(got) >= 20 and got[-1].frame_id == "map"
    track = [tr for tr in got[-1].tracks if tr.state == "confirmed"][0]
    truth = PERSON_START + PERSON_V * got[-1].stamp
    assert math.hypot(track.x - truth[0], track.y - truth[1]) < 0.2
