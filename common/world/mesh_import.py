"""Turn a 3-D model of a site (Wavefront OBJ, z up, metres) into a ROS map_server map.

    srs map from-mesh BRL_final.obj --res 0.1 --out maps/brl --seed 30,40
    # -> maps/brl/BRL_final.pgm, maps/brl/BRL_final.yaml, maps/brl/ground_z.npy

    from common.world.mesh_import import read_obj, mesh_to_map, write_map
    mesh = read_obj("site.obj")
    result = mesh_to_map(mesh, resolution=0.1, seed=(30.0, 40.0))
    yaml_path = write_map(result, "out_dir", "site")

The method (the "BRL derivation" of ../shared/maps/SOURCES.md, generalised):

1. Base slab: a model built as a solid block has a flat bottom under everything, which would
   make every cell of its footprint "modelled". Downward flat faces (n_z < -0.5) at the lowest
   level, more than ``SLAB_GAP_M`` below every other flat face and covering most of the
   footprint, are dropped; ``drop_below`` names the level explicitly instead (needed for a
   base plate whose top faces up, which cannot be told from a floor).
2. Ground: every upward-facing triangle (n_z > 0.5, from its winding) is rasterised at the
   resolution: each cell whose centre lies inside the triangle's xy projection gets the
   interpolated z; the LOWEST such z per cell is the cell's ground.
3. Walls: a steep triangle (|n_z| < 0.5) taller than ``step`` blocks every cell it crosses
   where its local bottom is less than ``head`` above the cell's ground (so an overhang above
   head height does not block the passage under it).
4. Flood fill: 4-connected, through non-wall cells with ground whose ground step to the
   neighbour is below ``step``, from ``seed`` (default: the largest such region).

Pixels: reached = free (254); any other cell touched by the model (after the slab is dropped)
= occupied (0); cells without geometry = unknown (205). The grid's origin is the lower-left
corner, a whole metre ``GRID_MARGIN_M`` beyond the model's footprint on every side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit
from PIL import Image
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from common.world.maps import DEFAULT_FREE_THRESH, DEFAULT_OCCUPIED_THRESH, MapError

# map_server shades (trinary mode, negate 0): 254 -> p 0.004 free, 205 -> p 0.196 unknown
# (not below free_thresh 0.196), 0 -> p 1 occupied.
PGM_FREE = 254
PGM_UNKNOWN = 205
PGM_OCCUPIED = 0

# A face is "upward" (walkable candidate) above this n_z and "steep" (wall candidate) below
# its absolute value: 60 degrees from horizontal.
FLAT_NZ = 0.5
# The base slab sits this far below every other flat face (BRL: 1.0 m under the patio floor)...
SLAB_GAP_M = 0.5
# ...and spans most of the model's xy bounding box (BRL: the whole of it).
SLAB_MIN_FOOTPRINT = 0.5
# Grid border around the footprint, so the map edge is never a modelled cell.
GRID_MARGIN_M = 1.0
# Centres this close (in cell units) outside a triangle edge still count as inside: a centre
# on an edge shared by two triangles belongs to both rather than to neither.
EDGE_TOLERANCE = 1e-9
# A wall sample this close (in cell units) below a cell boundary goes to the cell above it, so a
# wall drawn exactly on a boundary (round CAD coordinates) lands in one deterministic row of
# cells instead of zig-zagging with the rounding of its interpolated samples.
BOUNDARY_SNAP = 1e-6
# Steep triangles are sampled at this fraction of a cell in xy, so every cell their footprint
# crosses over at least half a cell gets a sample (a wall is an 8-connected chain of cells,
# which a 4-connected flood fill cannot slip through).
WALL_SAMPLE_CELLS = 0.5
# Grids beyond this many cells (about 1.5 GB of working arrays) are refused rather than swapped.
MAX_CELLS = 100_000_000
# Faces with less area than this (m^2) have no reliable normal.
DEGENERATE_AREA_M2 = 1e-12

# Statements a Wavefront OBJ may hold that carry nothing for a height map.
_IGNORED_OBJ_STATEMENTS = frozenset({"vt", "vn", "vp", "mtllib", "usemtl", "o", "g", "s", "l", "p"})


class MeshError(MapError):
    """A model file or import setting is unusable; the message names the file (and line) and the problem."""


@dataclass(frozen=True)
class Mesh:
    """Triangles of a model: ``vertices`` [N, 3] float64 metres, ``triangles`` [M, 3] int64 vertex ids."""

    vertices: np.ndarray
    triangles: np.ndarray
    name: str = ""


@dataclass(frozen=True)
class MeshMap:
    """The imported map: ``pixels`` uint8 (254/205/0) and ``ground_z`` float32 (NaN off the
    free area), both with row 0 = LOWEST y like :class:`common.world.maps.OccupancyGrid`; ``stats``
    counts what the import found (faces by kind, free area, walkable z range)."""

    pixels: np.ndarray
    ground_z: np.ndarray
    resolution: float
    origin: tuple[float, float]
    dropped_slab_faces: int
    stats: dict = field(default_factory=dict)

    @property
    def free(self) -> np.ndarray:
        return self.pixels == PGM_FREE

    @property
    def free_area_m2(self) -> float:
        return float(np.count_nonzero(self.free)) * self.resolution**2


# ===== OBJ reading ==========================================================
def read_obj(path) -> Mesh:
    """Read vertices and faces of a Wavefront OBJ; polygons are fan-triangulated.

    Faces may use any of ``v``, ``v/vt``, ``v//vn``, ``v/vt/vn`` and negative (relative)
    indices. Errors name the file and line: unknown statements, bad numbers, faces with fewer
    than 3 vertices or indices outside the vertices defined so far.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise MeshError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MeshError(f"{path}: cannot read it as a text OBJ file ({exc})") from None
    vertices: list[tuple[float, float, float]] = []
    triangles: list[tuple[int, int, int]] = []
    for line_number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        keyword, *fields = line.split()
        where = f"{path}:{line_number}"
        if keyword == "v":
            vertices.append(_parse_vertex(fields, where))
        elif keyword == "f":
            corners = [_parse_face_ref(ref, len(vertices), where) for ref in fields]
            if len(corners) < 3:
                raise MeshError(f"{where}: a face needs at least 3 vertices, got {len(corners)}: {raw.strip()!r}")
            triangles.extend((corners[0], corners[i], corners[i + 1]) for i in range(1, len(corners) - 1))
        elif keyword not in _IGNORED_OBJ_STATEMENTS:
            raise MeshError(
                f"{where}: unsupported OBJ statement {keyword!r} (expected v, f, vt, vn, o, g, s, usemtl, ...)"
            )
    if not triangles:
        raise MeshError(f"{path}: no faces (f lines) in the file")
    return Mesh(
        vertices=np.array(vertices, dtype=np.float64).reshape(-1, 3),
        triangles=np.array(triangles, dtype=np.int64).reshape(-1, 3),
        name=path.stem,
    )


