"""Worlds with clutter: the map the robot is served, the walls the laser sees, what bodies collide with.

A world's clutter (`common.world.clutter`: declared in its TOML, or generated here by seed) is on
or off by mode — ``"none"`` (the bare map), ``"mapped"`` (only the items on the map) or ``"all"``
(also the unmapped ones, which only the laser and the physics know)::

    world = load_world("campus", clutter="all")        # [sim] clutter
    world.map        # the OccupancyGrid served to the robot: walls + mapped items (their pixels)
    world.walls      # the map without clutter: the laser casts the items exactly, not their pixels
    world.physical   # walls + every active item: what the robot and people collide with
    world.clutter    # the active items; circles() / segments() for the laser
    layout = generate_clutter(world.walls, seed=7, count=40)          # a seeded layout (unmapped)
    world = load_world("plaza", "all", extra=layout)

Loading checks the clutter (every declared item, whatever the mode, so a world file is good in
every mode): none within `ORIGIN_CLEAR_M` of a named origin, and nothing cut off — every place a
body of `BODY_RADIUS_M` could reach without clutter stays reachable, except pockets close to the
clutter itself. A failure is a `MapError` naming the items and the place.

Generated layouts with a seed in `TRAINING_SEEDS` are for training the leg detector; tests and
benchmarks use other seeds, so they meet clutter layouts the detector never saw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
from scipy import ndimage

from common.world.clutter import ClutterItem, circles_of, distance_to, make_items, rasterise, segments_of
from common.world.errors import MapError
from common.world.maps import FOUR_CONNECTED, OccupancyGrid, load_map, rasterise as rasterise_world, vector_world_path
from common.world.vector_world import read_vector_world

CLUTTER_MODES = ("none", "mapped", "all")
BODY_RADIUS_M = 0.3  # connectivity is judged for a body this wide (the robot's footprint)
ORIGIN_CLEAR_M = 1.5  # no clutter this close to a named origin: the robot and the partner start there
NEAR_CLUTTER_M = 0.6  # a pocket this close to clutter may be lost; farther away it is a cut-off part of the world
TRAINING_SEEDS = range(1000, 2000)  # generated layouts the shipped leg model was trained on

# Generated clutter: kind weights and realistic sizes (uniform ranges; the kinds allow wider ones).
GENERATED_KINDS = {
    "chair": (2.0, {"size": (0.38, 0.48), "leg_r": (0.01, 0.02)}),
    "table": (1.0, {"length": (0.6, 1.4), "depth": (0.6, 0.9), "leg_r": (0.02, 0.04)}),
    "cafe": (1.5, {"length": (0.6, 0.9), "depth": (0.6, 0.9), "chairs": (1, 4), "leg_r": (0.02, 0.035)}),
    "bench": (1.0, {"length": (1.2, 2.4), "depth": (0.4, 0.7)}),
    "bin": (1.0, {"r": (0.15, 0.3)}),
    "bollard": (1.5, {"r": (0.08, 0.15)}),
    "tree": (1.0, {"r": (0.1, 0.35)}),
}
# Generated items keep this much room (beyond their own extent) to walls and to each other: a body passes.
GENERATED_GAP_M = 2 * BODY_RADIUS_M + 0.1
PLACEMENT_TRIES = 200


@dataclass(frozen=True, eq=False)
class World:
    walls: OccupancyGrid
    map: OccupancyGrid
    clutter: tuple[ClutterItem, ...]
    mode: str = "none"

    @classmethod
    def bare(cls, grid: OccupancyGrid) -> "World":
        """A world without clutter: the served map is the grid itself."""
        return cls(walls=grid, map=grid, clutter=())

    @cached_property
    def physical(self) -> OccupancyGrid:
        if not self.clutter:
            return self.map
        blocked = rasterise(self.clutter, self.walls.shape, self.walls.resolution, self.walls.origin)
        return _with_blocked(self.walls, blocked, "physical")

    def circles(self) -> np.ndarray:
        return circles_of(self.clutter)

    def segments(self) -> np.ndarray:
        return segments_of(self.clutter)


def _with_blocked(grid: OccupancyGrid, blocked: np.ndarray, what: str) -> OccupancyGrid:
    return OccupancyGrid(free=grid.free & ~blocked, resolution=grid.resolution, origin=grid.origin,
                         name=grid.name if what == "map" else f"{grid.name} ({what})", origins=grid.origins)


def world_with_clutter(walls: OccupancyGrid, items, mode: str, where: str = "") -> World:
    """The world of ``walls`` with the items active in ``mode`` (every item is checked, whatever the mode)."""
    if mode not in CLUTTER_MODES:
        raise MapError(f"{where or walls.name}: clutter mode must be one of {', '.join(CLUTTER_MODES)}, got {mode!r}")
    items = tuple(items)
    check_clutter(walls, items, where or walls.name)
    active = () if mode == "none" else tuple(i for i in items if mode == "all" or i.mapped)
    mapped = [i for i in active if i.mapped]
    served = walls if not mapped else _with_blocked(
        walls, rasterise(mapped, walls.shape, walls.resolution, walls.origin), "map")
    return World(walls=walls, map=served, clutter=active, mode=mode)


def load_world(spec: str | Path, clutter: str = "none", extra=()) -> World:
    """A world by map spec (`common.world.maps.load_map`) with its declared clutter plus ``extra`` items."""
    toml_path = vector_world_path(spec)
    if toml_path is None:
        walls, declared = load_map(spec), ()
    else:
        vector = read_vector_world(toml_path)
        walls, declared = rasterise_world(vector), vector.clutter
    return world_with_clutter(walls, (*declared, *extra), clutter, str(toml_path or spec))


def check_clutter(walls: OccupancyGrid, items, where: str) -> None:
    """MapError unless the items keep the origins clear and cut off no part of the world."""
    if not items:
        return
    for label, (x, y, _) in walls.origins.items():
        d = distance_to(items, [[x, y]])[0]
        if d < ORIGIN_CLEAR_M:
            item = _nearest_items(items, (x, y), 1)[0]
            raise MapError(f"{where}: {item.describe()} is {d:.2f} m from origin {label!r}; keep {ORIGIN_CLEAR_M} m "
                           "clear (the robot and the partner start there)")
    res = walls.resolution
    clutter_distance = _distance_map(walls, items, NEAR_CLUTTER_M)
    before = _largest(walls.clearance >= BODY_RADIUS_M)
    # Less a pixel: bodies keep out of every pixel an item touches (`World.physical`).
    after = _largest((walls.clearance >= BODY_RADIUS_M) & (clutter_distance >= BODY_RADIUS_M + res))
    lost = before & ~after & (clutter_distance > NEAR_CLUTTER_M)
    if lost.any():
        labels, count = ndimage.label(lost, structure=FOUR_CONNECTED)
        biggest = int(np.argmax(np.bincount(labels.ravel())[1:])) + 1
        iy, ix = np.nonzero(labels == biggest)
        centre = walls.pixel_center(iy.mean(), ix.mean())
        culprits = ", ".join(item.describe() for item in _nearest_items(items, centre, 2))
        raise MapError(f"{where}: clutter cuts off {np.count_nonzero(lost) * res * res:.1f} m² around "
                       f"({centre[0]:.1f}, {centre[1]:.1f}) from the rest of the world (a {BODY_RADIUS_M} m body "
                       f"could reach it without clutter); nearest items: {culprits}")


def _distance_map(grid: OccupancyGrid, items, reach: float) -> np.ndarray:
    """Metres from each pixel centre to the nearest item, exact within ``reach`` of an item (inf beyond)."""
    out = np.full(grid.shape, np.inf)
    res, (ox, oy) = grid.resolution, grid.origin
    h, w = grid.shape
    for item in items:
        extent = _extent(item) + reach
        c0, c1 = max(int((item.x - extent - ox) / res), 0), min(int((item.x + extent - ox) / res) + 1, w)
        r0, r1 = max(int((item.y - extent - oy) / res), 0), min(int((item.y + extent - oy) / res) + 1, h)
        if c0 >= c1 or r0 >= r1:
            continue
        iy, ix = np.mgrid[r0:r1, c0:c1]
        d = distance_to([item], grid.pixel_center(iy, ix).reshape(-1, 2)).reshape(iy.shape)
        np.minimum(out[r0:r1, c0:c1], d, out=out[r0:r1, c0:c1])
    return out


def _largest(mask: np.ndarray) -> np.ndarray:
    labels, count = ndimage.label(mask, structure=FOUR_CONNECTED)
    if count == 0:
        return mask
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return labels == int(np.argmax(sizes))


def _nearest_items(items, xy, n: int) -> list[ClutterItem]:
    d = [distance_to([item], [xy])[0] for item in items]
    return [items[i] for i in np.argsort(d, kind="stable")[:n]]


def _extent(item: ClutterItem) -> float:
    """Radius around the item's position that holds all of it."""
    reach = [math.hypot(cx - item.x, cy - item.y) + r for cx, cy, r in item.circles]
    reach += [float(np.max(np.hypot(poly[:, 0] - item.x, poly[:, 1] - item.y))) for poly in item.polygons]
    return max(reach)


