"""The costs of DESIGN.md §2.2, from a set of sources at planning time.

    C_gen(n) = Σ_{i∈P_n} [ Σ_{j∈S_gen,cm} s_j(i)·d(i-1,i) + c_conn(i-1,i) ] + Σ_{j∈S_gen,cs} max_{i∈P_n} s_j(i)
    C_sel(n) = (the same over S_sel)                                        + Σ_{j∈S_sel,f} s_j(n)

with c_conn = d (metres of travel). The cumulative densities at a node are summed and clamped so
that an edge costs at least ``min_edge_factor`` times its length (a negative edge breaks RRT*).
A consumable counts its best magnitude along the path, once, with its sign; a final counts at the
end node only.

Growing the tree needs the generation sources at every new node inside the compiled loop, so
`bake` rasterises them on the map's pixel grid (each source only over its support window; the
static obstacle layer is cached by its model). Selection evaluates the selection sources
exactly, vectorised over the finished tree's nodes (`SelectionValues`)::

    fields = bake(book, grid, now, min_edge_factor=0.05)      # for srrt.grow
    values = selection_values(book, tree.xy[:tree.n], now, 0.05) # for srrt.select
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.world.maps import OccupancyGrid
from services.planner.sources import Source, SourceBook


@dataclass
class GenFields:
    """Generation sources on the map's pixels: signed cumulative density, consumable magnitudes."""

    density: np.ndarray  # float32 [H, W], Σ signed cumulative densities (unclamped)
    consumables: np.ndarray  # float32 [K, H, W], magnitudes (>= 0); K >= 1 (a zero layer if none)
    signs: np.ndarray  # float64 [K], +1 repulsive, -1 attractive (0 for the zero layer)
    sources: list[str]  # ids of the sources baked in, for reports


def _window(grid: OccupancyGrid, box) -> tuple[slice, slice] | None:
    h, w = grid.shape
    if box is None:
        return slice(0, h), slice(0, w)
    x0, y0, x1, y1 = box
    ox, oy = grid.origin
    res = grid.resolution
    c0, c1 = max(int(np.floor((x0 - ox) / res)), 0), min(int(np.ceil((x1 - ox) / res)) + 1, w)
    r0, r1 = max(int(np.floor((y0 - oy) / res)), 0), min(int(np.ceil((y1 - oy) / res)) + 1, h)
    if c0 >= c1 or r0 >= r1:
        return None
    return slice(r0, r1), slice(c0, c1)


def _add_source(out: np.ndarray, source: Source, grid: OccupancyGrid, now: float, sign: float) -> None:
    strength = source.strength(now)
    if strength == 0.0:
        return
    window = _window(grid, source.support(now))
    if window is None:
        return
    rows, cols = window
    out[rows, cols] += (sign * strength) * source.model.magnitude_on_pixels(source.placed(now), grid, rows, cols)


def bake(book: SourceBook, grid: OccupancyGrid, now: float) -> GenFields:
    """Rasterise the generation sources (cumulative into one density, one layer per consumable)."""
    density = np.zeros(grid.shape, dtype=np.float32)
    names = []
    for source in book.select("gen", "cumulative"):
        _add_source(density, source, grid, now, source.signum)
        names.append(source.sid)
    consumable = book.select("gen", "consumable")
    layers = np.zeros((max(len(consumable), 1),) + grid.shape, dtype=np.float32)
    signs = np.zeros(layers.shape[0])
    for k, source in enumerate(consumable):
        _add_source(layers[k], source, grid, now, 1.0)
        signs[k] = source.signum
        names.append(source.sid)
    return GenFields(density=density, consumables=layers, signs=signs, sources=names)


@dataclass
class SelectionValues:
    """Selection sources at each node: clamped edge factor, consumable magnitudes, signed final."""

    factor: np.ndarray  # [N], max(1 + Σ signed cumulative densities, min_edge_factor)
    consumables: np.ndarray  # [N, K], magnitudes; K >= 1
    signs: np.ndarray  # [K]
    final: np.ndarray  # [N], Σ signed finals (negative = reward)
    sources: list[str]


def selection_values(book: SourceBook, xy: np.ndarray, now: float, min_edge_factor: float) -> SelectionValues:
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    density = np.zeros(len(xy))
    names = []
    for source in book.select("sel", "cumulative"):
        density += source.value(xy, now)
        names.append(source.sid)
    consumable = book.select("sel", "consumable")
    layers = np.zeros((len(xy), max(len(consumable), 1)))
    signs = np.zeros(layers.shape[1])
    for k, source in enumerate(consumable):
        layers[:, k] = source.magnitude(xy, now)
        signs[k] = source.signum
        names.append(source.sid)
    final = np.zeros(len(xy))
    for source in book.select("sel", "final"):
        final += source.value(xy, now)
        names.append(source.sid)
    return SelectionValues(factor=np.maximum(1.0 + density, min_edge_factor), consumables=layers, signs=signs,
                           final=final, sources=names)


def path_cost(points: np.ndarray, factor: np.ndarray, consumables: np.ndarray, signs: np.ndarray,
              final: float = 0.0) -> float:
    """The cost of one explicit path (points[0] = root) from per-point values: the reference formula."""
    points = np.asarray(points, dtype=np.float64)
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    cumulative = float(np.sum(factor[1:] * seg))
    consumable = float(np.sum(signs * consumables.max(axis=0))) if len(points) else 0.0
    return cumulative + consumable + final
