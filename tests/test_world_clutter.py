"""Clutter in worlds: kinds and their primitives, the TOML, modes, the load-time checks, seeded layouts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.world.clutter import KINDS, circles_of, distance_to, make_items, rasterise, segments_of
from common.world.maps import MapError, OccupancyGrid, load_map
from common.world.world import (BODY_RADIUS_M, CLUTTER_MODES, ORIGIN_CLEAR_M, TRAINING_SEEDS, generate_clutter,
                                load_world, world_with_clutter)

HEAD = 'name = "w"\nresolution = 0.1\nbounds = [0.0, 0.0, 12.0, 8.0]\n[origins]\nA = [1.0, 1.0, 0.0]\n'


def write_world(tmp_path, clutter: str, obstacles: str = ""):
    path = tmp_path / "w.toml"
    path.write_text(HEAD + obstacles + clutter)
    return path


def test_kinds_are_built_of_their_primitives():
    chair = make_items("chair", 2.0, 3.0, theta=math.pi / 2)[0]
    assert chair.circles.shape == (4, 3) and np.all(chair.circles[:, 2] == 0.015) and not chair.mapped
    # The legs sit on a square of side 0.42 less a leg radius each side, turned with the chair.
    assert np.allclose(sorted(np.hypot(chair.circles[:, 0] - 2, chair.circles[:, 1] - 3)), [math.hypot(0.195, 0.195)] * 4)
    cafe = make_items("cafe", 0.0, 0.0, chairs=3)[0]
    assert cafe.circles.shape == (4 + 3 * 4, 3)
    bench = make_items("bench", 5.0, 5.0, theta=0.5, length=2.0, depth=0.4)[0]
    assert bench.mapped and len(bench.polygons) == 1 and len(bench.circles) == 0
    edges = segments_of([bench])
    assert edges.shape == (4, 4)
    assert sorted(np.round(np.hypot(edges[:, 2] - edges[:, 0], edges[:, 3] - edges[:, 1]), 9)) == [0.4, 0.4, 2.0, 2.0]
    row = make_items("bollard", 0.0, 0.0, theta=0.0, count=3, spacing=1.5, label="clutter 7")
    assert [i.x for i in row] == [0.0, 1.5, 3.0] and [i.label for i in row] == ["clutter 7.0", "clutter 7.1", "clutter 7.2"]
    assert set(KINDS) == {"chair", "table", "cafe", "bench", "bin", "bollard", "tree"}


def test_distance_to_items_is_exact_for_circles_and_polygons():
    items = make_items("bin", 0.0, 0.0, r=0.5) + make_items("bench", 5.0, 0.0, length=2.0, depth=1.0)
    d = distance_to(items, [[2.0, 0.0], [0.2, 0.0], [5.0, 2.5], [5.5, 0.2], [7.0, 1.5]])
    assert np.allclose(d, [1.5, 0.0, 2.0, 0.0, math.sqrt(2)])


def test_rasterise_blocks_exactly_the_pixels_an_item_touches():
    res = 0.1
    items = make_items("table", 1.03, 1.07, theta=0.3, leg_r=0.02) + make_items("bench", 3.0, 2.0, theta=0.7)
    blocked = rasterise(items, (40, 50), res, (0.0, 0.0))
    # Sample each pixel densely: it touches an item iff some sample point lies in one.
    rng = np.random.default_rng(0)
    iy, ix = np.mgrid[0:40, 0:50]
    for _ in range(3):
        pts = np.stack([(ix + rng.uniform(0, 1, ix.shape)) * res, (iy + rng.uniform(0, 1, iy.shape)) * res], -1)
        inside = distance_to(items, pts.reshape(-1, 2)).reshape(iy.shape) == 0
        assert not np.any(inside & ~blocked)  # conservative: nothing of an item lies in a free pixel
    # ... and not much more: every blocked pixel is within a pixel diagonal of an item.
    centres = np.stack([(ix + 0.5) * res, (iy + 0.5) * res], -1).reshape(-1, 2)
    assert np.all(distance_to(items, centres[blocked.ravel()]) <= res * math.sqrt(0.5) + 1e-9)


@pytest.mark.parametrize("entry, problem", [
    ('kind = "sofa"\nx = 5.0\ny = 5.0\n', "clutter 0: kind must be one of chair, table"),
    ('kind = "bench"\nx = 5.0\n', "clutter 0: missing key(s) y"),
    ('kind = "bench"\nx = 5.0\ny = 5.0\nlength = 40.0\n', "clutter 0: length must be a number in [0.4, 6.0]"),
    ('kind = "bin"\nx = 5.0\ny = 5.0\nlength = 1.0\n', "clutter 0: unknown key(s) length for kind 'bin'"),
    ('kind = "bin"\nx = 5.0\ny = 5.0\ncount = 0\n', "clutter 0: count must be a whole number in [1, 100]"),
    ('kind = "bin"\nx = 5.0\ny = "a"\n', "clutter 0: x, y, theta and spacing must be finite numbers"),
    ('kind = "bin"\nx = 5.0\ny = 5.0\nmapped = 1\n', "clutter 0: mapped must be true or false"),
])
def test_clutter_errors_name_the_file_and_the_entry(tmp_path, entry, problem):
    path = write_world(tmp_path, "[[clutter]]\n" + entry)
    with pytest.raises(MapError) as error:
        load_world(path)
    assert str(path) in str(error.value) and problem in str(error.value)


def test_clutter_near_an_origin_is_refused(tmp_path):
    path = write_world(tmp_path, '[[clutter]]\nkind = "bin"\nx = 2.0\ny = 1.0\n')
    with pytest.raises(MapError, match=r"clutter 0 \(bin at \(2.00, 1.00\)\) is 0.75 m from origin 'A'; keep 1.5 m"):
        load_world(path)


def test_clutter_that_cuts_off_part_of_the_world_is_refused(tmp_path):
    # A 2 m wide passage (y 0-2 between the map edge and a wall) closed by a bench: the east end is cut off.
    wall = '[[obstacles]]\nkind = "rect"\nx0 = 4.0\ny0 = 2.0\nx1 = 12.0\ny1 = 8.0\n'
    bench = '[[clutter]]\nkind = "bench"\nx = 7.0\ny = 1.0\ntheta = 1.5708\nlength = 2.0\ndepth = 0.4\nmapped = false\n'
    with pytest.raises(MapError, match=r"clutter cuts off [56].\d m² around \(9.\d, 1.0\) .* nearest items: clutter 0 \(bench"):
        load_world(write_world(tmp_path, bench, wall), "none")  # checked whatever the mode
    # Narrower, it leaves room for a body at one end: accepted.
    narrower = bench.replace("length = 2.0", "length = 1.2").replace("y = 1.0", "y = 0.6")
    world = load_world(write_world(tmp_path, narrower, wall), "all")
    assert len(world.clutter) == 1 and world.physical.free_area_m2 < world.walls.free_area_m2


def test_modes_choose_what_the_map_laser_and_bodies_know(tmp_path):
    clutter = ('[[clutter]]\nkind = "bench"\nx = 6.0\ny = 6.0\n'           # mapped by default
               '[[clutter]]\nkind = "cafe"\nx = 9.0\ny = 3.0\n')             # unmapped by default
    path = write_world(tmp_path, clutter)
    none, mapped, everything = (load_world(path, mode) for mode in CLUTTER_MODES)
    assert none.map is none.walls and none.physical is none.map and none.clutter == ()
    assert [i.kind for i in mapped.clutter] == ["bench"] and not mapped.map.is_free(np.array([6.0, 6.0]))
    assert mapped.physical.free.sum() == mapped.map.free.sum()
    assert [i.kind for i in everything.clutter] == ["bench", "cafe"]
    assert np.array_equal(everything.map.free, mapped.map.free)  # the cafe is not on the served map ...
    table_leg = everything.circles()[0]
    assert not everything.physical.is_free(table_leg[None, :2])[0]  # ... but bodies hit its legs
    assert everything.circles().shape == (4 + 16, 3) and everything.segments().shape == (4, 4)
    with pytest.raises(MapError, match="clutter mode must be one of none, mapped, all"):
        load_world(path, "some")


@pytest.mark.parametrize("name", ["campus", "plaza"])
def test_the_shipped_worlds_have_realistic_clutter_that_passes_the_checks(name):
    world = load_world(name, "all")
    kinds = {i.kind for i in world.clutter}
    assert {"bench", "bin", "tree", "cafe", "bollard"} <= kinds
    assert 0 < sum(i.mapped for i in world.clutter) < len(world.clutter)
    assert np.array_equal(load_world(name).map.free, load_map(name).free)  # off by default: the bare map
    for x, y, _ in world.walls.origins.values():
        assert distance_to(world.clutter, [[x, y]])[0] >= ORIGIN_CLEAR_M
        assert world.physical.clearance_at(np.array([[x, y]]))[0] >= BODY_RADIUS_M


def test_generated_layouts_are_seeded_placed_in_the_open_and_checked():
    walls = load_map("plaza")
    a, b, c = generate_clutter(walls, 7, 25), generate_clutter(walls, 7, 25), generate_clutter(walls, 8, 25)
    assert [(i.kind, i.x, i.y) for i in a] == [(i.kind, i.x, i.y) for i in b]
    assert [(i.kind, i.x, i.y) for i in a] != [(i.kind, i.x, i.y) for i in c]
    assert all(not i.mapped for i in a) and len({i.kind for i in a}) >= 4
    world = world_with_clutter(walls, a, "all")  # raises if the layout cut anything off
    assert np.all(walls.clearance_at(circles_of(a)[:, :2]) > 0)
    assert world.physical.free_area_m2 < walls.free_area_m2
    with pytest.raises(MapError, match="no room for generated clutter item"):
        generate_clutter(walls, 7, 200)
    assert 7 not in TRAINING_SEEDS and 8 not in TRAINING_SEEDS


def test_a_world_without_a_toml_has_no_clutter():
    grid = OccupancyGrid(free=np.ones((20, 30), dtype=bool), resolution=0.1, origin=(0.0, 0.0), name="g")
    world = world_with_clutter(grid, make_items("bin", 1.5, 1.0), "all")
    assert len(world.clutter) == 1 and world.map is grid
