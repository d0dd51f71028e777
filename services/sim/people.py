"""People in the simulator: the partner (driven by HumanCommand) and passers-by, with walking legs.

Everybody is a disc of ``person_radius`` that never overlaps a blocked pixel (checked exactly by
`kernels.circle_clear`), the robot or another person (`kernels.move_disc`); the laser sees each
person as two leg circles.

* The **partner** is holonomic: the commanded map-frame velocity (clipped to ``person_max_v``) is
  approached under ``person_max_acc``; against a wall it slides along it, else it stops at contact.
* **Passers-by** walk between random reachable goals: a route on a coarse graph (0.5 m cells with
  room for a body, 8-connected, shortest paths by Dijkstra from the goal) gives waypoints; a
  social-force model (Helbing & Molnár 1995: relaxation to the desired velocity plus exponential
  repulsion from other people, the robot and walls) moves them; the hard disc constraint keeps
  them out of walls whatever the forces say.
* **Gait**: the legs stand ``leg_spacing`` apart across the heading; while walking they swing fore
  and aft in antiphase, the phase advancing with distance walked (half a cycle per
  ``step_length``), the swing amplitude growing with speed — still legs stand side by side.

Usage::

    people = People(grid, clearance_px, cfg["sim"], rng)
    people.add_partner((x, y), heading)
    people.add_walkers(8, robot_xy=(x, y), robot_radius=0.3)
    people.step(dt, partner_velocity=(vx, vy), robot_xy=(x, y), robot_radius=0.3)
    legs = people.legs()        # [2 N, 3]: x, y, r
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from common.world.maps import OccupancyGrid
from services.sim import kernels

ROUTE_CELL = 0.5  # m: coarse enough for a quick Dijkstra on a campus, fine enough for 4 m passages
ROUTE_MARGIN = 0.1  # m of room beyond the body radius for a route cell
WAYPOINT_REACHED = 0.6  # m: switch to the next waypoint this close to the current one
GOAL_REACHED = 0.8  # m
STUCK_AFTER = 8.0  # s without reaching a waypoint: pick another goal
# Social force (Helbing & Molnár 1995; values in the range of Moussaïd et al. 2009).
RELAXATION_TIME = 0.5  # s
PEOPLE_FORCE = 2.0  # m/s²
PEOPLE_RANGE = 0.35  # m
ROBOT_FORCE = 3.0  # m/s²: keep more distance from a machine
WALL_FORCE = 2.0  # m/s²
WALL_RANGE = 0.25  # m
INTERACTION_CUTOFF = 3.0  # m: farther people exert no force worth computing
MAX_SPEED_FACTOR = 1.3  # pushes may exceed the preferred speed by this much
GAIT_FULL_SPEED = 0.6  # m/s: at and above this speed the legs swing at full amplitude
HEADING_MIN_SPEED = 0.05  # m/s: slower than this, the heading is kept


class People:
    """Positions, velocities, headings and gait of every person; index 0 is the partner if present."""

    def __init__(self, grid: OccupancyGrid, clearance_px: np.ndarray, sim: dict[str, Any], rng: np.random.Generator):
        self.grid = grid
        self.res = grid.resolution
        self.origin = np.asarray(grid.origin, dtype=np.float64)
        self.free = np.ascontiguousarray(grid.free)
        self.clearance_px = clearance_px
        self.radius = sim["person_radius"]
        self.max_v = sim["person_max_v"]
        self.max_acc = sim["person_max_acc"]
        self.leg_radius = sim["leg_radius"]
        self.leg_spacing = sim["leg_spacing"]
        self.stride_amplitude = sim["stride_amplitude"]
        self.step_length = sim["step_length"]
        self.walker_speed = sim["walker_speed"]
        self.walker_speed_spread = sim["walker_speed_spread"]
        self.rng = rng
        self.pos = np.zeros((0, 2))
        self.vel = np.zeros((0, 2))
        self.heading = np.zeros(0)
        self.phase = np.zeros(0)
        self.pids: list[str] = []
        self.has_partner = False
        self.partners = 0  # people driven by a command (rows 0..partners-1): the partner, then other participants
        # Walkers (rows 1.. if there is a partner, else 0..): preferred speed, route, progress.
        self.preferred = np.zeros(0)
        self.routes: list[np.ndarray] = []
        self.route_index: list[int] = []
        self.since_progress = np.zeros(0)  # s since each walker last reached a waypoint
        self._graph: RouteGraph | None = None
        self._wall_dir: np.ndarray | None = None

    def share_map_data(self, other: "People") -> None:
        """Reuse another People's map-derived data (route graph, wall directions): same map, no rebuild."""
        self._graph, self._wall_dir = other._graph, other._wall_dir

    def wall_direction(self) -> np.ndarray:
        """Unit vectors away from the nearest wall per pixel (the clearance gradient), [H, W, 2]."""
        if self._wall_dir is None:
            gy, gx = np.gradient(self.grid.clearance.astype(np.float64))
            norm = np.hypot(gx, gy)
            norm[norm == 0] = 1.0
            self._wall_dir = np.stack([gx / norm, gy / norm], axis=-1)
        return self._wall_dir

    # ----- set-up -------------------------------------------------------------------------------
    @property
    def count(self) -> int:
        return len(self.pids)

    @property
    def first_walker(self) -> int:
        return max(self.partners, 1 if self.has_partner else 0)

    def _append(self, pid: str, xy, heading: float) -> None:
        self.pos = np.vstack([self.pos, np.asarray(xy, dtype=np.float64).reshape(1, 2)])
        self.vel = np.vstack([self.vel, np.zeros((1, 2))])
        self.heading = np.append(self.heading, heading)
        self.phase = np.append(self.phase, 0.0)
        self.pids.append(pid)

    def add_partner(self, xy, heading: float, pid: str = "partner") -> None:
        """A person driven by a command: the robot's partner first, then the other participants (before the walkers)."""
        if self.count != self.partners:
            raise ValueError("the partners must be added first")
        self._append(pid, xy, heading)
        self.partners += 1
        self.has_partner = True

    def fits(self, xy, robot_xy=None, robot_radius: float = 0.0) -> bool:
        """A body at xy overlaps no wall, no other person and not the robot."""
        xy = np.asarray(xy, dtype=np.float64)
        if not self._disc_clear(xy):
            return False
        if self.count and np.min(np.hypot(*(self.pos - xy).T)) < 2 * self.radius:
            return False
        return robot_xy is None or math.dist(xy, robot_xy) >= self.radius + robot_radius

    def add_walkers(self, n: int, robot_xy=None, robot_radius: float = 0.0) -> None:
        """Place n passers-by at random reachable places (not on anyone), each with a first goal."""
        if n == 0:
            return
        graph = self.graph()
        nodes = graph.main_nodes
        if nodes.size == 0:
            raise ValueError(f"map {self.grid.name!r}: no room for passers-by")
        for k in range(n):
            for _ in range(1000):
                xy = graph.xy[self.rng.choice(nodes)] + self.rng.uniform(-0.2, 0.2, 2)
                if self.fits(xy, robot_xy, robot_radius):
                    break
            else:
                raise ValueError(f"map {self.grid.name!r}: no free place for passer-by {k}")
            self._append(f"walker{k}", xy, float(self.rng.uniform(-math.pi, math.pi)))
            speed = self.walker_speed + self.walker_speed_spread * self.rng.standard_normal()
            self.preferred = np.append(self.preferred, float(np.clip(speed, 0.3 * self.walker_speed, 1.5 * self.walker_speed)))
            self.routes.append(np.zeros((0, 2)))
            self.route_index.append(0)
            self.since_progress = np.append(self.since_progress, 0.0)
            self._new_goal(len(self.routes) - 1)

    def graph(self) -> "RouteGraph":
        if self._graph is None:
            self._graph = RouteGraph(self.grid, self.radius + ROUTE_MARGIN)
        return self._graph

    def _new_goal(self, w: int) -> None:
        graph = self.graph()
        here = self.pos[self.first_walker + w]
        start = graph.node_at(here)
        for _ in range(20):
            goal = int(self.rng.choice(graph.main_nodes))
            route = graph.route(start, goal) if start >= 0 else np.zeros((0, 2))
            if len(route) >= 2:
                break
        else:
            # Off the route graph (pushed into a corner): head straight for the goal; the stuck
            # timer picks another one if that does not work out.
            route = np.vstack([here, graph.xy[goal]])
        self.routes[w] = route
        self.route_index[w] = 1
        self.since_progress[w] = 0.0

    # ----- motion -------------------------------------------------------------------------------
    def _disc_clear(self, xy) -> bool:
        p = (np.asarray(xy) - self.origin) / self.res
        return bool(kernels.circle_clear(self.free, self.clearance_px, float(p[0]), float(p[1]), self.radius / self.res))

    def _move_people(self, indices: np.ndarray, deltas: np.ndarray, robot_xy, robot_radius: float) -> np.ndarray:
        """Move people ``indices`` by ``deltas`` (m), sliding along walls, never into anyone; True where stuck."""
        res = self.res
        people_px = (self.pos - self.origin) / res
        if robot_xy is None:
            rx, ry, gap = 0.0, 0.0, 0.0
        else:
            rx, ry = (np.asarray(robot_xy) - self.origin) / res
            gap = (self.radius + robot_radius) / res
        blocked = np.zeros(len(indices), dtype=np.bool_)
        kernels.move_people(self.free, self.clearance_px, people_px, indices.astype(np.int64),
                            np.ascontiguousarray(deltas / res), self.radius / res, float(rx), float(ry), gap, blocked)
        # Write back only the movers: the others keep their exact coordinates (no pixel round trip).
        self.pos[indices] = self.origin + people_px[indices] * res
        return blocked

    def step(self, dt: float, partner_velocity=(0.0, 0.0), robot_xy=None, robot_radius: float = 0.0) -> int:
        """Advance everybody by dt; returns how many people were stopped by the robot (contacts)."""
        if not self.count:
            return 0
        old = self.pos.copy()
        contacts = 0
        commands = np.asarray(partner_velocity, dtype=np.float64).reshape(-1, 2)  # one (vx, vy) per partner
        for i in range(self.first_walker):
            command = commands[i] if i < len(commands) else np.zeros(2)
            contacts += self._step_partner(dt, command, robot_xy, robot_radius, i)
        if self.count > self.first_walker:
            contacts += self._step_walkers(dt, robot_xy, robot_radius)
        moved = np.hypot(*(self.pos - old).T)
        speed = np.hypot(*self.vel.T)
        turning = speed > HEADING_MIN_SPEED
        self.heading[turning] = np.arctan2(self.vel[turning, 1], self.vel[turning, 0])
        self.phase = (self.phase + math.pi * moved / self.step_length) % (2 * math.pi)
        return contacts

    def _step_partner(self, dt: float, command: np.ndarray, robot_xy, robot_radius: float, i: int = 0) -> int:
        speed = math.hypot(*command)
        if speed > self.max_v:
            command = command * (self.max_v / speed)
        change = command - self.vel[i]
        limit = self.max_acc * dt
        if math.hypot(*change) > limit:
            change *= limit / math.hypot(*change)
        self.vel[i] += change
        if self._move_people(np.array([i]), self.vel[i:i + 1] * dt, robot_xy, robot_radius)[0]:
            self.vel[i] = 0.0
            return int(robot_xy is not None and math.dist(self.pos[i], robot_xy) < self.radius + robot_radius + 0.05)
        return 0

    def _step_walkers(self, dt: float, robot_xy, robot_radius: float) -> int:
        first = self.first_walker
        idx = np.arange(first, self.count)
        pos, vel = self.pos[idx], self.vel[idx]
        targets = self._targets()
        reach = np.where(self._on_last_waypoint(), GOAL_REACHED, WAYPOINT_REACHED)
        arrived = np.hypot(*(targets - pos).T) < reach
        self.since_progress += dt
        for w in np.flatnonzero(arrived | (self.since_progress > STUCK_AFTER)):
            k = self.route_index[w]
            if arrived[w] and k < len(self.routes[w]) - 1:
                self.route_index[w] = k + 1
                self.since_progress[w] = 0.0
            else:
                self._new_goal(w)  # at the goal, or stuck on the way
            targets[w] = self.routes[w][self.route_index[w]]
        to_target = targets - pos
        dist = np.maximum(np.hypot(*to_target.T), 1e-9)
        desired = to_target * (self.preferred / dist)[:, None]
        force = (desired - vel) / RELAXATION_TIME
        # Repulsion from every other person (partner included).
        diff = pos[:, None, :] - self.pos[None, :, :]
        d = np.hypot(diff[..., 0], diff[..., 1])
        d[np.arange(len(idx)), idx] = np.inf
        near = d < INTERACTION_CUTOFF
        if near.any():
            push = np.where(near, PEOPLE_FORCE * np.exp((2 * self.radius - d) / PEOPLE_RANGE), 0.0)
            force += (push[..., None] * diff / np.maximum(d, 1e-9)[..., None]).sum(axis=1)
        if robot_xy is not None:
            diff_r = pos - np.asarray(robot_xy)
            d_r = np.maximum(np.hypot(*diff_r.T), 1e-9)
            push_r = np.where(d_r < INTERACTION_CUTOFF,
                              ROBOT_FORCE * np.exp((self.radius + robot_radius - d_r) / PEOPLE_RANGE), 0.0)
            force += push_r[:, None] * diff_r / d_r[:, None]
        iy, ix = self.grid.world_to_pixel(pos)
        iy = np.clip(iy, 0, self.free.shape[0] - 1)
        ix = np.clip(ix, 0, self.free.shape[1] - 1)
        wall_gap = self.clearance_px[iy, ix] * self.res - self.radius
        force += (WALL_FORCE * np.exp(-wall_gap / WALL_RANGE))[:, None] * self.wall_direction()[iy, ix]
        vel = vel + force * dt
        speed = np.hypot(*vel.T)
        cap = MAX_SPEED_FACTOR * self.preferred
        too_fast = speed > cap
        vel[too_fast] *= (cap[too_fast] / speed[too_fast])[:, None]
        self.vel[idx] = vel
        blocked = self._move_people(idx, vel * dt, robot_xy, robot_radius)
        self.vel[idx[blocked]] = 0.0
        if robot_xy is None or not blocked.any():
            return 0
        near_robot = np.hypot(*(self.pos[idx[blocked]] - np.asarray(robot_xy)).T) < self.radius + robot_radius + 0.05
        return int(np.count_nonzero(near_robot))

    def _targets(self) -> np.ndarray:
        return np.array([route[k] for route, k in zip(self.routes, self.route_index)]).reshape(-1, 2)

    def _on_last_waypoint(self) -> np.ndarray:
        return np.array([k == len(route) - 1 for route, k in zip(self.routes, self.route_index)], dtype=bool)

    # ----- what the laser sees ------------------------------------------------------------------
    def legs(self) -> np.ndarray:
        """Two leg circles per person, [2 N, 3] rows (x, y, r) (`kernels.leg_circles`, every laser scan).

        Legs stand leg_spacing apart across the heading and swing fore and aft, in antiphase, by
        stride_amplitude / 2 * sin(phase) * min(1, speed / GAIT_FULL_SPEED).
        """
        return kernels.leg_circles(self.pos, self.vel, self.heading, self.phase, self.leg_spacing / 2,
                                   0.5 * self.stride_amplitude, GAIT_FULL_SPEED, self.leg_radius)