def _parse_vertex(fields: list[str], where: str) -> tuple[float, float, float]:
    # x y z, optionally w (rational curves) or r g b (a common colour extension).
    if len(fields) not in (3, 4, 6):
        raise MeshError(f"{where}: a vertex needs x y z (optionally w or r g b), got {len(fields)} numbers")
    try:
        x, y, z = (float(value) for value in fields[:3])
    except ValueError:
        raise MeshError(f"{where}: vertex coordinates must be numbers, got {' '.join(fields[:3])!r}") from None
    if not all(math.isfinite(value) for value in (x, y, z)):
        raise MeshError(f"{where}: vertex coordinates must be finite, got {x} {y} {z}")
    return x, y, z


def _parse_face_ref(ref: str, defined: int, where: str) -> int:
    parts = ref.split("/")
    if len(parts) > 3 or not parts[0]:
        raise MeshError(f"{where}: face vertex {ref!r} is not v, v/vt, v//vn or v/vt/vn")
    try:
        index = int(parts[0])
        for other in parts[1:]:
            if other:
                int(other)
    except ValueError:
        raise MeshError(f"{where}: face vertex {ref!r} has an index that is not an integer") from None
    if index == 0 or index > defined or index < -defined:
        raise MeshError(f"{where}: face vertex index {index} is out of range ({defined} vertices defined so far)")
    return index - 1 if index > 0 else defined + index


