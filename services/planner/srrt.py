"""S-RRT* (DESIGN.md §2.3): RRT* over the sum of the social reward sources, with several trees.

    T ← get_tree_origins(S); initialise
    while n < nodes and t < time: expand_rrt(S_gen)
    eval_rrt(S_sel)

Our reading (docs/planner.md): one tree is rooted at the robot, one more at every source with a
place the robot should reach (a go-to); a sample is offered to every live tree (each steers
towards it from its nearest node), and when a new node reaches a node of another tree the two
merge (the robot's tree absorbs the other, re-rooted at the meeting node). Growth stops when
either budget is spent; without a wall clock (lockstep runs) only the node budget counts.
``select`` is eval_rrt: the node of the robot's tree minimising C_sel, and the path to it::

    from services.planner.costs import bake, selection_values
    from services.planner.srrt import SRRTStar
    planner = SRRTStar(grid, cfg["planner"])
    tree = planner.plan([(x, y)], bake(book, grid, now), nodes=2000, seed=0)
    choice = planner.select(tree, selection_values(book, tree.points, now, 0.05), robot_xy=(x, y))
    choice.path            # [[x, y], ...] from the robot to the chosen end node

The hot loop is `services.planner.kernels.grow` (numba); this module draws the samples, owns
the arrays and does the selection. Samples lie where the robot fits (pixels with clearance >=
robot radius + margin): with go-to roots, first the waypoints of the route to each (so the robot's
tree follows it through doors and corridors), then ``guide_fraction`` of them near the routes and
the rest uniform (`services.planner.guide`); without, all uniform.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from common.world.maps import OccupancyGrid
from services.planner import kernels
from services.planner.costs import GenFields, SelectionValues
from services.planner.guide import RouteGuide

# The least jitter of a guided sample [m]: the route's cells are coarse, a door's opening is not.
GUIDE_MIN_SPREAD = 0.1
# Waypoints along a route are this fraction of a steer step apart (so each is reached in one step).
WAYPOINT_STEP = 0.95
# A slice offers the samples of a chunk this many at a time, checking its end between (a chunk of
# 256 takes up to ~10 ms on the campus at 5,000 nodes; 32 about 1 ms). The kernel keeps no state
# between calls, so the tree is the same.
SLICE_PIECE = 32

# Laser obstacles lower the clearance raster exactly this far around them (and cap it there elsewhere).
OBSTACLE_REACH_M = 2.0


@dataclass
class Tree:
    """The S-RRT* forest in flat arrays (capacity ``len(xy)``, ``n`` nodes used); node i < len(roots) is root i."""

    xy: np.ndarray
    parent: np.ndarray
    label: np.ndarray
    limit: np.ndarray
    factor: np.ndarray
    cval: np.ndarray
    csign: np.ndarray
    cm: np.ndarray
    cbest: np.ndarray
    cost: np.ndarray
    first_child: np.ndarray
    next_sib: np.ndarray
    prev_sib: np.ndarray
    label_alive: np.ndarray
    bin_head: np.ndarray  # [labels, bins y, bins x]: first node of each tree in each spatial bin
    node_next: np.ndarray  # next node in the same bin list
    n: int
    roots: np.ndarray
    samples_used: int = 0
    merges: int = 0
    grow_time_s: float = 0.0
    stopped_by: str = "nodes"  # which budget ended growth: "nodes", "time" or "samples"

    @property
    def points(self) -> np.ndarray:
        return self.xy[: self.n]

    def path_to(self, node: int) -> np.ndarray:
        """Points from the node's root to the node."""
        chain = []
        while node >= 0:
            chain.append(node)
            node = int(self.parent[node])
        return self.xy[chain[::-1]].copy()

    def decimated(self, limit: int) -> tuple[np.ndarray, np.ndarray]:
        """At most ``limit`` nodes for viewing, closed under parents (every kept node's parent is kept)."""
        keep = np.zeros(self.n, dtype=bool)
        stride = max(1, math.ceil(self.n / max(limit, 1)))
        keep[::stride] = True
        keep[: len(self.roots)] = True
        parent = self.parent[: self.n]
        # Walk kept nodes up to their nearest kept ancestor so edges stay meaningful.
        index = np.full(self.n, -1, dtype=np.int64)
        kept = np.flatnonzero(keep)
        index[kept] = np.arange(kept.size)
        parents = np.empty(kept.size, dtype=np.int32)
        kernels.kept_parents(parent, keep, index, kept, parents)
        return self.xy[kept].astype(np.float32), parents


