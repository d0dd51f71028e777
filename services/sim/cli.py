"""The ``srs sim`` commands: run the simulator node, or render one laser scan.

    srs sim                                   # campus world, episode at origin A, real time
    srs sim --map plaza --setup robot_only --seed 3 --speed 0     # lockstep, as fast as possible
    srs sim --map plaza --clutter all         # with the world's clutter, unmapped items too
    srs sim --map ../shared/maps/brl_upc_campus_nord/brl_upc_campus_nord.yaml --no-autostart
    srs sim scan plaza --pose 13,16.5,0 --leg 15,16.5 --noise 0 --out scan.npz
    srs sim scan campus --pose 41.75,39.25,0 --clutter all --out scan.npz     # with the world's clutter

``scan`` writes an .npz with ``ranges`` (float32, REP-117: +inf no return, -inf too close),
``angle_min``, ``angle_increment``, ``range_min``, ``range_max``: beam i points at
angle_min + i * angle_increment from the robot heading, as in sensor_msgs/LaserScan.
"""

from __future__ import annotations

import argparse
import sys

from app.options import add_config_options, effective_config, setup_logging

SETUP_CHOICES = ("robot_only", "person_only", "collab_l1", "collab_l2", "collab_l3")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sim", help="run the simulator (robot, laser, people, episodes); 'srs sim scan' renders one scan",
        description="Run the simulator node: it publishes the clock, the robot's scan, pose and odometry, the ground "
                    "truth and the episode state, takes robot and human velocity commands, answers the map and the "
                    "control queryables. By default it starts an episode at origin A in real time.")
    p.add_argument("--map", metavar="NAME|FILE", help="built-in world, map_server .yaml or vector .toml (default: [sim] world)")
    p.add_argument("--origin", metavar="LABEL|X,Y[,THETA]",
                   help="start origin: a label of the map (A, B, C) or a pose in metres/radians (default: [sim] origin)")
    p.add_argument("--setup", choices=SETUP_CHOICES, help="who takes part (default: [sim] setup)")
    p.add_argument("--mode", choices=("task", "coverage"), help="episode mode (default: [sim] mode)")
    p.add_argument("--seed", type=int, help="episode seed (default: [sim] seed)")
    p.add_argument("--speed", type=float, help="sim seconds per wall second, 0 = lockstep (default: [sim] speed)")
    p.add_argument("--timeout", type=float, help="episode time limit in sim seconds (default: [sim] timeout)")
    p.add_argument("--clutter", choices=("none", "mapped", "all"),
                   help="the world's clutter: none, mapped items only, or all, unmapped too (default: [sim] clutter)")
    p.add_argument("--autostart", action=argparse.BooleanOptionalAction, default=True,
                   help="start an episode right away (default); --no-autostart waits for a reset on the control queryable")
    add_config_options(p)
    p.set_defaults(func=_cmd_node)
    commands = p.add_subparsers(dest="sim_command", metavar="{scan}", required=False)

    s = commands.add_parser(
        "scan", help="render what the laser sees from a pose into an .npz",
        description="Render one laser scan on a map from a pose, optionally with leg circles and the world's clutter, "
                    "into an .npz with ranges "
                    "(float32, +inf no return, -inf too close), angle_min, angle_increment, range_min, range_max. "
                    "Beam i points at angle_min + i * angle_increment from the heading.")
    s.add_argument("map", metavar="MAP", help="built-in world, map_server .yaml or vector .toml")
    s.add_argument("--pose", required=True, metavar="X,Y,THETA", help="laser pose in the map frame (m, m, rad)")
    s.add_argument("--leg", action="append", default=[], metavar="X,Y[,R]",
                   help="a leg circle (repeatable); radius default [sim] leg_radius")
    s.add_argument("--noise", type=float, help="range noise sigma in m, 0 = exact (default: [sim] laser_noise)")
    s.add_argument("--seed", type=int, default=0, help="noise seed")
    s.add_argument("--beams", type=int, help="beam count (default: [sim] laser_beams)")
    s.add_argument("--fov", type=float, metavar="DEG", help="field of view (default: [sim] laser_fov_deg)")
    s.add_argument("--range-max", type=float, metavar="M", help="maximum range (default: [sim] laser_range_max)")
    s.add_argument("--clutter", choices=("none", "mapped", "all"),
                   help="the world's clutter in the scan: none, mapped items only, or all (default: [sim] clutter)")
    s.add_argument("--out", required=True, help="the .npz file to write")
    add_config_options(s)
    s.set_defaults(func=_cmd_scan)


