"""The tracker's commands: ``srs tracker`` (the node) and ``srs track`` (a recorded bag to CSV).

    srs tracker                               # map from the bus's map queryable, tracks on srs/tracker/<rid>/people
    srs tracker --map plaza                   # map from a built-in world or a map_server .yaml
    srs tracker --no-map                      # no map: static background is learnt from the scans
    srs track run.bag --scan-topic /scan --odom-topic /odom --out tracks.csv --detections detections.csv

``srs track`` reads ROS 1 bags and ROS 2 bags (folder or .mcap) with the ``rosbags`` library: tracks
are in the odometry's frame with ``--odom-topic``, in the laser frame without it.
"""

from __future__ import annotations

import json
import sys

from app.options import add_config_options, effective_config, setup_logging


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "tracker", help="run the people tracker node (scans + pose in, people tracks with the partner out)",
        description="Run the tracker node: detects legs and people in each laser scan (static returns on the map are "
                    "background), tracks them with Kalman filters in the map frame, identifies the partner (the person "
                    "beside the robot at the episode start) and publishes PeopleTracks at scan rate.")
    p.add_argument("--map", metavar="NAME|FILE", help="built-in world, map_server .yaml or vector .toml (default: ask the map queryable)")
    p.add_argument("--no-map", action="store_true", help="run without a map: learn the static background from the scans")
    p.add_argument("--map-timeout", type=float, default=30.0, help="seconds to wait for the map queryable (default 30)")
    add_config_options(p)
    p.set_defaults(func=_cmd_node)

    t = subparsers.add_parser(
        "track", help="track people in a recorded ROS 1/ROS 2 bag and write CSV",
        description="Track people through a bag's sensor_msgs/LaserScan topic (ROS 1 .bag, ROS 2 folder or .mcap). With "
                    "--odom-topic (nav_msgs/Odometry), the laser pose is interpolated at each scan stamp and tracks are in "
                    "the odometry frame; without it they are in the laser frame. Writes tracks.csv "
                    "(stamp,track_id,x,y,vx,vy,partner; one row per confirmed track per scan) and optionally "
                    "detections.csv (stamp,kind,x,y; kind leg|person). Prints a JSON summary.")
    t.add_argument("bag", metavar="BAG", help="ROS 1 .bag file, ROS 2 bag folder or .mcap file")
    t.add_argument("--scan-topic", required=True, help="sensor_msgs/LaserScan topic, e.g. /scan")
    t.add_argument("--odom-topic", help="nav_msgs/Odometry topic giving the laser's pose, e.g. /odom")
    t.add_argument("--out", required=True, metavar="TRACKS_CSV", help="tracks CSV to write")
    t.add_argument("--detections", metavar="DETECTIONS_CSV", help="also write the per-scan detections")
    t.add_argument("--laser-mount", metavar="X,Y,THETA", default="0,0,0",
                   help="laser pose in the odometry's body frame (m, m, rad; default 0,0,0)")
    add_config_options(t)
    t.set_defaults(func=_cmd_track)


def _cmd_node(args) -> int:
    from services.tracker import node

    cfg = effective_config(args)
    setup_logging(args.log_level, "tracker")
    return node.run(cfg, map_spec=args.map, use_map=not args.no_map, map_timeout=args.map_timeout)


def _cmd_track(args) -> int:
    from services.tracker.bag import BagError, track_bag

    cfg = effective_config(args)
    setup_logging(args.log_level, "track")
    try:
        mount = tuple(float(v) for v in args.laser_mount.split(","))
        if len(mount) != 3:
            raise ValueError
    except ValueError:
        print(f"srs track: --laser-mount {args.laser_mount!r}: expected X,Y,THETA", file=sys.stderr)
        return 2
    try:
        summary = track_bag(args.bag, args.scan_topic, odom_topic=args.odom_topic, tracks_csv=args.out,
                            detections_csv=args.detections, params=cfg["tracker"], mount=mount)
    except BagError as exc:
        print(f"srs track: {exc}", file=sys.stderr)
        return 1
    print(json.dumps({"scans": summary.scans, "tracked": summary.tracked, "skipped_no_odom": summary.skipped_no_odom,
                      "track_rows": summary.track_rows, "detection_rows": summary.detection_rows, "frame": summary.frame,
                      "dropped_inconsistent": summary.tracker_stats.get("dropped_inconsistent", 0),
                      "dropped_out_of_sequence": summary.tracker_stats.get("dropped_out_of_sequence", 0)}))
    return 0
