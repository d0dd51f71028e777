"""The bridge core: ROS samples to our messages, and the cmd_vel safety gate (pure, stepped by hand)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.contract.config import load_config
from common.contract.keys import Keys
from common.contract.messages import EStop, LaserScan, Odometry, Path, PeopleTracks, PersonTrack, Pose2D, Twist
from services.bridge import params as _params  # noqa: F401  (declares [bridge])
from services.bridge import ros2
from services.bridge.core import BridgeCore

KEYS = Keys()


def make_core(**overrides) -> BridgeCore:
    # --set values are TOML: booleans are lowercase.
    cfg = load_config(None, [f"bridge.{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in overrides.items()],
                      sections=["bridge"])
    return BridgeCore(cfg["bridge"], KEYS)


def ros_sample(core: BridgeCore, role: str, msg) -> tuple[str, bytes]:
    endpoint = next(e for e in core.endpoints if e.role == role)
    return endpoint.key(core.ros, core.domain_id), core.ros.serialize(msg, endpoint.ros_type)


def scan_at(t: float) -> LaserScan:
    return LaserScan(stamp=t, angle_min=-1.0, angle_max=1.0, angle_increment=0.5, range_min=0.1, range_max=20.0,
                     ranges=np.full(5, 3.0, np.float32))


def decode_twist(core, payload):
    return ros2.twist_from_ros(core.ros.deserialize(payload, core.cmd_out.ros_type))


def test_scan_gets_the_pose_interpolated_at_its_stamp_and_the_mount():
    core = make_core(laser_x=0.2, laser_theta=math.pi)
    for t, x in [(10.0, 0.0), (10.2, 0.2)]:
        key, payload = ros_sample(core, "odom", ros2.odom_to_ros(core.ros, Odometry(stamp=t, x=x, y=0.0, theta=0.0, v=1.0, w=0.0)))
        out = core.on_ros(key, payload, now=100.0)
        assert out[0][0] == KEYS.robot_odom and out[0][1].x == x
    key, payload = ros_sample(core, "amcl", ros2.pose_to_ros(core.ros, Pose2D(stamp=10.0, x=5.0, y=5.0, theta=0.0)))
    core.on_ros(key, payload, now=100.0)
    key, payload = ros_sample(core, "scan", ros2.scan_to_ros(core.ros, scan_at(10.1)))
    out = core.on_ros(key, payload, now=100.1)
    assert [k for k, _ in out] == [KEYS.robot_pose, KEYS.robot_scan]
    pose, scan = out[0][1], out[1][1]
    assert (pose.stamp, pose.x, pose.y) == pytest.approx((10.1, 5.1, 5.0))
    assert scan.mount_x == 0.2 and scan.mount_theta == pytest.approx(math.pi) and scan.stamp == pytest.approx(10.1)


def test_tf_pose_source():
    core = make_core(pose_source="tf")
    tf = [ros2.Transform2D(1.0, "map", "odom", 2.0, 0.0, math.pi / 2), ros2.Transform2D(1.0, "odom", "base_link", 1.0, 0.0, 0.0),
          ros2.Transform2D(1.2, "odom", "base_link", 1.2, 0.0, 0.0)]
    key, payload = ros_sample(core, "tf", ros2.transforms_to_ros(core.ros, tf))
    core.on_ros(key, payload, now=50.0)
    key, payload = ros_sample(core, "scan", ros2.scan_to_ros(core.ros, scan_at(1.1)))
    pose = core.on_ros(key, payload, now=50.1)[0][1]
    assert (pose.x, pose.y, pose.theta) == pytest.approx((2.0, 1.1, math.pi / 2))


def test_bad_and_foreign_samples_are_counted_and_dropped():
    core = make_core()
    key, _ = ros_sample(core, "scan", ros2.scan_to_ros(core.ros, scan_at(1.0)))
    assert core.on_ros(key, b"\x00\x01\x00\x00\x05", now=1.0) == []
    inconsistent = ros2.scan_to_ros(core.ros, LaserScan(stamp=1.0, angle_min=-1, angle_max=1, angle_increment=0.5,
                                                        range_min=0.1, range_max=20.0, ranges=np.ones(40, np.float32)))
    assert core.on_ros(key, core.ros.serialize(inconsistent, ros2.LASER_SCAN), now=1.0) == []
    assert core.counts["scan_bad"] == 2 and "40 beams" in core.last_error
    humble_key = key.rsplit("/", 1)[0] + "/TypeHashNotSupported"
    out = core.on_ros(humble_key, core.ros.serialize(ros2.scan_to_ros(core.ros, scan_at(2.0)), ros2.LASER_SCAN), now=2.0)
    assert out[-1][0] == KEYS.robot_scan and core.counts["scan_foreign_hash"] == 1
    assert core.on_ros("0/unrelated/x/y", b"", now=2.0) == []


def test_fresh_commands_are_forwarded_and_stale_ones_stop_the_base():
    core = make_core(zero_repeats=2)
    assert core.tick(0.0) == []  # nothing ever commanded: silent
    core.on_message(KEYS.robot_cmd_vel, Twist(stamp=0.0, v=0.4, w=0.1), now=1.00)
    (endpoint, payload), = core.tick(1.05)
    assert endpoint.topic == "/cmd_vel" and decode_twist(core, payload).v == pytest.approx(0.4)
    assert len(core.tick(1.20)) == 1  # still fresh at exactly the timeout
    stop = core.tick(1.25)
    assert [decode_twist(core, p).v for _, p in stop] == [0.0] and core.last_stop == "stale"
    assert [decode_twist(core, p).v for _, p in core.tick(1.30)] == [0.0]  # second of zero_repeats
    assert core.tick(1.35) == []  # then silent: a joystick on the same topic is not overridden


def test_estop_latches_until_released():
    core = make_core()
    core.on_message(KEYS.robot_cmd_vel, Twist(stamp=0.0, v=0.4, w=0.0), now=1.0)
    core.tick(1.0)
    zeros = core.on_message(KEYS.planner_estop, EStop(stamp=1.0, latched=True, source="hmi"), now=1.01)
    assert [decode_twist(core, p).v for _, p in zeros] == [0.0] and core.last_stop == "estop"
    core.on_message(KEYS.robot_cmd_vel, Twist(stamp=0.0, v=0.4, w=0.0), now=1.02)
    assert all(decode_twist(core, p).v == 0.0 for _, p in core.tick(1.05))
    core.on_message(KEYS.planner_estop, EStop(stamp=2.0, latched=False), now=2.0)
    core.on_message(KEYS.robot_cmd_vel, Twist(stamp=0.0, v=0.3, w=0.0), now=2.0)
    assert decode_twist(core, core.tick(2.05)[0][1]).v == pytest.approx(0.3)


def test_router_loss_and_shutdown_send_zeros():
    core = make_core(zero_repeats=3)
    core.on_message(KEYS.robot_cmd_vel, Twist(stamp=0.0, v=0.4, w=0.0), now=1.0)
    core.tick(1.0)
    assert [decode_twist(core, p).v for _, p in core.set_link(False, 1.05)] == [0.0]
    core.on_message(KEYS.robot_cmd_vel, Twist(stamp=0.0, v=0.4, w=0.0), now=1.06)
    assert all(decode_twist(core, p).v == 0.0 for _, p in core.tick(1.1))
    core.set_link(True, 1.2)
    core.on_message(KEYS.robot_cmd_vel, Twist(stamp=0.0, v=0.2, w=0.0), now=1.2)
    assert decode_twist(core, core.tick(1.25)[0][1]).v == pytest.approx(0.2)
    assert [decode_twist(core, p).v for _, p in core.on_stop(1.3)] == [0.0, 0.0, 0.0]


def test_commands_beyond_the_base_limits_are_clamped():
    core = make_core(max_v=0.7, max_w=1.0)
    core.on_message(KEYS.robot_cmd_vel, Twist(stamp=0.0, v=2.0, w=-3.0), now=1.0)
    twist = decode_twist(core, core.tick(1.0)[0][1])
    assert (twist.v, twist.w) == pytest.approx((0.7, -1.0)) and core.counts["cmd_clamped"] == 1


def test_twist_stamped_and_outputs_for_ros_tools():
    core = make_core(cmd_vel_stamped=True)
    core.stamp_offset = 1.7e9  # the node's wall-minus-monotonic offset: header stamps are wall time
    core.on_message(KEYS.robot_cmd_vel, Twist(stamp=0.0, v=0.1, w=0.0), now=5.0)
    endpoint, payload = core.tick(5.0)[0]
    msg = core.ros.deserialize(payload, ros2.TWIST_STAMPED)
    assert msg.header.frame_id == "base_link" and ros2.stamp_to_seconds(msg.header.stamp) == pytest.approx(1.7e9 + 5.0)
    (ep, data), = core.on_message(KEYS.planner_path, Path(stamp=1.0, points=np.zeros((2, 2))), now=5.0)
    assert ep.ros_type == ros2.PATH and len(core.ros.deserialize(data, ros2.PATH).poses) == 2
    (ep, data), = core.on_message(KEYS.tracker_people, PeopleTracks(stamp=1.0, tracks=[]), now=5.0)
    assert ep.ros_type == ros2.MARKER_ARRAY


def test_what_ros_cannot_hold_is_refused_and_counted_not_raised():
    """A stamp past 2038 (ROS Time.sec is an int32), a track id whose marker id overflows int32, or path points
    whose headings overflow (found by fuzzing)."""
    core = make_core()
    assert core.on_message(KEYS.planner_path, Path(stamp=1e300, points=np.zeros((2, 2))), now=5.0) == []
    huge_id = PeopleTracks(stamp=1.0, tracks=[PersonTrack(track_id=2**31 - 1, x=0.0, y=0.0, vx=0.0, vy=0.0)])
    assert core.on_message(KEYS.tracker_people, huge_id, now=5.0) == []
    assert core.counts["path_refused"] == 1 and core.counts["people_refused"] == 1
    assert "does not fit" in core.last_error
    far_apart = Path(stamp=1.0, points=np.array([[1.7e308, 0.0], [-1.7e308, 0.0]]))
    assert core.on_message(KEYS.planner_path, far_apart, now=5.0) == []
    assert core.counts["path_refused"] == 2 and "too far apart" in core.last_error
    (ep, _), = core.on_message(KEYS.planner_path, Path(stamp=1.0, points=np.zeros((2, 2))), now=5.0)
    assert ep.ros_type == ros2.PATH, "the next good message goes out"


def test_liveliness_tokens_name_every_endpoint():
    core = make_core(node_name="srs_bridge", pose_source="tf")
    tokens = [ros2.parse_liveliness_token(t) for t in core.liveliness_tokens("0123abcd")]
    assert tokens[0]["kind"] == "NN" and tokens[0]["node_name"] == "srs_bridge"
    by_topic = {t["topic"]: t for t in tokens[1:]}
    assert by_topic["/scan"]["kind"] == "MS" and by_topic["/scan"]["qos"].startswith("2:")  # best effort
    assert by_topic["/tf"]["dds_type"] == "tf2_msgs::msg::dds_::TFMessage_"
    assert by_topic["/cmd_vel"]["kind"] == "MP" and by_topic["/cmd_vel"]["type_hash"] == core.ros.type_hash(ros2.TWIST)
    assert len({t["entity_id"] for t in tokens[1:]}) == len(tokens) - 1
