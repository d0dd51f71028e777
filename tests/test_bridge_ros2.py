"""The bridge's ROS 2 wire format and mappings, checked against rmw_zenoh's documented format (pure, fast).

The expected strings below are the examples of ros2/rmw_zenoh docs/design.md ("Topic and Service name
mapping to Zenoh key expressions", "Graph Cache", "Publishers"); type hashes come from rosbags.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from common.contract.messages import LaserScan, Odometry, Path, PeopleTracks, PersonTrack, Pose2D, Twist
from services.bridge import ros2
from services.bridge.poses import PoseEstimator, PoseHistory, compose, inverse
from services.bridge.ros2 import Attachment, QoS, RosTypes, RosWireError

# From rmw_zenoh's design doc: std_msgs/String's RIHS01 hash and the demo_nodes_cpp keys/tokens.
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
DOC_CHATTER_KEY = f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
DOC_NAMESPACED_KEY = f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
DOC_LISTENER_NODE = "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
DOC_LISTENER_SUB = ("@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/"
                    f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,")
DOC_TALKER_PUB = ("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
                  f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,")


@pytest.fixture(scope="module")
def ros() -> RosTypes:
    return RosTypes("jazzy")


def test_string_hash_matches_rmw_zenoh_doc(ros):
    assert ros.type_hash("std_msgs/msg/String") == STRING_HASH


def test_topic_keys_match_the_documented_examples(ros):
    dds = ros.dds_name("std_msgs/msg/String")
    assert dds == "std_msgs::msg::dds_::String_"
    assert ros2.topic_key(0, "/chatter", dds, ros.type_hash("std_msgs/msg/String")) == DOC_CHATTER_KEY
    assert ros2.topic_key(0, "/robot1/chatter", dds, STRING_HASH) == DOC_NAMESPACED_KEY
    assert ros2.topic_key_any_hash(3, "/scan/", ros.dds_name(ros2.LASER_SCAN)) == \
        "3/scan/sensor_msgs::msg::dds_::LaserScan_/*"


@pytest.mark.parametrize("ros_type", ros2.BRIDGED_TYPES)
def test_key_of_every_bridged_type(ros, ros_type):
    package, _, name = ros_type.split("/")
    type_hash = ros.store.hash_rihs01(ros_type)
    assert type_hash.startswith("RIHS01_") and len(type_hash) == 7 + 64
    key = ros2.topic_key(0, "/robot/topic", ros.dds_name(ros_type), ros.type_hash(ros_type))
    assert key == f"0/robot/topic/{package}::msg::dds_::{name}_/{type_hash}"


def test_humble_has_no_type_hashes():
    assert RosTypes("humble").type_hash(ros2.LASER_SCAN) == "TypeHashNotSupported"
    with pytest.raises(ValueError, match="use one of"):
        RosTypes("melodic")


def test_attachment_layout_is_33_bytes_little_endian():
    gid = bytes(range(16))
    data = Attachment(sequence_number=7, source_timestamp=1_700_000_000_123_456_789, gid=gid).encode()
    assert len(data) == ros2.ATTACHMENT_SIZE == 33
    assert data[:8] == (7).to_bytes(8, "little")
    assert struct.unpack("<q", data[8:16])[0] == 1_700_000_000_123_456_789
    assert data[16] == 16 and data[17:] == gid
    assert Attachment.decode(data) == Attachment(7, 1_700_000_000_123_456_789, gid)


def test_bad_attachments_are_rejected_with_a_reason():
    good = Attachment(1, 2, bytes(16)).encode()
    with pytest.raises(RosWireError, match="33"):
        Attachment.decode(good[:-1])
    with pytest.raises(RosWireError, match="GID length 15"):
        Attachment.decode(good[:16] + bytes([15]) + good[17:])
    with pytest.raises(ValueError, match="16 bytes"):
        Attachment(1, 2, bytes(8)).encode()


def test_liveliness_tokens_match_the_documented_examples():
    dds, zid = "std_msgs::msg::dds_::String_", "aac3178e146ba6f1fc6e6a4085e77f21"
    assert ros2.liveliness_token(2, zid, 0, 0, ros2.NODE, "listener") == DOC_LISTENER_NODE
    sub = ros2.liveliness_token(2, zid, 0, 10, ros2.SUBSCRIPTION, "listener", topic="/chatter", dds_type=dds,
                                type_hash=STRING_HASH, qos=QoS(depth=10))
    assert sub == DOC_LISTENER_SUB
    pub = ros2.liveliness_token(2, "8b20917502ee955ac4476e0266340d5c", 0, 10, ros2.PUBLISHER, "talker",
                                topic="chatter", dds_type=dds, type_hash=STRING_HASH, qos=QoS(depth=7))
    assert pub == DOC_TALKER_PUB


def test_liveliness_token_round_trip_and_qos_encoding():
    token = ros2.liveliness_token(0, "ab12", 0, 3, ros2.SUBSCRIPTION, "srs_bridge", "/robot1", topic="/robot1/scan",
                                  dds_type="sensor_msgs::msg::dds_::LaserScan_", type_hash="RIHS01_x",
                                  qos=ros2.SENSOR_QOS)
    parsed = ros2.parse_liveliness_token(token)
    assert parsed["namespace"] == "/robot1" and parsed["topic"] == "/robot1/scan" and parsed["kind"] == "MS"
    assert parsed["qos"] == "2::,5:,:,:,,"  # best effort, otherwise defaults, depth 5
    assert QoS(reliability="reliable", durability="transient_local", depth=42).keyexpr() == ":1:,:,:,:,,"
    with pytest.raises(RosWireError):
        ros2.parse_liveliness_token("@ros2_lv/0/ab/0/3/MS/%/%/node")  # a publisher token without its topic
    with pytest.raises(ValueError, match="topic"):
        ros2.liveliness_token(0, "ab", 0, 1, ros2.PUBLISHER, "n")


def test_gid_is_stable_and_16_bytes():
    assert ros2.gid_for("a") == ros2.gid_for("a") != ros2.gid_for("b")
    assert len(ros2.gid_for("a")) == 16


# --- CDR round trips through the mappings ----------------------------------------------------------

def _cdr_round_trip(ros, msg, ros_type):
    data = ros.serialize(msg, ros_type)
    assert data[:4] == b"\x00\x01\x00\x00"  # CDR little endian encapsulation, no options
    return ros.deserialize(data, ros_type)


def test_laser_scan_round_trip(ros):
    ranges = np.array([0.0, 1.5, np.inf, -np.inf, np.nan, 29.9], dtype=np.float32)
    ours = LaserScan(stamp=1403201183.698857, angle_min=-2.0, angle_max=0.5, angle_increment=0.5, range_min=0.05,
                     range_max=30.0, ranges=ranges, frame_id="laser", time_increment=1e-4, scan_time=0.1)
    back = ros2.scan_from_ros(_cdr_round_trip(ros, ros2.scan_to_ros(ros, ours), ros2.LASER_SCAN), (0.2, -0.1, math.pi))
    np.testing.assert_array_equal(back.ranges, ranges)
    assert back.stamp == pytest.approx(ours.stamp, abs=1e-9)
    assert back.angle_increment == 0.5 and back.range_max == 30.0 and back.frame_id == "laser"
    assert (back.mount_x, back.mount_y, back.mount_theta) == (0.2, -0.1, math.pi)
    assert back.consistency_error() == ""


def test_odometry_round_trip(ros):
    ours = Odometry(stamp=10.25, x=1.0, y=-2.0, theta=3.0, v=0.4, w=-0.2)
    back = ros2.odom_from_ros(_cdr_round_trip(ros, ros2.odom_to_ros(ros, ours), ros2.ODOMETRY))
    assert back.x == 1.0 and back.y == -2.0 and back.v == pytest.approx(0.4) and back.w == pytest.approx(-0.2)
    assert back.theta == pytest.approx(3.0) and back.stamp == pytest.approx(10.25) and back.frame_id == "odom"


def test_amcl_pose_round_trip_keeps_planar_covariance(ros):
    cov = np.array([[0.1, 0.01, 0.0], [0.01, 0.2, 0.0], [0.0, 0.0, 0.05]])
    ours = Pose2D(stamp=5.0, x=3.0, y=4.0, theta=-1.0, covariance=cov)
    back = ros2.pose_from_ros(_cdr_round_trip(ros, ros2.pose_to_ros(ros, ours), ros2.POSE_COV_STAMPED))
    assert (back.x, back.y) == (3.0, 4.0) and back.theta == pytest.approx(-1.0)
    np.testing.assert_allclose(back.covariance, cov)


def test_tf_round_trip(ros):
    tfs = [ros2.Transform2D(1.0, "map", "odom", 1.0, 2.0, 0.5), ros2.Transform2D(1.1, "odom", "base_link", 0.3, 0.0, -0.1)]
    back = ros2.transforms_from_ros(_cdr_round_trip(ros, ros2.transforms_to_ros(ros, tfs), ros2.TF_MESSAGE))
    assert [(t.parent, t.child) for t in back] == [("map", "odom"), ("odom", "base_link")]
    assert back[0].theta == pytest.approx(0.5) and back[1].stamp == pytest.approx(1.1)


@pytest.mark.parametrize("stamped", [False, True])
def test_twist_round_trip(ros, stamped):
    ros_type = ros2.TWIST_STAMPED if stamped else ros2.TWIST
    msg = ros2.twist_to_ros(ros, Twist(stamp=2.0, v=0.5, w=-0.25), stamped=stamped, frame_id="base_link", stamp=2.0)
    back = ros2.twist_from_ros(_cdr_round_trip(ros, msg, ros_type))
    assert (back.v, back.w) == (0.5, -0.25)
    if stamped:
        assert back.stamp == pytest.approx(2.0)


def test_path_to_ros(ros):
    path = Path(stamp=3.0, points=np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 2.0]]))
    back = _cdr_round_trip(ros, ros2.path_to_ros(ros, path, "map"), ros2.PATH)
    assert back.header.frame_id == "map" and len(back.poses) == 3
    xy = [(p.pose.position.x, p.pose.position.y) for p in back.poses]
    assert xy == [(0.0, 0.0), (1.0, 1.0), (1.0, 2.0)]
    headings = [ros2.yaw_of(p.pose.orientation) for p in back.poses]
    assert headings == pytest.approx([math.pi / 4, math.pi / 2, math.pi / 2])


def test_people_to_markers(ros):
    tracks = PeopleTracks(stamp=4.0, tracks=[PersonTrack(track_id=1, x=2.0, y=3.0, vx=0, vy=0, partner=True),
                                             PersonTrack(track_id=5, x=-1.0, y=0.5, vx=0, vy=0)], partner_id=1)
    back = _cdr_round_trip(ros, ros2.tracks_to_markers(ros, tracks, "map"), ros2.MARKER_ARRAY)
    assert back.markers[0].action == ros2.MARKER_DELETEALL
    cylinders = [m for m in back.markers if m.type == ros2.MARKER_CYLINDER]
    assert [(m.id, m.pose.position.x, m.pose.position.y) for m in cylinders] == [(2, 2.0, 3.0), (10, -1.0, 0.5)]
    assert cylinders[0].color.g > cylinders[0].color.r  # the partner is green
    assert [m.text for m in back.markers if m.type == ros2.MARKER_TEXT] == ["partner #1", "#5"]


def test_malformed_cdr_is_a_wire_error(ros):
    good = ros.serialize(ros2.scan_to_ros(ros, LaserScan(stamp=0.0, angle_min=0, angle_max=1, angle_increment=1,
                                                         range_min=0, range_max=1, ranges=np.ones(2, np.float32))),
                         ros2.LASER_SCAN)
    with pytest.raises(RosWireError, match="encapsulation"):
        ros.deserialize(b"\x12", ros2.LASER_SCAN)
    with pytest.raises(RosWireError, match="not valid CDR"):
        ros.deserialize(good[:30], ros2.LASER_SCAN)


# --- poses ---------------------------------------------------------------------------------------

def test_compose_and_inverse():
    a = (1.0, 2.0, 0.7)
    assert compose(a, inverse(a)) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert compose((1.0, 0.0, math.pi / 2), (1.0, 0.0, 0.0)) == pytest.approx((1.0, 1.0, math.pi / 2))


def test_history_interpolates_on_the_short_arc_and_bounds_extrapolation():
    h = PoseHistory(horizon=10.0, max_extrapolation=0.2)
    h.add(0.0, (0.0, 0.0, 3.0))
    h.add(1.0, (1.0, 2.0, -3.0))  # crossing +-pi: the short way is through pi
    x, y, th = h.at(0.5)
    assert (x, y) == pytest.approx((0.5, 1.0)) and abs(abs(th) - math.pi) < 1e-9
    x, y, th = h.at(1.1)  # extrapolated along the last motion
    assert (x, y) == pytest.approx((1.1, 2.2)) and th == pytest.approx(-3.0 + (2 * math.pi - 6.0) * 0.1)
    assert h.at(1.5) is None and h.at(1.5, hold=True) == (1.0, 2.0, -3.0) and h.at(-0.1) == (0.0, 0.0, 3.0)
    h.add(0.2, (9.0, 9.0, 0.0))  # time went backwards (a looping replay): start over
    assert len(h) == 1


def test_amcl_correction_composes_with_odometry():
    est = PoseEstimator("amcl", horizon=10.0, max_extrapolation=0.5)
    for i in range(11):  # driving straight along odom x at 1 m/s
        est.add_odom(i * 0.1, i * 0.1, 0.0, 0.0)
    # amcl at t=0.5: the robot is at (10, 5) facing +y in the map.
    est.add_map_pose(0.5, 10.0, 5.0, math.pi / 2)
    assert est.pose_at(0.5) == pytest.approx((10.0, 5.0, math.pi / 2))
    assert est.pose_at(0.85) == pytest.approx((10.0, 5.35, math.pi / 2))  # between odom samples, corrected


def test_amcl_without_odometry_holds_the_estimate():
    est = PoseEstimator("amcl")
    assert est.pose_at(1.0) is None
    est.add_map_pose(1.0, 2.0, 3.0, 0.1)
    assert est.pose_at(7.0) == (2.0, 3.0, 0.1)
