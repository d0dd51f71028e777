"""Tests for common.world.maps (loading, geometry, LOS), the built-in worlds' facts, and `srs map`."""

from __future__ import annotations

import argparse
import json
import math
import re

import numpy as np
import pytest
from PIL import Image
from scipy import ndimage

from app import map_cli
from common.world.maps import (
    FOUR_CONNECTED,
    MapError,
    OccupancyGrid,
    builtin_worlds,
    load_map,
    load_map_server,
    load_vector_world,
    save_map_server,
)
from tests.shared_data import shared_path

SHARED_MAP_FOLDERS = [
    "brl_upc_campus_nord", "willow_full", "nav2_warehouse", "nav2_depot", "tb3_world",
    "stage_hospital", "stage_cave", "stage_sfu_campus", "stage_freiburg",
]

GOOD_YAML = "image: {image}\nresolution: 0.5\norigin: [1.0, -2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"


def write_map(tmp_path, pixels: np.ndarray, suffix=".png", yaml_text=GOOD_YAML, mode=None):
    image_path = tmp_path / f"m{suffix}"
    Image.fromarray(pixels, mode=mode).save(image_path)
    yaml_path = tmp_path / "m.yaml"
    yaml_path.write_text(yaml_text.format(image=image_path.name))
    return yaml_path


def free_area_in_sources(folder: str) -> float:
    """The first number in SOURCES.md's 'free m²' column for this folder's row."""
    for line in shared_path("maps/SOURCES.md").read_text().splitlines():
        cells = [c.strip() for c in line.split("|")]
        if len(cells) > 9 and cells[1] == folder:
            return float(re.search(r"[\d,]+", cells[8]).group().replace(",", ""))
    raise AssertionError(f"{folder} is not in SOURCES.md")


# ----- map_server loading ------------------------------------------------
@pytest.mark.parametrize("folder", SHARED_MAP_FOLDERS)
def test_shared_maps_load_with_the_documented_free_area(folder):
    (yaml_path,) = shared_path(f"maps/{folder}").glob("*.yaml")
    grid = load_map(yaml_path)
    expected = free_area_in_sources(folder)
    # 0.5 %, or the table's rounding to whole square metres on the tiny maps.
    assert abs(grid.free_area_m2 - expected) <= max(0.005 * expected, 0.5)


def test_image_rows_are_flipped_so_row_0_is_the_lowest_y(tmp_path):
    pixels = np.full((4, 6), 254, np.uint8)
    pixels[0, 0] = 0  # image top-left = highest y, lowest x
    grid = load_map_server(write_map(tmp_path, pixels))
    assert not grid.free[3, 0] and grid.free[0, 0]
    assert grid.origin == (1.0, -2.0) and grid.resolution == 0.5
    assert not grid.is_free(np.array([1.1, -2.0 + 4 * 0.5 - 0.1]))


def test_trinary_thresholds_and_negate(tmp_path):
    # p = (255 - v)/255: 254 free, 205 (p = 0.196) unknown, 100 unknown, 0 occupied.
    pixels = np.array([[254, 205, 100, 0]], np.uint8)
    assert load_map_server(write_map(tmp_path, pixels)).free[0].tolist() == [True, False, False, False]
    negated = GOOD_YAML.replace("negate: 0", "negate: 1")
    assert load_map_server(write_map(tmp_path, pixels, yaml_text=negated)).free[0].tolist() == [False, False, False, True]


def test_pgm_and_colour_images_load(tmp_path):
    grey = np.array([[254, 0], [0, 254]], np.uint8)
    expected = np.flipud(grey == 254)
    assert (load_map_server(write_map(tmp_path, grey, suffix=".pgm")).free == expected).all()
    rgb = np.repeat(grey[..., None], 3, axis=2)
    rgb[0, 0] = (255, 255, 250)  # channels are averaged
    assert (load_map_server(write_map(tmp_path, rgb)).free == expected).all()


def test_alpha_follows_nav2_map_server(tmp_path):
    rgba = np.zeros((1, 3, 4), np.uint8)
    rgba[0, 0] = (255, 255, 255, 255)  # opaque white: free
    rgba[0, 1] = (255, 255, 255, 0)    # transparent white: trinary averages opacity in -> p 0.25, unknown
    rgba[0, 2] = (255, 255, 255, 254)  # nearly opaque: free in trinary, unknown in scale
    assert load_map_server(write_map(tmp_path, rgba)).free[0].tolist() == [True, False, True]
    scale = GOOD_YAML + "mode: scale\n"
    assert load_map_server(write_map(tmp_path, rgba, yaml_text=scale)).free[0].tolist() == [True, False, False]


