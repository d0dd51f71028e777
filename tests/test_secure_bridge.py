"""deploy/robot.toml's secure robot side: `srs bridge ros2` with its identity, the ROS 2 side with the robot role's.

A real bridge process and a fake rmw_zenoh robot (tests.test_bridge_node.FakeRos's wire format) as
clients of the robot's TLS router with its access control: scans, odometry and amcl's cached
estimate (an advanced publisher's cache, queried through the router) come in, the planner's
cmd_vel goes out to the base, the ROS graph sees the bridge; the observer's cmd_vel does not.
"""

from __future__ import annotations

import signal
import subprocess
import time

import numpy as np
import zenoh
import zenoh.ext

from common.contract import codec
from common.contract.keys import Keys
from common.contract.messages import LaserScan, Odometry, Pose2D, Twist
from common.runtime.node import wait_for
from common.transport.bus import open_router
from common.transport.net import free_tcp_port
from services.bridge import ros2
from tests.secure_helpers import REPO, Witness, config, secure_folder, session
from tests.conftest import SRS
from tests.test_bridge_node import ROS, FakeRos, key_of

KEYS = Keys()


def test_bridge_and_ros_nodes_through_the_robots_secure_router(tmp_path, monkeypatch):
    monkeypatch.setenv("SRS_MAP", str(tmp_path / "unused.yaml"))
    folder = secure_folder(tmp_path, REPO / "deploy" / "robot.toml", monkeypatch)
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    router = open_router([endpoint], str(folder / "router-robot.json5"))
    fake = FakeRos(endpoint, config(folder / "robot.json5", endpoint))  # rmw_zenoh with ZENOH_SESSION_CONFIG_URI
    robot = (2.0, 4.0, 0.0)
    # amcl publishes once, transient-local, before the bridge is up: the bridge must get it from the cache.
    amcl = zenoh.ext.declare_advanced_publisher(fake.session, key_of("/amcl_pose", ros2.POSE_COV_STAMPED),
                                                cache=zenoh.ext.CacheConfig(max_samples=1), publisher_detection=True)
    amcl.put(ROS.serialize(ros2.pose_to_ros(ROS, Pose2D(stamp=time.time(), x=robot[0], y=robot[1], theta=robot[2])),
                           ros2.POSE_COV_STAMPED), attachment=ros2.Attachment(1, time.time_ns(), fake.gid).encode())
    planner, observer = session(folder / "planner.json5", endpoint), session(folder / "observer.json5", endpoint)
    log = tmp_path / "bridge.log"
    with open(log, "w") as out:
        bridge = subprocess.Popen([*SRS, "bridge", "ros2", "--set", f"bus.zenoh_config={folder / 'bridge.json5'}",
                                   "--set", f'bus.connect=["{endpoint}"]', "--set", "bus.use_sim_time=false"],
                                  cwd=REPO, stdout=out, stderr=subprocess.STDOUT, text=True)
    try:
        poses, scans = Witness(observer, KEYS.robot_pose), Witness(observer, KEYS.robot_scan)

        def tokens():
            with fake.lock:
                return set(fake.tokens)

        assert wait_for(lambda: len(tokens()) == 7, 20.0), (tokens(), log.read_text())  # node + 3 in + 3 out
        t0 = time.time()
        ranges = np.linspace(0.5, 5.0, 181, dtype=np.float32)
        k = [0]

        def sensors_in() -> bool:
            t = t0 + 0.1 * k[0]
            k[0] += 1
            fake.publish("/odom", ros2.ODOMETRY, ros2.odom_to_ros(ROS, Odometry(stamp=t, x=0.0, y=0.0, theta=0.0, v=0.0, w=0.0)))
            fake.publish("/scan", ros2.LASER_SCAN, ros2.scan_to_ros(ROS, LaserScan(
                stamp=t, angle_min=-np.pi / 2, angle_max=np.pi / 2, angle_increment=np.pi / 180, range_min=0.1,
                range_max=30.0, ranges=ranges)))
            return bool(scans.payloads()) and any(abs(codec.decode(p, Pose2D).x - robot[0]) < 1e-6 for p in poses.payloads())

        assert wait_for(sensors_in, 15.0, interval=0.1), ("scans and amcl's cached pose through the router", log.read_text())

        def drive(s, v: float) -> None:
            for _ in range(10):
                s.put(KEYS.robot_cmd_vel, codec.encode(Twist(stamp=time.time(), v=v, w=0.0)))
                time.sleep(0.05)

        drive(observer, 0.45)
        drive(planner, 0.3)
        assert wait_for(lambda: any(c[1].v == 0.3 for c in fake.commands()), 3.0), log.read_text()
        assert not any(c[1].v == 0.45 for c in fake.commands()), "the observer drove the robot"
        bridge.send_signal(signal.SIGTERM)
        assert bridge.wait(10) == 0, log.read_text()
    finally:
        if bridge.poll() is None:
            bridge.kill()
            bridge.wait(5)
        amcl.undeclare()
        for s in (planner, observer):
            s.close()
        fake.close()
        router.close()
    assert "Traceback" not in log.read_text(), log.read_text()
