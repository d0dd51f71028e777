"""The ``srs map`` command group: look at a map before running anything on it.

    srs map show campus --out campus.png               # free white, blocked dark, origins labelled
    srs map show campus --out campus.png --show-cells  # also tint the explorable 0.5 m search cells
    srs map show ../shared/maps/tb3_world/map.yaml --out tb3.png --cell 0.25
    srs map info plaza                                 # the same facts as JSON
    srs map from-mesh BRL_final.obj --res 0.1 --out maps/brl --seed 30,40   # 3-D model -> map_server map
    srs map generate indoor --seed 3 --out maps/indoor_3   # a building of rooms, doors and corridors

``show`` prints a one-line summary (name, size, resolution, free area,
explorable cells). ``from-mesh`` imports a Wavefront OBJ model (see
:mod:`common.world.mesh_import`). ``generate indoor`` writes a building by seed (see
:mod:`common.world.indoor`) as a vector world with origins, a map_server map and its layout. The top-level CLI calls :func:`register`; each subcommand's
``func`` takes the parsed namespace and returns the exit code.
"""

from __future__ import annotations

import json
import sys
import time

from pathlib import Path
from typing import TYPE_CHECKING

from app.options import numbers_arg

if TYPE_CHECKING:  # the map modules pull in numba and scipy: import them only when a command runs
    from PIL import Image

    from common.world.maps import OccupancyGrid
    from common.world.search_grid import SearchGrid

WORLDS_DIR = Path(__file__).resolve().parents[1] / "common" / "world" / "worlds"  # as common.world.maps.builtin_worlds

FREE_RGB = (255, 255, 255)
BLOCKED_RGB = (48, 48, 48)
CELL_TINT_RGB = (150, 200, 255)
ORIGIN_RGB = (220, 30, 30)
# Markers stay visible on coarse maps and do not swamp fine ones.
ORIGIN_MARKER_MIN_PX = 4
ORIGIN_MARKER_M = 0.6


def register(subparsers) -> None:
    """Add ``map show``, ``map info``, ``map from-mesh`` and ``map generate`` to the top-level CLI's subparsers."""
    worlds = ", ".join(sorted(p.stem for p in WORLDS_DIR.glob("*.toml")))
    group = subparsers.add_parser(
        "map",
        help="inspect maps (built-in worlds, map_server .yaml, vector .toml)",
        description=f"Inspect a map: a built-in world ({worlds}), a ROS map_server .yaml, or a vector world .toml.",
    )
    commands = group.add_subparsers(dest="map_command", required=True, metavar="{show,info,from-mesh,generate,serve}")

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

    from_mesh = commands.add_parser(
        "from-mesh",
        help="turn a 3-D model (Wavefront OBJ) into a map_server map",
        description="Turn a 3-D model (Wavefront OBJ, z up, metres) into a map_server map: walkable ground is the "
        "lowest upward-facing surface per cell, walls are steep faces taller than --step whose bottom is less than "
        "--head above the ground, free space is the flood fill from --seed (default: the largest walkable region) "
        "across ground steps below --step. A flat base slab under the whole model is detected and dropped "
        "(or give --drop-below). Writes OUT/NAME.pgm, OUT/NAME.yaml and OUT/ground_z.npy.",
    )
    from_mesh.add_argument("model", metavar="MODEL.obj", help="Wavefront OBJ file (v and f lines; polygons allowed)")
    from_mesh.add_argument("--out", required=True, metavar="DIR", help="folder to write the map into (created)")
    from_mesh.add_argument("--res", type=float, default=0.1, help="metres per pixel (default: 0.1)")
    from_mesh.add_argument("--seed", type=_xy, metavar="X,Y", help="a walkable point (model frame) to flood from")
    from_mesh.add_argument("--step", type=float, default=0.25,
                           help="highest walkable step and lowest wall, m (default: 0.25)")
    from_mesh.add_argument("--head", type=float, default=2.0,
                           help="faces starting this far above the ground or more do not block, m (default: 2.0)")
    from_mesh.add_argument("--drop-below", type=float, metavar="Z",
                           help="drop flat faces lying wholly below this z instead of detecting a base slab")
    from_mesh.add_argument("--name", help="map name: file stem of the .pgm/.yaml (default: the model's stem)")
    from_mesh.set_defaults(func=_from_mesh)

    generate = commands.add_parser(
        "generate",
        help="generate a world by seed (indoor: rooms, doors, corridors)",
        description="Generate a world by seed. indoor: rooms of 3-6 m joined by 1.0-1.2 m doors, along 1.5-2 m "
        "corridors (style 'corridors') or as a grid of rooms with doors only (style 'suites'); origins A-D in four "
        "far-apart rooms. Writes OUT/NAME.toml (vector world with origins: srs sim --map OUT/NAME.toml), "
        "OUT/NAME.yaml + .pgm (map_server) and OUT/NAME.layout.json (rooms, corridors, doors).",
    )
    generate.add_argument("kind", choices=["indoor"], help="what to generate")
    generate.add_argument("--seed", type=int, required=True, help="the same seed gives the same world")
    generate.add_argument("--out", required=True, metavar="DIR", help="folder to write into (created)")
    generate.add_argument("--style", choices=["corridors", "suites"], help="layout style (default: the seed chooses)")
    generate.add_argument("--resolution", type=float, default=0.05, help="metres per pixel (default: 0.05)")
    generate.add_argument("--name", help="world name and file stem (default: indoor_SEED)")
    generate.set_defaults(func=_generate)

    from services.bridge.map_server import add_map_serve_parser  # `srs map serve MAP` (docs/real_robot.md)

    add_map_serve_parser(commands)


