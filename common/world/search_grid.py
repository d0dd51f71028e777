"""The search grid: the one discretisation of the explorable area everybody shares (DESIGN.md §2.4, §3).

The simulator (truth), the explorer (belief), the HMI and the metrics all count
the same cells, so they all build a ``SearchGrid`` from the same map and cell
size, and messages about cells carry ``SearchGrid.hash``.

* Cells are ``cell`` metres square, aligned with the map's lower-left corner;
  cell (iy, ix) has its centre at ``origin + (ix, iy) * cell``; row 0 is the lowest y.
* A cell is *explorable* iff its centre pixel is free, at least half of its
  nominal ``(cell / resolution)²`` fine pixels are free (the outside of the map
  counts as blocked), and its centre pixel lies in the chosen free region: the
  4-connected region containing ``region_seed``, by default the largest one.
  Unreachable pockets are not part of the search.
* Explorable cells get compact ids 0..n_cells-1 in row-major order.
* ``obs(radius)``: the observability graph, a symmetric sparse boolean matrix;
  (i, j) is set iff the centres are at most ``radius`` apart and the segment
  between them crosses no blocked fine pixel (exact traversal, see
  ``common.world.kernels_grid``). The diagonal is set. It is built once per
  (grid hash, radius), kept in memory for the process, and cached on disk in
  ``$SRS_CACHE_DIR`` (default ``~/.cache/srs-search/obs``); a stale or corrupt
  file is rebuilt and replaced atomically.

Usage::

    from common.world.maps import load_map
    from common.world.search_grid import SearchGrid
    grid = SearchGrid(load_map("campus"), cell=0.5)
    seen = grid.visible_from((12.0, 7.5), radius=5.0)      # compact ids
    obs = grid.obs(5.0)                                     # csr_matrix, n_cells x n_cells
    observability = obs @ belief                            # O(p) for every cell
    image = grid.to_image(observability)                    # [ny, nx], NaN off the grid
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import tempfile
import zipfile
from collections import Counter
from pathlib import Path

import numpy as np
from scipy import sparse

from common.world import kernels_grid
from common.world.maps import MapError, OccupancyGrid, floor_index

log = logging.getLogger(__name__)

# A cell needs at least this share of free fine pixels to be searched: a cell
# mostly inside a wall is not a place an object can lie or an agent can stand.
MIN_FREE_FRACTION = 0.5

# Bump when the on-disk layout or the obs semantics change: old files then read as stale.
OBS_CACHE_FORMAT = 1

# How obs() matrices were obtained in this process ("built", "loaded" from disk,
# "memory"); lets tools and tests tell a cache hit from a rebuild.
obs_cache_events: Counter = Counter()

_obs_memory: dict[tuple[str, float], sparse.csr_matrix] = {}


def obs_cache_dir() -> Path:
    """Where observability graphs are cached: ``$SRS_CACHE_DIR`` or ``~/.cache/srs-search/obs``."""
    configured = os.environ.get("SRS_CACHE_DIR")
    return Path(configured) if configured else Path.home() / ".cache" / "srs-search" / "obs"


def clear_memory_cache() -> None:
    """Forget the in-process obs matrices (the disk cache stays); for tools that switch maps, and tests."""
    _obs_memory.clear()


class SearchGrid:
    """Search cells over an ``OccupancyGrid`` (see the module docstring)."""

    def __init__(self, grid: OccupancyGrid, cell: float = 0.5, region_seed: tuple[float, float] | None = None):
        if not (isinstance(cell, (int, float)) and math.isfinite(cell) and cell > 0):
            raise MapError(f"map {grid.name!r}: search cell size must be a positive number, got {cell!r}")
        self.grid = grid
        self.cell = float(cell)
        x0, y0 = grid.origin
        self.origin = (x0 + self.cell / 2, y0 + self.cell / 2)
        # A tolerance so that a map 10.0 m wide with 0.5 m cells has 20 columns, not 21.
        nx = max(1, math.ceil(grid.width_m / self.cell - 1e-9))
        ny = max(1, math.ceil(grid.height_m / self.cell - 1e-9))
        self.shape = (ny, nx)
        region = grid.largest_free_region() if region_seed is None else grid.region_containing(region_seed)
        self.explorable = self._explorable_mask(region)
        self.explorable.flags.writeable = False
        self.flat = np.flatnonzero(self.explorable)
        self.n_cells = int(self.flat.size)
        iy, ix = np.divmod(self.flat, nx)
        self.centers = np.stack([self.origin[0] + ix * self.cell, self.origin[1] + iy * self.cell], axis=-1)
        self._corner = np.asarray(self.origin) - self.cell / 2  # the lower-left corner of cell (0, 0)
        self._corner_xy = (float(self._corner[0]), float(self._corner[1]))
        self._id_map = np.full(self.shape, -1, dtype=np.int64)
        self._id_map.flat[self.flat] = np.arange(self.n_cells)
        digest = hashlib.sha256()
        digest.update(f"{grid.content_hash}|cell={self.cell!r}|".encode())
        digest.update(self.explorable.tobytes())
        self.hash = digest.hexdigest()

    def _explorable_mask(self, region: np.ndarray) -> np.ndarray:
        grid, (ny, nx) = self.grid, self.shape
        height, width = grid.shape
        # The cell of every fine pixel, by its centre.
        row_of_pixel = np.floor((np.arange(height) + 0.5) * grid.resolution / self.cell).astype(np.int64)
        col_of_pixel = np.floor((np.arange(width) + 0.5) * grid.resolution / self.cell).astype(np.int64)
        cell_of_pixel = (np.minimum(row_of_pixel, ny - 1)[:, None] * nx + np.minimum(col_of_pixel, nx - 1)[None, :])
        free_pixels = np.bincount(cell_of_pixel.ravel(), weights=grid.free.ravel(), minlength=ny * nx)
        nominal_pixels = (self.cell / grid.resolution) ** 2
        mostly_free = (free_pixels / nominal_pixels >= MIN_FREE_FRACTION).reshape(ny, nx)
        iy, ix = np.mgrid[0:ny, 0:nx]
        centres = np.stack([self.origin[0] + ix * self.cell, self.origin[1] + iy * self.cell], axis=-1)
        piy, pix = grid.world_to_pixel(centres)
        inside = (piy >= 0) & (piy < height) & (pix >= 0) & (pix < width)
        centre_in_region = inside & region[np.clip(piy, 0, height - 1), np.clip(pix, 0, width - 1)]
        return mostly_free & centre_in_region

    @property
    def area_m2(self) -> float:
        return self.n_cells * self.cell**2

    def cell_id(self, xy) -> np.ndarray:
        """Compact id of the cell containing each point of ``xy`` [..., 2]; -1 if not an explorable cell."""
        xy = np.asarray(xy, dtype=np.float64)
        with np.errstate(over="ignore", invalid="ignore"):
            index = floor_index((xy - self._corner) / self.cell)
        ix, iy = index[..., 0], index[..., 1]
        ny, nx = self.shape
        inside = (iy >= 0) & (iy < ny) & (ix >= 0) & (ix < nx)
        ids = self._id_map[np.clip(iy, 0, ny - 1), np.clip(ix, 0, nx - 1)]
        return np.where(inside, ids, -1)

    # ----- observability ----------------------------------------------------
    def obs(self, radius: float) -> sparse.csr_matrix:
        """The observability graph for ``radius`` metres (shared, read-only; see the module docstring)."""
        radius = float(radius)
        if not (math.isfinite(radius) and radius >= 0):
            raise MapError(f"map {self.grid.name!r}: detection radius must be a number >= 0, got {radius!r}")
        memory_key = (self.hash, radius)
        if memory_key in _obs_memory:
            obs_cache_events["memory"] += 1
            return _obs_memory[memory_key]
        path = obs_cache_dir() / f"obs_{self.hash}_r{radius!r}.npz"
        cache_key = f"srs-search obs v{OBS_CACHE_FORMAT}|{self.hash}|radius={radius!r}"
        matrix = self._load_obs(path, cache_key)
        if matrix is None:
            matrix = self._build_obs(radius)
            obs_cache_events["built"] += 1
            self._save_obs(path, cache_key, matrix)
        else:
            obs_cache_events["loaded"] += 1
        for array in (matrix.data, matrix.indices, matrix.indptr):
            array.flags.writeable = False
        _obs_memory[memory_key] = matrix
        return matrix

    def _build_obs(self, radius: float) -> sparse.csr_matrix:
        ny, nx = self.shape
        iy, ix = np.divmod(self.flat, nx)
        reach = radius / self.cell
        # Half of the stencil of cell offsets within the radius: each unordered pair is tested once.
        k = int(math.floor(reach + 1e-9))
        sources, targets = [], []
        for dy in range(0, k + 1):
            for dx in range(-k, k + 1):
                if (dy == 0 and dx <= 0) or dx * dx + dy * dy > reach * reach + 1e-9:
                    continue
                ty, tx = iy + dy, ix + dx
                inside = (ty < ny) & (tx >= 0) & (tx < nx)
                target = np.full(self.n_cells, -1, dtype=np.int64)
                target[inside] = self._id_map[ty[inside], tx[inside]]
                hit = target >= 0
                sources.append(np.flatnonzero(hit))
                targets.append(target[hit])
        src = np.concatenate(sources) if sources else np.empty(0, dtype=np.int64)
        dst = np.concatenate(targets) if targets else np.empty(0, dtype=np.int64)
        centres_px = np.ascontiguousarray(self.grid.to_pixel_units(self.centers))
        clear = kernels_grid.point_pairs_clear(self.grid.free, centres_px, src, dst)
        src, dst = src[clear], dst[clear]
        diagonal = np.arange(self.n_cells)
        rows = np.concatenate([src, dst, diagonal]).astype(np.int32)
        cols = np.concatenate([dst, src, diagonal]).astype(np.int32)
        matrix = sparse.coo_matrix(
            (np.ones(rows.size, dtype=bool), (rows, cols)), shape=(self.n_cells, self.n_cells)
        ).tocsr()
        matrix.sort_indices()
        return matrix

    def _load_obs(self, path: Path, cache_key: str) -> sparse.csr_matrix | None:
        if not path.exists():
            return None
        try:
            # Our own handle: np.load leaks its file when the archive is truncated.
            with open(path, "rb") as handle, np.load(handle, allow_pickle=False) as archive:
                header = json.loads(str(archive["header"]))
                indptr = archive["indptr"]
                indices = archive["indices"]
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            log.warning("obs cache %s is unreadable (%s); rebuilding", path, exc)
            return None
        if header.get("key") != cache_key:
            log.info("obs cache %s is stale (key %r); rebuilding", path, header.get("key"))
            return None
        if header.get("checksum") != _checksum(indptr, indices) or indptr.shape != (self.n_cells + 1,):
            log.warning("obs cache %s fails its checksum; rebuilding", path)
            return None
        data = np.ones(indices.size, dtype=bool)
        matrix = sparse.csr_matrix((data, indices, indptr), shape=(self.n_cells, self.n_cells))
        matrix.has_sorted_indices = True
        return matrix

    def _save_obs(self, path: Path, cache_key: str, matrix: sparse.csr_matrix) -> None:
        header = json.dumps({"key": cache_key, "checksum": _checksum(matrix.indptr, matrix.indices)})
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=path.parent, prefix=path.stem, suffix=".tmp", delete=False) as tmp:
                np.savez(tmp, header=np.array(header), indptr=matrix.indptr, indices=matrix.indices)
            # Readers never see a half-written file: the rename is atomic.
            os.replace(tmp.name, path)
        except OSError as exc:
            # A read-only cache costs a rebuild next time, not a failure now.
            log.warning("cannot write obs cache %s (%s)", path, exc)

    def _point_cell_id(self, x: float, y: float) -> int:
        """`cell_id` of one finite point in plain Python (NumPy on scalars is slow; this runs for every pose)."""
        corner_x, corner_y = self._corner_xy
        ix = math.floor((x - corner_x) / self.cell)
        iy = math.floor((y - corner_y) / self.cell)
        ny, nx = self.shape
        return int(self._id_map[iy, ix]) if 0 <= iy < ny and 0 <= ix < nx else -1

    def visible_from(self, xy, radius: float) -> np.ndarray:
        """Compact ids of the cells seen from ``xy``: its cell's obs row, or a direct LOS query off the grid."""
        point = np.asarray(xy, dtype=np.float64).reshape(2)
        x, y = float(point[0]), float(point[1])
        own = self._point_cell_id(x, y) if math.isfinite(x) and math.isfinite(y) else int(self.cell_id(point))
        if own >= 0:
            matrix = self.obs(radius)
            return matrix.indices[matrix.indptr[own] : matrix.indptr[own + 1]].astype(np.int64)
        ny, nx = self.shape
        corner = self._corner
        low = np.clip(np.floor((point - radius - corner) / self.cell).astype(np.int64), 0, [nx - 1, ny - 1])
        high = np.clip(np.floor((point + radius - corner) / self.cell).astype(np.int64), 0, [nx - 1, ny - 1])
        window = self._id_map[low[1] : high[1] + 1, low[0] : high[0] + 1].ravel()
        candidates = np.sort(window[window >= 0])
        near = candidates[np.linalg.norm(self.centers[candidates] - point, axis=1) <= radius]
        if near.size == 0:
            return near
        starts = np.broadcast_to(point, (near.size, 2))
        return near[self.grid.line_of_sight_many(starts, self.centers[near])]

    def to_image(self, values, fill: float = np.nan) -> np.ndarray:
        """Per-cell ``values`` [n_cells] as a float [ny, nx] image (row 0 = lowest y), ``fill`` elsewhere."""
        values = np.asarray(values)
        if values.shape != (self.n_cells,):
            raise ValueError(f"to_image needs {self.n_cells} values (one per explorable cell), got shape {values.shape}")
        image = np.full(self.shape, fill, dtype=np.float64)
        image.flat[self.flat] = values
        return image


def _checksum(indptr: np.ndarray, indices: np.ndarray) -> str:
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(indptr, dtype=np.int32).tobytes())
    digest.update(np.ascontiguousarray(indices, dtype=np.int32).tobytes())
    return digest.hexdigest()
