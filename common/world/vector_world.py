"""Vector worlds: the project's own maps, shapes in metres in a TOML file, and their clutter.

The format (``common/world/worlds/*.toml``; `common.world.maps.load_map` rasterises it)::

    name = "campus"
    resolution = 0.1                   # metres per pixel when rasterised
    bounds = [x_min, y_min, x_max, y_max]   # walkable inside; outside is blocked

    [[obstacles]]
    kind = "rect"                      # x0 < x1, y0 < y1
    x0 = 0.0
    y0 = 0.0
    x1 = 4.0
    y1 = 2.0

    [[obstacles]]
    kind = "polygon"                   # simple polygon, >= 3 points, even-odd rule
    points = [[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]]

    [[obstacles]]
    kind = "circle"                    # r > 0
    x = 5.0
    y = 5.0
    r = 0.5

    [[clutter]]                        # chairs, tables, benches, bins, bollards, trees: common.world.clutter
    kind = "bench"
    x = 6.0
    y = 1.0

    [origins]                          # named start poses, must be in free space
    A = [x, y, theta]

A pixel is blocked when its centre lies inside (or on the edge of) an obstacle. Clutter is not
part of the rasterised map: `common.world.world` adds it when a world is loaded with clutter on.
Errors name the file, the obstacle or clutter index (0-based, in file order) and the problem.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.world.clutter import ClutterItem, parse_clutter
from common.world.errors import MapError


@dataclass(frozen=True)
class RectObstacle:
    x0: float
    y0: float
    x1: float
    y1: float

    def covers(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return (x >= self.x0) & (x <= self.x1) & (y >= self.y0) & (y <= self.y1)


@dataclass(frozen=True)
class CircleObstacle:
    x: float
    y: float
    r: float

    def covers(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return (x - self.x) ** 2 + (y - self.y) ** 2 <= self.r**2


@dataclass(frozen=True)
class PolygonObstacle:
    points: tuple[tuple[float, float], ...]

    def covers(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        # Even-odd crossing rule; a centre exactly on an edge may fall either way.
        inside = np.zeros(np.broadcast(x, y).shape, dtype=bool)
        vertices = self.points
        for (xa, ya), (xb, yb) in zip(vertices, vertices[1:] + vertices[:1]):
            straddles = (ya > y) != (yb > y)
            if not straddles.any():
                continue
            with np.errstate(divide="ignore", invalid="ignore"):
                x_cross = xa + (y - ya) * (xb - xa) / (yb - ya)
            inside ^= straddles & (x < x_cross)
        return inside


Obstacle = RectObstacle | CircleObstacle | PolygonObstacle


@dataclass(frozen=True)
class VectorWorld:
    """A world described by shapes in metres (see the module docstring for the TOML format)."""

    name: str
    resolution: float
    bounds: tuple[float, float, float, float]
    obstacles: tuple[Obstacle, ...]
    origins: dict[str, tuple[float, float, float]]
    source: str = ""
    clutter: tuple[ClutterItem, ...] = ()


_WORLD_KEYS = {"name", "resolution", "bounds", "obstacles", "clutter", "origins"}
_OBSTACLE_FIELDS = {"rect": ("x0", "y0", "x1", "y1"), "circle": ("x", "y", "r"), "polygon": ("points",)}


def _finite_numbers(value, count: int | None) -> list[float] | None:
    if not isinstance(value, list) or (count is not None and len(value) != count):
        return None
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value):
        return None
    return [float(v) for v in value]


def _parse_obstacle(entry, where: str) -> Obstacle:
    if not isinstance(entry, dict):
        raise MapError(f"{where}: must be a table")
    kind = entry.get("kind")
    if kind not in _OBSTACLE_FIELDS:
        raise MapError(f"{where}: kind must be one of {', '.join(_OBSTACLE_FIELDS)}, got {kind!r}")
    expected = set(_OBSTACLE_FIELDS[kind]) | {"kind"}
    unknown = sorted(set(entry) - expected)
    if unknown:
        raise MapError(f"{where}: unknown key(s) {', '.join(unknown)} for kind {kind!r}")
    missing = sorted(expected - set(entry))
    if missing:
        raise MapError(f"{where}: missing key(s) {', '.join(missing)} for kind {kind!r}")
    if kind == "polygon":
        points = entry["points"]
        parsed = [_finite_numbers(p, 2) for p in points] if isinstance(points, list) else [None]
        if len(parsed) < 3 or any(p is None for p in parsed):
            raise MapError(f"{where}: points must be a list of >= 3 [x, y] finite numbers")
        return PolygonObstacle(tuple((p[0], p[1]) for p in parsed))
    values = _finite_numbers([entry[k] for k in _OBSTACLE_FIELDS[kind]], None)
    if values is None:
        raise MapError(f"{where}: {', '.join(_OBSTACLE_FIELDS[kind])} must be finite numbers")
    if kind == "rect":
        x0, y0, x1, y1 = values
        if not (x0 < x1 and y0 < y1):
            raise MapError(f"{where}: rect needs x0 < x1 and y0 < y1, got {values}")
        return RectObstacle(x0, y0, x1, y1)
    x, y, r = values
    if r <= 0:
        raise MapError(f"{where}: circle radius r must be > 0, got {r}")
    return CircleObstacle(x, y, r)


def read_vector_world(toml_path) -> VectorWorld:
    """Parse and validate a vector world TOML file (without rasterising it)."""
    path = Path(toml_path)
    try:
        document = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise MapError(f"{path}: world file not found") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise MapError(f"{path}: cannot parse TOML ({exc})") from None
    unknown = sorted(set(document) - _WORLD_KEYS)
    if unknown:
        raise MapError(f"{path}: unknown key(s) {', '.join(unknown)} (allowed: {', '.join(sorted(_WORLD_KEYS))})")
    name = document.get("name", path.stem)
    if not isinstance(name, str) or not name:
        raise MapError(f"{path}: name must be a non-empty string")
    resolution = _finite_numbers([document.get("resolution")], 1)
    if resolution is None or resolution[0] <= 0:
        raise MapError(f"{path}: resolution must be a number > 0, got {document.get('resolution')!r}")
    bounds = _finite_numbers(document.get("bounds"), 4)
    if bounds is None or not (bounds[0] < bounds[2] and bounds[1] < bounds[3]):
        raise MapError(f"{path}: bounds must be [x_min, y_min, x_max, y_max] with min < max")
    entries = document.get("obstacles", [])
    if not isinstance(entries, list):
        raise MapError(f"{path}: obstacles must be an array of tables ([[obstacles]])")
    obstacles = tuple(_parse_obstacle(entry, f"{path}: obstacle {index}") for index, entry in enumerate(entries))
    origins_table = document.get("origins", {})
    if not isinstance(origins_table, dict):
        raise MapError(f"{path}: origins must be a table of name = [x, y, theta]")
    origins = {}
    for label, pose in origins_table.items():
        values = _finite_numbers(pose, 3)
        if values is None:
            raise MapError(f"{path}: origin {label!r} must be [x, y, theta] finite numbers, got {pose!r}")
        origins[label] = (values[0], values[1], values[2])
    clutter_entries = document.get("clutter", [])
    if not isinstance(clutter_entries, list):
        raise MapError(f"{path}: clutter must be an array of tables ([[clutter]])")
    clutter = tuple(item for index, entry in enumerate(clutter_entries)
                    for item in parse_clutter(entry, f"{path}: clutter {index}"))
    return VectorWorld(name, resolution[0], tuple(bounds), obstacles, origins, source=str(path), clutter=clutter)


def rasterise_free(world: VectorWorld, resolution: float | None = None) -> np.ndarray:
    """The free pixels of ``world`` (row 0 = lowest y): a pixel is blocked iff its centre is covered by an obstacle."""
    resolution = world.resolution if resolution is None else float(resolution)
    if not (math.isfinite(resolution) and resolution > 0):
        raise MapError(f"{world.source or world.name}: resolution must be > 0, got {resolution!r}")
    x_min, y_min, x_max, y_max = world.bounds
    # Round, not ceil: bounds that are whole multiples of the resolution must not grow a sliver column.
    width = max(1, round((x_max - x_min) / resolution))
    height = max(1, round((y_max - y_min) / resolution))
    xs = x_min + (np.arange(width) + 0.5) * resolution
    ys = y_min + (np.arange(height) + 0.5) * resolution
    free = np.ones((height, width), dtype=bool)
    for obstacle in world.obstacles:
        # Only test the pixels inside the obstacle's bounding box: keeps big worlds fast.
        bx0, by0, bx1, by1 = _bounding_box(obstacle)
        cols = slice(np.searchsorted(xs, bx0), np.searchsorted(xs, bx1, side="right"))
        rows = slice(np.searchsorted(ys, by0), np.searchsorted(ys, by1, side="right"))
        if cols.start >= cols.stop or rows.start >= rows.stop:
            continue
        grid_x, grid_y = np.meshgrid(xs[cols], ys[rows])
        free[rows, cols] &= ~obstacle.covers(grid_x, grid_y)
    return free


def _bounding_box(obstacle: Obstacle) -> tuple[float, float, float, float]:
    if isinstance(obstacle, RectObstacle):
        return obstacle.x0, obstacle.y0, obstacle.x1, obstacle.y1
    if isinstance(obstacle, CircleObstacle):
        return obstacle.x - obstacle.r, obstacle.y - obstacle.r, obstacle.x + obstacle.r, obstacle.y + obstacle.r
    xs, ys = zip(*obstacle.points)
    return min(xs), min(ys), max(xs), max(ys)
