"""S-RRT* and the social reward sources: the model, the cost bookkeeping, the planner, `srs plan`."""

from __future__ import annotations

import json
import math
import subprocess

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.reference_paths import GridReference
from common.contract import codec, instructions
from common.contract.config import load_config
from common.contract.messages import Instruction, PeopleTracks, PersonTrack, Shape, SourceSet
from common.world.maps import OccupancyGrid, load_map
from services.planner import kernels, social
from services.planner.costs import GenFields, bake, path_cost, selection_values
import services.planner.params  # noqa: F401
from services.planner.sources import MODELS, Dynamics, Source, SourceBook, SourceError, make_model
from services.planner.srrt import SRRTStar, plan_and_select, recompute_costs_reference
from tests.conftest import REPO, SRS

P = load_config(None, [])["planner"]


def open_grid(width=20.0, height=10.0, res=0.1, walls=()) -> OccupancyGrid:
    """An open rectangle with optional blocked boxes (x0, y0, x1, y1)."""
    free = np.ones((int(round(height / res)), int(round(width / res))), dtype=bool)
    for x0, y0, x1, y1 in walls:
        free[int(y0 / res):int(y1 / res), int(x0 / res):int(x1 / res)] = False
    return OccupancyGrid(free=free, resolution=res, origin=(0.0, 0.0), name="test")


def circle(x, y, r):
    return Shape("circle", x=x, y=y, r=r)


def instruction(kind, x, y, r, iid="i1", ttl=0.0, stamp=0.0):
    return Instruction(iid, "h1", kind, "add", circle(x, y, r), ttl_s=ttl, stamp=stamp)


def densified(path, step=0.05):
    out = [path[0]]
    for a, b in zip(path[:-1], path[1:]):
        k = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        out.extend(a + (b - a) * t for t in np.linspace(0, 1, k + 1)[1:])
    return np.array(out)


def goal_book(gx, gy, radius=0.0):
    book = SourceBook()
    book.put(social.instruction_source(instruction("go_to", gx, gy, radius, iid="goal"), P))
    return book


# ----- sources ------------------------------------------------------------------------------------

def test_models_register_by_name_and_declare_their_parameters():
    assert {"gaussian", "power_decay", "uniform", "grid_field", "obstacle_proximity"} <= set(MODELS)
    for cls in MODELS.values():
        for param in cls.params:
            assert param.low <= param.default <= param.high and param.description
    assert make_model("gaussian").values["sigma"] == 1.0
    with pytest.raises(SourceError, match="sigma"):
        make_model("gaussian", sigma=-1.0)
    with pytest.raises(SourceError, match="unknown parameter"):
        make_model("uniform", sigma=1.0)
    with pytest.raises(SourceError, match="registered"):
        make_model("no-such-model")


def test_models_evaluate_vectorised_with_their_formulas():
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 4.0], [10.0, 0.0]])
    g = Source("g", make_model("gaussian", sigma=2.0), "repulsive", "both", "cumulative", 3.0, circle(0, 0, 0))
    np.testing.assert_allclose(g.value(pts, 0.0), [3.0, 3 * math.exp(-1 / 8), 3 * math.exp(-25 / 8), 0.0])  # 10 m > 4 sigma
    pd = Source("p", make_model("power_decay", r0=1.0, k=2.0, reach=8.0), "attractive", "sel", "final", 2.0, circle(0, 0, 1.0))
    np.testing.assert_allclose(pd.value(pts, 0.0), [-2.0, -2.0, -2.0 / 25, 0.0])  # distance to the circle
    square = Shape("polygon", points=np.array([[-1.0, -1.0], [2.0, -1.0], [2.0, 2.0], [-1.0, 2.0]]))
    u = Source("u", make_model("uniform"), "repulsive", "both", "cumulative", 5.0, square)
    np.testing.assert_allclose(u.value(pts, 0.0), [5.0, 5.0, 0.0, 0.0])
    field = np.arange(12.0).reshape(3, 4)  # row 0 = lowest y
    f = Source("f", make_model("grid_field", field=field, origin=(0.5, 0.5), cell=1.0), "attractive", "sel", "final", 1.0, square)
    np.testing.assert_allclose(f.magnitude([[0.6, 0.4], [3.4, 2.6], [1.5, 2.5], [9.0, 9.0]], 0.0), [0.0, 11.0, 9.0, 0.0])
    grid = open_grid()
    obstacle = social.obstacle_source(grid, P)
    limit = P["robot_radius"] + P["clearance_margin"]
    near_wall, open_space = obstacle.value([[limit, 5.0], [10.0, 5.0]], 0.0)
    beyond = max(float(grid.clearance_at([[limit, 5.0]])[0]) - limit, 0.0)  # the raster's clearance at that pixel
    expected = P["obstacle_amplitude"] * (1 + beyond / P["obstacle_r0"]) ** -P["obstacle_k"]
    assert near_wall == pytest.approx(expected, rel=1e-5) and beyond < grid.resolution and open_space == 0.0


