"""Occupancy maps: loading ROS ``map_server`` maps and the project's vector worlds.

Every service that needs the map uses :class:`OccupancyGrid`: a boolean grid of
traversable pixels with its metric frame, plus the geometric queries shared by
the simulator, explorer, planner and HMI (clearance, exact line of sight,
connected free regions).

Conventions (DESIGN.md §4):

* ``free[row, col]``: row 0 is the LOWEST y. Images have row 0 at the top, so
  they are flipped on load and on save.
* ``origin`` is the world (x, y) of the lower-left CORNER of pixel (0, 0), as in
  ``map_server``. A non-zero origin yaw is refused.
* Occupied and unknown pixels are both "blocked": nobody walks or sees through
  them, and the outside of the map counts as blocked too.

Usage::

    from common.world.maps import load_map
    grid = load_map("campus")                      # built-in vector world
    grid = load_map("/path/to/map.yaml")           # any ROS map_server map
    grid.is_free([[10.0, 20.0]])                   # -> array([ True])
    grid.line_of_sight((1.0, 1.0), (8.0, 3.5))     # -> bool
    grid.clearance_at([[10.0, 20.0]])              # metres to the nearest obstacle

map_server YAML: simple ``key: value`` lines; keys ``image``, ``resolution``,
``origin: [x, y, yaw]``, ``negate``, ``occupied_thresh``, ``free_thresh`` are
required, ``mode`` (``trinary`` default, ``scale``, ``raw``) is optional.
With v the mean of a pixel's channels, p = (255 - v)/255 (v/255 if negate);
the pixel is free iff p < free_thresh. Alpha follows nav2's map_server: in
trinary mode the opacity is averaged in with the colour channels; in scale mode
a pixel that is not fully opaque is unknown; in raw mode v is the occupancy in
percent (negate ignored) and the pixel is free iff v <= 100 and v/100 < free_thresh.
Named start poses, which the format has no place for, may sit beside the YAML in a sidecar
``NAME.origins.toml`` (``[origins]`` then ``A = [x, y, theta]``, theta optional), as in vector
worlds; `save_map_server` writes one when the grid has named origins.

Vector worlds (the project's own maps, ``common/world/worlds/*.toml``) are parsed by
`common.world.vector_world`, which documents their format; `load_map` rasterises them.
"""

from __future__ import annotations

import hashlib
import math
import re
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError
from scipy import ndimage

from common.world import kernels_grid
from common.world.errors import MapError
from common.world.vector_world import VectorWorld, read_vector_world, rasterise_free

WORLDS_DIR = Path(__file__).resolve().parent / "worlds"

# Pixel values written by save_map_server: map_server's own free/occupied shades.
PGM_FREE = 254
PGM_BLOCKED = 0

# Written thresholds: ROS's customary values; 254 -> p 0.004 (free), 0 -> p 1 (occupied).
DEFAULT_OCCUPIED_THRESH = 0.65
DEFAULT_FREE_THRESH = 0.196

# Cross-shaped structuring element: "connected" means 4-connected everywhere.
FOUR_CONNECTED = ndimage.generate_binary_structure(2, 1)
FAR_INDEX = 2**40  # an index this far is outside every map, and still an int64 after any arithmetic on it