@dataclass
class Selection:
    node: int
    cost: float
    path: np.ndarray
    length_m: float
    kept_previous: bool = False
    costs: np.ndarray = field(default=None, repr=False)  # C_sel of every node (inf where not selectable)


def _empty_tree(capacity: int, n_cons: int, n_roots: int, bins: tuple[int, int]) -> Tree:
    return Tree(
        xy=np.zeros((capacity, 2)), parent=np.full(capacity, -1, dtype=np.int64), label=np.zeros(capacity, dtype=np.int64),
        limit=np.zeros(capacity), factor=np.ones(capacity), cval=np.zeros((capacity, n_cons)), csign=np.zeros(n_cons),
        cm=np.zeros(capacity), cbest=np.zeros((capacity, n_cons)), cost=np.zeros(capacity),
        first_child=np.full(capacity, -1, dtype=np.int64), next_sib=np.full(capacity, -1, dtype=np.int64),
        prev_sib=np.full(capacity, -1, dtype=np.int64), label_alive=np.ones(n_roots, dtype=np.bool_),
        bin_head=np.full((n_roots,) + bins, -1, dtype=np.int64), node_next=np.full(capacity, -1, dtype=np.int64), n=0,
        roots=np.arange(n_roots, dtype=np.int64))


class Growth:
    """A plan in progress: the forest and everything its growth needs to resume (`SRRTStar.begin`).

    ``advance`` grows ``sample_chunk`` samples at a time until the node budget, the samples or the
    time budget is spent (checked between chunks, as without slices), or — when given — until the
    timer reaches ``until`` (a slice: the node loop handles messages between slices; checked every
    `SLICE_PIECE` samples). The chunks and their samples do not depend on the slices, so a tree
    grown in slices equals the tree grown at once (node budget).
    """

    def __init__(self, planner: "SRRTStar", tree: Tree, fields: GenFields, rng: np.random.Generator, capacity: int, grow,
                 timer: Callable[[], float] | None, time_budget: float | None):
        self.planner, self.tree, self.fields, self.rng = planner, tree, fields, rng
        self.capacity, self.grow, self.timer, self.time_budget = capacity, grow, timer, time_budget
        self.routes: list[np.ndarray] = []
        self.pending: list[np.ndarray] = []
        self.queue = np.zeros((0, 2))  # the current chunk's samples not offered yet
        self.spent = 0.0  # wall time spent growing so far (0 without a timer)
        self.done = False
        # Give up when samples stop producing nodes (e.g. a robot boxed in by obstacles).
        self.max_samples = 50 * capacity + 10000
        self.scratch = (np.zeros(capacity, dtype=np.int64), np.zeros(capacity), np.zeros(capacity),
                        np.zeros(capacity, dtype=np.int64), np.zeros(capacity, dtype=np.int64),
                        np.zeros(capacity, dtype=np.int64), np.zeros(capacity), np.zeros(capacity, dtype=np.int64),
                        np.full(capacity, -1, dtype=np.int64))
        tree.stopped_by = "nodes"

    def advance(self, until: float | None = None) -> bool:
        """Grow until done, or until the timer reaches ``until``; True once the tree is done."""
        tree, planner, timer = self.tree, self.planner, self.timer
        p = planner.p
        ox, oy = planner.grid.origin
        res = planner.grid.resolution
        start = timer() if timer is not None else 0.0
        scratch_idx, scratch_d, scratch_c, scratch_ok, scratch_order, other_idx, other_d, stack, mark = self.scratch
        while not self.done:
            if tree.n >= self.capacity:
                self.done = True
                break
            if timer is not None and until is not None and timer() >= until:
                break
            if len(self.queue) == 0:
                if timer is not None and self.time_budget is not None and self.spent + timer() - start >= self.time_budget:
                    tree.stopped_by, self.done = "time", True
                    break
                if tree.samples_used >= self.max_samples or planner.sample_pool.size == 0:
                    tree.stopped_by, self.done = "samples", True
                    break
                self.queue = planner.sample(self.rng, int(p["sample_chunk"]), self.routes)
                if self.pending:
                    self.queue = np.concatenate(self.pending + [self.queue])
                    self.pending = []
            samples = self.queue if until is None else self.queue[:SLICE_PIECE]
            self.queue = self.queue[len(samples):]
            n, used, merges = self.grow(
                tree.xy, tree.parent, tree.label, tree.limit, tree.factor, tree.cval, tree.csign, tree.cm, tree.cbest,
                tree.cost, tree.first_child, tree.next_sib, tree.prev_sib, tree.label_alive, samples, tree.n, self.capacity,
                planner.clear, self.fields.density, self.fields.consumables, ox, oy, res, planner.r_safe, float(p["steer_step"]),
                float(p["neighbour_radius"]), planner.gamma, int(p["max_neighbours"]), float(p["min_edge_factor"]),
                scratch_idx, scratch_d, scratch_c, scratch_ok, scratch_order, other_idx, other_d, stack, mark, tree.bin_head,
                tree.node_next, ox, oy, planner.bin_size)
            tree.n = int(n)
            tree.samples_used += int(used)
            tree.merges += int(merges)
        if timer is not None:
            self.spent += timer() - start
            tree.grow_time_s = self.spent
        return self.done