def test_raw_mode_reads_occupancy_percent(tmp_path):
    pixels = np.array([[0, 19, 20, 100, 255]], np.uint8)
    raw = GOOD_YAML + "mode: raw\n"
    assert load_map_server(write_map(tmp_path, pixels, yaml_text=raw)).free[0].tolist() == [True, True, False, False, False]


def test_save_and_load_round_trip(tmp_path):
    free = np.random.default_rng(1).random((7, 9)) > 0.3
    grid = OccupancyGrid(free=free, resolution=0.05, origin=(-3.25, 4.5), name="r")
    save_map_server(grid, tmp_path / "saved.yaml")
    back = load_map_server(tmp_path / "saved.yaml")
    assert (back.free == free).all() and back.resolution == 0.05 and back.origin == (-3.25, 4.5)
    assert back.content_hash == grid.content_hash


@pytest.mark.parametrize(
    "yaml_text, problem",
    [
        (GOOD_YAML + "colour: red\n", "unknown key 'colour'"),
        (GOOD_YAML.replace("origin: [1.0, -2.0, 0.0]", "origin: [1.0, -2.0, 0.3]"), "yaw must be 0"),
        (GOOD_YAML.replace("resolution: 0.5", "resolution: fine"), "resolution must be a number"),
        (GOOD_YAML.replace("resolution: 0.5", "resolution: -1"), "resolution must be > 0"),
        (GOOD_YAML.replace("negate: 0\n", ""), "missing key(s) negate"),
        (GOOD_YAML + "just words\n", "expected 'key: value'"),
        (GOOD_YAML + "mode: fancy\n", "mode must be one of"),
        (GOOD_YAML.replace("free_thresh: 0.196", "free_thresh: 0.9"), "free_thresh <= occupied_thresh"),
        (GOOD_YAML.replace("image: {image}", "image: nowhere.pgm"), "not found"),
    ],
)
def test_bad_yaml_raises_map_error_naming_the_file(tmp_path, yaml_text, problem):
    yaml_path = write_map(tmp_path, np.full((2, 2), 254, np.uint8), yaml_text=yaml_text)
    with pytest.raises(MapError) as error:
        load_map_server(yaml_path)
    assert str(yaml_path) in str(error.value) and problem in str(error.value)


def test_missing_file_and_garbage_image_raise_map_error(tmp_path):
    with pytest.raises(MapError, match=re.escape(str(tmp_path / "absent.yaml"))):
        load_map(tmp_path / "absent.yaml")
    yaml_path = write_map(tmp_path, np.full((2, 2), 254, np.uint8))
    (tmp_path / "m.png").write_bytes(b"\x89PNG this is not an image")
    with pytest.raises(MapError, match="cannot read image") as error:
        load_map_server(yaml_path)
    assert str(yaml_path) in str(error.value)
    with pytest.raises(MapError, match="not a map"):
        load_map(tmp_path / "m.png")


# ----- geometry ------------------------------------------------------------
def small_grid(free: np.ndarray, resolution=0.1, origin=(2.0, -1.0)) -> OccupancyGrid:
    return OccupancyGrid(free=free, resolution=resolution, origin=origin, name="hand-made")


def test_world_pixel_round_trip_and_bounds():
    grid = small_grid(np.ones((30, 40), bool))
    rng = np.random.default_rng(2)
    iy, ix = rng.integers(0, 30, 100), rng.integers(0, 40, 100)
    back_iy, back_ix = grid.world_to_pixel(grid.pixel_center(iy, ix))
    assert (back_iy == iy).all() and (back_ix == ix).all()
    assert grid.bounds == pytest.approx((2.0, -1.0, 6.0, 2.0))
    corners = np.array([[2.0, -1.0], [5.99, 1.99], [1.99, 0.0], [6.0, 0.0]])
    assert grid.in_bounds(corners).tolist() == [True, True, False, False]
    assert grid.is_free(corners).tolist() == [True, True, False, False]