def test_dynamics_move_decay_and_expire():
    gauss = make_model("gaussian", sigma=1.0)
    moving = Source("m", gauss, "repulsive", "both", "cumulative", 1.0, circle(0, 0, 0),
                    Dynamics("constant_velocity", vx=1.0, vy=0.5, t0=10.0))
    assert moving.placed(12.0).x == pytest.approx(2.0) and moving.placed(12.0).y == pytest.approx(1.0)
    fading = Source("f", gauss, "repulsive", "both", "cumulative", 2.0, circle(0, 0, 0), Dynamics(t0=0.0, tau=5.0, ttl=20.0))
    assert fading.strength(5.0) == pytest.approx(2 * math.exp(-1)) and fading.strength(20.0) == 0.0
    book = SourceBook()
    book.put(fading)
    assert [s.sid for s in book.prune(25.0)] == ["f"] and len(book) == 0
    tracks = PeopleTracks(stamp=0.0, tracks=[PersonTrack(track_id=4, x=3.0, y=2.0, vx=0.0, vy=0.0)])
    book.update_tracks(tracks, lambda tid: social.person_source(tid, P))
    person = book.get("person-4")
    assert person.value([[3.0, 2.0]], 0.0)[0] == pytest.approx(P["personal_space_amplitude"])
    version = book.version
    book.update_tracks(PeopleTracks(stamp=0.1, tracks=[PersonTrack(track_id=4, x=5.0, y=2.0, vx=0.0, vy=0.0)]),
                       lambda tid: social.person_source(tid, P))
    assert person.placed(0.1).x == 5.0 and book.version == version  # moving does not count as a change
    book.update_tracks(PeopleTracks(stamp=0.2, tracks=[]), lambda tid: social.person_source(tid, P))
    assert "person-4" not in book and book.version > version


def test_source_set_message_round_trips():
    book = SourceBook()
    for spec in instructions.for_consumer("planner"):
        book.put(social.instruction_source(instruction(spec.name, 3, 4, 1.5, iid=spec.name.replace("_", "-")), P))
    msg = codec.decode(codec.encode(book.to_message(1.0)), SourceSet)
    by_kind = {s.sid.split("-")[0]: s for s in msg.sources}
    assert (by_kind["go_to"].nature, by_kind["go_to"].sign, by_kind["go_to"].policy) == ("final", "attractive", "sel")
    assert (by_kind["pass_through"].nature, by_kind["pass_through"].policy) == ("consumable", "both")
    assert (by_kind["avoid"].nature, by_kind["avoid"].sign) == ("cumulative", "repulsive")
    assert by_kind["avoid"].shape.r == 1.5 and by_kind["avoid"].origin == "avoid"


# ----- costs ------------------------------------------------------------------------------------------

def chain_costs(points, book):
    """C_sel of every node of a hand-made chain (node i's parent is i - 1), through the planner's kernels."""
    n = len(points)
    xy = np.asarray(points, dtype=float)
    parent = np.arange(-1, n - 1)
    first_child = np.append(np.arange(1, n), -1)
    next_sib = np.full(n, -1)
    values = selection_values(book, xy, 0.0, P["min_edge_factor"])
    _, cost = kernels.path_costs(xy, parent, first_child, next_sib, np.array([0]), values.factor, values.consumables,
                                 values.signs, n, np.zeros(n, dtype=np.int64))
    return cost + values.final, values


