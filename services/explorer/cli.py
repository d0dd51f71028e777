"""``srs explorer``: run the explorer node, or compute the search reward fields offline.

    srs explorer --map campus                               # the node (map from --map or the srs/map queryable)
    srs explorer fields campus --explored-disc 60,40,15 --out fields.npz --png fields.png
    srs explorer fields map.yaml --origin 3,2 --explored seen.npy --cell 0.5 --radius 5 --out fields.npz

``fields`` writes O, I, S, R (DESIGN.md §2.4) and the explorable mask as [iy, ix] arrays, row 0 at
the lowest y (NaN off the explorable cells), with ``origin`` (x, y of cell (0, 0)'s centre) and
``cell`` (m): cell (iy, ix) is centred at origin + (ix, iy)·cell. The belief is uniform over the
explorable cells not marked explored. Without ``--origin`` the explorable region is the largest
connected free region, with it the region containing that point.
"""

from __future__ import annotations

import argparse
import json
import sys

from app.options import add_config_options, effective_config, setup_logging
from common.contract.config import parse_numbers


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "explorer", help="the exploration belief and search reward (node, or offline fields)",
        description="Run the explorer node: it keeps the robot's belief of the explored area (its own observations, "
                    "the partner's inferred ones, 'been here' / 'going to' instructions), publishes it with the search "
                    "reward R (and O, I) on change and at >= 1 Hz, and keeps its state on disk across crashes. "
                    "'srs explorer fields' computes the reward fields offline.")
    parser.add_argument("--map", metavar="NAME|FILE", help="built-in world or map file (default: ask the srs/map queryable)")
    add_config_options(parser)
    parser.set_defaults(func=_run_node)
    commands = parser.add_subparsers(dest="explorer_command", metavar="{fields}")

    fields = commands.add_parser(
        "fields", help="write O, I, S, R for a map and an explored area to .npz (and a PNG)",
        description="Compute the search reward fields O (observability), I (isolation), S (score) and R (reward) of "
                    "DESIGN.md 2.4 for a map with part of it explored, and write them with the explorable mask as "
                    "[iy, ix] arrays (row 0 = lowest y, NaN off the explorable cells) plus 'origin' (x, y of cell "
                    "(0,0)'s centre) and 'cell' (m). Weights w_o, w_i come from [explorer].")
    fields.add_argument("map", metavar="MAP", help="built-in world (campus, plaza) or a map_server .yaml / vector .toml")
    fields.add_argument("--origin", metavar="X,Y", help="a free point: the explorable region is the one containing it "
                                                         "(default: the largest connected free region)")
    explored = fields.add_mutually_exclusive_group()
    explored.add_argument("--explored", metavar="MASK.npy", help="bool [ny, nx] array of explored cells, same indexing")
    explored.add_argument("--explored-disc", metavar="X,Y,R", help="mark the cells whose centres lie within R m of X,Y explored")
    fields.add_argument("--cell", type=float, help="search cell size, m (default: [search] cell)")
    fields.add_argument("--radius", type=float, help="detection radius, m (default: [search] robot_detection_radius)")
    fields.add_argument("--out", required=True, metavar="FIELDS.npz", help="output .npz")
    fields.add_argument("--png", metavar="FIELDS.png", help="also draw the four fields as a 2x2 panel")
    add_config_options(fields)
    fields.set_defaults(func=_run_fields)


def _run_node(args: argparse.Namespace) -> int:
    from services.explorer import node

    cfg = effective_config(args)
    setup_logging(args.log_level, "explorer")
    return node.run(cfg, args.map)


def _numbers(text: str, count: int, option: str) -> tuple[float, ...]:
    try:
        return parse_numbers(text, (count,), option)
    except ValueError as exc:
        raise SystemExit(f"srs explorer fields: {exc}") from None


def _run_fields(args: argparse.Namespace) -> int:
    import numpy as np

    from common.world.maps import MapError, load_map
    from common.world.search_grid import SearchGrid
    from services.explorer.reward import search_fields, uniform_belief

    cfg = effective_config(args)
    setup_logging(args.log_level, "explorer")
    cell = args.cell if args.cell is not None else cfg["search"]["cell"]
    radius = args.radius if args.radius is not None else cfg["search"]["robot_detection_radius"]
    seed = _numbers(args.origin, 2, "--origin") if args.origin else None
    try:
        search = SearchGrid(load_map(args.map), cell=cell, region_seed=seed)
    except (MapError, OSError) as exc:
        print(f"srs explorer fields: {exc}", file=sys.stderr)
        return 1
    if args.explored:
        mask = np.load(args.explored, allow_pickle=False)
        if mask.shape != search.shape:
            print(f"srs explorer fields: {args.explored} has shape {mask.shape}, the grid is {search.shape} [ny, nx]",
                  file=sys.stderr)
            return 1
        explored = mask.astype(bool).ravel()[search.flat]
    elif args.explored_disc:
        x, y, r = _numbers(args.explored_disc, 3, "--explored-disc")
        explored = np.hypot(search.centers[:, 0] - x, search.centers[:, 1] - y) <= r
    else:
        explored = np.zeros(search.n_cells, dtype=bool)
    w = cfg["explorer"]
    fields = search_fields(search.obs(radius), uniform_belief(~explored), w["w_o"], w["w_i"])
    images = {"O": search.to_image(fields.observability), "I": search.to_image(fields.isolation),
              "S": search.to_image(fields.score), "R": search.to_image(fields.reward)}
    np.savez(args.out, **images, explorable=search.explorable, explored=search.to_image(explored, fill=0.0) > 0,
             origin=np.array(search.origin), cell=np.array(search.cell), radius=np.array(radius),
             grid_hash=np.array(search.hash))
    if args.png:
        _draw(images, search, args.png, title=f"{search.grid.name}: cell {search.cell:g} m, radius {radius:g} m")
    print(json.dumps({"out": args.out, "png": args.png, "shape": list(search.shape), "cells": search.n_cells,
                      "explored_fraction": round(float(explored.mean()) if explored.size else 0.0, 4),
                      "max_O": float(fields.observability.max(initial=0)), "max_I": float(fields.isolation.max(initial=0)),
                      "max_R": float(fields.reward.max(initial=0))}))
    return 0


def _draw(images: dict, search, path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x0, y0 = search.origin[0] - search.cell / 2, search.origin[1] - search.cell / 2
    ny, nx = search.shape
    extent = (x0, x0 + nx * search.cell, y0, y0 + ny * search.cell)
    names = {"O": "O observability", "I": "I isolation", "S": "S search score", "R": "R reward"}
    figure, axes = plt.subplots(2, 2, figsize=(11, 9), constrained_layout=True)
    for axis, (key, image) in zip(axes.ravel(), images.items()):
        shown = axis.imshow(image, origin="lower", extent=extent, cmap="viridis", interpolation="nearest")
        axis.set_title(names[key])
        axis.set_xlabel("x [m]")
        axis.set_ylabel("y [m]")
        figure.colorbar(shown, ax=axis, shrink=0.8)
    figure.suptitle(title)
    figure.savefig(path, dpi=90)
    plt.close(figure)
