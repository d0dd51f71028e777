"""ROS 2 over rmw_zenoh without a ROS install: key expressions, attachments, liveliness tokens, CDR.

rmw_zenoh_cpp (docs/design.md of ros2/rmw_zenoh) maps every ROS 2 topic onto a Zenoh key

    <domain_id>/<topic, no leading or trailing slash>/<DDS type name>/<type hash>
    0/scan/sensor_msgs::msg::dds_::LaserScan_/RIHS01_64c1...d828

with a CDR payload (4-byte encapsulation header, little endian) and a 33-byte attachment: sequence
number (int64 LE), source timestamp (int64 LE, ns since the epoch), GID length (one byte, 16) and the
16-byte publisher GID. Every node, publisher and subscription also declares a liveliness token

    @ros2_lv/<domain>/<zid>/<nid>/<eid>/<NN|MP|MS|SS|SC>/<enclave>/<namespace>/<node>
             [/<topic>/<DDS type name>/<type hash>/<qos>]       ('/' inside a part becomes '%')

which is how `ros2 topic list` / `ros2 node list` see endpoints. Type hashes (REP-2016, RIHS01) and CDR
come from the `rosbags` typestore of the robot's distribution (Humble has no type hashes: rmw_zenoh
puts the constant ``TypeHashNotSupported`` there)::

    ros = RosTypes("jazzy")
    key = topic_key(0, "/scan", ros.dds_name(LASER_SCAN), ros.type_hash(LASER_SCAN))
    payload = ros.serialize(msg, LASER_SCAN)              # CDR bytes
    att = Attachment(seq, time_ns, gid).encode()          # 33 bytes
    token = liveliness_token(0, zid, 0, 3, PUBLISHER, "srs_bridge", topic="/cmd_vel", ...)

This module is pure (no Zenoh, no clock): `services.bridge.node` puts the bytes on the wire.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

# The ROS types the bridge speaks, by role.
LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
PATH = "nav_msgs/msg/Path"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
BRIDGED_TYPES = (LASER_SCAN, ODOMETRY, POSE_COV_STAMPED, TF_MESSAGE, TWIST, TWIST_STAMPED, PATH, MARKER_ARRAY)

# Distributions whose typestore rosbags ships; rmw_zenoh exists from Humble on.
DISTROS = ("humble", "jazzy", "kilted")
HASH_NOT_SUPPORTED = "TypeHashNotSupported"  # what rmw_zenoh on Humble puts in place of RIHS01

GID_SIZE = 16  # RMW_GID_STORAGE_SIZE
ATTACHMENT_SIZE = 8 + 8 + 1 + GID_SIZE
ADMIN_SPACE = "@ros2_lv"
SLASH_REPLACEMENT = "%"

# Entity kinds of liveliness tokens.
NODE, PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT = "NN", "MP", "MS", "SS", "SC"
ENTITY_KINDS = (NODE, PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT)


class RosWireError(ValueError):
    """A ROS payload, attachment or token is malformed; the text says which and why."""


# --- type names, hashes, CDR ---------------------------------------------------------------------

def dds_type_name(ros_type: str) -> str:
    """'sensor_msgs/msg/LaserScan' -> 'sensor_msgs::msg::dds_::LaserScan_' (the name rmw_zenoh keys use)."""
    package, kind, name = ros_type.split("/")
    return f"{package}::{kind}::dds_::{name}_"


class RosTypes:
    """The message types of one ROS 2 distribution: hashes, CDR, and message construction."""

    def __init__(self, distro: str = "jazzy"):
        from rosbags.typesys import Stores, get_typestore

        if distro not in DISTROS:
            raise ValueError(f"ROS distribution {distro!r}: use one of {', '.join(DISTROS)}")
        self.distro = distro
        self.store = get_typestore(getattr(Stores, f"ROS2_{distro.upper()}"))
        self._hashes: dict[str, str] = {}

    def type_hash(self, ros_type: str) -> str:
        if ros_type not in self._hashes:
            self._hashes[ros_type] = HASH_NOT_SUPPORTED if self.distro == "humble" else self.store.hash_rihs01(ros_type)
        return self._hashes[ros_type]

    @staticmethod
    def dds_name(ros_type: str) -> str:
        return dds_type_name(ros_type)

    def serialize(self, msg: Any, ros_type: str) -> bytes:
        """Message object -> CDR bytes; RosWireError if a value does not fit its field (an id past int32)."""
        try:
            return bytes(self.store.serialize_cdr(msg, ros_type))
        except (struct.error, OverflowError) as exc:
            raise RosWireError(f"{ros_type}: a value does not fit its ROS field ({type(exc).__name__}: {exc})") from None

    def deserialize(self, payload: bytes, ros_type: str) -> Any:
        """CDR bytes -> message object; RosWireError if they are not a valid ros_type."""
        if len(payload) < 4 or payload[0] != 0 or payload[1] not in (0, 1):
            raise RosWireError(f"{ros_type}: {len(payload)} bytes without a CDR encapsulation header")
        try:
            return self.store.deserialize_cdr(payload, ros_type)
        except Exception as exc:  # rosbags raises struct/index/value errors on truncated data
            raise RosWireError(f"{ros_type}: not valid CDR ({type(exc).__name__}: {exc})") from None

    def make(self, ros_type: str, **fields: Any) -> Any:
        """Build a message, every field not given set to its zero value (nested types too)."""
        msgdef = self.store.get_msgdef(ros_type)
        values = {}
        for name, desc in msgdef.fields:
            values[name] = fields.pop(name) if name in fields else self._zero(desc)
        if fields:
            raise TypeError(f"{ros_type} has no field(s) {', '.join(fields)}")
        return self.store.types[ros_type](**values)

    def _zero(self, desc: tuple) -> Any:
        from rosbags.interfaces import Nodetype

        kind, detail = desc
        if kind == Nodetype.BASE:
            return _zero_base(detail[0])
        if kind == Nodetype.NAME:
            return self.make(detail)
        (inner_kind, inner), length = detail
        if kind == Nodetype.ARRAY:
            if inner_kind == Nodetype.BASE and inner[0] in _NUMPY_BASE:
                return np.zeros(length, dtype=_NUMPY_BASE[inner[0]])
            return [self._zero((inner_kind, inner)) for _ in range(length)]
        if inner_kind == Nodetype.BASE and inner[0] in _NUMPY_BASE:
            return np.zeros(0, dtype=_NUMPY_BASE[inner[0]])
        return []


_NUMPY_BASE = {"int8": np.int8, "int16": np.int16, "int32": np.int32, "int64": np.int64, "uint8": np.uint8,
               "byte": np.uint8, "char": np.uint8, "uint16": np.uint16, "uint32": np.uint32,
               "uint64": np.uint64, "float32": np.float32, "float64": np.float64}


def _zero_base(name: str) -> Any:
    if name in ("string", "wstring"):
        return ""
    if name == "bool":
        return False
    if name.startswith("float"):
        return 0.0
    return 0


# --- key expressions -----------------------------------------------------------------------------

def strip_slashes(name: str) -> str:
    return name.strip("/")


def topic_key(domain_id: int, topic: str, dds_type: str, type_hash: str) -> str:
    """The Zenoh key rmw_zenoh publishes a topic on."""
    name = strip_slashes(topic)
    if not name:
        raise ValueError(f"topic {topic!r} is empty")
    return f"{domain_id}/{name}/{dds_type}/{type_hash}"


def topic_key_any_hash(domain_id: int, topic: str, dds_type: str) -> str:
    """Subscribe with any type hash, so a robot on another distribution still reaches us (checked per sample)."""
    return f"{domain_id}/{strip_slashes(topic)}/{dds_type}/*"


def hash_of_key(key: str) -> str:
    return key.rsplit("/", 1)[-1]


@dataclass(frozen=True)
class Attachment:
    """The per-sample metadata rmw_zenoh attaches to every publication."""

    sequence_number: int
    source_timestamp: int  # ns since the UNIX epoch
    gid: bytes  # the publisher's 16-byte GID

    def encode(self) -> bytes:
        if len(self.gid) != GID_SIZE:
            raise ValueError(f"GID must be {GID_SIZE} bytes, got {len(self.gid)}")
        return struct.pack("<qqB", self.sequence_number, self.source_timestamp, GID_SIZE) + bytes(self.gid)

    @classmethod
    def decode(cls, data: bytes) -> "Attachment":
        if len(data) != ATTACHMENT_SIZE:
            raise RosWireError(f"attachment of {len(data)} bytes, rmw_zenoh sends {ATTACHMENT_SIZE}")
        seq, stamp, gid_len = struct.unpack_from("<qqB", data)
        if gid_len != GID_SIZE:
            raise RosWireError(f"attachment GID length {gid_len}, expected {GID_SIZE}")
        return cls(seq, stamp, bytes(data[17:]))


# --- liveliness tokens -------------------------------------------------------------------------

# rmw QoS enum values (rmw/types.h) and rmw_zenoh's defaults, which the token leaves empty.
RELIABILITY = {"reliable": 1, "best_effort": 2}
DURABILITY = {"transient_local": 1, "volatile": 2}
HISTORY = {"keep_last": 1, "keep_all": 2}
DEFAULT_QOS = {"reliability": 1, "durability": 2, "history": 1, "depth": 42}


@dataclass(frozen=True)
class QoS:
    reliability: str = "reliable"
    durability: str = "volatile"
    history: str = "keep_last"
    depth: int = 10

    def keyexpr(self) -> str:
        """rmw_zenoh's compact form: rel:dur:hist,depth:deadline:lifespan:liveliness, defaults left empty."""
        def part(value: int, default: int) -> str:
            return "" if value == default else str(value)

        rel = part(RELIABILITY[self.reliability], DEFAULT_QOS["reliability"])
        dur = part(DURABILITY[self.durability], DEFAULT_QOS["durability"])
        hist = part(HISTORY[self.history], DEFAULT_QOS["history"])
        depth = part(self.depth, DEFAULT_QOS["depth"])
        # Deadline, lifespan and liveliness are always the defaults (infinite, automatic) for us.
        return f"{rel}:{dur}:{hist},{depth}:,:,:,,"