def _numbers(text: str, counts: tuple[int, ...], what: str) -> list[float]:
    from common.contract.config import parse_numbers

    return list(parse_numbers(text, counts, what))


def _cmd_scan(args: argparse.Namespace) -> int:
    import math

    import numpy as np

    from common.world.maps import MapError
    from common.world.world import load_world
    from services.sim.laser import Laser, LaserSpec

    setup_logging(args.log_level, "sim")
    overrides = {"laser_beams": args.beams, "laser_fov_deg": args.fov, "laser_range_max": args.range_max,
                 "laser_noise": args.noise, "clutter": args.clutter}
    args.overrides = list(args.overrides) + [f"sim.{k}={v!r}" if not isinstance(v, str) else f'sim.{k}="{v}"'
                                             for k, v in overrides.items() if v is not None]
    cfg = effective_config(args)["sim"]
    try:
        x, y, theta = _numbers(args.pose, (3,), "--pose")
        legs = []
        for text in args.leg:
            values = _numbers(text, (2, 3), "--leg")
            legs.append(values if len(values) == 3 else values + [cfg["leg_radius"]])
        if not all(math.isfinite(v) for v in (x, y, theta)) or any(not r > 0 for *_, r in legs):
            raise ValueError("--pose must be finite and every leg radius > 0")
        world = load_world(args.map, cfg["clutter"])
    except (ValueError, MapError) as exc:
        print(f"srs sim scan: error: {exc}", file=sys.stderr)
        return 2
    grid = world.map
    if not grid.in_bounds(np.array([x, y])):
        print(f"srs sim scan: error: pose ({x}, {y}) is outside map {grid.name!r} (bounds {grid.bounds})", file=sys.stderr)
        return 2
    if not world.physical.is_free(np.array([x, y])):
        print(f"srs sim scan: error: pose ({x}, {y}) is inside an obstacle of map {grid.name!r}", file=sys.stderr)
        return 2
    spec = LaserSpec.from_config(cfg)
    laser = Laser(world.walls, spec, world.circles(), world.segments())
    rng = np.random.default_rng(args.seed) if spec.noise > 0 else None
    ranges = laser.scan((x, y, theta), np.array(legs, dtype=np.float64).reshape(-1, 3), rng)
    np.savez(args.out, ranges=ranges, angle_min=spec.angle_min, angle_increment=spec.angle_increment,
             range_min=spec.range_min, range_max=spec.range_max)
    finite = ranges[np.isfinite(ranges)]
    nearest = f", nearest {finite.min():.3f} m" if finite.size else ""
    print(f"{args.out}: {spec.beams} beams over {spec.fov_deg:g}°, {finite.size} returns, "
          f"{int(np.sum(ranges == np.inf))} +inf, {int(np.sum(ranges == -np.inf))} -inf{nearest}; "
          f"clutter {world.mode}: {len(world.clutter)} items")
    return 0


def _cmd_node(args: argparse.Namespace) -> int:
    from services.sim import node

    setup_logging(args.log_level, "sim")
    start_pose = None
    if args.origin and "," in args.origin:  # a pose instead of a label: maps without named origins
        try:
            start_pose = _numbers(args.origin, (2, 3), "--origin")
        except ValueError as exc:
            print(f"srs sim: error: {exc}", file=sys.stderr)
            return 2
        args.origin = None
    options = {"origin": args.origin, "setup": args.setup, "mode": args.mode, "seed": args.seed, "speed": args.speed,
               "timeout": args.timeout, "clutter": args.clutter}
    args.overrides = list(args.overrides) + [f"sim.{k}={v!r}" if not isinstance(v, str) else f'sim.{k}="{v}"'
                                             for k, v in options.items() if v is not None]
    return node.run(effective_config(args), args.map, autostart=args.autostart, start_pose=start_pose)