# ===== the import ===========================================================
def mesh_to_map(
    mesh: Mesh,
    resolution: float = 0.1,
    seed: tuple[float, float] | None = None,
    step: float = 0.25,
    head: float = 2.0,
    drop_below: float | None = None,
) -> MeshMap:
    """Rasterise ``mesh`` into a map (see the module docstring for the method).

    ``drop_below``: drop every flat face lying entirely below this z instead of detecting a
    base slab. ``seed``: world (x, y) inside the walkable area to flood from.
    """
    for label, value in (("resolution", resolution), ("step", step), ("head", head)):
        if not (math.isfinite(value) and value > 0):
            raise MeshError(f"{mesh.name}: {label} must be a positive number of metres, got {value!r}")
    vertices = mesh.vertices
    corners = vertices[mesh.triangles]  # [M, 3 corners, xyz]
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    double_area = np.linalg.norm(normal, axis=1)
    proper = double_area > 2 * DEGENERATE_AREA_M2
    nz = np.zeros(len(corners))
    nz[proper] = normal[proper, 2] / double_area[proper]
    z_low = corners[:, :, 2].min(axis=1)
    z_high = corners[:, :, 2].max(axis=1)
    flat = proper & (np.abs(nz) > FLAT_NZ)
    steep = proper & (np.abs(nz) < FLAT_NZ)

    dropped = _slab_faces(corners, flat, nz, z_high, drop_below)
    kept = proper & ~dropped
    footprint = corners[kept].reshape(-1, 3)
    if len(footprint) == 0:
        raise MeshError(f"{mesh.name}: no faces left after dropping the base slab")
    origin = np.floor(footprint[:, :2].min(axis=0)) - GRID_MARGIN_M
    margin_cells = round(GRID_MARGIN_M / resolution)
    width, height = (np.ceil((footprint[:, :2].max(axis=0) - origin) / resolution).astype(int) + margin_cells).tolist()
    if width * height > MAX_CELLS:
        raise MeshError(
            f"{mesh.name}: a {width * resolution:.0f} x {height * resolution:.0f} m footprint at {resolution} m/px is "
            f"{width * height:,} cells (limit {MAX_CELLS:,}): use a coarser --res"
        )

    # Corners in cell units (x right, y up), so cell (iy, ix) has its centre at (ix + 0.5, iy + 0.5).
    cell_xyz = corners.copy()
    cell_xyz[:, :, :2] = (corners[:, :, :2] - origin) / resolution
    upward = kept & flat & (nz > 0)
    ground = np.full((height, width), np.inf)
    modelled = np.zeros((height, width), dtype=np.bool_)
    _rasterise_lowest(np.ascontiguousarray(cell_xyz[upward]), ground, modelled)
    _rasterise_lowest(np.ascontiguousarray(cell_xyz[kept & flat & (nz < 0)]), np.full_like(ground, np.inf), modelled)
    has_ground = np.isfinite(ground)

    blocking = kept & steep & (z_high - z_low > step)
    wall = np.zeros_like(modelled)
    _mark_walls(np.ascontiguousarray(cell_xyz[blocking]), ground, head, wall, modelled)
    # Steep faces no taller than a step never block (head -inf): they only mark their cells modelled.
    _mark_walls(np.ascontiguousarray(cell_xyz[kept & steep & ~blocking]), ground, -np.inf, wall, modelled)

    walkable = has_ground & ~wall
    seed_cell = _seed_cell(seed, origin, resolution, walkable, mesh.name)
    free = _flood(walkable, np.where(has_ground, ground, 0.0), step, seed_cell)
    pixels = np.where(free, PGM_FREE, np.where(modelled | has_ground, PGM_OCCUPIED, PGM_UNKNOWN)).astype(np.uint8)
    ground_z = np.where(free, ground, np.nan).astype(np.float32)
    stats = {
        "triangles": int(len(corners)),
        "upward": int(np.count_nonzero(upward)),
        "walls": int(np.count_nonzero(blocking)),
        "dropped_slab_faces": int(np.count_nonzero(dropped)),
        "free_m2": round(float(np.count_nonzero(free)) * resolution**2, 2),
        "ground_z_range": [round(float(np.nanmin(ground_z)), 3), round(float(np.nanmax(ground_z)), 3)]
        if free.any()
        else None,
    }
    origin_xy = (float(origin[0]), float(origin[1]))
    return MeshMap(pixels, ground_z, float(resolution), origin_xy, int(np.count_nonzero(dropped)), stats)


