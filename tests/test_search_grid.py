"""Tests for common.world.search_grid: explorable cells, the observability graph and its disk cache."""

from __future__ import annotations

import json

import numpy as np
import pytest

from common.world import search_grid
from common.world.maps import MapError, OccupancyGrid, load_map
from common.world.search_grid import SearchGrid


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    """Each test gets an empty disk cache and an empty in-process cache."""
    monkeypatch.setenv("SRS_CACHE_DIR", str(tmp_path / "obs-cache"))
    search_grid.clear_memory_cache()
    yield tmp_path / "obs-cache"
    search_grid.clear_memory_cache()


def grid_of(free: np.ndarray, resolution=0.1, origin=(0.0, 0.0)) -> OccupancyGrid:
    return OccupancyGrid(free=free, resolution=resolution, origin=origin, name="hand-made")


def brute_force_visible(grid: OccupancyGrid, centers: np.ndarray, point, radius: float) -> np.ndarray:
    near = np.flatnonzero(np.linalg.norm(centers - np.asarray(point), axis=1) <= radius)
    return np.array([j for j in near if grid.line_of_sight(point, centers[j])], dtype=np.int64)


def test_explorable_rule_half_blocked_cells_and_regions():
    free = np.ones((20, 30), bool)   # 4 x 6 cells of 5 x 5 pixels
    free[5:7, 5:10] = free[7, 5:7] = free[8, 5] = False  # cell (1, 1): 12 of 25 free, centre (7, 7) free
    free[5:7, 10:15] = free[7, 10:12] = False            # cell (1, 2): 13 of 25 free
    free[7, 27] = False                  # cell (1, 5): only its centre pixel blocked
    free[15:20, 20:30] = False
    free[16:20, 26:30] = True            # a free pocket (16 px of cell (3, 5)) cut off from the rest
    grid = grid_of(free)
    cells = SearchGrid(grid, cell=0.5)
    assert cells.shape == (4, 6) and cells.origin == pytest.approx((0.25, 0.25))
    assert free[7, 7] and not cells.explorable[1, 1]
    assert cells.explorable[1, 2]
    assert not cells.explorable[1, 5]
    assert not cells.explorable[3, 5]    # the pocket is not in the largest region
    only_pocket = SearchGrid(grid, cell=0.5, region_seed=(2.75, 1.75))
    assert np.flatnonzero(only_pocket.explorable).tolist() == [3 * 6 + 5]
    with pytest.raises(MapError):
        SearchGrid(grid, cell=0.5, region_seed=(2.25, 1.55))
    assert cells.hash != only_pocket.hash != SearchGrid(grid, cell=0.25).hash
    assert cells.n_cells == cells.explorable.sum() == cells.flat.size
    assert cells.area_m2 == pytest.approx(cells.n_cells * 0.25)
    assert (np.diff(cells.flat) > 0).all()


def test_cell_ids_and_centres():
    cells = SearchGrid(load_map("plaza"), cell=0.5)
    assert (cells.cell_id(cells.centers) == np.arange(cells.n_cells)).all()
    assert (cells.cell_id(cells.centers + 0.24) == np.arange(cells.n_cells)).all()
    assert cells.cell_id(np.array([[-1.0, 3.0], [7.0, 6.0]])).tolist() == [-1, -1]  # outside; inside a block
    iy, ix = np.divmod(cells.flat, cells.shape[1])
    np.testing.assert_allclose(cells.centers, np.stack([0.25 + 0.5 * ix, 0.25 + 0.5 * iy], axis=-1))


def test_one_points_cell_is_the_cell_id_of_the_array_path():
    cells = SearchGrid(load_map("plaza"), cell=0.5)
    rng = np.random.default_rng(2)
    x0, y0, x1, y1 = cells.grid.bounds
    # Anywhere on and around the map, and exactly on cell borders (where floor decides).
    points = np.concatenate([rng.uniform([x0 - 2, y0 - 2], [x1 + 2, y1 + 2], (3000, 2)),
                             np.asarray(cells.origin) - 0.25 + 0.5 * rng.integers(-2, 80, (500, 2))])
    assert [cells._point_cell_id(float(x), float(y)) for x, y in points] == cells.cell_id(points).tolist()


def test_obs_is_symmetric_with_diagonal_and_matches_brute_force_on_plaza():
    plaza = load_map("plaza")
    cells = SearchGrid(plaza, cell=0.5)
    obs = cells.obs(3.0)
    assert obs.shape == (cells.n_cells, cells.n_cells)
    assert obs.dtype in (np.bool_, np.uint8)
    assert (obs != obs.T).nnz == 0
    assert (obs.diagonal() != 0).all()
    rng = np.random.default_rng(4)
    for i in rng.choice(cells.n_cells, 40, replace=False):
        row = obs.indices[obs.indptr[i] : obs.indptr[i + 1]]
        assert row.tolist() == brute_force_visible(plaza, cells.centers, cells.centers[i], 3.0).tolist()
    # Radius respected: no pair farther apart than the radius, and exactly-at-radius pairs kept.
    rows, cols = obs.nonzero()
    distances = np.linalg.norm(cells.centers[rows] - cells.centers[cols], axis=1)
    assert distances.max() == pytest.approx(3.0)


