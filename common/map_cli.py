"""The ``srs map`` command group: look at a map before running anything on it.

    srs map show campus --out campus.png               # free white, blocked dark, origins labelled
    srs map show campus --out campus.png --show-cells  # also tint the explorable 0.5 m search cells
    srs map show ../shared/maps/tb3_world/map.yaml --out tb3.png --cell 0.25
    srs map info plaza                                 # the same facts as JSON

``show`` prints a one-line summary (name, size, resolution, free area,
explorable cells). The top-level CLI calls :func:`register`; each subcommand's
``func`` takes the parsed namespace and returns the exit code.
"""

from __future__ import annotations

import json
import sys

import numpy as np
from PIL import Image, ImageDraw

from common.maps import MapError, OccupancyGrid, builtin_worlds, load_map
from common.search_grid import SearchGrid

FREE_RGB = (255, 255, 255)
BLOCKED_RGB = (48, 48, 48)
CELL_TINT_RGB = (150, 200, 255)
ORIGIN_RGB = (220, 30, 30)
# Markers stay visible on coarse maps and do not swamp fine ones.
ORIGIN_MARKER_MIN_PX = 4
ORIGIN_MARKER_M = 0.6


def register(subparsers) -> None:
    """Add ``map show`` and ``map info`` to the top-level CLI's subparsers."""
    worlds = ", ".join(builtin_worlds())
    group = subparsers.add_parser(
        "map",
        help="inspect maps (built-in worlds, map_server .yaml, vector .toml)",
        description=f"Inspect a map: a built-in world ({worlds}), a ROS map_server .yaml, or a vector world .toml.",
    )
    commands = group.add_subparsers(dest="map_command", required=True, metavar="{show,info}")

    show = commands.add_parser(
        "show",
        help="render a map to PNG",
        description="Render a map to PNG: free space white, blocked (occupied or unknown) dark, named origins "
        "as labelled red markers, optionally the explorable search cells tinted. Prints a one-line summary.",
    )
    show.add_argument("map", metavar="NAME|FILE", help=f"built-in world ({worlds}) or a .yaml / .toml file")
    show.add_argument("--out", required=True, help="PNG file to write")
    show.add_argument("--cell", type=float, default=0.5, help="search cell size in metres (default: 0.5)")
    show.add_argument("--show-cells", action="store_true", help="tint the explorable search cells")
    show.set_defaults(func=_show)

    info = commands.add_parser(
        "info",
        help="print a map's facts as JSON",
        description="Print a map's facts as JSON: size, resolution, free area, explorable search cells, origins, hashes.",
    )
    info.add_argument("map", metavar="NAME|FILE", help=f"built-in world ({worlds}) or a .yaml / .toml file")
    info.add_argument("--cell", type=float, default=0.5, help="search cell size in metres (default: 0.5)")
    info.set_defaults(func=_info)


def map_facts(grid: OccupancyGrid, search: SearchGrid) -> dict:
    """The facts ``srs map info`` prints (and ``show`` summarises)."""
    return {
        "name": grid.name,
        "width_px": grid.shape[1],
        "height_px": grid.shape[0],
        "width_m": round(grid.width_m, 3),
        "height_m": round(grid.height_m, 3),
        "resolution": grid.resolution,
        "origin": list(grid.origin),
        "free_area_m2": round(grid.free_area_m2, 2),
        "largest_region_m2": round(float(np.count_nonzero(grid.largest_free_region())) * grid.resolution**2, 2),
        "cell": search.cell,
        "explorable_cells": search.n_cells,
        "explorable_area_m2": round(search.area_m2, 2),
        "origins": {label: list(pose) for label, pose in grid.origins.items()},
        "content_hash": grid.content_hash,
        "search_grid_hash": search.hash,
    }


def render(grid: OccupancyGrid, search: SearchGrid | None = None) -> Image.Image:
    """The map as an RGB image, one image pixel per map pixel, north (max y) up."""
    rgb = np.where(grid.free[..., None], np.array(FREE_RGB, np.uint8), np.array(BLOCKED_RGB, np.uint8))
    if search is not None:
        iy, ix = np.mgrid[0 : grid.shape[0], 0 : grid.shape[1]]
        tinted = (search.cell_id(grid.pixel_center(iy, ix)) >= 0) & grid.free
        rgb[tinted] = CELL_TINT_RGB
    image = Image.fromarray(np.ascontiguousarray(np.flipud(rgb)), mode="RGB")
    draw = ImageDraw.Draw(image)
    radius = max(ORIGIN_MARKER_MIN_PX, round(ORIGIN_MARKER_M / grid.resolution))
    for label, (x, y, _) in grid.origins.items():
        iy, ix = grid.world_to_pixel(np.array([x, y]))
        row = grid.shape[0] - 1 - int(iy)
        col = int(ix)
        draw.ellipse((col - radius, row - radius, col + radius, row + radius), fill=ORIGIN_RGB)
        draw.text((col + radius + 2, row - radius - 2), label, fill=ORIGIN_RGB)
    return image


def _load(args) -> tuple[OccupancyGrid, SearchGrid]:
    grid = load_map(args.map)
    return grid, SearchGrid(grid, cell=args.cell)


def _show(args) -> int:
    try:
        grid, search = _load(args)
    except MapError as exc:
        print(f"srs map show: error: {exc}", file=sys.stderr)
        return 2
    render(grid, search if args.show_cells else None).save(args.out)
    facts = map_facts(grid, search)
    print(
        f"{facts['name']}: {facts['width_px']}x{facts['height_px']} px = {facts['width_m']:.1f} x "
        f"{facts['height_m']:.1f} m at {facts['resolution']} m/px, free {facts['free_area_m2']:.0f} m², "
        f"{facts['explorable_cells']} explorable {facts['cell']} m cells ({facts['explorable_area_m2']:.0f} m²) "
        f"-> {args.out}"
    )
    return 0


def _info(args) -> int:
    try:
        grid, search = _load(args)
    except MapError as exc:
        print(f"srs map info: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(map_facts(grid, search), indent=2))
    return 0