SENSOR_QOS = QoS(reliability="best_effort", depth=5)  # rclcpp's SensorDataQoS


def mangle(name: str) -> str:
    return name.replace("/", SLASH_REPLACEMENT)


def demangle(name: str) -> str:
    return name.replace(SLASH_REPLACEMENT, "/")


def liveliness_token(domain_id: int, zid: str, node_id: int, entity_id: int, kind: str, node_name: str,
                     namespace: str = "/", enclave: str = "/", *, topic: str = "", dds_type: str = "",
                     type_hash: str = "", qos: QoS | None = None) -> str:
    """The liveliness key of a node (kind NN) or of one of its publishers/subscriptions."""
    if kind not in ENTITY_KINDS:
        raise ValueError(f"entity kind {kind!r}: use one of {', '.join(ENTITY_KINDS)}")
    parts = [ADMIN_SPACE, str(domain_id), zid, str(node_id), str(entity_id), kind, mangle(enclave),
             mangle(namespace), mangle(node_name)]
    if kind != NODE:
        if not (topic and dds_type and type_hash):
            raise ValueError(f"a {kind} token needs a topic, a type and a type hash")
        name = topic if topic.startswith("/") else "/" + topic
        parts += [mangle(name), mangle(dds_type), mangle(type_hash), (qos or QoS()).keyexpr()]
    return "/".join(parts)


