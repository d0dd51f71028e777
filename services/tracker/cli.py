"""The tracker's commands: ``srs tracker`` (the node) and ``srs track`` (a recorded bag to CSV).

    srs tracker                               # map from the bus's map queryable, tracks on srs/tracker/<rid>/people
    srs tracker --map plaza                   # map from a built-in world or a map_server .yaml
    srs tracker --no-map                      # no map: static background is learnt from the scans
    srs track run.bag --scan-topic /scan --odom-topic /odom --out tracks.csv --detections detections.csv
    srs track run.bag --scan-topic /scan --odom-topic /odom --map site.yaml --map-offset 2,-1,0.1 --out tracks.csv
    srs track train --positives legs.bag --negatives empty.bag:/scan --out my_legs.npz   # train the leg model

``srs track`` reads ROS 1 bags and ROS 2 bags (folder or .mcap) with the ``rosbags`` library: tracks
are in the odometry's frame with ``--odom-topic``, in the laser frame without it; with ``--map`` static
removal is the live tracker's and tracks are in the map frame. ``srs track train``
(`services.tracker.training`) trains the learned leg detector on a user's own bags or .npz files.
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
                    "the odometry frame; without it they are in the laser frame. With --map, returns on the map's "
                    "blocked pixels are background (as in the live tracker) and tracks are in the map frame. Writes tracks.csv "
                    "(stamp,track_id,x,y,vx,vy,partner; one row per confirmed track per scan) and optionally "
                    "detections.csv (stamp,kind,x,y; kind leg|person). Prints a JSON summary.")
    t.add_argument("bag", metavar="BAG", help="ROS 1 .bag file, ROS 2 bag folder or .mcap file")
    t.add_argument("--scan-topic", required=True, help="sensor_msgs/LaserScan topic, e.g. /scan")
    t.add_argument("--odom-topic", help="nav_msgs/Odometry topic giving the laser's pose, e.g. /odom")
    t.add_argument("--out", required=True, metavar="TRACKS_CSV", help="tracks CSV to write")
    t.add_argument("--detections", metavar="DETECTIONS_CSV", help="also write the per-scan detections")
    t.add_argument("--laser-mount", metavar="X,Y,THETA", default="0,0,0",
                   help="laser pose in the odometry's body frame (m, m, rad; default 0,0,0)")
    t.add_argument("--map", metavar="MAP", help="map for static removal: map_server .yaml, vector .toml or built-in world")
    t.add_argument("--map-offset", metavar="X,Y,THETA", default="0,0,0",
                   help="the odometry frame's origin in the map frame (m, m, rad; default 0,0,0: odom is the map frame)")
    add_config_options(t)
    t.set_defaults(func=_cmd_track)

    tr = subparsers.add_parser(
        "track-train", prog="srs track train", help="train the learned leg detector (srs track train ...)",
        description="Train the learned leg detector (tracker.detector = \"learned\") on labelled scans: every segment "
                    "inside the wedge of a positive file is a leg (segments outside it are not used), every segment of "
                    "a negative file is not, nor is the steady background of a background file (a static laser with "
                    "people walking past); --sim-layouts adds simulated clutter and people. Files are ROS 1/2 bags or "
                    ".npz, FILE:TOPIC picks the scan topic. Writes the model (.npz, arrays only) and its training report "
                    "(.json: data, features, cross-validation by file, the tracker on --evaluate files).")
    tr.add_argument("--positives", nargs="+", required=True, metavar="FILE[:TOPIC]", help="scans whose wedge holds only legs")
    tr.add_argument("--negatives", nargs="+", default=[], metavar="FILE[:TOPIC]", help="scans with no people in them")
    tr.add_argument("--background", nargs="*", default=[], metavar="FILE[:TOPIC]",
                    help="a static laser's scans with people walking past: their steady background is not legs")
    tr.add_argument("--sim-layouts", type=int, default=0, metavar="N",
                    help="add N simulated clutter layouts with people (seeds from common.world.world.TRAINING_SEEDS)")
    tr.add_argument("--evaluate", nargs="*", default=[], metavar="FILE[:TOPIC]",
                    help="scans with no people, not trained on: report the tracker's confirmed (phantom) tracks per scan")
    tr.add_argument("--wedge", metavar="DEG,M",
                    help="the positives' wedge: half angle either side of the laser's axis and range "
                         "(default 15,5: leg_tracker's positives)")
    tr.add_argument("--seed", type=int, default=0, help="the forest's random seed")
    tr.add_argument("--out", required=True, metavar="MODEL_NPZ", help="model file to write (use it with --set tracker.leg_model=...)")
    tr.add_argument("--report", metavar="REPORT_JSON", help="training report to write (default: the model's name with .json)")
    add_config_options(tr)
    tr.set_defaults(func=_cmd_train)


def _cmd_node(args) -> int:
    from services.tracker import node

    cfg = effective_config(args)
    setup_logging(args.log_level, "tracker")
    return node.run(cfg, map_spec=args.map, use_map=not args.no_map, map_timeout=args.map_timeout)


def _cmd_track(args) -> int:
    from services.tracker.bag import BagError, track_bag

    cfg = effective_config(args)
    setup_logging(args.log_level, "track")
    mount, offset = _pose_arg(args.laser_mount), _pose_arg(args.map_offset)
    for flag, value, parsed in (("--laser-mount", args.laser_mount, mount), ("--map-offset", args.map_offset, offset)):
        if parsed is None:
            print(f"srs track: {flag} {value!r}: expected X,Y,THETA (three finite numbers)", file=sys.stderr)
            return 2
    grid = None
    if args.map is not None:
        from common.world.errors import MapError
        from common.world.maps import load_map

        try:
            grid = load_map(args.map)
        except (MapError, OSError, ValueError) as exc:
            print(f"srs track: --map {args.map}: the map does not load: {exc}", file=sys.stderr)
            return 2
    try:
        summary = track_bag(args.bag, args.scan_topic, odom_topic=args.odom_topic, tracks_csv=args.out,
                            detections_csv=args.detections, params=cfg["tracker"], mount=mount, grid=grid,
                            map_offset=offset)
    except BagError as exc:
        print(f"srs track: {exc}", file=sys.stderr)
        return 1
    print(json.dumps({"scans": summary.scans, "tracked": summary.tracked, "skipped_no_odom": summary.skipped_no_odom,
                      "track_rows": summary.track_rows, "detection_rows": summary.detection_rows, "frame": summary.frame,
                      "static_returns": summary.static_returns,
                      "dropped_inconsistent": summary.tracker_stats.get("dropped_inconsistent", 0),
                      "dropped_out_of_sequence": summary.tracker_stats.get("dropped_out_of_sequence", 0)}))
    return 0


def _pose_arg(text: str) -> tuple[float, float, float] | None:
    """X,Y,THETA as three finite floats, None if it is not that."""
    from common.contract.config import parse_numbers

    try:
        return parse_numbers(text, (3,), "X,Y,THETA")
    except ValueError:
        return None


def _cmd_train(args) -> int:
    from pathlib import Path

    from services.tracker.training import WEDGE_HALF_ANGLE_DEG, WEDGE_RANGE_M, TrainingError, train

    cfg = effective_config(args)
    setup_logging(args.log_level, "track-train")
    args.wedge = args.wedge or f"{WEDGE_HALF_ANGLE_DEG:g},{WEDGE_RANGE_M:g}"
    try:
        wedge = tuple(float(v) for v in args.wedge.split(","))
        if len(wedge) != 2 or not (0 < wedge[0] <= 90 and wedge[1] > 0):
            raise ValueError
    except ValueError:
        print(f"srs track train: --wedge {args.wedge!r}: expected DEG,M with 0 < DEG <= 90 and M > 0", file=sys.stderr)
        return 2
    if args.sim_layouts < 0:
        print("srs track train: --sim-layouts must be >= 0", file=sys.stderr)
        return 2
    try:
        model, report = train(args.positives, args.negatives, args.background, args.sim_layouts, cfg["tracker"],
                              evaluate=args.evaluate, wedge=wedge, seed=args.seed,
                              log=lambda text: print(text, file=sys.stderr))
    except TrainingError as exc:
        print(f"srs track train: {exc}", file=sys.stderr)
        return 1
    out = Path(args.out)
    report_path = Path(args.report) if args.report else out.with_suffix(".json")
    report["command"] = "srs track train " + " ".join(_quoted_args(args))
    model.save(out)
    report_path.write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")
    print(json.dumps({"model": str(out), "report": str(report_path), "trees": model.trees, "nodes": model.nodes,
                      "cross_validation": report["cross_validation"]["pooled_segments"]}))
    return 0


def _quoted_args(args) -> list[str]:
    """The training command's arguments as written to the report (file names as given)."""
    parts = ["--positives", *args.positives]
    for flag, values in (("--negatives", args.negatives), ("--background", args.background), ("--evaluate", args.evaluate)):
        if values:
            parts += [flag, *values]
    parts += ["--sim-layouts", str(args.sim_layouts), "--wedge", args.wedge, "--seed", str(args.seed), "--out", args.out]
    return parts + [f"--set {o}" for o in args.overrides]
