"""Benchmark: the ROS 2 bridge's per-sample work (no bus).

- a 1081-beam sensor_msgs/LaserScan CDR sample -> our LaserScan + the pose at its stamp (what the
  bridge does per scan; budget 0.2 ms so a 40 Hz laser costs < 1 % of a core);
- a cmd_vel tick -> TwistStamped CDR (budget 0.1 ms; it runs at 20 Hz);
- 10 people -> visualization_msgs/MarkerArray CDR (budget 2 ms; at scan rate, for ROS tools only).

    .venv/bin/python -m bench.bench_bridge
"""

from __future__ import annotations

import numpy as np

from bench.common import report, timeit
from common.contract.keys import Keys
from common.contract.messages import LaserScan, Odometry, PeopleTracks, PersonTrack, Pose2D, Twist
from services.bridge import ros2
from services.bridge.core import BridgeCore
from services.params import load_config


def main() -> None:
    keys = Keys()
    core = BridgeCore(load_config(None, ["bridge.cmd_vel_stamped=true"])["bridge"], keys)
    ros = core.ros
    endpoint = {e.role: e for e in core.endpoints}
    for i in range(50):  # 1 s of 50 Hz odometry and one amcl estimate
        odom = ros2.odom_to_ros(ros, Odometry(stamp=0.02 * i, x=0.01 * i, y=0.0, theta=0.0, v=0.5, w=0.0))
        core.on_ros(endpoint["odom"].key(ros, 0), ros.serialize(odom, ros2.ODOMETRY), now=0.0)
    amcl = ros2.pose_to_ros(ros, Pose2D(stamp=0.5, x=3.0, y=4.0, theta=1.0))
    core.on_ros(endpoint["amcl"].key(ros, 0), ros.serialize(amcl, ros2.POSE_COV_STAMPED), now=0.0)
    ranges = np.random.default_rng(0).uniform(0.1, 30, 1081).astype(np.float32)
    scan = LaserScan(stamp=0.73, angle_min=-2.356, angle_max=2.356, angle_increment=4.712 / 1080, range_min=0.1,
                     range_max=30.0, ranges=ranges)
    scan_key, scan_cdr = endpoint["scan"].key(ros, 0), ros.serialize(ros2.scan_to_ros(ros, scan), ros2.LASER_SCAN)
    assert [k for k, _ in core.on_ros(scan_key, scan_cdr, now=1.0)] == [keys.robot_pose, keys.robot_scan]
    report("bridge_scan_1081_in", timeit(lambda: core.on_ros(scan_key, scan_cdr, now=1.0), repeat=500, warmup=10),
           unit="ms", budget=0.2, sizes={"beams": 1081, "cdr_bytes": len(scan_cdr), "odom_history": 50})

    core.on_message(keys.robot_cmd_vel, Twist(stamp=0.0, v=0.3, w=0.1), now=1.0)
    report("bridge_cmd_vel_tick", timeit(lambda: core.tick(1.05), repeat=500, warmup=10), unit="ms", budget=0.1,
           sizes={"type": "TwistStamped"})

    tracks = PeopleTracks(stamp=1.0, tracks=[PersonTrack(track_id=i, x=float(i), y=2.0, vx=0.0, vy=0.0) for i in range(10)])
    report("bridge_people_10_markers", timeit(lambda: core.on_message(keys.tracker_people, tracks, now=1.0), repeat=200),
           unit="ms", budget=2.0, sizes={"tracks": 10, "markers": 21})


if __name__ == "__main__":
    main()