def parse_liveliness_token(key: str) -> dict[str, Any]:
    """The fields of a liveliness token (the inverse of `liveliness_token`); RosWireError if malformed."""
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != ADMIN_SPACE or parts[5] not in ENTITY_KINDS or any(not p for p in parts):
        raise RosWireError(f"not an rmw_zenoh liveliness token: {key!r}")
    out: dict[str, Any] = {"domain_id": int(parts[1]), "zid": parts[2], "node_id": int(parts[3]),
                           "entity_id": int(parts[4]), "kind": parts[5], "enclave": demangle(parts[6]),
                           "namespace": demangle(parts[7]), "node_name": demangle(parts[8])}
    if parts[5] != NODE:
        if len(parts) != 13:
            raise RosWireError(f"{parts[5]} token without topic, type, hash and QoS: {key!r}")
        out.update(topic=demangle(parts[9]), dds_type=demangle(parts[10]), type_hash=demangle(parts[11]),
                   qos=parts[12])
    return out


def gid_for(token: str) -> bytes:
    """A 16-byte GID derived from the entity's token (rmw_zenoh hashes the token too, with XXH3-128;
    subscribers only compare GIDs, so any stable 16-byte digest of the token serves)."""
    return hashlib.blake2b(token.encode(), digest_size=GID_SIZE).digest()