def test_one_point_in_bounds_equals_the_vectorised_test():
    grid = small_grid(np.ones((30, 40), bool))
    rng = np.random.default_rng(5)
    points = np.concatenate([rng.uniform([1.0, -2.0], [7.0, 3.0], (2000, 2)),
                             [[2.0, -1.0], [6.0, 2.0], [np.nextafter(6.0, 0.0), np.nextafter(2.0, 0.0)],
                              [np.nextafter(2.0, 0.0), 0.0], [np.nan, 0.0], [np.inf, 0.0], [3.0, -np.inf], [0.0, 1.7976931348623157e308], [-1e308, 2.0]]])
    with np.errstate(invalid="ignore"):
        expected = grid.in_bounds(points).tolist()
    assert [grid.point_in_bounds(float(x), float(y)) for x, y in points] == expected


def test_clearance_is_the_distance_to_the_nearest_blocked_pixel_or_the_outside():
    height, width, wall = 20, 30, (10, 15)
    free = np.ones((height, width), bool)
    free[wall] = False
    grid = small_grid(free, resolution=0.2)
    iy, ix = np.mgrid[0:height, 0:width]
    # The outside of the map is a blocked ring of pixel centres at -1 and H/W.
    analytic = 0.2 * np.minimum.reduce(
        [np.hypot(iy - wall[0], ix - wall[1]), iy + 1, height - iy, ix + 1, width - ix]
    )
    assert grid.clearance.dtype == np.float32
    np.testing.assert_allclose(grid.clearance, analytic, rtol=1e-6)
    assert grid.clearance_at(np.array([[-5.0, 0.0]]))[0] == 0.0


def test_line_of_sight_blocked_by_a_one_pixel_wall():
    free = np.ones((20, 20), bool)
    free[:, 10] = False
    grid = small_grid(free, resolution=1.0, origin=(0.0, 0.0))
    assert not grid.line_of_sight((2.5, 5.5), (17.5, 6.5))
    assert grid.line_of_sight((2.5, 5.5), (9.9, 18.5))   # stays left of the wall
    free[7, 10] = True  # a one-pixel door
    door = small_grid(free, resolution=1.0, origin=(0.0, 0.0))
    assert door.line_of_sight((2.5, 7.5), (17.5, 7.5))
    assert not door.line_of_sight((2.5, 5.5), (17.5, 5.5))


def test_line_of_sight_corner_cases():
    free = np.ones((6, 6), bool)
    free[2, 2] = False
    free[3, 3] = False  # two blocked pixels touching only at the corner (3, 3)
    grid = small_grid(free, resolution=1.0, origin=(0.0, 0.0))
    # Through the shared corner of a diagonal crack: blocked (both side pixels are tested).
    assert not grid.line_of_sight((2.5, 3.5), (3.5, 2.5))
    # Past a single blocked pixel's corner: the segment touches it, so blocked too.
    assert not grid.line_of_sight((0.5, 1.5), (2.5, 3.5))
    # A 45 degree line through corners of free pixels only is clear.
    assert grid.line_of_sight((0.5, 3.5), (2.5, 5.5))
    # End point inside a blocked pixel, or outside the map: blocked.
    assert not grid.line_of_sight((0.5, 0.5), (2.5, 2.5))
    assert not grid.line_of_sight((0.5, 0.5), (-0.5, 0.5))
    assert grid.line_of_sight((4.2, 1.3), (4.2, 1.3))
    # The kernel agrees on each of them.
    starts = np.array([(2.5, 3.5), (0.5, 1.5), (0.5, 3.5), (0.5, 0.5), (0.5, 0.5), (4.2, 1.3)])
    ends = np.array([(3.5, 2.5), (2.5, 3.5), (2.5, 5.5), (2.5, 2.5), (-0.5, 0.5), (4.2, 1.3)])
    assert grid.line_of_sight_many(starts, ends).tolist() == [False, False, True, False, False, True]


