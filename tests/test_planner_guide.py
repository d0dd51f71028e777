"""S-RRT* through doors: the route guide (services/planner/guide.py), the kernel's neighbour sets, indoor go-tos."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import sparse
from scipy.sparse import csgraph

from bench.reference_paths import GridReference
from common.contract.config import load_config
from common.contract.messages import Instruction, Shape
from common.world.indoor import generate_indoor
from common.world.maps import OccupancyGrid
import services.planner.params  # noqa: F401
from services.planner import kernels, social
from services.planner.guide import RouteGuide, descend, geodesic
from services.planner.sources import SourceBook
from services.planner.srrt import SRRTStar, plan_and_select, recompute_costs_reference

P = load_config(None, [])["planner"]


def scipy_geodesic(passable: np.ndarray, goal) -> np.ndarray:
    """The same distances from scipy: 8-connected, a diagonal only where both cells beside it are passable."""
    h, w = passable.shape
    idx = np.arange(h * w).reshape(h, w)
    rows, cols, weights = [], [], []
    for iy in range(h):
        for ix in range(w):
            if not passable[iy, ix]:
                continue
            for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
                ny, nx = iy + dy, ix + dx
                if not (0 <= ny < h and 0 <= nx < w and passable[ny, nx]):
                    continue
                if dy and dx and not (passable[iy, nx] and passable[ny, ix]):
                    continue
                rows.append(idx[iy, ix])
                cols.append(idx[ny, nx])
                weights.append(math.hypot(dy, dx))
    graph = sparse.coo_matrix((weights, (rows, cols)), shape=(h * w, h * w)).tocsr()
    return csgraph.dijkstra(graph, directed=False, indices=int(idx[goal])).reshape(h, w)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6), density=st.floats(0.5, 0.95))
def test_the_cost_to_go_field_matches_scipys_dijkstra_compiled_and_interpreted(seed, density):
    rng = np.random.default_rng(seed)
    passable = rng.random((14, 17)) < density
    goal = tuple(int(v) for v in np.argwhere(passable)[0]) if passable.any() else (0, 0)
    expected = scipy_geodesic(passable, goal) if passable[goal] else np.full(passable.shape, np.inf)
    compiled = geodesic(passable, *goal)
    np.testing.assert_allclose(compiled, expected, rtol=1e-12)
    np.testing.assert_array_equal(geodesic.py_func(passable, *goal), compiled)
    reachable = np.argwhere(np.isfinite(compiled))
    if len(reachable):
        start = reachable[rng.integers(len(reachable))]
        cells = descend(compiled, passable, 1.0, *start)
        steps = np.abs(np.diff(cells, axis=0))
        assert tuple(cells[-1]) == goal and np.all(steps.max(axis=1) == 1)  # neighbour to neighbour, down to the goal
        assert np.all(np.diff(compiled[cells[:, 0], cells[:, 1]]) < 0)
        length = np.sum(np.hypot(*np.diff(cells, axis=0).T))
        assert length == pytest.approx(compiled[tuple(start)])  # the descent is a shortest path


@settings(max_examples=50, deadline=None)
@given(d=st.lists(st.floats(0.0, 100.0), min_size=0, max_size=80), k=st.integers(1, 30))
def test_the_kernel_keeps_the_k_nearest_and_orders_by_cost(d, k):
    idx, dist = np.zeros(len(d) + 1, dtype=np.int64), np.zeros(len(d) + 1)
    m = 0
    for node, value in enumerate(d):
        m = kernels.keep_nearest(idx, dist, m, k, node, value)
    assert m == min(k, len(d))
    assert sorted(dist[:m]) == sorted(d)[:m]
    assert all(d[i] == dist[j] for j, i in enumerate(idx[:m]))
    order = np.zeros(m, dtype=np.int64)
    kernels.order_by(dist, order, m)
    np.testing.assert_array_equal(order, np.argsort(dist[:m], kind="stable"))


def go_to(goal) -> SourceBook:
    book = SourceBook()
    book.put(social.instruction_source(Instruction("g", "h1", "go_to", "add", Shape("circle", x=float(goal[0]), y=float(goal[1]), r=0.0)), P))
    return book


def far_pair_through_doors(layout, grid, r_safe, min_distance=30.0, min_doors=2):
    """A start/goal pair of the benchmark's kind: grid shortest path >= 30 m through >= 2 doors."""
    ref = GridReference(grid, r_safe)
    start = np.array(grid.origins["A"][:2])
    dist = ref.distances_from(start)
    for goal_label in ("B", "D", "C"):
        goal = np.array(grid.origins[goal_label][:2])
        pixels = ref.pixel_path(start, goal)
        if pixels is not None and ref.shortened_length(start, goal) >= min_distance and len(layout.doors_crossed(pixels)) >= min_doors:
            return start, goal, ref.shortened_length(start, goal), len(layout.doors_crossed(pixels))
    raise AssertionError(f"no far pair through doors in {layout.world.name} (distances {np.nanmax(dist[np.isfinite(dist)])})")


