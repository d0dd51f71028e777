"""`srs bridge ros2` as a real process against a fake ROS 2 side: plain Zenoh publishers and subscribers
speaking rmw_zenoh's key format with rosbags-encoded CDR, on a loopback router."""

from __future__ import annotations

import signal
import subprocess
import threading
import time

import numpy as np
import pytest
import zenoh
import zenoh.ext

from common.contract.keys import Keys
from common.contract.messages import EStop, LaserScan, Odometry, Pose2D, Twist
from common.runtime.node import wait_for
from common.transport.bus import Bus
from services.bridge import ros2
from services.bridge.ros2 import Attachment, RosTypes
from tests.conftest import REPO, SRS, bus_overrides

KEYS = Keys()
ROS = RosTypes("jazzy")


def key_of(topic: str, ros_type: str) -> str:
    return ros2.topic_key(0, topic, ROS.dds_name(ros_type), ROS.type_hash(ros_type))


class FakeRos:
    """The robot's ROS 2 side as rmw_zenoh puts it on Zenoh: publishers with attachments, a cmd_vel listener."""

    def __init__(self, endpoint: str, conf: zenoh.Config | None = None):
        """conf: the session's config (default: a peer of the router at endpoint, as rmw_zenoh's default)."""
        if conf is None:
            conf = zenoh.Config()
            conf.insert_json5("mode", '"peer"')
            conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
            conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
            conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("timestamping/enabled", "true")  # as rmw_zenoh's session config: advanced publishers need it
        self.session = zenoh.open(conf)
        self.gid = ros2.gid_for("fake-ros")
        self.seq = 0
        self.cmd: list[tuple[float, Twist, bytes]] = []
        self.lock = threading.Lock()
        self.sub = self.session.declare_subscriber(key_of("/cmd_vel", ros2.TWIST), self._on_cmd)
        # The ROS graph as rmw_zenoh's graph cache builds it: a liveliness subscriber with history
        # (a one-off liveliness get between peers intermittently answers nothing).
        self.tokens: set[str] = set()
        self.graph = self.session.liveliness().declare_subscriber("@ros2_lv/0/**", self._on_token, history=True)

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.tokens.add(str(sample.key_expr))
            else:
                self.tokens.discard(str(sample.key_expr))

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        twist = ros2.twist_from_ros(ROS.deserialize(sample.payload.to_bytes(), ros2.TWIST))
        with self.lock:
            self.cmd.append((time.monotonic(), twist, sample.attachment.to_bytes()))

    def publish(self, topic: str, ros_type: str, msg) -> None:
        self.seq += 1
        self.session.put(key_of(topic, ros_type), ROS.serialize(msg, ros_type),
                         attachment=Attachment(self.seq, time.time_ns(), self.gid).encode())

    def commands(self) -> list[tuple[float, Twist, bytes]]:
        with self.lock:
            return list(self.cmd)

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def bridge(router_endpoint, tmp_path):
    log = tmp_path / "bridge.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([*SRS, "bridge", "ros2", *bus_overrides(router_endpoint), "--set", "bus.use_sim_time=false",
                                 "--set", "bridge.laser_x=0.15"], cwd=REPO, stdout=out, stderr=subprocess.STDOUT, text=True)
    proc.log = log
    yield proc
    if proc.poll() is None:
        proc.kill()
    proc.wait(5)


def collect(bus: Bus, key: str, cls) -> list:
    got: list = []
    bus.subscribe_decoded(key, cls, lambda _k, msg: got.append(msg))
    return got