def test_line_of_sight_many_agrees_with_the_reference_on_random_segments():
    rng = np.random.default_rng(3)
    free = rng.random((60, 80)) > 0.04
    grid = small_grid(free, resolution=0.1, origin=(-1.0, 3.0))
    x0, y0, x1, y1 = grid.bounds
    starts = rng.uniform([x0, y0], [x1, y1], (1500, 2))
    ends = starts + rng.normal(0.0, 1.5, (1500, 2))
    # Plus 45 degree segments between pixel centres: they pass exactly through corners.
    centres = grid.pixel_center(rng.integers(0, 60, 500), rng.integers(0, 80, 500))
    steps = rng.integers(-8, 9, (500, 1)) * 0.1
    starts = np.vstack([starts, centres, centres])
    ends = np.vstack([ends, centres + steps * [1, 1], centres + steps * [1, -1]])
    kernel = grid.line_of_sight_many(starts, ends)
    reference = np.array([grid.line_of_sight(p, q) for p, q in zip(starts, ends)])
    assert (kernel == reference).all()
    assert 0.15 < kernel.mean() < 0.9  # both outcomes are exercised


def test_regions_content_hash_and_read_only_grid():
    free = np.zeros((10, 10), bool)
    free[1:4, 1:9] = True   # 24 px
    free[6:9, 1:4] = True   # 9 px, separate
    grid = small_grid(free, resolution=1.0, origin=(0.0, 0.0))
    assert grid.largest_free_region().sum() == 24
    assert grid.region_containing((2.5, 7.5)).sum() == 9
    with pytest.raises(MapError, match="not in free space"):
        grid.region_containing((5.5, 5.5))
    assert grid.free_area_m2 == 33.0
    same = small_grid(free.copy(), resolution=1.0, origin=(0.0, 0.0))
    assert same.content_hash == grid.content_hash
    free[0, 0] = True
    assert small_grid(free, resolution=1.0, origin=(0.0, 0.0)).content_hash != grid.content_hash
    assert small_grid(free, resolution=1.0, origin=(0.0, 1.0)).content_hash != grid.content_hash
    with pytest.raises(ValueError):
        grid.free[0, 0] = True


# ----- vector worlds ---------------------------------------------------------
WORLD_HEAD = 'name = "w"\nresolution = 0.1\nbounds = [0.0, 0.0, 10.0, 8.0]\n'


def test_vector_world_shapes_rasterise_by_pixel_centre(tmp_path):
    path = tmp_path / "w.toml"
    path.write_text(
        WORLD_HEAD
        + '[[obstacles]]\nkind = "rect"\nx0 = 1.0\ny0 = 1.0\nx1 = 3.0\ny1 = 2.0\n'
        + '[[obstacles]]\nkind = "circle"\nx = 7.0\ny = 5.0\nr = 1.0\n'
        + '[[obstacles]]\nkind = "polygon"\npoints = [[4.0, 6.0], [6.0, 6.0], [4.0, 8.0]]\n'
        + "[origins]\nA = [9.0, 1.0, 0.5]\n"
    )
    grid = load_vector_world(path)
    assert grid.shape == (80, 100) and grid.origin == (0.0, 0.0) and grid.name == "w"
    assert grid.origins == {"A": (9.0, 1.0, 0.5)}
    blocked_m2 = (~grid.free).sum() * 0.01
    assert blocked_m2 == pytest.approx(2.0 + math.pi + 2.0, abs=0.15)
    assert not grid.is_free(np.array([4.5, 6.5])) and grid.is_free(np.array([5.8, 7.8]))


@pytest.mark.parametrize(
    "obstacles, problem",
    [
        ('kind = "blob"\n', "obstacle 1: kind must be one of"),
        ('kind = "rect"\nx0 = 3.0\ny0 = 1.0\nx1 = 2.0\ny1 = 2.0\n', "obstacle 1: rect needs x0 < x1"),
        ('kind = "circle"\nx = 1.0\ny = 1.0\nr = 0.0\n', "obstacle 1: circle radius r must be > 0"),
        ('kind = "circle"\nx = 1.0\ny = 1.0\nr = 1.0\nz = 2.0\n', "obstacle 1: unknown key(s) z"),
        ('kind = "circle"\nx = 1.0\ny = 1.0\n', "obstacle 1: missing key(s) r"),
        ('kind = "polygon"\npoints = [[0.0, 0.0], [1.0, 1.0]]\n', "obstacle 1: points must be"),
        ('kind = "rect"\nx0 = "a"\ny0 = 1.0\nx1 = 2.0\ny1 = 2.0\n', "obstacle 1: x0, y0, x1, y1 must be finite"),
    ],
)
def test_vector_world_errors_name_the_file_and_the_obstacle(tmp_path, obstacles, problem):
    path = tmp_path / "bad.toml"
    path.write_text(WORLD_HEAD + '[[obstacles]]\nkind = "circle"\nx = 5.0\ny = 5.0\nr = 1.0\n[[obstacles]]\n' + obstacles)
    with pytest.raises(MapError) as error:
        load_vector_world(path)
    assert str(path) in str(error.value) and problem in str(error.value)