# --- message mappings: ROS <-> ours ------------------------------------------------------------

def stamp_to_seconds(stamp: Any) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


ROS_TIME_MAX = 2**31  # builtin_interfaces/Time.sec is an int32: seconds from 0 to 2038


def seconds_to_stamp(ros: RosTypes, t: float) -> Any:
    """A ROS Time; ValueError for a time it cannot hold (negative, past 2038, not finite)."""
    if not 0.0 <= t < ROS_TIME_MAX:
        raise ValueError(f"stamp {t:.6g} s is outside ROS time (0 to {ROS_TIME_MAX} s)")
    ns = int(round(t * 1e9))
    return ros.make("builtin_interfaces/msg/Time", sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def yaw_of(q: Any) -> float:
    """Heading of a quaternion (rotation about z; roll and pitch ignored, as for a planar base)."""
    return float(np.arctan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z)))


def quaternion_of(ros: RosTypes, yaw: float) -> Any:
    return ros.make("geometry_msgs/msg/Quaternion", z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2)))


def header(ros: RosTypes, t: float, frame_id: str) -> Any:
    return ros.make("std_msgs/msg/Header", stamp=seconds_to_stamp(ros, t), frame_id=frame_id)


def scan_from_ros(msg: Any, mount: tuple[float, float, float] = (0.0, 0.0, 0.0)):
    """sensor_msgs/LaserScan (ROS 1 or 2) -> our LaserScan, with the laser's mounting pose on the base."""
    from common.contract.messages import LaserScan

    return LaserScan(stamp=stamp_to_seconds(msg.header.stamp), angle_min=float(msg.angle_min),
                     angle_max=float(msg.angle_max), angle_increment=float(msg.angle_increment),
                     range_min=float(msg.range_min), range_max=float(msg.range_max),
                     ranges=np.asarray(msg.ranges, dtype=np.float32), frame_id=msg.header.frame_id or "laser",
                     time_increment=float(msg.time_increment), scan_time=float(msg.scan_time),
                     mount_x=mount[0], mount_y=mount[1], mount_theta=mount[2])


def scan_to_ros(ros: RosTypes, scan) -> Any:
    """Our LaserScan -> sensor_msgs/LaserScan (recordings back to ROS tools, and tests)."""
    return ros.make(LASER_SCAN, header=header(ros, scan.stamp, scan.frame_id), angle_min=scan.angle_min,
                    angle_max=scan.angle_max, angle_increment=scan.angle_increment,
                    time_increment=scan.time_increment, scan_time=scan.scan_time, range_min=scan.range_min,
                    range_max=scan.range_max, ranges=np.asarray(scan.ranges, dtype=np.float32))


def odom_from_ros(msg: Any):
    """nav_msgs/Odometry -> our Odometry (planar: x, y, yaw; forward speed and turn rate)."""
    from common.contract.messages import Odometry

    p = msg.pose.pose
    return Odometry(stamp=stamp_to_seconds(msg.header.stamp), x=float(p.position.x), y=float(p.position.y),
                    theta=yaw_of(p.orientation), v=float(msg.twist.twist.linear.x),
                    w=float(msg.twist.twist.angular.z), frame_id=msg.header.frame_id or "odom")