def _slab_faces(corners: np.ndarray, flat: np.ndarray, nz: np.ndarray, z_high: np.ndarray,
                drop_below: float | None) -> np.ndarray:
    """Flat faces forming a base slab under the whole model (or lying below ``drop_below``).

    Detected: the lowest level of flat faces, all facing DOWN (the underside of a model built as
    a solid), more than SLAB_GAP_M below every other flat face, spanning most of the model's xy
    bounding box. An upward-facing lowest level is a floor, not a slab: it is kept (a slab
    whose top faces up, like a base plate, is only dropped with ``drop_below``).
    """
    if drop_below is not None:
        return flat & (z_high < drop_below)
    none = np.zeros_like(flat)
    if not flat.any():
        return none
    flat_low = corners[:, :, 2].min(axis=1)
    level = flat_low[flat].min()
    candidates = flat & (z_high < level + SLAB_GAP_M)
    rest = flat & ~candidates
    if (nz[candidates] > 0).any() or not rest.any() or flat_low[rest].min() - z_high[candidates].max() <= SLAB_GAP_M:
        return none
    xy = corners[:, :, :2]
    span = xy.reshape(-1, 2).max(axis=0) - xy.reshape(-1, 2).min(axis=0)
    tri = xy[candidates]
    cross = (tri[:, 1, 0] - tri[:, 0, 0]) * (tri[:, 2, 1] - tri[:, 0, 1]) - (tri[:, 1, 1] - tri[:, 0, 1]) * (
        tri[:, 2, 0] - tri[:, 0, 0]
    )
    # Half the summed |cross| is the projected area (a slab's faces do not overlap each other).
    if 0.5 * np.abs(cross).sum() < SLAB_MIN_FOOTPRINT * span[0] * span[1]:
        return none
    return candidates


@njit(cache=True)
def _rasterise_lowest(triangles, lowest, touched):
    """For each triangle ([K, 3, 3], xy in cell units), the cells whose centre lies inside get
    the interpolated z if it is lower than what they hold; all of them are marked touched."""
    height, width = lowest.shape
    for k in range(triangles.shape[0]):
        x0, y0, z0 = triangles[k, 0, 0], triangles[k, 0, 1], triangles[k, 0, 2]
        x1, y1, z1 = triangles[k, 1, 0], triangles[k, 1, 1], triangles[k, 1, 2]
        x2, y2, z2 = triangles[k, 2, 0], triangles[k, 2, 1], triangles[k, 2, 2]
        det = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if det == 0.0:
            continue
        ix_lo = max(0, int(math.ceil(min(x0, x1, x2) - 0.5)))
        ix_hi = min(width - 1, int(math.floor(max(x0, x1, x2) - 0.5)))
        iy_lo = max(0, int(math.ceil(min(y0, y1, y2) - 0.5)))
        iy_hi = min(height - 1, int(math.floor(max(y0, y1, y2) - 0.5)))
        for iy in range(iy_lo, iy_hi + 1):
            cy = iy + 0.5
            for ix in range(ix_lo, ix_hi + 1):
                cx = ix + 0.5
                # Barycentric weights of corners 1 and 2; inside iff all three are >= 0.
                w1 = ((cx - x0) * (y2 - y0) - (x2 - x0) * (cy - y0)) / det
                w2 = ((x1 - x0) * (cy - y0) - (cx - x0) * (y1 - y0)) / det
                w0 = 1.0 - w1 - w2
                if w0 < -EDGE_TOLERANCE or w1 < -EDGE_TOLERANCE or w2 < -EDGE_TOLERANCE:
                    continue
                z = w0 * z0 + w1 * z1 + w2 * z2
                touched[iy, ix] = True
                if z < lowest[iy, ix]:
                    lowest[iy, ix] = z


