"""The ROS 2 bridge's core: ROS samples in, our messages out, and the cmd_vel safety gate (pure).

In (rmw_zenoh keys, CDR): LaserScan -> `keys.robot_scan` (with the laser's mounting pose), Odometry ->
`keys.robot_odom`, and the robot's pose in the map (amcl_pose, TF, or odometry alone) interpolated at
each scan's stamp -> `keys.robot_pose`, published just before the scan it belongs to.
Out: the planner's Twist -> geometry_msgs/Twist or TwistStamped on /cmd_vel, the Path ->
nav_msgs/Path, PeopleTracks -> visualization_msgs/MarkerArray.

Safety on real hardware: a command is forwarded only while it is fresh (received within
``cmd_timeout``), no e-stop is latched on `keys.planner_estop`, the Zenoh router is reachable and
the commander's liveliness token (``commander``, the planner's) has not vanished; it is re-sent at
``cmd_rate_hz`` while fresh. The moment any of these fails — the planner stops or dies, an e-stop
latches, the router goes, the bridge shuts down — the gate sends ``zero_repeats`` zero Twists (the
first at once or on the next tick), so the base stops within ``cmd_timeout + 1/cmd_rate_hz``
(0.25 s by default) of the planner's last command, and within milliseconds of a planner killed
outright (its token goes with its process)::

    core = BridgeCore(cfg["bridge"], keys)
    core.ros_subscriptions          # [(endpoint, zenoh key pattern)] the node subscribes to
    core.on_ros(key, cdr, now)      # -> [(our key, message)]
    core.on_message(key, msg, now)  # -> [(RosEndpoint, cdr bytes)]
    core.tick(now)                  # -> [(RosEndpoint, cdr bytes)]   at cmd_rate_hz
    core.set_link(False, now)       # router lost -> zero Twists
    core.on_stop(now)               # zero Twists to send before closing

``now`` is a monotonic clock in seconds: the gate guards real wheels, so it never runs on sim time
and never on a wall clock that NTP may step back (a step back would keep a stale command "fresh").
Header stamps of what goes to ROS are ``now + stamp_offset``, the offset to wall time the node sets.
Commands beyond ``max_v`` / ``max_w`` are clamped (counted as ``cmd_clamped``): a last guard on
the base's limits, whatever the planner's configuration says.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

from common.contract.keys import Keys
from common.contract.messages import EStop, Odometry, Path, PeopleTracks, Pose2D, Twist
from common.runtime.core import Core, Subscription
from services.bridge import ros2
from services.bridge.poses import PoseEstimator
from services.bridge.ros2 import QoS, RosTypes, RosWireError

# Without scans (laser down, wrong topic) the pose still flows, from odometry, once scans are this old.
POSE_WITHOUT_SCAN_AFTER_S = 0.5


@dataclass(frozen=True)
class RosEndpoint:
    """One ROS topic the bridge subscribes to or publishes on."""

    role: str  # scan, odom, amcl, tf, cmd_vel, path, people
    topic: str
    ros_type: str
    qos: QoS
    direction: str  # "in" (we subscribe: MS token) or "out" (we publish: MP token)

    def key(self, ros: RosTypes, domain_id: int) -> str:
        return ros2.topic_key(domain_id, self.topic, ros.dds_name(self.ros_type), ros.type_hash(self.ros_type))

    @property
    def transient_local(self) -> bool:
        """Late joiners get the publisher's cached samples (rmw_zenoh: Zenoh advanced pub/sub with history)."""
        return self.qos.durability == "transient_local"

    def key_pattern(self, ros: RosTypes, domain_id: int) -> str:
        return ros2.topic_key_any_hash(domain_id, self.topic, ros.dds_name(self.ros_type))