class SRRTStar:
    """The planner over one map; ``plan`` grows trees, ``select`` picks the path (see the module docstring)."""

    def __init__(self, grid: OccupancyGrid, params: dict):
        self.grid = grid
        self.p = params
        self.r_safe = float(params["robot_radius"] + params["clearance_margin"])
        self.map_clear = np.ascontiguousarray(grid.clearance, dtype=np.float32)
        self.clear = self.map_clear  # the map's clearance, lowered around laser obstacles by set_obstacles
        pool = np.flatnonzero(self.clear.ravel() >= self.r_safe)
        self.sample_pool = pool
        free_area = max(pool.size * grid.resolution**2, 1.0)
        # Karaman & Frazzoli's gamma*_RRT* for d = 2, scaled like OMPL's rewire factor.
        self.gamma = params["rewire_factor"] * 2.0 * math.sqrt(1.5 * free_area / math.pi)
        # Spatial bins for neighbour queries: half the largest radius keeps a query to ~5 x 5 bins.
        self.bin_size = max(0.5 * float(params["neighbour_radius"]), grid.resolution)
        self.bins = (max(1, math.ceil(grid.height_m / self.bin_size)), max(1, math.ceil(grid.width_m / self.bin_size)))
        self.guide: RouteGuide | None = None  # built at the first plan with a go-to root

    def routes(self, roots: np.ndarray) -> list[np.ndarray]:
        """The guide's routes from the robot (roots[0]) to every other root (guide.py); none if disabled."""
        if self.p["guide_fraction"] <= 0.0 or len(roots) < 2:
            return []
        if self.guide is None:
            self.guide = RouteGuide(self.grid, self.r_safe, float(self.p["guide_cell"]))
        routes = [self.guide.route(roots[0], root) for root in roots[1:]]
        return [route for route in routes if route is not None and len(route) > 1]

    def set_obstacles(self, points: np.ndarray) -> None:
        """Plan around these obstacle points too (map frame; empty: the map alone).

        Edges are checked by sphere tracing, which needs a raster that never exceeds the true
        distance to an obstacle: the distances are exact within `OBSTACLE_REACH_M` of each point,
        and every pixel is capped at that reach (no point is nearer than it outside the windows).
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if len(points) == 0:
            self.clear = self.map_clear
            return
        clear = np.minimum(self.map_clear, np.float32(OBSTACLE_REACH_M))
        iy, ix = self.grid.world_to_pixel(points)
        inside = (iy >= 0) & (iy < self.grid.shape[0]) & (ix >= 0) & (ix < self.grid.shape[1])
        kernels.stamp_obstacles(clear, iy[inside], ix[inside], OBSTACLE_REACH_M / self.grid.resolution,
                                self.grid.resolution)
        self.clear = clear

    def _uniform(self, rng: np.random.Generator, count: int) -> np.ndarray:
        idx = self.sample_pool[rng.integers(0, self.sample_pool.size, count)]
        iy, ix = np.divmod(idx, self.grid.shape[1])
        jitter = rng.random((count, 2))
        ox, oy = self.grid.origin
        res = self.grid.resolution
        return np.stack([ox + (ix + jitter[:, 0]) * res, oy + (iy + jitter[:, 1]) * res], axis=1)

    def sample(self, rng: np.random.Generator, count: int, routes=()) -> np.ndarray:
        """Points where the robot fits: ``guide_fraction`` of them near the routes, the rest uniform.

        A guided point is a random point of a route jittered by the route's clearance there (beyond
        the robot's), between GUIDE_MIN_SPREAD and ``guide_spread``; where the robot does not fit,
        a uniform point takes its place.
        """
        if self.sample_pool.size == 0:
            return np.zeros((0, 2))
        out = self._uniform(rng, count)
        guided = int(round(count * float(self.p["guide_fraction"]))) if len(routes) else 0
        if guided == 0:
            return out
        which = rng.integers(0, len(routes), guided)
        picks = np.empty((guided, 2))
        for r, route in enumerate(routes):
            mine = which == r
            picks[mine] = route[rng.integers(0, len(route), int(mine.sum()))]
        # Narrow where the route is narrow: a door's samples stay on its axis, a room's spread out.
        spread = np.clip(self.grid.clearance_at(picks) - self.r_safe, GUIDE_MIN_SPREAD, float(self.p["guide_spread"]))
        picks += rng.normal(0.0, 1.0, picks.shape) * spread[:, None]
        fits = self.grid.clearance_at(picks) >= self.r_safe
        slots = rng.permutation(count)[:guided]
        out[slots[fits]] = picks[fits]
        return out

    def plan(self, roots, fields: GenFields, nodes: int, seed: int, *, time_budget: float | None = None,
             timer: Callable[[], float] | None = None, grow=kernels.grow) -> Tree:
        """Grow the forest from ``roots`` (robot first) until ``nodes`` nodes or the time budget.

        ``timer`` (seconds, e.g. time.perf_counter) enables the time budget; a core passes none in
        lockstep runs so that only the node budget counts. ``grow`` may be the interpreted kernel
        (``kernels.grow.py_func``) for the tests. The same as `begin` and `Growth.advance` to the end.
        """
        growth = self.begin(roots, fields, nodes, seed, time_budget=time_budget, timer=timer, grow=grow)
        growth.advance()
        return growth.tree

    def begin(self, roots, fields: GenFields, nodes: int, seed: int, *, time_budget: float | None = None,
              timer: Callable[[], float] | None = None, grow=kernels.grow) -> Growth:
        """Set the forest up at ``roots`` for `Growth.advance` (a plan that grows in slices)."""
        roots = np.asarray(roots, dtype=np.float64).reshape(-1, 2)
        n_roots = len(roots)
        capacity = max(int(nodes), n_roots)
        tree = _empty_tree(capacity, fields.consumables.shape[0], n_roots, self.bins)
        ox, oy = self.grid.origin
        res = self.grid.resolution
        tree.csign[:] = fields.signs
        for r, (x, y) in enumerate(roots):
            tree.xy[r] = (x, y)
            tree.label[r] = r
            # A root may sit closer to an obstacle than the limit (the robot is where it is):
            # edges leaving it only need the clearance it already has.
            tree.limit[r] = min(self.r_safe, 0.999 * kernels.raster_at(self.clear, ox, oy, res, x, y))
            tree.factor[r] = 1.0
            for k in range(fields.consumables.shape[0]):
                tree.cval[r, k] = kernels.raster_at(fields.consumables[k], ox, oy, res, x, y)
            tree.cbest[r] = tree.cval[r]
            tree.cost[r] = float(np.sum(tree.csign * tree.cbest[r]))
            kernels.bin_insert(tree.bin_head, tree.node_next, r, r, x, y, ox, oy, self.bin_size)
        tree.n = n_roots
        growth = Growth(self, tree, fields, np.random.default_rng(seed), capacity, grow, timer, time_budget)
        start = timer() if timer is not None else 0.0
        growth.routes = self.routes(roots)
        # The routes' waypoints come first: the robot's tree follows them through the doors.
        step = float(self.p["steer_step"])
        growth.pending = [self.guide.waypoints(route, self.clear, self.r_safe, WAYPOINT_STEP * step) for route in growth.routes]
        if timer is not None:
            growth.spent = timer() - start
        return growth

    def selection_costs(self, tree: Tree, values: SelectionValues) -> np.ndarray:
        """C_sel of every node (DESIGN.md §2.2), from the selection sources at the nodes."""
        n = tree.n
        stack = np.zeros(max(n, 1), dtype=np.int64)
        _, cost = kernels.path_costs(tree.xy, tree.parent, tree.first_child, tree.next_sib, tree.roots,
                                     np.ascontiguousarray(values.factor), np.ascontiguousarray(values.consumables),
                                     np.ascontiguousarray(values.signs), n, stack)
        return cost + values.final

    def select(self, tree: Tree, values: SelectionValues, robot_xy, previous_target=None,
               exclude: Callable[[np.ndarray], np.ndarray] | None = None) -> Selection | None:
        """eval_rrt: the node of the robot's tree minimising C_sel, with hysteresis on the target.

        Ends within ``selection_min_distance`` of the robot are skipped, and so are ends with nothing
        to gain: no better than staying put (C_sel of the root) and no more final reward than the
        robot's own place, and ends ``exclude`` (points -> bool) names: targets marked unreachable
        (`services.planner.recovery`). With nothing to gain anywhere there is no plan (None).
        """
        costs = self.selection_costs(tree, values)
        pts = tree.points
        robot = np.asarray(robot_xy, dtype=float)
        selectable = (tree.label[: tree.n] == 0) & np.isfinite(costs)
        selectable &= np.linalg.norm(pts - robot, axis=1) >= self.p["selection_min_distance"]
        # A path is worth driving if its end beats staying (C_sel of the robot's root), or if a
        # final source rewards its end more than where the robot is: far reward that does not pay
        # for the travel is still reward, and standing still would never collect it.
        selectable &= (costs < costs[0]) | (values.final < values.final[0] - 1e-9)
        if exclude is not None:
            selectable &= ~exclude(pts)
        if not selectable.any():
            return None
        masked = np.where(selectable, costs, np.inf)
        best = int(np.argmin(masked))
        kept = False
        if previous_target is not None:
            # The current target is a neighbourhood of the previous end: its cheapest node stands for it
            # (the nearest one could lie just outside a go-to's place the previous end was inside).
            d = np.linalg.norm(pts - np.asarray(previous_target, dtype=float), axis=1)
            around = np.where(d <= self.p["target_keep_radius"], masked, np.inf)
            near = int(np.argmin(around))
            if np.isfinite(around[near]):
                keep_cost = masked[near]
                if masked[best] > keep_cost - self.p["selection_hysteresis"] * abs(keep_cost):
                    best, kept = near, True
        path = tree.path_to(best)
        length = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
        return Selection(node=best, cost=float(masked[best]), path=path, length_m=length, kept_previous=kept, costs=masked)

    def path_clearance_ok(self, path: np.ndarray) -> bool:
        """Every segment of the path keeps the clearance limit (edges at a root use the root's own)."""
        ox, oy = self.grid.origin
        res = self.grid.resolution
        for k in range(len(path) - 1):
            (ax, ay), (bx, by) = path[k], path[k + 1]
            limit = self.r_safe if k > 0 else min(self.r_safe, 0.999 * kernels.raster_at(self.clear, ox, oy, res, ax, ay))
            if not kernels.segment_free(self.clear, ox, oy, res, ax, ay, bx, by, limit):
                return False
        return True


def recompute_costs_reference(tree: Tree) -> np.ndarray:
    """Every node's C_gen recomputed from its path alone (walks to the root; independent of the kernels)."""
    out = np.empty(tree.n)
    for node in range(tree.n):
        chain = []
        i = node
        while i >= 0:
            chain.append(i)
            i = int(tree.parent[i])
            if len(chain) > tree.n:
                raise AssertionError(f"cycle through node {node}")
        chain.reverse()
        pts = tree.xy[chain]
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        cumulative = float(np.sum(tree.factor[chain[1:]] * seg))
        best = tree.cval[chain].max(axis=0)
        out[node] = cumulative + float(np.sum(tree.csign * best))
    return out


@dataclass
class PlanResult:
    tree: Tree
    selection: Selection | None
    gen_sources: list[str]
    sel_sources: list[str]
    time_s: float  # wall time of baking, growth and selection (0 without a timer)


class PlanJob:
    """One S-RRT* cycle on the current sources that can run in slices: bake the generation fields, grow, select.

    The first ``step`` bakes the fields and sets the forest up (the guide's routes); each further
    ``step(until)`` grows until the tree is done or the timer reaches ``until`` (never stops early
    without a timer); ``result()`` selects once it is done. ``time_s`` counts only the time spent
    in the job, not the time between slices.
    """

    def __init__(self, planner: SRRTStar, book, roots, robot_xy, now: float, *, nodes: int, seed: int,
                 previous_target=None, timer: Callable[[], float] | None = None, time_budget: float | None = None,
                 exclude: Callable[[np.ndarray], np.ndarray] | None = None):
        self.planner, self.book, self.robot_xy, self.now = planner, book, robot_xy, now
        self.previous_target, self.timer, self.exclude = previous_target, timer, exclude
        self.roots, self.nodes, self.seed, self.time_budget = roots, nodes, seed, time_budget
        self.fields: GenFields | None = None
        self.growth: Growth | None = None
        self.time_s = 0.0

    @property
    def done(self) -> bool:
        return self.growth is not None and self.growth.done

    def step(self, until: float | None = None) -> bool:
        """Bake and set up (the first slice), or grow (a slice, with ``until``); True once the tree is done."""
        from services.planner.costs import bake

        start = self.timer() if self.timer is not None else 0.0
        if self.growth is None:
            self.fields = bake(self.book, self.planner.grid, self.now)
            self.growth = self.planner.begin(self.roots, self.fields, self.nodes, self.seed, time_budget=self.time_budget,
                                             timer=self.timer)
            if until is None:
                self.growth.advance()
        else:
            self.growth.advance(until if self.timer is not None else None)
        if self.timer is not None:
            self.time_s += self.timer() - start
        return self.done

    def result(self) -> PlanResult:
        """Select on the grown tree (grows the rest first if needed)."""
        from services.planner.costs import selection_values

        while not self.done:
            self.step()
        start = self.timer() if self.timer is not None else 0.0
        tree = self.growth.tree
        values = selection_values(self.book, tree.points, self.now, self.planner.p["min_edge_factor"])
        selection = self.planner.select(tree, values, self.robot_xy, self.previous_target, self.exclude)
        if self.timer is not None:
            self.time_s += self.timer() - start
        return PlanResult(tree=tree, selection=selection, gen_sources=self.fields.sources, sel_sources=values.sources,
                          time_s=self.time_s)


def plan_and_select(planner: SRRTStar, book, roots, robot_xy, now: float, *, nodes: int, seed: int,
                    previous_target=None, timer: Callable[[], float] | None = None,
                    time_budget: float | None = None, exclude: Callable[[np.ndarray], np.ndarray] | None = None) -> PlanResult:
    """One S-RRT* cycle on the current sources at once: bake the generation fields, grow, select (`PlanJob`)."""
    return PlanJob(planner, book, roots, robot_xy, now, nodes=nodes, seed=seed, previous_target=previous_target, timer=timer,
                   time_budget=time_budget, exclude=exclude).result()
