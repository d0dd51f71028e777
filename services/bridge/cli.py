"""Subcommands of the real-robot path: ``srs bridge ros2``, ``srs record``, ``srs replay``.

    srs bridge ros2 --set bus.use_sim_time=false       # ROS 2 (rmw_zenoh) <-> our keys
    srs record run.mcap --duration 120                 # every srs/** message into MCAP
    srs replay run.mcap --rate 2 --loop                # ... back onto the bus, original timing
    srs replay lab.bag --scan-topic /scan              # a ROS 1/2 bag's scans and odometry

(``srs map serve MAP`` lives in the ``srs map`` group; see `services.bridge.map_server`.)
"""

from __future__ import annotations

from app.options import add_config_options, effective_config, setup_logging


def register(subparsers) -> None:
    bridge = subparsers.add_parser(
        "bridge", help="bridge to a robot's middleware (ROS 2 over rmw_zenoh)",
        description="Bridge the system to a real robot. 'ros2' talks to ROS 2 nodes running rmw_zenoh_cpp on the "
                    "same Zenoh router, with no ROS install here.")
    kinds = bridge.add_subparsers(dest="bridge_kind", required=True, metavar="{ros2}")
    p = kinds.add_parser(
        "ros2", help="ROS 2 topics (rmw_zenoh) <-> our keys",
        description="In: sensor_msgs/LaserScan, nav_msgs/Odometry and the robot pose (amcl_pose, TF or odometry, "
                    "interpolated at each scan's stamp). Out: cmd_vel (Twist or TwistStamped) only while the "
                    "planner's commands are fresh and no e-stop is latched, the plan as nav_msgs/Path, people "
                    "as visualization_msgs/MarkerArray. Topics, frames, domain and QoS: the [bridge] section.")
    add_config_options(p)
    p.set_defaults(func=_bridge_ros2)

    p = subparsers.add_parser(
        "record", help="record bus messages into an MCAP file",
        description="Record every message under the namespace (or --key PATTERN) with its key and receive time "
                    "into MCAP, one channel per key, until Ctrl-C or --duration.")
    p.add_argument("out", metavar="OUT.mcap", help="file to write")
    p.add_argument("--key", help="key expression to record (default: <namespace>/**)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (default: until Ctrl-C)")
    p.add_argument("--with-health", action="store_true",
                   help="also record the services' heartbeats (<namespace>/health/**; left out by default: "
                        "they describe this run's processes, and srs replay never publishes them)")
    add_config_options(p)
    p.set_defaults(func=_record)

    p = subparsers.add_parser(
        "replay", help="publish a recording (MCAP from srs record, or a ROS 1/2 bag) on the bus",
        description="Publish an 'srs record' MCAP file byte for byte with its original timing, or a ROS 1/2 bag's "
                    "LaserScan and Odometry mapped onto our keys (scan, odom, pose, and a Clock on the bag's time).")
    p.add_argument("file", metavar="FILE", help=".mcap recording, ROS 1 .bag, or ROS 2 bag directory")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1: real time)")
    p.add_argument("--loop", action="store_true", help="start over at the end")
    p.add_argument("--scan-topic", default="/scan", help="bag topic with sensor_msgs/LaserScan (default /scan)")
    p.add_argument("--odom-topic", default="/odom", help="bag topic with nav_msgs/Odometry (default /odom)")
    p.add_argument("--pose", default="0,0,0", metavar="X,Y,THETA",
                   help="robot pose in the map for a bag without odometry (default 0,0,0)")
    p.add_argument("--no-clock", action="store_true", help="bags: do not publish a Clock on the bag's time")
    p.add_argument("--start-delay", type=float, default=0.5, help="seconds to wait before the first message")
    add_config_options(p)
    p.set_defaults(func=_replay)


def _bridge_ros2(args) -> int:
    from services.bridge import node

    cfg = effective_config(args)
    setup_logging(args.log_level, "bridge")
    return node.run(cfg)


def _record(args) -> int:
    from services.bridge.record import record_main

    return record_main(args)


def _replay(args) -> int:
    from services.bridge.replay import replay_main

    return replay_main(args)