_xy = numbers_arg((2,), "X,Y in metres")


def map_facts(grid: OccupancyGrid, search: SearchGrid) -> dict:
    """The facts ``srs map info`` prints (and ``show`` summarises)."""
    import numpy as np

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
    import numpy as np
    from PIL import Image, ImageDraw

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
    from common.world.maps import load_map
    from common.world.search_grid import SearchGrid

    grid = load_map(args.map)
    return grid, SearchGrid(grid, cell=args.cell)


def _show(args) -> int:
    from common.world.maps import MapError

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
    from common.world.maps import MapError

    try:
        grid, search = _load(args)
    except MapError as exc:
        print(f"srs map info: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(map_facts(grid, search), indent=2))
    return 0


def _from_mesh(args) -> int:
    from common.world.maps import MapError
    from common.world.mesh_import import mesh_to_map, read_obj, write_map

    started = time.perf_counter()
    try:
        mesh = read_obj(args.model)
        result = mesh_to_map(mesh, resolution=args.res, seed=args.seed, step=args.step, head=args.head,
                             drop_below=args.drop_below)
    except MapError as exc:
        print(f"srs map from-mesh: error: {exc}", file=sys.stderr)
        return 2
    yaml_path = write_map(result, args.out, args.name or mesh.name)
    height, width = result.pixels.shape
    stats = result.stats
    if stats["ground_z_range"] is None:
        z_range = "no walkable ground"
    else:
        z_range = "ground z {:.2f}..{:.2f} m".format(*stats["ground_z_range"])
    print(
        f"{mesh.name}: {stats['triangles']} triangles ({stats['upward']} upward, {stats['walls']} wall, "
        f"{stats['dropped_slab_faces']} base-slab dropped) -> {width}x{height} px at {result.resolution} m/px, origin "
        f"({result.origin[0]:g}, {result.origin[1]:g}), free {result.free_area_m2:.0f} m², {z_range}, "
        f"{time.perf_counter() - started:.1f} s -> {yaml_path}"
    )
    return 0


def _generate(args) -> int:
    from common.world.indoor import IndoorSpec, generate_indoor, world_toml
    from common.world.maps import MapError, save_map_server

    try:
        layout = generate_indoor(args.seed, IndoorSpec(resolution=args.resolution), style=args.style, name=args.name)
        grid = layout.grid()
    except MapError as exc:
        print(f"srs map generate: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = layout.world.name
    (out / f"{name}.toml").write_text(world_toml(layout.world))
    save_map_server(grid, out / f"{name}.yaml")
    (out / f"{name}.layout.json").write_text(json.dumps(layout.to_json(), indent=2) + "\n")
    x0, y0, x1, y1 = layout.world.bounds
    print(f"{name}: {layout.style}, {x1 - x0:.1f} x {y1 - y0:.1f} m, {len(layout.rooms)} rooms, {len(layout.corridors)} corridors, "
          f"{len(layout.doors)} doors, free {grid.free_area_m2:.0f} m², origins {', '.join(layout.world.origins)} -> "
          f"{out}/{name}.toml, .yaml, .layout.json")
    return 0
