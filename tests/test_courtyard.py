"""The courtyard, the open world where the issues' 2x sweep-bound requirements are checked.

The sweep bound (A − A₀)/(2·r·v) assumes a 2r = 10 m wide strip seen per metre travelled. On the
plaza's 3–4 m passages no agent can sweep that wide (tests/test_planner_behaviour.py and
tests/test_participant.py keep it as the narrow-passage check); on the courtyard every passage is
at least 8 m wide, so the bound is geometrically reachable and twice it is a fair target. Here:
the world's facts, measured from the raster, then the robot alone (sim + explorer + planner) and
the virtual participant alone, from each origin, within twice the bound.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from common.contract.config import load_config
from common.world.map_source import search_grid_for
from common.world.maps import load_map
import common.contract.params  # noqa: F401  (declares [search])
from tests.test_participant import assert_alone_it_explores, participant_world
from tests.test_planner_behaviour import robot_alone

SWEEP_FACTOR = 2.0  # the issues' requirement: >= 90 % within twice the sweep bound
MIN_PASSAGE_M = 8.0  # a 4 m disc passes everywhere: with r = 5 m the 10 m strip is (nearly) all walkable


def narrowest_passage(grid) -> float:
    """The narrowest free gap (m) between two separate obstacles, the map's outside counting as one obstacle.

    Blocked pixels are grouped into 8-connected obstacles (the border ring joins everything
    touching the walls); the gap between two is the distance between their nearest pixel centres
    less one pixel (the free pixels between them span that width).
    """
    blocked = np.pad(~grid.free, 1, constant_values=True)
    labels, count = ndimage.label(blocked, structure=np.ones((3, 3), dtype=bool))
    narrowest = np.inf
    for k in range(1, count + 1):
        distance = ndimage.distance_transform_edt(labels != k) * grid.resolution
        others = (labels > 0) & (labels != k)
        if others.any():
            narrowest = min(narrowest, float(distance[others].min()) - grid.resolution)
    return narrowest


@pytest.fixture(scope="module")
def courtyard():
    return load_map("courtyard")


def test_courtyard_is_a_small_open_site_in_one_piece_with_clear_origins(courtyard):
    grid = courtyard
    x0, y0, x1, y1 = grid.bounds
    assert (x1 - x0, y1 - y0) == pytest.approx((40.0, 30.0))
    assert 900.0 <= grid.free_area_m2 <= 1100.0, grid.free_area_m2
    region = grid.largest_free_region()
    assert region.sum() * grid.resolution**2 == pytest.approx(grid.free_area_m2)  # one connected region
    cfg = load_config(None, [], sections=["search"])
    search = search_grid_for(grid, cfg["search"])
    assert search.area_m2 >= 0.98 * grid.free_area_m2  # almost all of it is searched, no slivers
    assert set(grid.origins) == {"A", "B", "C"}
    for name, (x, y, _) in grid.origins.items():
        assert grid.clearance_at(np.array([[x, y]]))[0] >= 0.6, name
        assert search.cell_id((x, y)) >= 0, name
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    a, b, c = (np.array(grid.origins[k][:2]) for k in "ABC")
    to_walls = lambda p: np.array([p[0] - x0, x1 - p[0], p[1] - y0, y1 - p[1]])  # noqa: E731
    assert np.linalg.norm(a - centre) <= 2.0  # A central
    assert np.sort(to_walls(b))[0] <= 2.0 and np.sort(to_walls(b))[1] >= 10.0  # B at one edge, not a corner
    assert np.sort(to_walls(c))[1] <= 2.0  # C in a corner ...
    assert np.linalg.norm(c - a) >= 15.0 and np.linalg.norm(c - b) >= 15.0  # ... far from the others


def test_courtyard_passages_fit_a_full_sweep_and_the_plazas_do_not(courtyard):
    assert narrowest_passage(courtyard) >= MIN_PASSAGE_M - 1e-6  # the planters stand exactly 8 m from the walls
    assert narrowest_passage(load_map("plaza")) <= 4.0  # the measure sees narrow passages


@pytest.mark.parametrize("origin", ["A", "B", "C"])
def test_robot_alone_covers_the_courtyard_within_twice_the_sweep_bound(origin):
    run = robot_alone("courtyard", origin, SWEEP_FACTOR)
    assert run.failure(SWEEP_FACTOR) is None, run.failure(SWEEP_FACTOR)


@pytest.fixture(scope="module")
def person_world():
    return participant_world("courtyard")


@pytest.mark.parametrize("origin", ["A", "B", "C"])
def test_participant_alone_explores_the_courtyard_within_twice_the_sweep_bound(person_world, origin):
    assert_alone_it_explores(person_world, origin, SWEEP_FACTOR)