def odom_to_ros(ros: RosTypes, odom, child_frame: str = "base_link") -> Any:
    pose = ros.make("geometry_msgs/msg/Pose", position=ros.make("geometry_msgs/msg/Point", x=odom.x, y=odom.y),
                    orientation=quaternion_of(ros, odom.theta))
    twist = ros.make("geometry_msgs/msg/Twist", linear=ros.make("geometry_msgs/msg/Vector3", x=odom.v),
                     angular=ros.make("geometry_msgs/msg/Vector3", z=odom.w))
    return ros.make(ODOMETRY, header=header(ros, odom.stamp, odom.frame_id), child_frame_id=child_frame,
                    pose=ros.make("geometry_msgs/msg/PoseWithCovariance", pose=pose),
                    twist=ros.make("geometry_msgs/msg/TwistWithCovariance", twist=twist))


# Indices of x, y and yaw in ROS's row-major 6x6 pose covariance (x, y, z, roll, pitch, yaw).
_PLANAR = np.array([0, 1, 5])


def pose_from_ros(msg: Any):
    """geometry_msgs/PoseWithCovarianceStamped (amcl_pose) -> our Pose2D with the x, y, yaw covariance."""
    from common.contract.messages import Pose2D

    p = msg.pose.pose
    cov = np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6)[np.ix_(_PLANAR, _PLANAR)]
    return Pose2D(stamp=stamp_to_seconds(msg.header.stamp), x=float(p.position.x), y=float(p.position.y),
                  theta=yaw_of(p.orientation), frame_id=msg.header.frame_id or "map",
                  covariance=np.ascontiguousarray(cov))


def pose_to_ros(ros: RosTypes, pose) -> Any:
    cov = np.zeros((6, 6))
    cov[np.ix_(_PLANAR, _PLANAR)] = pose.covariance
    p = ros.make("geometry_msgs/msg/Pose", position=ros.make("geometry_msgs/msg/Point", x=pose.x, y=pose.y),
                 orientation=quaternion_of(ros, pose.theta))
    return ros.make(POSE_COV_STAMPED, header=header(ros, pose.stamp, pose.frame_id),
                    pose=ros.make("geometry_msgs/msg/PoseWithCovariance", pose=p, covariance=cov.ravel()))


@dataclass(frozen=True)
class Transform2D:
    """One planar transform parent -> child from /tf, at a stamp."""

    stamp: float
    parent: str
    child: str
    x: float
    y: float
    theta: float


def transforms_from_ros(msg: Any) -> list[Transform2D]:
    """tf2_msgs/TFMessage -> the planar transforms it carries (frame names without a leading '/')."""
    out = []
    for t in msg.transforms:
        tr = t.transform
        out.append(Transform2D(stamp_to_seconds(t.header.stamp), t.header.frame_id.lstrip("/"),
                               t.child_frame_id.lstrip("/"), float(tr.translation.x), float(tr.translation.y),
                               yaw_of(tr.rotation)))
    return out


def transforms_to_ros(ros: RosTypes, transforms: list[Transform2D]) -> Any:
    items = []
    for t in transforms:
        tr = ros.make("geometry_msgs/msg/Transform", translation=ros.make("geometry_msgs/msg/Vector3", x=t.x, y=t.y),
                      rotation=quaternion_of(ros, t.theta))
        items.append(ros.make("geometry_msgs/msg/TransformStamped", header=header(ros, t.stamp, t.parent),
                              child_frame_id=t.child, transform=tr))
    return ros.make(TF_MESSAGE, transforms=items)


def twist_to_ros(ros: RosTypes, cmd, *, stamped: bool, frame_id: str, stamp: float) -> Any:
    """Our Twist (v, w) -> geometry_msgs/Twist, or TwistStamped (what Jazzy's ros2_control wants)."""
    twist = ros.make(TWIST, linear=ros.make("geometry_msgs/msg/Vector3", x=float(cmd.v)),
                     angular=ros.make("geometry_msgs/msg/Vector3", z=float(cmd.w)))
    if not stamped:
        return twist
    return ros.make(TWIST_STAMPED, header=header(ros, stamp, frame_id), twist=twist)