def floor_index(units) -> np.ndarray:
    """int64 floor of continuous grid coordinates: a point beyond ±`FAR_INDEX` cells becomes ±FAR_INDEX and
    one that is not a number -1 (outside the map either way, no overflowing cast)."""
    units = np.asarray(units, dtype=np.float64)
    return np.floor(np.where(np.isnan(units), -1.0, np.clip(units, -FAR_INDEX, FAR_INDEX))).astype(np.int64)


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """A 2-D traversability grid in the map frame (see the module docstring for conventions)."""

    free: np.ndarray
    resolution: float
    origin: tuple[float, float]
    name: str = ""
    origins: dict[str, tuple[float, float, float]] = field(default_factory=dict)

    def __post_init__(self):
        free = np.asarray(self.free)
        if free.ndim != 2 or free.dtype != np.bool_ or 0 in free.shape:
            raise MapError(f"map {self.name!r}: free must be a non-empty 2-D bool array, got {free.dtype} {free.shape}")
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise MapError(f"map {self.name!r}: resolution must be a positive number, got {self.resolution!r}")
        if len(self.origin) != 2 or not all(math.isfinite(v) for v in self.origin):
            raise MapError(f"map {self.name!r}: origin must be two finite numbers, got {self.origin!r}")
        # The grid is shared by every consumer (and cached properties depend on it): freeze it.
        free = np.ascontiguousarray(free).copy()
        free.flags.writeable = False
        object.__setattr__(self, "free", free)
        object.__setattr__(self, "resolution", float(self.resolution))
        object.__setattr__(self, "origin", (float(self.origin[0]), float(self.origin[1])))
        object.__setattr__(self, "origins", {k: tuple(float(v) for v in pose) for k, pose in self.origins.items()})

    # ----- frame ---------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape

    @property
    def width_m(self) -> float:
        return self.free.shape[1] * self.resolution

    @property
    def height_m(self) -> float:
        return self.free.shape[0] * self.resolution

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        x0, y0 = self.origin
        return (x0, y0, x0 + self.width_m, y0 + self.height_m)

    @property
    def blocked(self) -> np.ndarray:
        return ~self.free

    def world_to_pixel(self, xy) -> tuple[np.ndarray, np.ndarray]:
        """(iy, ix) integer indices of the pixels containing ``xy`` [..., 2]; may be out of range (also for
        points at 1e300 or NaN: `floor_index`)."""
        with np.errstate(over="ignore", invalid="ignore"):
            px = self.to_pixel_units(xy)
        return floor_index(px[..., 1]), floor_index(px[..., 0])

    def pixel_center(self, iy, ix) -> np.ndarray:
        iy = np.asarray(iy, dtype=np.float64)
        ix = np.asarray(ix, dtype=np.float64)
        return np.stack(
            [self.origin[0] + (ix + 0.5) * self.resolution, self.origin[1] + (iy + 0.5) * self.resolution], axis=-1
        )

    def to_pixel_units(self, xy) -> np.ndarray:
        """Continuous pixel coordinates (x along columns, y along rows) of world points ``xy`` [..., 2]."""
        xy = np.asarray(xy, dtype=np.float64)
        if xy.shape[-1:] != (2,):
            raise MapError(f"map {self.name!r}: points must have shape [..., 2], got {xy.shape}")
        return (xy - np.asarray(self.origin)) / self.resolution

    def in_bounds(self, xy) -> np.ndarray:
        iy, ix = self.world_to_pixel(xy)
        return (iy >= 0) & (iy < self.shape[0]) & (ix >= 0) & (ix < self.shape[1])

    def point_in_bounds(self, x: float, y: float) -> bool:
        """`in_bounds` of one point in plain Python, the same arithmetic (the explorer asks for every pose, 40 a second)."""
        if not (math.isfinite(x) and math.isfinite(y)):
            return False  # NumPy's floor of a non-finite value casts to an index outside the map
        fx, fy = (x - self.origin[0]) / self.resolution, (y - self.origin[1]) / self.resolution
        if not (math.isfinite(fx) and math.isfinite(fy)):
            return False  # a finite coordinate near 1e308 overflows here: far outside, as NumPy has it
        return 0 <= math.floor(fy) < self.shape[0] and 0 <= math.floor(fx) < self.shape[1]

    def is_free(self, xy) -> np.ndarray:
        return self._lookup(self.free, xy, outside=False)

    # ----- clearance -----------------------------------------------------
    @cached_property
    def clearance(self) -> np.ndarray:
        """Metres from each pixel centre to the nearest blocked pixel centre (0 on blocked pixels)."""
        # Pad with a blocked ring so that the outside of the map counts as an obstacle.
        padded = np.pad(self.free, 1, constant_values=False)
        distance = ndimage.distance_transform_edt(padded)[1:-1, 1:-1] * self.resolution
        distance = distance.astype(np.float32)
        distance.flags.writeable = False
        return distance

    def clearance_at(self, xy) -> np.ndarray:
        return self._lookup(self.clearance, xy, outside=0.0)

    # ----- line of sight -------------------------------------------------
    def line_of_sight(self, p, q) -> bool:
        """True iff no blocked pixel lies on the segment p -> q (pure NumPy reference of the kernel)."""
        (x0, y0), (x1, y1) = self.to_pixel_units(p), self.to_pixel_units(q)
        return _segment_clear_reference(self.free, float(x0), float(y0), float(x1), float(y1))

    def line_of_sight_many(self, starts, ends) -> np.ndarray:
        """``line_of_sight`` for each row of ``starts`` / ``ends`` ([N, 2]), in the numba kernel."""
        starts_px = np.ascontiguousarray(self.to_pixel_units(starts).reshape(-1, 2))
        ends_px = np.ascontiguousarray(self.to_pixel_units(ends).reshape(-1, 2))
        if starts_px.shape != ends_px.shape:
            raise MapError(f"map {self.name!r}: line_of_sight_many needs as many starts as ends")
        return kernels_grid.segments_clear(self.free, starts_px, ends_px)

    # ----- identity and regions ------------------------------------------
    @cached_property
    def content_hash(self) -> str:
        digest = hashlib.sha256()
        digest.update(self.free.tobytes())
        digest.update(repr((self.shape, self.resolution, self.origin)).encode())
        return digest.hexdigest()

    @property
    def free_area_m2(self) -> float:
        return float(np.count_nonzero(self.free)) * self.resolution**2

    @cached_property
    def _free_labels(self) -> tuple[np.ndarray, int]:
        labels, count = ndimage.label(self.free, structure=FOUR_CONNECTED)
        return labels, count

    def largest_free_region(self) -> np.ndarray:
        labels, count = self._free_labels
        if count == 0:
            return np.zeros(self.shape, dtype=bool)
        sizes = np.bincount(labels.ravel(), minlength=count + 1)
        sizes[0] = 0
        return labels == int(np.argmax(sizes))

    def region_containing(self, xy) -> np.ndarray:
        point = np.asarray(xy, dtype=np.float64).reshape(2)
        if not self.is_free(point):
            raise MapError(f"map {self.name!r}: point {tuple(point)} is not in free space")
        iy, ix = self.world_to_pixel(point)
        labels, _ = self._free_labels
        return labels == labels[iy, ix]

    # ----- helpers -------------------------------------------------------
    def _lookup(self, layer: np.ndarray, xy, outside):
        iy, ix = self.world_to_pixel(xy)
        inside = (iy >= 0) & (iy < self.shape[0]) & (ix >= 0) & (ix < self.shape[1])
        values = layer[np.clip(iy, 0, self.shape[0] - 1), np.clip(ix, 0, self.shape[1] - 1)]
        return np.where(inside, values, outside)