def test_bridge_against_a_fake_ros_robot(bridge, router_endpoint, bus_config):
    fake = FakeRos(router_endpoint)
    bus = Bus(bus_config, "test", "t1", KEYS)
    try:
        # ROS tools see the bridge: its node, subscriptions and publishers as rmw_zenoh tokens.
        def tokens():
            with fake.lock:
                return set(fake.tokens)

        assert wait_for(lambda: len(tokens()) == 7, 15.0), (tokens(), bridge.log.read_text())  # node + 3 in + 3 out
        parsed = [ros2.parse_liveliness_token(t) for t in tokens()]
        assert {(p["kind"], p.get("topic", "")) for p in parsed} >= {
            ("NN", ""), ("MS", "/scan"), ("MS", "/odom"), ("MS", "/amcl_pose"), ("MP", "/cmd_vel")}

        scans, poses, odoms = collect(bus, KEYS.robot_scan, LaserScan), collect(bus, KEYS.robot_pose, Pose2D), \
            collect(bus, KEYS.robot_odom, Odometry)
        t0 = time.time()
        ranges = np.linspace(0.5, 5.0, 181, dtype=np.float32)

        rounds = [0]

        def scans_in():
            # The robot drives along x at 1 m/s; amcl has it at (4, 2) at t0, so at any stamp s its map pose
            # is (4 + s - t0, 2). Each round continues the time, so the pose is exact whether odometry
            # after a scan's stamp arrives before it (interpolated) or not yet (extrapolated).
            base = t0 + 0.3 * rounds[0]
            rounds[0] += 1
            for i in range(3):
                t = base + 0.1 * i
                fake.publish("/odom", ros2.ODOMETRY, ros2.odom_to_ros(ROS, Odometry(
                    stamp=t, x=t - t0, y=0.0, theta=0.0, v=1.0, w=0.0)))
            fake.publish("/amcl_pose", ros2.POSE_COV_STAMPED,
                         ros2.pose_to_ros(ROS, Pose2D(stamp=base, x=4.0 + base - t0, y=2.0, theta=0.0)))
            for i in range(3):
                fake.publish("/scan", ros2.LASER_SCAN, ros2.scan_to_ros(ROS, LaserScan(
                    stamp=base + 0.05 + 0.1 * i, angle_min=-np.pi / 2, angle_max=np.pi / 2,
                    angle_increment=np.pi / 180, range_min=0.1, range_max=30.0, ranges=ranges)))
            return len(scans) >= 3 and len(odoms) >= 3 and bool(corrected_poses())

        def corrected_poses():
            # Until every subscription is routed a round may miss the odometry (the amcl estimate is then
            # held as it is); once all arrive, the pose at each scan's stamp is amcl ∘ odometry.
            scan_stamps = {round(sc.stamp, 6) for sc in scans}
            return [p for p in poses if round(p.stamp, 6) in scan_stamps and abs(p.x - (4.0 + p.stamp - t0)) < 1e-6]

        # Zenoh delivers to subscribers it knows about: repeat until all of the bridge's subscriptions are routed.
        assert wait_for(scans_in, 10.0, interval=0.2), (len(scans), len(odoms), len(poses))
        scan = scans[-1]
        np.testing.assert_array_equal(scan.ranges, ranges)
        assert scan.mount_x == 0.15 and scan.consistency_error() == ""
        assert odoms and odoms[0].v == 1.0
        pose = corrected_poses()[-1]
        assert (pose.y, pose.theta, pose.frame_id) == pytest.approx((2.0, 0.0, "map"), abs=1e-6)
        fake.session.put(key_of("/scan", ros2.LASER_SCAN), b"\x00\x01\x00\x00\x07")  # truncated CDR: dropped, logged

        # cmd_vel: forwarded while fresh, with rmw_zenoh's attachment; zero within 0.3 s of the planner stopping.
        last_sent = 0.0
        for _ in range(15):
            bus.publish(KEYS.robot_cmd_vel, Twist(stamp=time.time(), v=0.3, w=0.1))
            last_sent = time.monotonic()
            time.sleep(0.05)
        assert wait_for(lambda: any(c[1].v == 0.0 for c in fake.commands()), 2.0)
        cmds = fake.commands()
        moving = [c for c in cmds if c[1].v == 0.3]
        assert moving and moving[0][1].w == pytest.approx(0.1)
        first_zero = next(c for c in cmds if c[1].v == 0.0)
        assert first_zero[0] - last_sent <= 0.3, f"zero Twist {first_zero[0] - last_sent:.3f} s after the last command"
        atts = [Attachment.decode(c[2]) for c in cmds]
        assert all(len(c[2]) == 33 for c in cmds)
        assert [a.sequence_number for a in atts] == list(range(1, len(atts) + 1))
        assert len({a.gid for a in atts}) == 1 and abs(atts[-1].source_timestamp - time.time_ns()) < 5e9

        # A latched e-stop blocks fresh commands until released.
        bus.publish(KEYS.planner_estop, EStop(stamp=time.time(), latched=True, source="test"))
        time.sleep(0.3)
        n = len(fake.commands())
        for _ in range(6):
            bus.publish(KEYS.robot_cmd_vel, Twist(stamp=time.time(), v=0.3, w=0.0))
            time.sleep(0.05)
        assert all(c[1].v == 0.0 for c in fake.commands()[n:])

        # Shutdown: zero Twists go out before the process exits.
        bus.publish(KEYS.planner_estop, EStop(stamp=time.time(), latched=False))
        time.sleep(0.1)
        for _ in range(4):
            bus.publish(KEYS.robot_cmd_vel, Twist(stamp=time.time(), v=0.2, w=0.0))
            time.sleep(0.05)
        assert wait_for(lambda: fake.commands()[-1][1].v == 0.2, 1.0)
        bridge.send_signal(signal.SIGTERM)
        assert bridge.wait(5) == 0, bridge.log.read_text()
        assert wait_for(lambda: fake.commands()[-1][1].v == 0.0, 1.0)
        assert "bad ROS samples, or messages ROS cannot hold (1 so far): /scan: " in bridge.log.read_text()
    finally:
        bus.close()
        fake.close()