class RouteGraph:
    """Coarse 8-connected graph of places with room for a body, for passers-by's routes."""

    def __init__(self, grid: OccupancyGrid, room: float):
        nx = max(1, int(grid.width_m / ROUTE_CELL))
        ny = max(1, int(grid.height_m / ROUTE_CELL))
        self.cell = ROUTE_CELL
        self.corner = np.asarray(grid.origin, dtype=np.float64)
        self.shape = (ny, nx)
        iy, ix = np.mgrid[0:ny, 0:nx]
        xy = self.corner + (np.stack([ix, iy], axis=-1) + 0.5) * ROUTE_CELL
        ok = grid.clearance_at(xy) >= room
        self.node_of = np.full((ny, nx), -1, dtype=np.int64)
        self.node_of[ok] = np.arange(int(ok.sum()))
        self.xy = xy[ok]
        rows, cols, weights = [], [], []
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            window_rows, window_cols = self._window(dy, dx)
            a = self.node_of[window_rows, window_cols]
            b = self._shifted(dy, dx)
            both = (a >= 0) & (b >= 0)
            if dy and dx:
                # A diagonal step must not cut a corner: both orthogonal neighbours must be open.
                both &= self._corner_open(dy, dx)
            rows.append(a[both])
            cols.append(b[both])
            weights.append(np.full(int(both.sum()), math.hypot(dx, dy) * ROUTE_CELL))
        n = len(self.xy)
        r = np.concatenate(rows)
        c = np.concatenate(cols)
        w = np.concatenate(weights)
        self.matrix = sparse.csr_matrix((np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))), shape=(n, n))
        _, labels = csgraph.connected_components(self.matrix, directed=False)
        main = np.argmax(np.bincount(labels)) if n else 0
        self.main_nodes = np.flatnonzero(labels == main) if n else np.zeros(0, dtype=np.int64)
        self.labels = labels

    def _window(self, dy: int, dx: int) -> tuple[slice, slice]:
        """Slices selecting the cells whose neighbour at (+dy, +dx) exists."""
        ny, nx = self.shape
        return slice(max(0, -dy), ny - max(0, dy)), slice(max(0, -dx), nx - max(0, dx))

    def _shifted(self, dy: int, dx: int) -> np.ndarray:
        rows, cols = self._window(dy, dx)
        return self.node_of[rows.start + dy:rows.stop + dy, cols.start + dx:cols.stop + dx]

    def _corner_open(self, dy: int, dx: int) -> np.ndarray:
        rows, cols = self._window(dy, dx)
        via_y = self.node_of[rows.start + dy:rows.stop + dy, cols]
        via_x = self.node_of[rows, cols.start + dx:cols.stop + dx]
        return (via_y >= 0) & (via_x >= 0)

    def node_at(self, xy) -> int:
        """The graph node containing xy, or the nearest one within 1.5 cells (-1 if none)."""
        index = np.floor((np.asarray(xy) - self.corner) / self.cell).astype(int)
        ix, iy = int(index[0]), int(index[1])
        ny, nx = self.shape
        best, best_d = -1, math.inf
        for jy in range(max(0, iy - 1), min(ny, iy + 2)):
            for jx in range(max(0, ix - 1), min(nx, ix + 2)):
                node = self.node_of[jy, jx]
                if node >= 0:
                    d = math.dist(self.xy[node], xy)
                    if d < best_d:
                        best, best_d = int(node), d
        return best

    def route(self, start: int, goal: int) -> np.ndarray:
        """Waypoints from start to goal ([m, 2]; empty if unreachable)."""
        if self.labels[start] != self.labels[goal]:
            return np.zeros((0, 2))
        _, pred = csgraph.dijkstra(self.matrix, indices=goal, return_predecessors=True, limit=np.inf)
        chain = [start]
        while chain[-1] != goal:
            chain.append(int(pred[chain[-1]]))
        return self.xy[chain]