def _segment_clear_reference(free: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> bool:
    """Reference LOS: list every axis crossing, test the pixel between consecutive ones and all four at corners."""
    dx, dy = x1 - x0, y1 - y0
    fx0, fy0, fx1, fy1 = (math.floor(v) for v in (x0, y0, x1, y1))
    # The grid lines the segment crosses, in walking order (same count as the kernel's steps).
    xs = np.arange(fx0 + 1, fx1 + 1) if dx > 0 else np.arange(fx0, fx1, -1)
    ys = np.arange(fy0 + 1, fy1 + 1) if dy > 0 else np.arange(fy0, fy1, -1)
    t_x = (xs - x0) / dx if xs.size else np.empty(0)
    t_y = (ys - y0) / dy if ys.size else np.empty(0)
    touched = [(fy0, fx0), (fy1, fx1)]
    t_all = np.sort(np.concatenate([[0.0, 1.0], t_x, t_y]))
    t_mid = (t_all[:-1] + t_all[1:]) / 2
    for t in t_mid:
        touched.append((math.floor(y0 + t * dy), math.floor(x0 + t * dx)))
    if t_x.size and t_y.size:
        gap = np.abs(t_x[:, None] - t_y[None, :])
        for i, j in zip(*np.nonzero(gap <= kernels_grid.CORNER_TOLERANCE)):
            cx, cy = int(xs[i]), int(ys[j])
            touched += [(cy - 1, cx - 1), (cy - 1, cx), (cy, cx - 1), (cy, cx)]
    h, w = free.shape
    return all(0 <= iy < h and 0 <= ix < w and bool(free[iy, ix]) for iy, ix in touched)


# ===== map_server =========================================================
_YAML_LINE = re.compile(r"^([A-Za-z_]+)\s*:\s*(.*?)\s*$")
_YAML_REQUIRED = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")
_YAML_KEYS = _YAML_REQUIRED + ("mode",)
_MODES = ("trinary", "scale", "raw")


def _parse_map_yaml(path: Path) -> dict:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise MapError(f"{path}: map file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MapError(f"{path}: cannot read map file ({exc})") from None
    raw: dict[str, str] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        content = line.split(" #")[0].strip() if not line.lstrip().startswith("#") else ""
        if not content:
            continue
        match = _YAML_LINE.match(content)
        if not match:
            raise MapError(f"{path}:{number}: expected 'key: value', got {line!r}")
        key, value = match.groups()
        if key not in _YAML_KEYS:
            raise MapError(f"{path}:{number}: unknown key {key!r} (allowed: {', '.join(_YAML_KEYS)})")
        if key in raw:
            raise MapError(f"{path}:{number}: duplicate key {key!r}")
        raw[key] = value
    missing = [k for k in _YAML_REQUIRED if k not in raw]
    if missing:
        raise MapError(f"{path}: missing key(s) {', '.join(missing)}")

    def number(key: str) -> float:
        try:
            value = float(raw[key])
        except ValueError:
            raise MapError(f"{path}: {key} must be a number, got {raw[key]!r}") from None
        if not math.isfinite(value):
            raise MapError(f"{path}: {key} must be finite, got {raw[key]!r}")
        return value

    image = raw["image"].strip("\"'")
    if not image:
        raise MapError(f"{path}: image is empty")
    resolution = number("resolution")
    if resolution <= 0:
        raise MapError(f"{path}: resolution must be > 0, got {resolution}")
    origin_text = raw["origin"]
    if not (origin_text.startswith("[") and origin_text.endswith("]")):
        raise MapError(f"{path}: origin must be [x, y, yaw], got {origin_text!r}")
    try:
        origin = [float(v) for v in origin_text[1:-1].split(",")]
    except ValueError:
        raise MapError(f"{path}: origin must be [x, y, yaw] numbers, got {origin_text!r}") from None
    if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
        raise MapError(f"{path}: origin must be three finite numbers [x, y, yaw], got {origin_text!r}")
    if origin[2] != 0.0:
        raise MapError(f"{path}: origin yaw must be 0 (rotated maps are not supported), got {origin[2]}")
    negate_text = raw["negate"].lower()
    if negate_text not in ("0", "1", "true", "false"):
        raise MapError(f"{path}: negate must be 0 or 1, got {raw['negate']!r}")
    occupied, free = number("occupied_thresh"), number("free_thresh")
    if not 0.0 <= free <= occupied <= 1.0:
        raise MapError(f"{path}: need 0 <= free_thresh <= occupied_thresh <= 1, got {free} and {occupied}")
    mode = raw.get("mode", "trinary").strip("\"'")
    if mode not in _MODES:
        raise MapError(f"{path}: mode must be one of {', '.join(_MODES)}, got {mode!r}")
    return {
        "image": image,
        "resolution": resolution,
        "origin": (origin[0], origin[1]),
        "negate": negate_text in ("1", "true"),
        "occupied_thresh": occupied,
        "free_thresh": free,
        "mode": mode,
    }


def _read_image_channels(image_path: Path, yaml_path: Path) -> tuple[np.ndarray, bool]:
    """Pixel channels as float [H, W, C] (image row order) and whether the last channel is alpha."""
    try:
        with Image.open(image_path) as image:
            image.load()
            if image.mode == "P":
                image = image.convert("RGBA" if "transparency" in image.info else "RGB")
            elif image.mode == "1":
                image = image.convert("L")
            mode = image.mode
            channels = np.asarray(image, dtype=np.float64)
    except FileNotFoundError:
        raise MapError(f"{yaml_path}: image {image_path} not found") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise MapError(f"{yaml_path}: cannot read image {image_path} ({exc})") from None
    if mode not in ("L", "LA", "RGB", "RGBA"):
        raise MapError(f"{yaml_path}: image {image_path} has unsupported mode {mode} (need 8-bit grey or colour)")
    if channels.ndim == 2:
        channels = channels[..., None]
    return channels, mode in ("LA", "RGBA")


def _free_from_channels(channels: np.ndarray, has_alpha: bool, params: dict) -> np.ndarray:
    colour = channels[..., :-1] if has_alpha else channels
    opaque = channels[..., -1] == 255 if has_alpha else np.ones(channels.shape[:2], dtype=bool)
    if params["mode"] == "raw":
        percent = colour.mean(axis=-1)
        return (percent <= 100) & (percent / 100.0 < params["free_thresh"])
    # nav2 averages the opacity in with the colours in trinary mode (a transparent pixel reads darker).
    shade = (channels if params["mode"] == "trinary" else colour).mean(axis=-1) / 255.0
    occupancy = shade if params["negate"] else 1.0 - shade
    free = occupancy < params["free_thresh"]
    if params["mode"] == "scale":
        free &= opaque
    return free


def origins_sidecar(yaml_path) -> Path:
    """Where a map_server map's named origins live: ``NAME.origins.toml`` beside ``NAME.yaml``."""
    return Path(yaml_path).with_suffix(".origins.toml")


def _read_origins_sidecar(path: Path) -> dict[str, tuple[float, float, float]]:
    try:
        document = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise MapError(f"{path}: cannot read the origins file ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise MapError(f"{path}: not valid TOML ({exc})") from None
    unknown = sorted(set(document) - {"origins"})
    table = document.get("origins")
    if unknown or not isinstance(table, dict):
        raise MapError(f"{path}: expected one table [origins] of name = [x, y] or [x, y, theta]"
                       f"{' (unknown keys: ' + ', '.join(unknown) + ')' if unknown else ''}")
    origins = {}
    for label, pose in table.items():
        ok = isinstance(pose, list) and len(pose) in (2, 3) and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in pose)
        if not ok:
            raise MapError(f"{path}: origin {label!r} must be [x, y] or [x, y, theta] finite numbers, got {pose!r}")
        origins[label] = (float(pose[0]), float(pose[1]), float(pose[2]) if len(pose) == 3 else 0.0)
    return origins


def load_map_server(yaml_path) -> OccupancyGrid:
    """Load a ROS map_server map (.yaml + PGM/PNG image), with the named origins of its sidecar if there is one."""
    yaml_path = Path(yaml_path)
    params = _parse_map_yaml(yaml_path)
    image_path = Path(params["image"])
    if not image_path.is_absolute():
        image_path = yaml_path.parent / image_path
    channels, has_alpha = _read_image_channels(image_path, yaml_path)
    free_top_down = _free_from_channels(channels, has_alpha, params)
    sidecar = origins_sidecar(yaml_path)
    origins = _read_origins_sidecar(sidecar) if sidecar.exists() else {}
    grid = OccupancyGrid(
        free=np.flipud(free_top_down),
        resolution=params["resolution"],
        origin=params["origin"],
        name=yaml_path.stem,
        origins=origins,
    )
    _check_origins_free(grid, sidecar)
    return grid


def _check_origins_free(grid: OccupancyGrid, where) -> None:
    for label, (x, y, _) in grid.origins.items():
        if not grid.is_free(np.array([x, y])):
            raise MapError(f"{where}: origin {label!r} at ({x}, {y}) is not in free space")


def save_map_server(grid: OccupancyGrid, yaml_path) -> None:
    """Write ``grid`` as ``<stem>.yaml`` + ``<stem>.pgm`` (254 free, 0 blocked), its named origins as ``<stem>.origins.toml``."""
    yaml_path = Path(yaml_path)
    if grid.origins:
        lines = ["# Named start poses of the map beside (x, y in metres, theta in radians).", "[origins]"]
        lines += [f"{label} = [{x!r}, {y!r}, {theta!r}]" for label, (x, y, theta) in grid.origins.items()]
        origins_sidecar(yaml_path).write_text("\n".join(lines) + "\n")
    image_path = yaml_path.with_suffix(".pgm")
    pixels = np.where(np.flipud(grid.free), PGM_FREE, PGM_BLOCKED).astype(np.uint8)
    Image.fromarray(pixels, mode="L").save(image_path)
    yaml_path.write_text(
        f"image: {image_path.name}\n"
        "mode: trinary\n"
        f"resolution: {grid.resolution!r}\n"
        f"origin: [{grid.origin[0]!r}, {grid.origin[1]!r}, 0.0]\n"
        "negate: 0\n"
        f"occupied_thresh: {DEFAULT_OCCUPIED_THRESH}\n"
        f"free_thresh: {DEFAULT_FREE_THRESH}\n"
    )


def map_files(spec: str | Path) -> dict[str, bytes]:
    """The files a map given by path is made of, by file name, relocatable into any one folder; {} for a built-in world.

    A map_server map gives its YAML (naming the image by file name only), the image and the
    origins sidecar if there is one; a vector world its TOML. Written into one folder, the YAML
    (or TOML) there loads the same grid: how a map reaches a machine that lacks the file.
    """
    if isinstance(spec, str) and spec in builtin_worlds():
        return {}
    path = Path(spec)
    if path.suffix.lower() not in (".yaml", ".yml"):
        load_map(path)  # the same errors as loading it (not a map, missing, malformed)
        return {path.name: path.read_bytes()}
    params = _parse_map_yaml(path)
    image = Path(params["image"]) if Path(params["image"]).is_absolute() else path.parent / params["image"]
    lines = []
    for line in path.read_text().splitlines():
        match = _YAML_LINE.match(line.split(" #")[0].strip())
        lines.append(f"image: {image.name}" if match and match.group(1) == "image" else line)
    text = "\n".join(lines) + "\n"
    try:
        files = {path.name: text.encode(), image.name: image.read_bytes()}
    except OSError as exc:
        raise MapError(f"{path}: cannot read image {image} ({exc})") from None
    sidecar = origins_sidecar(path)
    if sidecar.exists():
        files[sidecar.name] = sidecar.read_bytes()
    return files


def rasterise(world: VectorWorld, resolution: float | None = None) -> OccupancyGrid:
    """Rasterise ``world`` (`vector_world.rasterise_free`) into a grid with its named origins."""
    resolution = world.resolution if resolution is None else float(resolution)
    where = world.source or world.name
    free = rasterise_free(world, resolution)
    grid = OccupancyGrid(free=free, resolution=resolution, origin=world.bounds[:2], name=world.name, origins=world.origins)
    _check_origins_free(grid, where)
    return grid


def load_vector_world(toml_path) -> OccupancyGrid:
    return rasterise(read_vector_world(toml_path))


def builtin_worlds() -> list[str]:
    """Names of the vector worlds shipped in ``common/world/worlds``."""
    return sorted(p.stem for p in WORLDS_DIR.glob("*.toml"))


def vector_world_path(spec: str | Path) -> Path | None:
    """The TOML file of a built-in world name or a ``.toml`` path; None for anything else."""
    if isinstance(spec, str) and spec in builtin_worlds():
        return WORLDS_DIR / f"{spec}.toml"
    return Path(spec) if Path(spec).suffix.lower() == ".toml" else None


def load_map(spec: str | Path) -> OccupancyGrid:
    """Load a built-in world by name, a map_server ``.yaml`` or a vector world ``.toml`` (without its clutter)."""
    toml_path = vector_world_path(spec)
    if toml_path is not None:
        return load_vector_world(toml_path)
    if Path(spec).suffix.lower() in (".yaml", ".yml"):
        return load_map_server(Path(spec))
    raise MapError(
        f"{spec}: not a map (expected a built-in world {', '.join(builtin_worlds())}, a .yaml or a .toml file)"
    )