@pytest.mark.parametrize("seed", [0, 9])  # a suite of rooms (a maze of doors) and a corridor building
def test_a_go_to_30_m_away_through_doors_is_reached_at_5000_nodes_by_a_valid_tree(seed):
    layout = generate_indoor(seed)
    grid = layout.grid()
    planner = SRRTStar(grid, P)
    start, goal, reference, doors = far_pair_through_doors(layout, grid, planner.r_safe)
    assert reference >= 30.0 and doors >= 2
    book = go_to(goal)
    book.put(social.obstacle_source(grid, P))
    result = plan_and_select(planner, book, [start, goal], start, 0.0, nodes=5000, seed=1)
    path = result.selection.path
    assert np.allclose(path[-1], goal) and np.allclose(path[0], start), f"stopped at {path[-1]}, {doors} doors to go"
    assert planner.path_clearance_ok(path) and grid.line_of_sight_many(path[:-1], path[1:]).all()
    assert len(layout.doors_crossed(path)) >= 2
    assert reference * 0.97 <= result.selection.length_m <= 1.2 * reference  # obstacle proximity costs a little length
    np.testing.assert_allclose(result.tree.cost[: result.tree.n], recompute_costs_reference(result.tree), atol=1e-9)


def test_the_route_runs_from_the_robot_through_the_doors_and_its_waypoints_are_a_steer_step_apart():
    layout = generate_indoor(3)
    grid = layout.grid()
    planner = SRRTStar(grid, P)
    start, goal, reference, doors = far_pair_through_doors(layout, grid, planner.r_safe)
    route = planner.routes(np.array([start, goal]))[0]
    assert np.allclose(route[0], start) and np.allclose(route[-1], goal)
    assert len(layout.doors_crossed(route)) >= doors  # the route may take other doors, never fewer
    assert reference <= np.sum(np.linalg.norm(np.diff(route, axis=0), axis=1)) <= 1.3 * reference
    waypoints = planner.guide.waypoints(route, planner.clear, planner.r_safe, 1.9)
    gaps = np.linalg.norm(np.diff(np.vstack([start, waypoints]), axis=0), axis=1)
    assert np.allclose(waypoints[-1], goal) and gaps.max() <= 1.9 + 1e-9
    # Where the guide keeps straight stretches they are free for the robot (the tree can take them).
    ox, oy = grid.origin
    free = [kernels.segment_free(planner.clear, ox, oy, grid.resolution, *a, *b, planner.r_safe)
            for a, b in zip(waypoints[:-1], waypoints[1:])]
    assert np.mean(free) >= 0.9  # 0.95-1.0 measured on the 20 benchmark layouts
    assert planner.routes(np.array([start])) == []  # no go-to root, no route
    assert SRRTStar(grid, dict(P, guide_fraction=0.0)).routes(np.array([start, goal])) == []


def test_guided_samples_stay_where_the_robot_fits_and_follow_the_route():
    layout = generate_indoor(3)
    grid = layout.grid()
    planner = SRRTStar(grid, P)
    start, goal, _, _ = far_pair_through_doors(layout, grid, planner.r_safe)
    routes = planner.routes(np.array([start, goal]))
    samples = planner.sample(np.random.default_rng(0), 4000, routes)
    assert np.all(grid.clearance_at(samples) >= planner.r_safe - 1e-6)
    near = np.linalg.norm(samples[:, None, :] - routes[0][None, ::4, :], axis=2).min(axis=1) <= 3 * P["guide_spread"]
    uniform = planner.sample(np.random.default_rng(0), 4000)
    near_uniform = np.linalg.norm(uniform[:, None, :] - routes[0][None, ::4, :], axis=2).min(axis=1) <= 3 * P["guide_spread"]
    # Near the route: the guided samples that fit (the others were replaced by uniform ones) plus
    # the uniform share's own; most guided samples fit.
    guided_share = (near.mean() - near_uniform.mean()) / (1.0 - near_uniform.mean())
    assert guided_share >= 0.6 * P["guide_fraction"], (near.mean(), near_uniform.mean())


def test_a_field_is_built_once_per_go_to_and_an_unreachable_go_to_has_no_route():
    free = np.ones((100, 200), dtype=bool)
    free[30:70, 30:32] = free[30:70, 68:70] = free[30:32, 30:70] = free[68:70, 30:70] = False  # a closed box
    grid = OccupancyGrid(free=free, resolution=0.1, origin=(0.0, 0.0), name="box")
    guide = RouteGuide(grid, 0.4, 0.3)
    goal = np.array([15.2, 5.2])
    assert guide.field(goal) is guide.field(goal + 0.05)  # the same cell: the same field
    route = guide.route(np.array([1.0, 1.0]), goal)
    assert np.allclose(route[0], (1.0, 1.0)) and np.allclose(route[-1], goal)
    assert guide.route(np.array([5.0, 5.0]), goal) is None  # inside the box