@njit(cache=True)
def _mark_walls(triangles, ground, head, wall, touched):
    """Sample each triangle ([K, 3, 3], xy in cell units) every WALL_SAMPLE_CELLS in xy; a
    sampled cell is a wall where a sample lies below its ground + head (or it has no ground)."""
    height, width = ground.shape
    for k in range(triangles.shape[0]):
        a = triangles[k, 0]
        b = triangles[k, 1]
        c = triangles[k, 2]
        longest = max(math.hypot(b[0] - a[0], b[1] - a[1]), math.hypot(c[0] - a[0], c[1] - a[1]),
                      math.hypot(c[0] - b[0], c[1] - b[1]))
        n = int(math.ceil(longest / WALL_SAMPLE_CELLS)) + 1
        for i in range(n + 1):
            for j in range(n + 1 - i):
                u = i / n
                v = j / n
                x = a[0] + u * (b[0] - a[0]) + v * (c[0] - a[0])
                y = a[1] + u * (b[1] - a[1]) + v * (c[1] - a[1])
                ix = int(math.floor(x + BOUNDARY_SNAP))
                iy = int(math.floor(y + BOUNDARY_SNAP))
                if ix < 0 or iy < 0 or ix >= width or iy >= height:
                    continue
                touched[iy, ix] = True
                z = a[2] + u * (b[2] - a[2]) + v * (c[2] - a[2])
                if z < ground[iy, ix] + head:
                    wall[iy, ix] = True


def _seed_cell(seed, origin, resolution, walkable, name) -> tuple[int, int] | None:
    if seed is None:
        return None
    ix = int(math.floor((seed[0] - origin[0]) / resolution))
    iy = int(math.floor((seed[1] - origin[1]) / resolution))
    height, width = walkable.shape
    if not (0 <= iy < height and 0 <= ix < width):
        x_max = origin[0] + width * resolution
        y_max = origin[1] + height * resolution
        raise MeshError(
            f"{name}: seed ({seed[0]}, {seed[1]}) is outside the model's footprint "
            f"x {origin[0]:.1f}..{x_max:.1f}, y {origin[1]:.1f}..{y_max:.1f}"
        )
    if not walkable[iy, ix]:
        raise MeshError(f"{name}: seed ({seed[0]}, {seed[1]}) is not on walkable ground (no upward surface, or a wall)")
    return iy, ix


def _flood(walkable: np.ndarray, ground: np.ndarray, step: float, seed: tuple[int, int] | None) -> np.ndarray:
    """The 4-connected region of walkable cells joined by ground steps below ``step``: the
    one holding ``seed``, or the largest."""
    height, width = walkable.shape
    ids = np.arange(height * width).reshape(height, width)
    sources, targets = [], []
    for a, b, ga, gb, ia, ib in (
        (walkable[:, :-1], walkable[:, 1:], ground[:, :-1], ground[:, 1:], ids[:, :-1], ids[:, 1:]),
        (walkable[:-1], walkable[1:], ground[:-1], ground[1:], ids[:-1], ids[1:]),
    ):
        joined = a & b & (np.abs(ga - gb) < step)
        sources.append(ia[joined])
        targets.append(ib[joined])
    source = np.concatenate(sources)
    graph = coo_matrix((np.ones(len(source), np.bool_), (source, np.concatenate(targets))), shape=(ids.size, ids.size))
    _, labels = connected_components(graph.tocsr(), directed=False)
    labels = labels.reshape(height, width)
    if seed is not None:
        return labels == labels[seed]
    if not walkable.any():
        return np.zeros_like(walkable)
    counts = np.bincount(labels[walkable])
    return labels == np.argmax(counts)


# ===== writing ==============================================================
def write_map(result: MeshMap, out_dir, name: str) -> Path:
    """Write ``<out_dir>/<name>.pgm``, ``<name>.yaml`` (map_server, trinary) and
    ``ground_z.npy`` (float32 metres, NaN off the free area, rows top-down like the image).
    Returns the yaml path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    image_path = out_dir / f"{name}.pgm"
    yaml_path = out_dir / f"{name}.yaml"
    Image.fromarray(np.ascontiguousarray(np.flipud(result.pixels)), mode="L").save(image_path)
    np.save(out_dir / "ground_z.npy", np.ascontiguousarray(np.flipud(result.ground_z)))
    yaml_path.write_text(
        f"image: {image_path.name}\n"
        "mode: trinary\n"
        f"resolution: {result.resolution!r}\n"
        f"origin: [{result.origin[0]!r}, {result.origin[1]!r}, 0.0]\n"
        "negate: 0\n"
        f"occupied_thresh: {DEFAULT_OCCUPIED_THRESH}\n"
        f"free_thresh: {DEFAULT_FREE_THRESH}\n"
    )
    return yaml_path