@pytest.mark.parametrize(
    "text, problem",
    [
        (WORLD_HEAD + "colour = 1\n", "unknown key(s) colour"),
        (WORLD_HEAD.replace("[0.0, 0.0, 10.0, 8.0]", "[0.0, 0.0, -1.0, 8.0]"), "bounds must be"),
        (WORLD_HEAD.replace("0.1", "0"), "resolution must be"),
        (WORLD_HEAD + "[origins]\nA = [1.0, 1.0]\n", "origin 'A' must be [x, y, theta]"),
        (WORLD_HEAD + "[origins]\nA = [1.5, 1.5, 0.0]\n"
         + '[[obstacles]]\nkind = "rect"\nx0 = 1.0\ny0 = 1.0\nx1 = 2.0\ny1 = 2.0\n', "origin 'A' at (1.5, 1.5) is not in free"),
        ("name = [unterminated\n", "cannot parse TOML"),
    ],
)
def test_vector_world_file_errors(tmp_path, text, problem):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(MapError) as error:
        load_vector_world(path)
    assert str(path) in str(error.value) and problem in str(error.value)


# ----- built-in worlds ------------------------------------------------------
def free_run_length_m(line: np.ndarray, index: int, resolution: float) -> float:
    """Length of the run of free pixels in ``line`` that contains ``index``."""
    assert line[index]
    lo = index
    while lo > 0 and line[lo - 1]:
        lo -= 1
    hi = index
    while hi < line.size - 1 and line[hi + 1]:
        hi += 1
    return (hi - lo + 1) * resolution


def free_arcs_around(grid: OccupancyGrid, centre, radius: float) -> int:
    """Number of separate free arcs on a circle: the ways out of a junction."""
    angles = np.linspace(0.0, 2 * np.pi, 1440, endpoint=False)
    ring = np.asarray(centre) + radius * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    free = grid.is_free(ring)
    return int(np.count_nonzero(free & ~np.roll(free, 1)))


def zone_area_after_cutting(grid: OccupancyGrid, cut: tuple[float, float, float, float], seed) -> float:
    """Area of the free region around ``seed`` once the rectangle ``cut`` (x0, y0, x1, y1) is blocked."""
    iy, ix = np.mgrid[0 : grid.shape[0], 0 : grid.shape[1]]
    centres = grid.pixel_center(iy, ix)
    x0, y0, x1, y1 = cut
    inside_cut = (centres[..., 0] >= x0) & (centres[..., 0] <= x1) & (centres[..., 1] >= y0) & (centres[..., 1] <= y1)
    cut_free = grid.free & ~inside_cut
    labels, _ = ndimage.label(cut_free, structure=FOUR_CONNECTED)
    sy, sx = grid.world_to_pixel(np.asarray(seed, dtype=float))
    return float(np.count_nonzero(labels == labels[sy, sx])) * grid.resolution**2


def test_builtin_worlds_are_listed_and_load_by_name():
    assert builtin_worlds() == ["campus", "courtyard", "plaza"]
    assert load_map("plaza").name == "plaza"


@pytest.fixture(scope="module")
def campus() -> OccupancyGrid:
    return load_map("campus")


def test_campus_is_one_walkable_region_of_7000_to_10000_m2(campus):
    assert campus.resolution == 0.1
    assert 7000 <= campus.free_area_m2 <= 10000
    assert campus.largest_free_region().sum() == campus.free.sum()


def test_campus_has_eleven_big_blocks(campus):
    # A block = a 4-connected blocked component of the raster of at least 500 m².
    labels, count = ndimage.label(campus.blocked, structure=FOUR_CONNECTED)
    areas = np.bincount(labels.ravel())[1:] * campus.resolution**2
    assert 11 <= np.count_nonzero(areas >= 500) <= 12


