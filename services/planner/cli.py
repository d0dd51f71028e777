"""`srs planner` (the node) and `srs plan` (one offline S-RRT* plan, for tuning sources and checking).

    srs plan campus --start A --goal 120,100 --nodes 5000 --seed 1 --out plan.json
    srs plan plaza --start 13,16.5 --fields fields.npz --avoid 18,10,2 --out plan.json
    srs planner --map campus          # the node (map from the bus when --map is not given)

plan.json: ``path`` [[x, y], ...] from the start to the selected end node, ``length_m``, ``cost``
(C_sel of the end node), ``nodes``, ``time_s`` (planning alone: baking, growth, selection; no
start-up or map loading), ``sources`` (the SourceInfo of every source used), and the inputs.
"""

from __future__ import annotations

import argparse
import json
import sys

from app.options import add_config_options, effective_config, numbers_arg, setup_logging


_point = numbers_arg((2, 3), "x,y[,theta]")
_circle = numbers_arg((3,), "x,y,r")


def _cmd_plan(args: argparse.Namespace) -> int:
    import time

    from common.contract.messages import Instruction, Shape
    from common.world.maps import MapError, load_map
    from services.planner import social
    from services.planner.sources import SourceBook
    from services.planner.srrt import SRRTStar, plan_and_select

    cfg = effective_config(args)
    p = cfg["planner"]
    try:
        grid = load_map(args.map)
    except MapError as exc:
        print(f"srs plan: {exc}", file=sys.stderr)
        return 2
    if args.start in grid.origins:
        start = grid.origins[args.start][:2]
    else:
        try:
            start = _point(args.start)[:2]
        except argparse.ArgumentTypeError as exc:
            print(f"srs plan: --start {exc} or an origin name ({', '.join(grid.origins)})", file=sys.stderr)
            return 2
    if not grid.is_free([start])[0]:
        print(f"srs plan: start {start} is not in free space on {grid.name!r}", file=sys.stderr)
        return 2
    book = SourceBook()
    if not args.no_obstacles:
        book.put(social.obstacle_source(grid, p))
    roots = [start]
    if args.goal is not None:
        gx, gy = args.goal[:2]
        if not grid.is_free([(gx, gy)])[0]:
            print(f"srs plan: goal {(gx, gy)} is not in free space", file=sys.stderr)
            return 2
        book.put(social.instruction_source(Instruction("goal", "cli", "go_to", "add", Shape("circle", x=gx, y=gy, r=args.goal_radius)), p))
        roots.append((gx, gy))
    if args.fields is not None:
        import numpy as np

        try:
            data = np.load(args.fields)
            field, origin, cell = data["R"], tuple(data["origin"]), float(data["cell"])
        except (OSError, KeyError, ValueError) as exc:
            print(f"srs plan: cannot read fields {args.fields}: {exc} (expected arrays R, origin, cell from `srs explorer fields`)",
                  file=sys.stderr)
            return 2
        book.put(social.reward_source(field, origin, cell, p))
    for k, (x, y, r) in enumerate(args.pass_through):
        book.put(social.instruction_source(Instruction(f"pt{k}", "cli", "pass_through", "add", Shape("circle", x=x, y=y, r=r)), p))
    for k, (x, y, r) in enumerate(args.avoid):
        book.put(social.instruction_source(Instruction(f"av{k}", "cli", "avoid", "add", Shape("circle", x=x, y=y, r=r)), p))
    planner = SRRTStar(grid, p)
    nodes = args.nodes if args.nodes is not None else p["nodes"]
    seed = args.seed if args.seed is not None else p["seed"]
    # Warm up once (numba's cached kernels load on first call, the static obstacle layer is built
    # once): time_s is the planning itself.
    plan_and_select(planner, book, roots, start, 0.0, nodes=len(roots) + 10, seed=seed)
    result = plan_and_select(planner, book, roots, start, 0.0, nodes=nodes, seed=seed, timer=time.perf_counter,
                             time_budget=args.time_budget)
    sel = result.selection
    out = {
        "map": grid.name, "start": list(start), "goal": list(args.goal[:2]) if args.goal else None,
        "fields": args.fields, "seed": seed, "nodes": int(result.tree.n), "merges": int(result.tree.merges),
        "stopped_by": result.tree.stopped_by, "time_s": result.time_s,
        "path": sel.path.tolist() if sel else [], "length_m": sel.length_m if sel else 0.0,
        "cost": sel.cost if sel else None, "valid": sel is not None,
        "sources": [_source_json(s.to_info(0.0)) for s in book if s.sid in set(result.gen_sources) | set(result.sel_sources)],
    }
    text = json.dumps(out)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text + "\n")
    print(json.dumps({k: out[k] for k in ("nodes", "length_m", "cost", "time_s", "valid")}))
    return 0 if sel is not None else 1