def generate_clutter(walls: OccupancyGrid, seed: int, count: int, mapped: bool = False,
                     kinds: dict = GENERATED_KINDS, among=()) -> tuple[ClutterItem, ...]:
    """A seeded layout of ``count`` items placed in open space, each with room for a body around it.

    among: items already in the world (its declared clutter) that the new ones keep the same room
    from. Raises MapError if the map has no room for that many.
    """
    rng = np.random.default_rng([seed, 77])
    names = list(kinds)
    weights = np.array([kinds[k][0] for k in names])
    pool_iy, pool_ix = np.nonzero(walls.clearance >= BODY_RADIUS_M + GENERATED_GAP_M)
    if pool_iy.size == 0:
        raise MapError(f"{walls.name}: no open space for clutter")
    origins = np.array([(x, y) for x, y, _ in walls.origins.values()]).reshape(-1, 2)
    present = [(item, _extent(item)) for item in among]
    placed: list[tuple[ClutterItem, float]] = []
    for n in range(count):
        kind = names[int(rng.choice(len(names), p=weights / weights.sum()))]
        sizes = {key: (int(rng.integers(lo, hi + 1)) if key == "chairs" else float(rng.uniform(lo, hi)))
                 for key, (lo, hi) in kinds[kind][1].items()}
        for _ in range(PLACEMENT_TRIES):
            k = int(rng.integers(pool_iy.size))
            xy = walls.pixel_center(pool_iy[k], pool_ix[k]) + rng.uniform(-0.5, 0.5, 2) * walls.resolution
            item = make_items(kind, float(xy[0]), float(xy[1]), float(rng.uniform(-math.pi, math.pi)), mapped,
                              label=f"generated {seed}.{n}", **sizes)[0]
            extent = _extent(item)
            if walls.clearance_at(xy[None])[0] < extent + GENERATED_GAP_M:
                continue
            if len(origins) and np.min(np.hypot(*(origins - xy).T)) < extent + ORIGIN_CLEAR_M:
                continue
            if any(math.hypot(o.x - item.x, o.y - item.y) < extent + e + GENERATED_GAP_M for o, e in present + placed):
                continue
            placed.append((item, extent))
            break
        else:
            raise MapError(f"{walls.name}: no room for generated clutter item {n} (seed {seed}, {count} items)")
    return tuple(item for item, _ in placed)