def test_campus_passages_have_the_brl_widths(campus):
    res = campus.resolution
    # Column passages (4.5 m), measured across x at mid-height of rows 1, 2 and 4.
    for y in (24.0, 54.0, 114.0):
        row, _ = campus.world_to_pixel(np.array([0.0, y]))
        for x in (41.75, 85.75):
            _, col = campus.world_to_pixel(np.array([x, y]))
            assert free_run_length_m(campus.free[row], int(col), res) == pytest.approx(4.5, abs=0.5)
    # Cross passages (about 11.5 m), measured along y through the west column.
    _, col = campus.world_to_pixel(np.array([20.0, 0.0]))
    for y in (39.0, 69.0, 99.0):
        row, _ = campus.world_to_pixel(np.array([20.0, y]))
        assert free_run_length_m(campus.free[:, col], int(row), res) == pytest.approx(11.5, abs=1.0)


def test_campus_origins(campus):
    assert set(campus.origins) == {"A", "B", "C"}
    for x, y, _ in campus.origins.values():
        assert campus.clearance_at(np.array([x, y])) >= 0.6
    a, b, c = (np.array(campus.origins[k][:2]) for k in "ABC")
    # A: four ways out within 8 m (two passages cross: two major bifurcations).
    assert free_arcs_around(campus, a, 8.0) == 4
    # B: at the edge of a small zone whose only exit is the 4 m gap in the court wall.
    zone = zone_area_after_cutting(campus, (131.0, 104.9, 135.0, 105.6), b)
    assert 200 <= zone <= 800
    assert zone_area_after_cutting(campus, (131.0, 104.9, 135.0, 105.6), (133.0, 100.0)) > campus.free_area_m2 - 801
    assert np.linalg.norm(b - np.array([133.0, 105.25])) < 2.0  # B stands by the exit
    # C: the other end of the site, in the hallway strip along the south side.
    assert c[1] < 15.0 and np.linalg.norm(c - b) > 100.0


def test_plaza_facts():
    plaza = load_map("plaza")
    assert plaza.resolution == 0.1
    assert plaza.width_m == pytest.approx(30.0) and plaza.height_m == pytest.approx(24.0)
    assert 400 <= plaza.free_area_m2 <= 550
    assert plaza.largest_free_region().sum() == plaza.free.sum()
    for x, y, _ in plaza.origins.values():
        assert plaza.clearance_at(np.array([x, y])) >= 0.6
    # The dead end: cutting its 8 m mouth leaves the pocket (8 x 6 m) on its own.
    pocket = zone_area_after_cutting(plaza, (17.0, 12.9, 25.0, 13.05), (21.0, 16.0))
    assert pocket == pytest.approx(48.0, abs=2.0)


# ----- srs map ----------------------------------------------------------------
def run_map_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    map_cli.register(parser.add_subparsers(dest="cmd"))
    args = parser.parse_args(argv)
    return args.func(args)


def test_map_show_writes_a_png_with_origins_drawn(tmp_path, capsys):
    out = tmp_path / "plaza.png"
    assert run_map_cli(["map", "show", "plaza", "--out", str(out), "--show-cells"]) == 0
    summary = capsys.readouterr().out
    assert "plaza" in summary and "m²" in summary and "explorable" in summary
    image = np.asarray(Image.open(out).convert("RGB"))
    plaza = load_map("plaza")
    assert image.shape == (plaza.shape[0], plaza.shape[1], 3)
    for x, y, _ in plaza.origins.values():
        iy, ix = plaza.world_to_pixel(np.array([x, y]))
        assert tuple(image[plaza.shape[0] - 1 - iy, ix]) == map_cli.ORIGIN_RGB
    # Blocked is dark, explorable free space is tinted: north-up (block SW's centre at (7, 6)).
    iy, ix = plaza.world_to_pixel(np.array([7.0, 6.0]))
    assert tuple(image[plaza.shape[0] - 1 - iy, ix]) == map_cli.BLOCKED_RGB
    iy, ix = plaza.world_to_pixel(np.array([13.0, 22.5]))
    assert tuple(image[plaza.shape[0] - 1 - iy, ix]) == map_cli.CELL_TINT_RGB


def test_map_info_prints_json_and_bad_maps_exit_2(capsys):
    assert run_map_cli(["map", "info", "plaza"]) == 0
    facts = json.loads(capsys.readouterr().out)
    assert facts["name"] == "plaza" and facts["explorable_cells"] > 1500 and set(facts["origins"]) == {"A", "B", "C"}
    assert run_map_cli(["map", "info", "no-such-map"]) == 2
    assert "no-such-map" in capsys.readouterr().err