def _source_json(info) -> dict:
    shape = info.shape
    place = {"kind": shape.kind, "x": shape.x, "y": shape.y, "r": shape.r} if shape.kind == "circle" else \
        {"kind": shape.kind, "points": shape.points.tolist()}
    return {"sid": info.sid, "model": info.model, "sign": info.sign, "policy": info.policy, "nature": info.nature,
            "amplitude": info.amplitude, "shape": place, "origin": info.origin, "params": dict(info.params)}


def _cmd_planner(args: argparse.Namespace) -> int:
    from services.planner import node

    cfg = effective_config(args)
    setup_logging(args.log_level, "planner")
    return node.run(cfg, args.map)


def register(subparsers) -> None:
    p = subparsers.add_parser("plan", help="plan once with S-RRT* offline and write plan.json",
                              description="Grow S-RRT* once on a map with a goal (go-to source and tree origin) or the "
                                          "explorer's search reward (fields.npz from `srs explorer fields`), optional pass-"
                                          "through and avoid places, and write the selected path as JSON. Exit 1 if no path.")
    p.add_argument("map", help="built-in world (campus, plaza), map_server .yaml or vector .toml")
    p.add_argument("--start", required=True, help="x,y[,theta] in metres, or an origin name of the map (A, B, C)")
    target = p.add_mutually_exclusive_group(required=True)
    target.add_argument("--goal", type=_point, metavar="X,Y", help="go to this place (final source plus a tree origin)")
    target.add_argument("--fields", metavar="NPZ", help="search reward: arrays R, origin, cell from `srs explorer fields`")
    p.add_argument("--goal-radius", type=float, default=0.0, help="radius of the go-to place [m] (0: the point)")
    p.add_argument("--pass-through", type=_circle, action="append", default=[], metavar="X,Y,R", help="a pass-through place (repeatable)")
    p.add_argument("--avoid", type=_circle, action="append", default=[], metavar="X,Y,R", help="an avoid place (repeatable)")
    p.add_argument("--no-obstacles", action="store_true", help="leave out the obstacle-proximity source (length cost only)")
    p.add_argument("--nodes", type=int, help="node budget (default planner.nodes)")
    p.add_argument("--seed", type=int, help="random seed (default planner.seed)")
    p.add_argument("--time-budget", type=float, default=None, help="wall-time budget [s] (default: only the node budget)")
    p.add_argument("--out", metavar="JSON", help="write plan.json here")
    add_config_options(p)
    p.set_defaults(func=_cmd_plan)

    p = subparsers.add_parser("planner", help="run the planner node (S-RRT* + path following)",
                              description="The planner service: replans S-RRT* over the social reward sources at "
                                          "planner.replan_hz, follows the path with cmd_vel at planner.control_hz, "
                                          "answers planner instructions, honours the e-stop.")
    p.add_argument("--map", help="map to use (default: fetch it from the bus's map queryable)")
    add_config_options(p)
    p.set_defaults(func=_cmd_planner)