def test_a_wall_blocks_obs():
    free = np.ones((20, 40), bool)
    free[:, 19:21] = False   # a wall 0.2 m thick at x 1.9-2.1
    free[0:2, 19:21] = True  # with a gap at the bottom so it is one region
    cells = SearchGrid(grid_of(free), cell=0.5)
    obs = cells.obs(1.5)
    left = cells.cell_id(np.array([1.75, 1.25]))
    right = cells.cell_id(np.array([2.25, 1.25]))
    far_left = cells.cell_id(np.array([0.75, 1.25]))
    assert obs[left, far_left] and not obs[left, right]


def test_obs_disk_cache_hit_and_memory(private_cache):
    plaza = load_map("plaza")
    events = search_grid.obs_cache_events
    before = events.copy()
    built = SearchGrid(plaza).obs(2.0)
    assert events["built"] == before["built"] + 1
    assert len(list(private_cache.glob("obs_*.npz"))) == 1
    assert not list(private_cache.glob("*.tmp"))
    search_grid.clear_memory_cache()
    loaded = SearchGrid(load_map("plaza")).obs(2.0)
    assert events["loaded"] == before["loaded"] + 1 and events["built"] == before["built"] + 1
    assert (loaded != built).nnz == 0
    assert SearchGrid(plaza).obs(2.0) is loaded
    assert events["memory"] == before["memory"] + 1
    with pytest.raises(ValueError):
        loaded.data[0] = False  # the shared matrix is read-only


def rewrite_cache(path, key: str | None = None, scramble_indices: bool = False):
    """Rewrite a cache file with a different key in its header, or with wrong indices under the old checksum."""
    with np.load(path) as archive:
        arrays = {name: archive[name] for name in archive.files}
    if key is not None:
        header = json.loads(str(arrays["header"]))
        arrays["header"] = np.array(json.dumps({**header, "key": key}))
    if scramble_indices:
        arrays["indices"] = np.zeros_like(arrays["indices"])
    with open(path, "wb") as handle:
        np.savez(handle, **arrays)


@pytest.mark.parametrize(
    "damage",
    [
        lambda path: rewrite_cache(path, key="srs-search obs v0|an older format"),
        lambda path: path.write_bytes(b"not a zip file at all"),
        lambda path: path.write_bytes(path.read_bytes()[:200]),
        lambda path: rewrite_cache(path, scramble_indices=True),
    ],
    ids=["stale", "garbage", "truncated", "checksum"],
)
def test_stale_or_corrupt_cache_is_rebuilt_and_replaced(private_cache, damage):
    plaza = load_map("plaza")
    reference = SearchGrid(plaza).obs(2.0)
    (path,) = private_cache.glob("obs_*.npz")
    damage(path)
    search_grid.clear_memory_cache()
    events = search_grid.obs_cache_events
    built_before = events["built"]
    rebuilt = SearchGrid(plaza).obs(2.0)
    assert events["built"] == built_before + 1
    assert (rebuilt != reference).nnz == 0
    search_grid.clear_memory_cache()
    loaded_before = events["loaded"]
    SearchGrid(plaza).obs(2.0)
    assert events["loaded"] == loaded_before + 1  # the rewritten file is good again


def test_visible_from_explorable_and_non_explorable_points():
    plaza = load_map("plaza")
    cells = SearchGrid(plaza)
    obs = cells.obs(4.0)
    inside = cells.centers[100] + 0.1
    assert cells.visible_from(inside, 4.0).tolist() == obs.indices[obs.indptr[100] : obs.indptr[101]].tolist()
    # Free, but in a cell whose centre lies in the fountain (13, 11, r 1), so not explorable.
    edge = np.array([12.05, 10.55])
    assert plaza.is_free(edge) and cells.cell_id(edge) == -1
    seen = cells.visible_from(edge, 4.0)
    assert seen.size > 10
    assert seen.tolist() == brute_force_visible(plaza, cells.centers, edge, 4.0).tolist()
    assert cells.visible_from(np.array([7.0, 6.0]), 4.0).size == 0  # inside a block


def test_to_image_has_row_0_at_the_lowest_y():
    cells = SearchGrid(load_map("plaza"))
    image = cells.to_image(cells.centers[:, 1])
    assert image.shape == cells.shape
    iy, ix = np.divmod(cells.flat, cells.shape[1])
    np.testing.assert_allclose(image[iy, ix], 0.25 + 0.5 * iy)
    assert np.isnan(image[~cells.explorable]).all()
    assert (cells.to_image(np.ones(cells.n_cells), fill=-1.0)[~cells.explorable] == -1.0).all()
    with pytest.raises(ValueError, match="one per explorable cell"):
        cells.to_image(np.ones(3))


def test_points_far_outside_or_not_numbers_are_outside_without_overflow():
    """A pose at 1e300, ±inf or NaN (a hostile message; found by fuzzing) is outside the map and the
    search grid: no overflowing cast (a RuntimeWarning per message) and no index that wraps into the map."""
    grid = load_map("plaza")
    search = SearchGrid(grid, 0.5)
    far = np.array([[1e300, 0.0], [-1.7976931348623157e308, 1.0], [np.inf, 2.0], [np.nan, 3.0], [4.0, -1e308]])
    with np.errstate(all="raise"):
        assert not grid.in_bounds(far).any()
        assert (search.cell_id(far) == -1).all()