def test_tracker_tracks_a_person_from_bridged_ros_scans(bridge, router_endpoint, bus_config, tmp_path):
    """A fake ROS robot's laser sees a person walk by; through the bridge our tracker tracks them in the map."""
    pytest.importorskip("services.tracker.node", reason="the tracker service (services.tracker) is not in this checkout")
    from common.contract.messages import PeopleTracks
    from services.tracker.synthetic import Room, synth_scan

    with open(tmp_path / "tracker.log", "w") as out:
        tracker = subprocess.Popen([*SRS, "tracker", "--no-map", *bus_overrides(router_endpoint),
                                    "--set", "bus.use_sim_time=false"], cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    fake = FakeRos(router_endpoint)
    robot = (2.0, 4.0, 0.3)  # where amcl has the robot; the laser sits 0.15 m ahead on the base
    # amcl publishes once, transient-local, before the bridge is up (it only publishes again once the
    # robot moves): the bridge must fetch it from the publisher's cache.
    amcl = zenoh.ext.declare_advanced_publisher(fake.session, key_of("/amcl_pose", ros2.POSE_COV_STAMPED),
                                                cache=zenoh.ext.CacheConfig(max_samples=1), publisher_detection=True)
    amcl.put(ROS.serialize(ros2.pose_to_ros(ROS, Pose2D(stamp=time.time(), x=robot[0], y=robot[1], theta=robot[2])),
                           ros2.POSE_COV_STAMPED), attachment=Attachment(1, time.time_ns(), fake.gid).encode())
    bus = Bus(bus_config, "test", "t1", KEYS)
    tracks: list[PeopleTracks] = []
    bus.subscribe_decoded(KEYS.tracker_people, PeopleTracks, lambda _k, m: tracks.append(m))
    room, rng = Room(bounds=(0.0, 0.0, 12.0, 8.0)), np.random.default_rng(3)
    laser = (robot[0] + 0.15 * np.cos(robot[2]), robot[1] + 0.15 * np.sin(robot[2]), robot[2])
    truth: dict[float, tuple[float, float]] = {}
    try:
        t0, k = time.time(), 0

        def walk() -> bool:
            nonlocal k
            t = t0 + 0.1 * k
            person = (4.0 + 1.0 * 0.1 * (k % 40), 5.0, 0.0, 0.1 * k * 2 * np.pi)  # 1 m/s along +x, 4 m, repeat
            truth[round(t, 6)] = person[:2]
            fake.publish("/odom", ros2.ODOMETRY, ros2.odom_to_ros(ROS, Odometry(stamp=t, x=0.0, y=0.0, theta=0.0, v=0.0, w=0.0)))
            scan = synth_scan(room, laser, [person], stamp=t, beams=541, rng=rng)
            fake.publish("/scan", ros2.LASER_SCAN, ros2.scan_to_ros(ROS, scan))
            k += 1
            return any(tr.state == "confirmed" for msg in tracks[-3:] for tr in msg.tracks)

        assert wait_for(walk, 30.0, interval=0.1), (tmp_path / "tracker.log").read_text()
        msg = next(m for m in reversed(tracks) if any(tr.state == "confirmed" for tr in m.tracks))
        # The scan's stamp went through ROS's integer nanoseconds: the nearest stamp walked, to a microsecond.
        walked = min(truth, key=lambda stamp: abs(stamp - msg.stamp))
        assert abs(walked - msg.stamp) < 1e-6, (walked, msg.stamp)
        person = truth[walked]
        best = min(msg.tracks, key=lambda tr: np.hypot(tr.x - person[0], tr.y - person[1]))
        assert np.hypot(best.x - person[0], best.y - person[1]) < 0.3, (best, person)
        assert msg.frame_id == "map"
    finally:
        bus.close()
        amcl.undeclare()
        fake.close()
        tracker.send_signal(signal.SIGINT)
        try:
            tracker.wait(10)
        finally:
            if tracker.poll() is None:
                tracker.kill()


def test_losing_the_router_stops_the_base(tmp_path):
    """Peers also link directly (rmw_zenoh's topology: the router is for discovery), so when the router
    goes, the bridge's zero Twists still reach the base over the peer-to-peer link."""
    from common.transport.bus import BusConfig, open_router
    from tests.conftest import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([endpoint])
    with open(tmp_path / "bridge.log", "w") as out:
        proc = subprocess.Popen([*SRS, "bridge", "ros2", *bus_overrides(endpoint), "--set", "bus.use_sim_time=false",
                                 "--set", "bridge.silent_input_hint=1.0"], cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    fake = FakeRos(endpoint)
    bus = Bus(BusConfig(connect=[endpoint]), "test", "t1", KEYS)
    try:
        assert wait_for(lambda: len(fake.tokens) == 7, 15.0), (tmp_path / "bridge.log").read_text()

        def drive() -> bool:
            bus.publish(KEYS.robot_cmd_vel, Twist(stamp=time.time(), v=0.3, w=0.0))
            return any(c[1].v == 0.3 for c in fake.commands())

        assert wait_for(drive, 5.0, interval=0.05)
        time.sleep(0.5)  # the peers find each other through the router's gossip
        router.close()
        lost = time.monotonic()
        deadline = lost + 1.5
        while time.monotonic() < deadline:  # the planner keeps commanding over the direct link
            bus.publish(KEYS.robot_cmd_vel, Twist(stamp=time.time(), v=0.3, w=0.0))
            time.sleep(0.05)
        after = [c for c in fake.commands() if c[0] > lost]
        zeros = [c for c in after if c[1].v == 0.0]
        assert zeros and zeros[0][0] - lost < 0.5, [(round(c[0] - lost, 3), c[1].v) for c in after]
        assert all(c[1].v == 0.0 for c in after if c[0] >= zeros[0][0])  # nothing forwarded without the router
        log = (tmp_path / "bridge.log").read_text()
        assert "lost the Zenoh router" in log
        assert "nothing on /scan" in log and "RMW_IMPLEMENTATION=rmw_zenoh_cpp" in log  # no laser here: a hint
    finally:
        bus.close()
        fake.close()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(5)
        finally:
            if proc.poll() is None:
                proc.kill()