class BridgeCore(Core):
    """A core with a second input: ``on_ros`` takes rmw_zenoh samples; its other outputs go to ROS endpoints."""

    name = "bridge"

    def __init__(self, section: dict[str, Any], keys: Keys, ros: RosTypes | None = None):
        self.cfg = section
        self.keys = keys
        self.ros = ros or RosTypes(section["ros_distro"])
        self.domain_id = section["domain_id"]
        sensor = QoS(reliability=section["sensor_reliability"], depth=section["qos_depth"])
        command = QoS(reliability="reliable", depth=section["qos_depth"])
        # amcl publishes its pose transient-local and only after the robot moved: a bridge started
        # next to a robot standing still gets the last estimate from the publisher's cache.
        latched = QoS(reliability="reliable", durability="transient_local", depth=1)
        inputs = [RosEndpoint("scan", section["scan_topic"], ros2.LASER_SCAN, sensor, "in"),
                  RosEndpoint("odom", section["odom_topic"], ros2.ODOMETRY, sensor, "in")]
        if section["pose_source"] == "amcl":
            inputs.append(RosEndpoint("amcl", section["amcl_topic"], ros2.POSE_COV_STAMPED, latched, "in"))
        elif section["pose_source"] == "tf":
            inputs.append(RosEndpoint("tf", section["tf_topic"], ros2.TF_MESSAGE, command, "in"))
        cmd_type = ros2.TWIST_STAMPED if section["cmd_vel_stamped"] else ros2.TWIST
        self.cmd_out = RosEndpoint("cmd_vel", section["cmd_vel_topic"], cmd_type, command, "out")
        outputs = [self.cmd_out]
        self.path_out = self.people_out = None
        if section["path_topic"]:
            self.path_out = RosEndpoint("path", section["path_topic"], ros2.PATH, command, "out")
            outputs.append(self.path_out)
        if section["people_topic"]:
            self.people_out = RosEndpoint("people", section["people_topic"], ros2.MARKER_ARRAY, command, "out")
            outputs.append(self.people_out)
        self.endpoints = inputs + outputs
        self.ros_subscriptions = [(e, e.key_pattern(self.ros, self.domain_id)) for e in inputs]
        self._prefix = {e.key_pattern(self.ros, self.domain_id)[:-1]: e for e in inputs}
        # Our side: the command, the e-stop (latched: fetched on start), what we show to ROS tools.
        self.subscriptions = [Subscription(keys.robot_cmd_vel, Twist),
                              Subscription(keys.planner_estop, EStop, latest_only=False, fetch_latest=True)]
        if self.path_out:
            self.subscriptions.append(Subscription(keys.planner_path, Path))
        if self.people_out:
            self.subscriptions.append(Subscription(keys.tracker_people, PeopleTracks))
        self.tick_hz = section["cmd_rate_hz"]
        self.liveliness = [keys.alive(section["commander"], keys.rid)] if section["commander"] else []
        self.commander_alive: bool | None = None  # None: never heard of (no liveliness in process)
        self.mount = (section["laser_x"], section["laser_y"], section["laser_theta"])
        self.poses = PoseEstimator(section["pose_source"], section["pose_horizon"], section["pose_max_extrapolation"])
        # Gate state.
        self._cmd: Twist | None = None
        self._cmd_rx = -math.inf
        self._estop: EStop | None = None
        self._link_up = True
        self._forwarding = False
        self._zeros_pending = 0
        self._last_scan_rx = -math.inf
        self.counts: dict[str, int] = {}
        self.last_error = ""  # the latest bad ROS sample, for the node's log
        self.last_stop = ""  # why the gate last stopped the base: stale, estop, link
        self.stamp_offset = 0.0  # wall time - now, set by the node; ROS header stamps are wall time

    # --- ROS -> ours ---------------------------------------------------------------------------

    def on_ros(self, key: str, payload: bytes, now: float) -> list[tuple[str, Any]]:
        endpoint = self._endpoint_of(key)
        if endpoint is None:
            return []
        if ros2.hash_of_key(key) != self.ros.type_hash(endpoint.ros_type):
            # Another distribution's definition: decode anyway (the bridged types are stable) but say so.
            self._count(f"{endpoint.role}_foreign_hash")
        try:
            msg = self.ros.deserialize(payload, endpoint.ros_type)
            out = getattr(self, f"_in_{endpoint.role}")(msg, now)
        except (RosWireError, ValueError) as exc:
            self._count(f"{endpoint.role}_bad")
            self.last_error = f"{endpoint.topic}: {exc}"
            return []
        self._count(f"{endpoint.role}_in")
        return out

    def _endpoint_of(self, key: str) -> RosEndpoint | None:
        prefix = key.rsplit("/", 1)[0] + "/"
        return self._prefix.get(prefix)

    def _in_scan(self, msg: Any, now: float) -> list[tuple[str, Any]]:
        scan = ros2.scan_from_ros(msg, self.mount)
        problem = scan.consistency_error()
        if problem:
            raise ValueError(problem)
        self._last_scan_rx = now
        out: list[tuple[str, Any]] = []
        pose = self.poses.pose_at(scan.stamp)
        if pose is None:
            self._count("scan_without_pose")
        else:
            out.append((self.keys.robot_pose, Pose2D(stamp=scan.stamp, x=pose[0], y=pose[1], theta=pose[2],
                                                     frame_id=self.cfg["map_frame"])))
        out.append((self.keys.robot_scan, scan))
        return out

    def _in_odom(self, msg: Any, now: float) -> list[tuple[str, Any]]:
        odom: Odometry = ros2.odom_from_ros(msg)
        self.poses.add_odom(odom.stamp, odom.x, odom.y, odom.theta)
        return [(self.keys.robot_odom, odom)] + self._pose_without_scan(odom.stamp, now)

    def _in_amcl(self, msg: Any, now: float) -> list[tuple[str, Any]]:
        pose = ros2.pose_from_ros(msg)
        self.poses.add_map_pose(pose.stamp, pose.x, pose.y, pose.theta)
        return self._pose_without_scan(pose.stamp, now)

    def _in_tf(self, msg: Any, now: float) -> list[tuple[str, Any]]:
        latest = -math.inf
        for t in ros2.transforms_from_ros(msg):
            if (t.parent, t.child) == (self.cfg["map_frame"], self.cfg["odom_frame"]):
                self.poses.add_map_odom(t.stamp, t.x, t.y, t.theta)
            elif (t.parent, t.child) == (self.cfg["odom_frame"], self.cfg["base_frame"]):
                self.poses.add_odom(t.stamp, t.x, t.y, t.theta)
                latest = max(latest, t.stamp)
        return self._pose_without_scan(latest, now) if math.isfinite(latest) else []

    def _pose_without_scan(self, stamp: float, now: float) -> list[tuple[str, Any]]:
        if now - self._last_scan_rx < POSE_WITHOUT_SCAN_AFTER_S:
            return []
        pose = self.poses.pose_at(stamp)
        if pose is None:
            return []
        return [(self.keys.robot_pose, Pose2D(stamp=stamp, x=pose[0], y=pose[1], theta=pose[2],
                                              frame_id=self.cfg["map_frame"]))]

    # --- ours -> ROS -----------------------------------------------------------------------------

    def on_message(self, key: str, msg: Any, now: float) -> list[tuple[RosEndpoint, bytes]]:
        if key == self.keys.robot_cmd_vel:
            if self.commander_alive is False:  # sent before the planner died, delivered after: nobody behind it
                self._count("cmd_without_commander")
                return []
            v = min(max(msg.v, -self.cfg["max_v"]), self.cfg["max_v"])
            w = min(max(msg.w, -self.cfg["max_w"]), self.cfg["max_w"])
            if (v, w) != (msg.v, msg.w):
                self._count("cmd_clamped")
                msg = Twist(stamp=msg.stamp, v=v, w=w)
            self._cmd, self._cmd_rx = msg, now
            self._count("cmd_in")
            return []
        if key == self.keys.planner_estop:
            was = self._estop_latched
            self._estop = msg
            self._count("estop_in")
            if self._estop_latched and not was:
                return self._stop(now, "estop")
            return []
        if self.path_out and key == self.keys.planner_path:
            return self._to_ros(self.path_out, lambda: ros2.path_to_ros(self.ros, msg, self.cfg["map_frame"]))
        if self.people_out and key == self.keys.tracker_people:
            return self._to_ros(self.people_out, lambda: ros2.tracks_to_markers(self.ros, msg, self.cfg["map_frame"]))
        return []

    def _to_ros(self, endpoint: RosEndpoint, convert: Callable[[], Any]) -> list[tuple[RosEndpoint, bytes]]:
        """One message for ROS, or none (counted, with the reason) when ROS cannot hold it (a stamp past 2038)."""
        try:
            return [self._out(endpoint, convert())]
        except (RosWireError, ValueError) as exc:
            self._count(f"{endpoint.role}_refused")
            self.last_error = f"{endpoint.topic}: {exc}"
            return []

    @property
    def _estop_latched(self) -> bool:
        return self._estop is not None and self._estop.latched

    def command_allowed(self, now: float) -> bool:
        return (self._cmd is not None and now - self._cmd_rx <= self.cfg["cmd_timeout"] and self._link_up
                and not self._estop_latched)

    def tick(self, now: float) -> list[tuple[RosEndpoint, bytes]]:
        if self.command_allowed(now):
            self._forwarding = True
            self._zeros_pending = 0
            self._count("cmd_out")
            return [self._twist(self._cmd.v, self._cmd.w, now)]
        if self._forwarding:
            self._count("stale_stop")
            return self._stop(now, "stale")
        return self._pending_zeros(now)

    def on_liveliness(self, key: str, alive: bool, now: float) -> list[tuple[RosEndpoint, bytes]]:
        """The commander's token came or went: gone, the base gets zero Twists now, not at the timeout."""
        self.commander_alive = alive
        if alive:
            return []
        self._count("commander_lost")
        self._cmd = None
        return self._stop(now, "commander")

    def set_link(self, up: bool, now: float) -> list[tuple[RosEndpoint, bytes]]:
        """The node reports whether the Zenoh router is reachable."""
        was, self._link_up = self._link_up, up
        if was and not up:
            self._count("link_lost")
            return self._stop(now, "link")
        return []

    def on_stop(self, now: float) -> list[tuple[RosEndpoint, bytes]]:
        """Zero Twists to send before the node closes (always, even if nothing was forwarded)."""
        self._cmd = None
        self._forwarding = False
        self._zeros_pending = 0
        return [self._twist(0.0, 0.0, now) for _ in range(self.cfg["zero_repeats"])]

    def _stop(self, now: float, why: str) -> list[tuple[RosEndpoint, bytes]]:
        self._forwarding = False
        self._zeros_pending = self.cfg["zero_repeats"]
        self.last_stop = why
        return self._pending_zeros(now)

    def _pending_zeros(self, now: float) -> list[tuple[RosEndpoint, bytes]]:
        if self._zeros_pending <= 0:
            return []
        self._zeros_pending -= 1
        self._count("zero_out")
        return [self._twist(0.0, 0.0, now)]

    def _twist(self, v: float, w: float, now: float) -> tuple[RosEndpoint, bytes]:
        stamp = now + self.stamp_offset
        msg = ros2.twist_to_ros(self.ros, Twist(stamp=stamp, v=v, w=w), stamped=self.cfg["cmd_vel_stamped"],
                                frame_id=self.cfg["base_frame"], stamp=stamp)
        return self._out(self.cmd_out, msg)

    def _out(self, endpoint: RosEndpoint, msg: Any) -> tuple[RosEndpoint, bytes]:
        return endpoint, self.ros.serialize(msg, endpoint.ros_type)

    # --- graph -------------------------------------------------------------------------------------

    def liveliness_tokens(self, zid: str) -> list[str]:
        """The node's token and one per endpoint, so `ros2 node list` / `ros2 topic info` see the bridge."""
        node, ns, domain = self.cfg["node_name"], self.cfg["node_namespace"], self.domain_id
        tokens = [ros2.liveliness_token(domain, zid, 0, 0, ros2.NODE, node, ns)]
        for eid, e in enumerate(self.endpoints, start=1):
            kind = ros2.SUBSCRIPTION if e.direction == "in" else ros2.PUBLISHER
            tokens.append(ros2.liveliness_token(domain, zid, 0, eid, kind, node, ns, topic=e.topic,
                                                dds_type=self.ros.dds_name(e.ros_type),
                                                type_hash=self.ros.type_hash(e.ros_type), qos=e.qos))
        return tokens

    def _count(self, name: str) -> None:
        self.counts[name] = self.counts.get(name, 0) + 1

    def stats(self) -> dict[str, Any]:
        return dict(self.counts, estop=self._estop_latched, link_up=self._link_up, forwarding=self._forwarding)