def twist_from_ros(msg: Any):
    """geometry_msgs/Twist or TwistStamped -> our Twist (tests and recordings of a ROS teleop)."""
    from common.contract.messages import Twist

    stamped = hasattr(msg, "header")
    twist = msg.twist if stamped else msg
    return Twist(stamp=stamp_to_seconds(msg.header.stamp) if stamped else 0.0, v=float(twist.linear.x),
                 w=float(twist.angular.z))


def path_to_ros(ros: RosTypes, path, frame_id: str) -> Any:
    """Our Path -> nav_msgs/Path; each pose faces along its segment (the last keeps the previous heading)."""
    points = np.asarray(path.points, dtype=float).reshape(-1, 2)
    if len(points) >= 2:
        with np.errstate(over="ignore", invalid="ignore"):
            d = np.diff(points, axis=0)
        if not np.isfinite(d).all():
            raise ValueError("path points too far apart for a heading (beyond ±1e308 m)")
        headings = np.append(np.arctan2(d[:, 1], d[:, 0]), np.arctan2(d[-1, 1], d[-1, 0]))
    else:
        headings = np.zeros(len(points))
    hdr = header(ros, path.stamp, frame_id)
    poses = [ros.make("geometry_msgs/msg/PoseStamped", header=hdr,
                      pose=ros.make("geometry_msgs/msg/Pose",
                                    position=ros.make("geometry_msgs/msg/Point", x=float(x), y=float(y)),
                                    orientation=quaternion_of(ros, float(h))))
             for (x, y), h in zip(points, headings)]
    return ros.make(PATH, header=hdr, poses=poses)


# Marker constants (visualization_msgs/Marker): types and actions.
MARKER_CYLINDER, MARKER_TEXT = 3, 9
MARKER_ADD, MARKER_DELETEALL = 0, 3
PERSON_DIAMETER_M = 0.5  # a body-sized cylinder
PERSON_HEIGHT_M = 1.7
PARTNER_RGBA = (0.1, 0.8, 0.2, 0.9)
OTHER_RGBA = (0.9, 0.4, 0.1, 0.7)


def tracks_to_markers(ros: RosTypes, tracks, frame_id: str) -> Any:
    """Our PeopleTracks -> visualization_msgs/MarkerArray: a DELETEALL (stale ids vanish), then per
    person a cylinder (green for the partner) and a text label with the track id."""
    hdr = header(ros, tracks.stamp, frame_id)
    markers = [ros.make("visualization_msgs/msg/Marker", header=hdr, ns="people", action=MARKER_DELETEALL)]
    for t in tracks.tracks:
        rgba = PARTNER_RGBA if t.partner else OTHER_RGBA
        color = ros.make("std_msgs/msg/ColorRGBA", r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
        body = ros.make("geometry_msgs/msg/Pose",
                        position=ros.make("geometry_msgs/msg/Point", x=t.x, y=t.y, z=PERSON_HEIGHT_M / 2),
                        orientation=quaternion_of(ros, 0.0))
        markers.append(ros.make("visualization_msgs/msg/Marker", header=hdr, ns="people", id=2 * t.track_id,
                                type=MARKER_CYLINDER, action=MARKER_ADD, pose=body, color=color,
                                scale=ros.make("geometry_msgs/msg/Vector3", x=PERSON_DIAMETER_M,
                                               y=PERSON_DIAMETER_M, z=PERSON_HEIGHT_M)))
        label = ros.make("geometry_msgs/msg/Pose",
                         position=ros.make("geometry_msgs/msg/Point", x=t.x, y=t.y, z=PERSON_HEIGHT_M + 0.3),
                         orientation=quaternion_of(ros, 0.0))
        markers.append(ros.make("visualization_msgs/msg/Marker", header=hdr, ns="people", id=2 * t.track_id + 1,
                                type=MARKER_TEXT, action=MARKER_ADD, pose=label, color=color,
                                scale=ros.make("geometry_msgs/msg/Vector3", z=0.3),
                                text=f"{'partner ' if t.partner else ''}#{t.track_id}"))
    return ros.make(MARKER_ARRAY, markers=markers)