def test_consumable_counts_once_even_when_crossed_twice():
    book = SourceBook()
    book.put(social.instruction_source(instruction("pass_through", 5.0, 0.0, 1.0), P))
    there_and_back = [(0.0, 0.0), (5.0, 0.0), (8.0, 0.0), (5.0, 0.5), (0.0, 0.5)]
    cost, values = chain_costs(there_and_back, book)
    length = np.sum(np.linalg.norm(np.diff(there_and_back, axis=0), axis=1))
    assert cost[-1] == pytest.approx(length - P["pass_through_amplitude"])
    assert cost[0] == 0.0 and cost[1] == pytest.approx(5.0 - P["pass_through_amplitude"])
    assert path_cost(there_and_back, values.factor, values.consumables, values.signs) == pytest.approx(cost[-1])


def test_final_counts_only_at_the_end_node():
    book = goal_book(5.0, 0.0, radius=1.0)
    through = [(0.0, 0.0), (5.0, 0.0), (10.0, 0.0)]
    cost, _ = chain_costs(through, book)
    assert cost[1] == pytest.approx(5.0 - P["go_to_amplitude"])
    assert cost[2] == pytest.approx(10.0 - P["go_to_amplitude"] / (1 + 4.0 / P["go_to_r0"]))  # 4 m past the place


def test_attractive_cumulative_densities_are_clamped_to_keep_edges_non_negative():
    book = SourceBook()
    book.put(Source("lure", make_model("uniform"), "attractive", "both", "cumulative", 5.0, circle(0, 0, 100)))
    cost, values = chain_costs([(0, 0), (1, 0), (2, 0)], book)
    assert values.factor[1] == P["min_edge_factor"] and np.all(np.diff(cost) > 0)


# ----- S-RRT* ------------------------------------------------------------------------------------------

def random_fields(grid, rng, n_cons):
    density = rng.uniform(-1.5, 3.0, size=grid.shape).astype(np.float32)
    layers = rng.uniform(0.0, 4.0, size=(max(n_cons, 1),) + grid.shape).astype(np.float32) * (n_cons > 0)
    signs = rng.choice([-1.0, 1.0], size=layers.shape[0]) * (n_cons > 0)
    return GenFields(density=density, consumables=layers, signs=signs, sources=[])


def check_tree_structure(tree):
    n = tree.n
    children = {i: [] for i in range(n)}
    for i in range(n):
        if tree.parent[i] >= 0:
            children[int(tree.parent[i])].append(i)
    for i in range(n):
        listed, c = [], tree.first_child[i]
        while c >= 0:
            listed.append(int(c))
            c = tree.next_sib[c]
        assert sorted(listed) == sorted(children[i]), f"children list of node {i} is stale"


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10**6), n_cons=st.integers(0, 3), nodes=st.integers(20, 400), two_trees=st.booleans())
def test_every_stored_cost_equals_the_cost_recomputed_from_its_path(seed, n_cons, nodes, two_trees):
    grid = open_grid(12.0, 8.0, res=0.2, walls=[(5.0, 0.0, 6.0, 5.0)])
    rng = np.random.default_rng(seed)
    params = dict(P, steer_step=1.0, neighbour_radius=2.5, sample_chunk=64)
    planner = SRRTStar(grid, params)
    roots = [(1.5, 1.5), (10.5, 1.5)] if two_trees else [(1.5, 1.5)]
    tree = planner.plan(roots, random_fields(grid, rng, n_cons), nodes, seed)
    check_tree_structure(tree)
    np.testing.assert_allclose(tree.cost[: tree.n], recompute_costs_reference(tree), rtol=1e-9, atol=1e-9)


def test_compiled_growth_matches_the_interpreted_kernel():
    grid = open_grid(12.0, 8.0, res=0.2, walls=[(5.0, 0.0, 6.0, 5.0)])
    fields = random_fields(grid, np.random.default_rng(3), 2)
    params = dict(P, steer_step=1.0, neighbour_radius=2.5)
    planner = SRRTStar(grid, params)
    compiled = planner.plan([(1.5, 1.5), (10.5, 1.5)], fields, 150, seed=7)
    interpreted = planner.plan([(1.5, 1.5), (10.5, 1.5)], fields, 150, seed=7, grow=kernels.grow.py_func)
    np.testing.assert_array_equal(compiled.parent[:150], interpreted.parent[:150])
    np.testing.assert_allclose(compiled.cost[:150], interpreted.cost[:150], rtol=1e-12)


@pytest.mark.parametrize("seed, two_trees", [(0, False), (5, True), (11, True)])
def test_a_plan_grown_in_slices_equals_the_plan_grown_at_once(seed, two_trees):
    """Time-sliced planning (the node loop handles messages between slices) does not change the tree."""
    grid = open_grid(12.0, 8.0, res=0.2, walls=[(5.0, 0.0, 6.0, 5.0)])
    fields = random_fields(grid, np.random.default_rng(seed), 2)
    params = dict(P, steer_step=1.0, neighbour_radius=2.5, sample_chunk=16)
    planner = SRRTStar(grid, params)
    roots = [(1.5, 1.5), (10.5, 1.5)] if two_trees else [(1.5, 1.5)]
    whole = planner.plan(roots, fields, 300, seed)
    clock = iter(np.arange(0.0, 1e4, 0.01))  # every reading 10 ms later: a slice of 25 ms holds a few chunks
    timer = lambda: float(next(clock))  # noqa: E731
    growth = planner.begin(roots, fields, 300, seed, timer=timer)
    slices = 0
    while not growth.advance(until=timer() + 0.025):
        slices += 1
    sliced = growth.tree
    assert slices >= 5 and sliced.n == whole.n == 300 and sliced.stopped_by == "nodes"
    np.testing.assert_array_equal(sliced.parent[:300], whole.parent[:300])
    np.testing.assert_array_equal(sliced.xy[:300], whole.xy[:300])
    np.testing.assert_array_equal(sliced.cost[:300], whole.cost[:300])
    check_tree_structure(sliced)
    np.testing.assert_allclose(sliced.cost[:300], recompute_costs_reference(sliced), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("limit", [1, 7, 40, 10000])
def test_decimated_tree_equals_its_definition_bit_for_bit(limit):
    grid = open_grid(12.0, 8.0, res=0.2, walls=[(5.0, 0.0, 6.0, 5.0)])
    tree = SRRTStar(grid, P).plan([(1.5, 1.5), (10.5, 1.5)], random_fields(grid, np.random.default_rng(3), 1), 300,
                                  seed=5)
    xy, parents = tree.decimated(limit)
    # The definition: every kept node's nearest kept ancestor, walked up in plain Python.
    keep = np.zeros(tree.n, dtype=bool)
    keep[::max(1, math.ceil(tree.n / limit))] = True
    keep[: len(tree.roots)] = True
    kept = [int(i) for i in np.flatnonzero(keep)]
    expected = []
    for node in kept:
        p = int(tree.parent[node])
        while p >= 0 and not keep[p]:
            p = int(tree.parent[p])
        expected.append(kept.index(p) if p >= 0 else -1)
    assert parents.dtype == np.int32 and parents.tolist() == expected
    np.testing.assert_array_equal(xy, tree.xy[kept].astype(np.float32))


def test_two_trees_merge_into_the_robots_tree_with_a_valid_path():
    grid = load_map("plaza")
    planner = SRRTStar(grid, P)
    start, goal = (1.5, 1.5), (21.0, 16.0)
    result = plan_and_select(planner, goal_book(*goal), [start, goal], start, 0.0, nodes=2000, seed=1)
    tree = result.tree
    assert tree.merges >= 1 and not tree.label_alive[1] and np.all(tree.label[: tree.n] == 0)
    path = result.selection.path
    assert np.allclose(path[0], start) and np.allclose(path[-1], goal)
    assert planner.path_clearance_ok(path) and grid.line_of_sight_many(path[:-1], path[1:]).all()
    np.testing.assert_allclose(tree.cost[: tree.n], recompute_costs_reference(tree), atol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_no_edge_of_the_tree_violates_clearance(seed):
    grid = load_map("plaza")
    planner = SRRTStar(grid, P)
    rng = np.random.default_rng(seed)
    start = grid.pixel_center(*np.argwhere(planner.clear >= planner.r_safe)[rng.integers(0, len(planner.sample_pool))])
    tree = planner.plan([start], bake(SourceBook(), grid, 0.0), 1500, seed)
    tolerance = grid.resolution  # the raster is per pixel: a point inside a pixel is off by at most its size
    for node in range(1, tree.n):
        seg = densified(np.array([tree.xy[tree.parent[node]], tree.xy[node]]))
        assert grid.clearance_at(seg).min() >= planner.r_safe - tolerance, f"edge to node {node}"


def test_length_only_path_approaches_the_any_angle_shortest_path():
    grid = load_map("plaza")
    planner = SRRTStar(grid, P)
    start, goal = (1.5, 1.5), (21.0, 16.0)
    reference = GridReference(grid, planner.r_safe).shortened_length(start, goal)
    result = plan_and_select(planner, goal_book(*goal), [start, goal], start, 0.0, nodes=5000, seed=0)
    assert np.allclose(result.selection.path[-1], goal)
    assert result.selection.length_m <= 1.10 * reference, (result.selection.length_m, reference)
    assert result.selection.length_m >= 0.97 * reference  # a "shorter" path would cut through clearance


@pytest.mark.parametrize("amplitude, skirted", [(5.0, True), (0.02, False)])
def test_avoid_zone_is_skirted_when_the_detour_is_cheaper_and_crossed_when_not(amplitude, skirted):
    grid = open_grid(20.0, 12.0)
    planner = SRRTStar(grid, P)
    start, goal, centre, radius = (2.0, 6.0), (18.0, 6.0), np.array([10.0, 6.0]), 2.5
    book = goal_book(*goal)
    book.put(social.instruction_source(instruction("avoid", *centre, radius), dict(P, avoid_amplitude=amplitude)))
    for seed in (2, 3, 4):
        path = plan_and_select(planner, book, [start, goal], start, 0.0, nodes=3000, seed=seed).selection.path
        nearest = np.linalg.norm(densified(path) - centre, axis=1).min()
        if skirted:
            # An edge is charged by its child node's density (DESIGN.md §2.2): the path's nodes stay
            # out of the zone, and an edge between two of them may clip its rim by at most the
            # sagitta of that edge (edges are up to neighbour_radius long).
            assert np.linalg.norm(path - centre, axis=1).min() >= radius - grid.resolution
            for a, b in zip(path[:-1], path[1:]):
                closest = np.linalg.norm(densified(np.array([a, b])) - centre, axis=1).min()
                half = np.linalg.norm(b - a) / 2
                assert closest >= math.sqrt(max(radius**2 - half**2, 0.0)) - grid.resolution, (seed, a, b)
            assert nearest >= radius - 1.0, nearest  # the longest edge's sagitta on this circle
        else:
            assert nearest <= 1.0, nearest


def test_pass_through_pulls_the_path_through_its_place():
    grid = open_grid(20.0, 12.0)
    planner = SRRTStar(grid, P)
    start, goal, place = (2.0, 6.0), (18.0, 6.0), (10.0, 10.0)
    book = goal_book(*goal)
    book.put(social.instruction_source(instruction("pass_through", *place, 1.0), P))
    path = plan_and_select(planner, book, [start, goal], start, 0.0, nodes=3000, seed=4).selection.path
    assert np.linalg.norm(densified(path) - place, axis=1).min() <= 1.0


def test_selection_skips_nodes_near_the_robot_and_keeps_its_target_within_the_hysteresis():
    grid = open_grid(20.0, 12.0)
    planner = SRRTStar(grid, P)
    start = (10.0, 6.0)
    book = SourceBook()
    field = np.zeros((24, 40))
    field[12, 38] = 0.69  # two rewarding cells at either end, the east one slightly better
    field[12, 2] = 0.66
    book.put(social.reward_source(field, (0.25, 0.25), 0.5, P))
    res1 = plan_and_select(planner, book, [start], start, 0.0, nodes=2000, seed=5)
    end = res1.selection.path[-1]
    assert np.linalg.norm(end - start) >= P["selection_min_distance"] and end[0] > 15
    # With the west cell as the current target, the east one is not 10 % better: keep the west.
    res2 = plan_and_select(planner, book, [start], start, 0.0, nodes=2000, seed=6, previous_target=(1.25, 6.25))
    assert res2.selection.kept_previous and res2.selection.path[-1][0] < 5


def test_time_budget_stops_growth_only_with_a_timer():
    grid = load_map("plaza")
    planner = SRRTStar(grid, P)
    ticks = iter(np.arange(0.0, 100.0, 0.01))
    tree = planner.plan([(1.5, 1.5)], bake(SourceBook(), grid, 0.0), 100000, 0, time_budget=0.05, timer=lambda: next(ticks))
    assert tree.stopped_by == "time" and tree.n < 100000
    tree = planner.plan([(1.5, 1.5)], bake(SourceBook(), grid, 0.0), 500, 0, time_budget=1e-9)
    assert tree.stopped_by == "nodes" and tree.n == 500


# ----- srs plan --------------------------------------------------------------------------------------------

def run_srs(*args):
    return subprocess.run([*SRS, *args], cwd=REPO, capture_output=True, text=True, timeout=120)


def test_srs_plan_writes_plan_json_with_a_goal(tmp_path):
    out = tmp_path / "plan.json"
    proc = run_srs("plan", "plaza", "--start", "1.5,1.5,0", "--goal", "21,16", "--nodes", "1500", "--seed", "3",
                   "--avoid", "12,6,1.5", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    plan = json.loads(out.read_text())
    path = np.array(plan["path"])
    assert np.allclose(path[0], (1.5, 1.5)) and np.allclose(path[-1], (21.0, 16.0))
    assert plan["nodes"] == 1500 and 0 < plan["time_s"] < 5.0
    assert plan["length_m"] == pytest.approx(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    assert {s["sid"].split("-")[0] for s in plan["sources"]} == {"obstacles", "go_to", "avoid"}


def test_srs_plan_follows_the_reward_in_fields_npz(tmp_path):
    grid = load_map("plaza")
    cell = 0.5
    ny, nx = int(grid.height_m / cell), int(grid.width_m / cell)
    reward = np.zeros((ny, nx), dtype=np.float32)
    reward[3, 24] = math.log(2)  # one rewarding cell, centre (12.25, 1.75): worth 35 m, 11 m away
    npz = tmp_path / "fields.npz"
    np.savez(npz, O=reward, I=reward, S=reward, R=reward, origin=np.array([cell / 2, cell / 2]), cell=np.array(cell))
    out = tmp_path / "plan.json"
    proc = run_srs("plan", "plaza", "--start", "C", "--fields", str(npz), "--nodes", "3000", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    end = np.array(json.loads(out.read_text())["path"][-1])
    assert np.linalg.norm(end - (12.25, 1.75)) <= 0.75


def test_srs_plan_rejects_a_start_inside_an_obstacle():
    proc = run_srs("plan", "plaza", "--start", "5,5", "--goal", "21,16")
    assert proc.returncode == 2 and "not in free space" in proc.stderr


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10**6), count=st.integers(1, 300), bin_size=st.floats(0.3, 6.0))
def test_binned_nearest_and_neighbours_match_a_brute_force_search(seed, count, bin_size):
    rng = np.random.default_rng(seed)
    xy = rng.uniform([0.0, 0.0], [20.0, 12.0], size=(count, 2))
    labels = rng.integers(0, 2, size=count)
    nbx, nby = math.ceil(20.0 / bin_size), math.ceil(12.0 / bin_size)
    bin_head = np.full((2, nby, nbx), -1, dtype=np.int64)
    node_next = np.full(count, -1, dtype=np.int64)
    for i in range(count):
        kernels.bin_insert(bin_head, node_next, labels[i], i, xy[i, 0], xy[i, 1], 0.0, 0.0, bin_size)
    box = kernels.bin_boxes(bin_head)
    for qx, qy in rng.uniform([-2.0, -2.0], [22.0, 14.0], size=(10, 2)):
        d2 = ((xy - (qx, qy)) ** 2).sum(axis=1)
        for lab in (0, 1):
            best, best_d2 = kernels.nearest_in_tree(bin_head, node_next, xy, lab, qx, qy, 0.0, 0.0, bin_size, box)
            mine = d2[labels == lab]
            if mine.size == 0:
                assert best == -1
            else:
                assert best_d2 == pytest.approx(mine.min()) and labels[best] == lab
    kernels.bin_splice(bin_head, node_next, 1, 0)
    listed = []
    for head in bin_head[0].ravel():
        while head >= 0:
            listed.append(int(head))
            head = node_next[head]
    assert sorted(listed) == list(range(count)) and np.all(bin_head[1] == -1)


def _nearest_by_whole_rings(bin_head, node_next, xy, lab, qx, qy, bin_size):
    """The definition of the binned nearest: every bin of every ring, rows up then columns right, first best kept."""
    nby, nbx = bin_head.shape[1:]
    cx = min(max(math.floor(qx / bin_size), 0), nbx - 1)
    cy = min(max(math.floor(qy / bin_size), 0), nby - 1)
    best, best_d2 = -1, math.inf
    for ring in range(max(nbx, nby) + 1):
        for iy in range(cy - ring, cy + ring + 1):
            columns = range(cx - ring, cx + ring + 1) if iy in (cy - ring, cy + ring) else sorted({cx - ring, cx + ring})
            for ix in columns:
                if 0 <= iy < nby and 0 <= ix < nbx:
                    node = bin_head[lab, iy, ix]
                    while node >= 0:
                        d2 = (xy[node, 0] - qx) ** 2 + (xy[node, 1] - qy) ** 2
                        if d2 < best_d2:
                            best, best_d2 = int(node), d2
                        node = node_next[node]
        if best >= 0 and best_d2 <= (ring * bin_size) ** 2:
            break
    return best, best_d2


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10**6), count=st.integers(0, 200), bin_size=st.sampled_from([0.5, 1.0, 2.0]))
def test_nearest_in_its_box_equals_the_whole_ring_search_bit_for_bit(seed, count, bin_size):
    rng = np.random.default_rng(seed)
    # Points on a lattice, some in a cluster: equal distances (ties) are common, as in a young tree.
    xy = np.round(np.concatenate([rng.uniform([0.0, 0.0], [40.0, 30.0], size=(count // 4, 2)),
                                  rng.uniform([5.0, 5.0], [9.0, 8.0], size=(count - count // 4, 2))]) * 2) / 2
    labels = rng.integers(0, 3, size=count)
    bin_head = np.full((3, math.ceil(30.0 / bin_size), math.ceil(40.0 / bin_size)), -1, dtype=np.int64)
    node_next = np.full(count, -1, dtype=np.int64)
    for i in range(count):
        kernels.bin_insert(bin_head, node_next, labels[i], i, xy[i, 0], xy[i, 1], 0.0, 0.0, bin_size)
    box = kernels.bin_boxes(bin_head)
    for qx, qy in np.round(rng.uniform([-5.0, -5.0], [45.0, 35.0], size=(20, 2)) * 2) / 2:
        for lab in range(3):
            got = kernels.nearest_in_tree(bin_head, node_next, xy, lab, qx, qy, 0.0, 0.0, bin_size, box)
            assert (int(got[0]), got[1]) == _nearest_by_whole_rings(bin_head, node_next, xy, lab, qx, qy, bin_size)


def test_segment_check_agrees_with_dense_sampling_of_the_clearance():
    grid = load_map("plaza")
    clear = grid.clearance.astype(np.float32)
    rng = np.random.default_rng(11)
    limit = 0.55
    disagreements = 0
    for a, b in rng.uniform([0.0, 0.0], [30.0, 24.0], size=(400, 2, 2)):
        fast = kernels.segment_free(clear, 0.0, 0.0, grid.resolution, *a, *b, limit)
        dense = bool(grid.clearance_at(densified(np.array([a, b]), step=0.01)).min() >= limit)
        if fast and not dense:
            # Sphere tracing may step over a sliver of pixels below the limit, never deeper than a pixel.
            assert grid.clearance_at(densified(np.array([a, b]), step=0.01)).min() >= limit - grid.resolution
        disagreements += fast != dense
    assert disagreements <= 2  # of 400 (0 measured): only grazing segments could


def test_plans_across_the_real_brl_map():
    from tests.shared_data import shared_path

    grid = load_map(shared_path("maps/brl_upc_campus_nord/brl_upc_campus_nord.yaml"))
    planner = SRRTStar(grid, P)
    open_space = np.argwhere(grid.largest_free_region() & (grid.clearance >= 1.0))
    start = grid.pixel_center(*open_space[len(open_space) // 10])
    goal = grid.pixel_center(*open_space[-len(open_space) // 10])
    book = goal_book(*goal)
    book.put(social.obstacle_source(grid, P))
    result = plan_and_select(planner, book, [start, goal], start, 0.0, nodes=5000, seed=0)
    path = result.selection.path
    assert result.tree.merges >= 1 and np.allclose(path[-1], goal)
    assert planner.path_clearance_ok(path) and grid.line_of_sight_many(path[:-1], path[1:]).all()
    assert np.linalg.norm(goal - start) <= result.selection.length_m <= 1.5 * np.linalg.norm(goal - start)
