"""The robot's belief of the person's search, also while it cannot see them (DESIGN.md §2.5b; issue 14).

Pure (no bus, no clock, no threads): per search cell c, the predicted probability q̂_h(c) that the
person has searched it. The explorer combines it with what it knows for certain (it saw the person
see c, or the person said "I've been here"): q_h = max(certain, q̂_h).

A generic model of a searching person, not of any one participant (nothing here comes from the
virtual participant): K particles, each a hypothesis of where the person is and what they have
seen. Particle k has a cell x_k, a heading h_k, a walking budget and marks m_k(c) ∈ [0, 1]; the
prediction is the weighted mean of the marks,

    q̂_h(c) = Σ_k w_k·m_k(c),    Σ_k w_k = 1.

*Motion.* A particle walks cell to cell over the 8-connected walkable cells (no corner cutting) at
the person's speed v (last seen, clamped to [0, max speed]; the prior walking speed before).
At each step it takes the neighbour n maximising (a Gumbel-max draw: a softmax choice)

    w_gain·g_k(n)/ḡ + w_heading·cos(n − x_k, h_k) + w_frontier·(φ_f(x_k) − φ_f(n))/ℓ
        + w_goal·(φ_g(x_k) − φ_g(n))/ℓ + noise·Gumbel

with g_k(n) = Σ_{q∈obs(n)} (1 − known(q))·(1 − m_k(q)) the cells this hypothesis has not searched
(known: the robot saw them, or the person did for certain) that n shows, ḡ the mean |obs|,
ℓ the step length, φ_f the walking distance to the nearest cell nobody has probably searched
(recomputed every ``frontier_period``) and φ_g the walking distance to the place the person said
they are going to ("I'm going to"; 0 without one). A searching person looks where nothing has been
seen, keeps going, and heads for unsearched ground or their stated goal; with all weights 0 but the
noise this is an isotropic random walk at walking speed (a diffusion), the baseline experiments
compare with.

*Marks and confidence.* Arriving at n, the particle marks obs(n) with the confidence
exp(−a/τ), a the time since the person was last seen: m_k(q) ← max(m_k(q), exp(−a/τ)). The longer
the person is out of sight the less a predicted sighting is worth (the model's error grows); what
was predicted earlier is not taken back by time, only by evidence.

*Evidence.* Seen again at p (after a gap): w_k ∝ w_k·exp(−|x_k − p|²/2σ²), then resampling keeps
the hypotheses whose walk ends where the person is (their marks say where they went and where not)
and every particle is set to p, the seen heading and speed. When no hypothesis came within
``INCONSISTENT``·σ of p the model did not foresee this walk: its marks since the last sighting are
dropped and the person is assumed to have taken the shortest walk between the two sightings. Not seen while a particle's cell is in
the robot's view: w_k ← w_k·miss (the tracker would probably have seen them there). Resampling
(systematic) when the effective sample size 1/Σw² drops below K/2.

    belief = PartnerBelief(search, params, human_radius=5.0)
    belief.seen((x, y), (vx, vy), now)                  # a detection of the partner
    belief.set_goal(cells)                              # "I'm going to" (None: no goal)
    belief.advance(now, known, robot_view)              # predict to now; known bool [n_cells]
    belief.probability()                                # q̂_h, float64 [n_cells]
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit
from scipy import sparse
from scipy.sparse.csgraph import dijkstra

from common.world.search_grid import SearchGrid

# The 8 neighbour offsets (dx, dy) in cells.
OFFSETS = np.array([(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)], dtype=np.int64)
# A gap in sightings longer than this makes the next one a correction (a shorter one is the same walk).
REACQUIRE_GAP = 1.0  # s
# Below this the person is standing: their heading says nothing.
MIN_MOVING_SPEED = 0.2  # m/s
# A hypothesis that probably searched a cell (q̂_h above this) does not pull the others there.
PROBABLY_SEARCHED = 0.5
# No hypothesis this close (in sigmas) to a sighting: the prediction since the last one is discarded.
INCONSISTENT = 3.0


class PartnerBelief:
    """Particles of the person's search (see the module docstring)."""

    def __init__(self, search: SearchGrid, params: dict[str, Any], human_radius: float):
        self.search = search
        self.k = int(params["tom_particles"])
        self.period = 1.0 / float(params["tom_hz"])
        self.prior_speed = float(params["tom_walking_speed"])
        self.max_speed = float(params["tom_max_speed"])
        self.horizon = float(params["tom_horizon"])
        self.weights_score = np.array([params["tom_w_gain"], params["tom_w_heading"], params["tom_w_frontier"],
                                       params["tom_w_goal"], params["tom_noise"]], dtype=np.float64)
        self.sigma = float(params["tom_seen_sigma"])
        self.miss = float(params["tom_miss_probability"])
        self.frontier_period = float(params["tom_frontier_period"])
        self.seed = int(params["tom_seed"])
        obs = search.obs(human_radius)
        self.indptr = np.ascontiguousarray(obs.indptr, dtype=np.int64)
        self.indices = np.ascontiguousarray(obs.indices, dtype=np.int64)
        self.mean_obs = float(np.diff(self.indptr).mean()) if search.n_cells else 1.0
        walkable = search.grid.clearance_at(search.centers) >= float(params["tom_clearance"])
        self.neighbours, self.step_length = _walk_graph(search, walkable)
        rows = np.repeat(np.arange(search.n_cells), 8)
        valid = self.neighbours.ravel() >= 0
        self.graph = sparse.csr_matrix((np.tile(self.step_length, search.n_cells)[valid],
                                        (rows[valid], self.neighbours.ravel()[valid])),
                                       shape=(search.n_cells, search.n_cells))
        self.reset()

    def reset(self) -> None:
        """A new episode: nothing is known of the person."""
        n = self.search.n_cells
        self.rng = np.random.default_rng(self.seed)
        self.cells = np.full(self.k, -1, dtype=np.int64)  # -1: never seen, no prediction
        self.heading = np.zeros((self.k, 2))
        self.budget = np.zeros(self.k)
        self.log_weights = np.zeros(self.k)
        self.marks = np.zeros((self.k, n), dtype=np.float32)
        self.speed = self.prior_speed
        self.last_seen = -math.inf
        self.last_advance = -math.inf
        self.frontier = np.zeros(n)
        self.next_frontier = -math.inf
        self.goal = np.zeros(n)
        self.known = np.zeros(n, dtype=np.bool_)
        self.seen_cell = -1
        self.anchor: np.ndarray | None = None  # the marks when the person was last seen (a copy)
        self._probability: np.ndarray | None = np.zeros(n)
        self.counters = {"resamples": 0, "reacquired": 0, "bridged": 0, "advances": 0}

    def restore(self, probability: np.ndarray) -> None:
        """Take back a saved q̂_h (after a restart): every hypothesis marks at least it, none knows where the person is.

        What was predicted stays predicted (marks only grow with time); where the person went since comes with
        the next sighting, which places every particle there as a first sighting does.
        """
        probability = np.asarray(probability, dtype=np.float32)
        if probability.shape != (self.search.n_cells,):
            raise ValueError(f"a saved prediction of {probability.shape} for {self.search.n_cells} cells")
        np.maximum(self.marks, np.clip(probability, 0.0, 1.0)[None, :], out=self.marks)
        self._probability = None

    # ----- evidence ---------------------------------------------------------------------------------
    def seen(self, xy, velocity, now: float) -> None:
        """The partner detected at ``xy`` moving at ``velocity`` (m/s, map frame) at ``now``."""
        cell = int(self.search.cell_id(np.asarray(xy, dtype=np.float64)))
        if cell < 0:
            raise ValueError(f"the partner at ({xy[0]:.2f}, {xy[1]:.2f}) is not on an explorable cell")
        if self.cells[0] >= 0 and now - self.last_seen > REACQUIRE_GAP:
            # Back in sight: first the walk until now, then keep the hypotheses that end up here.
            self.advance(now, None, None)
            distance = np.linalg.norm(self.search.centers[self.cells] - self.search.centers[cell], axis=1)
            if distance.min() > INCONSISTENT * self.sigma and self.anchor is not None:
                self._bridge(cell, now)
            else:
                self.log_weights += -distance**2 / (2.0 * self.sigma**2)
                self._resample()
            self.counters["reacquired"] += 1
        speed = float(np.hypot(*velocity))
        if math.isfinite(speed):
            self.speed = min(speed, self.max_speed) if speed >= MIN_MOVING_SPEED else self.speed
            if speed >= MIN_MOVING_SPEED:
                self.heading[:] = np.asarray(velocity, dtype=np.float64) / speed
        self.cells[:] = cell
        self.budget[:] = 0.0
        self.seen_cell = cell
        self.anchor = None
        self.last_seen = self.last_advance = now
        self._probability = None

    def set_goal(self, cells: np.ndarray | None) -> None:
        """Where the person said they are going (compact ids; None or empty: no goal)."""
        if cells is None or len(cells) == 0:
            self.goal = np.zeros(self.search.n_cells)
            return
        distance = dijkstra(self.graph, directed=True, indices=np.asarray(cells), min_only=True)
        self.goal = _finite(distance)

    # ----- prediction -------------------------------------------------------------------------------
    def advance(self, now: float, known: np.ndarray | None, robot_view: np.ndarray | None) -> bool:
        """Walk the hypotheses to ``now`` in steps of 1/tom_hz; True if the prediction moved.

        ``known`` (bool [n_cells]): cells searched for certain (None: as last time); ``robot_view``
        (compact ids the robot sees now, the partner not among them; None: no negative evidence).
        """
        if self.cells[0] < 0 or now - self.last_advance < self.period:
            return False
        if known is not None:
            self.known = np.asarray(known, dtype=np.bool_)
        if now >= self.next_frontier:
            self._update_frontier()
            self.next_frontier = now + self.frontier_period
        if self.anchor is None:
            self.anchor = self.marks.copy()  # the person just left sight: what was known then
        dt = now - self.last_advance
        confidence = math.exp(-max(0.0, now - self.last_seen) / self.horizon)
        max_moves = int(math.ceil(self.speed * dt / (self.search.cell * 0.99))) + 1
        noise = self.rng.gumbel(size=(self.k, max_moves, 8))
        _walk(self.cells, self.heading, self.budget, self.marks, self.known, self.neighbours, self.step_length,
              self.indptr, self.indices, self.frontier, self.goal, self.weights_score, self.mean_obs,
              self.speed * dt, np.float32(confidence), noise)
        self.last_advance = now
        if robot_view is not None and len(robot_view):
            in_view = np.zeros(self.search.n_cells, dtype=bool)
            in_view[robot_view] = True
            self.log_weights[in_view[self.cells]] += math.log(self.miss)
            if self._effective_size() < self.k / 2:
                self._resample()
        self._probability = None
        self.counters["advances"] += 1
        return True

    def probability(self) -> np.ndarray:
        """q̂_h (float64 [n_cells], read-only until the next change)."""
        if self._probability is None:
            w = self._weights()
            # einsum, not BLAS: a threaded sgemv on a busy machine costs 10x more than this loop.
            self._probability = np.einsum("k,kn->n", w.astype(np.float32), self.marks).astype(np.float64)
            np.clip(self._probability, 0.0, 1.0, out=self._probability)
        return self._probability

    # ----- internals --------------------------------------------------------------------------------
    def _weights(self) -> np.ndarray:
        w = np.exp(self.log_weights - self.log_weights.max())
        return w / w.sum()

    def _effective_size(self) -> float:
        w = self._weights()
        return 1.0 / float(np.sum(w * w))

    def _resample(self) -> None:
        """Systematic resampling: the copies share their parent's walk so far."""
        cumulative = np.cumsum(self._weights())
        picks = np.searchsorted(cumulative, (self.rng.random() + np.arange(self.k)) / self.k)
        picks = np.minimum(picks, self.k - 1)
        self.cells, self.heading, self.budget = self.cells[picks], self.heading[picks], self.budget[picks]
        self.marks = self.marks[picks]
        self.log_weights = np.zeros(self.k)
        self.counters["resamples"] += 1

    def _bridge(self, cell: int, now: float) -> None:
        """The unforeseen walk: the marks of the last sighting plus the shortest walk from there to ``cell``."""
        self.marks = self.anchor
        self.log_weights = np.zeros(self.k)
        _, pred = dijkstra(self.graph, directed=True, indices=self.seen_cell, return_predecessors=True)
        walk, at = [cell], cell
        while pred[at] >= 0:
            at = int(pred[at])
            walk.append(at)
        confidence = np.float32(math.exp(-max(0.0, now - self.last_seen) / self.horizon))
        seen = np.unique(np.concatenate([self.indices[self.indptr[c]:self.indptr[c + 1]] for c in walk]))
        self.marks[:, seen] = np.maximum(self.marks[:, seen], confidence)
        self.counters["bridged"] += 1

    def _update_frontier(self) -> None:
        unsearched = ~self.known & (self.probability() < PROBABLY_SEARCHED)
        sources = np.flatnonzero(unsearched)
        if sources.size == 0:
            self.frontier = np.zeros(self.search.n_cells)
            return
        # Walking distance to the nearest unsearched cell: the graph is symmetric, so from them to every cell.
        self.frontier = _finite(dijkstra(self.graph, directed=True, indices=sources, min_only=True))


def _finite(distance: np.ndarray) -> np.ndarray:
    """Unreachable cells get the largest reachable distance: no pull either way from there."""
    finite = np.isfinite(distance)
    top = float(distance[finite].max()) if finite.any() else 0.0
    return np.where(finite, distance, top)


def _walk_graph(search: SearchGrid, walkable: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Neighbour ids [n_cells, 8] (-1: none) and the step lengths [8] of the walkable 8-connected cells.

    A step enters a walkable cell (or leaves an unwalkable one, where a person was seen standing
    close to a wall) and a diagonal needs both orthogonal cells: a person does not cut a wall's corner.
    """
    ny, nx = search.shape
    ids = np.full(search.shape, -1, dtype=np.int64)
    ids.flat[search.flat] = np.arange(search.n_cells)
    iy, ix = np.divmod(search.flat, nx)

    def at(dy: int, dx: int) -> np.ndarray:
        ty, tx = iy + dy, ix + dx
        inside = (ty >= 0) & (ty < ny) & (tx >= 0) & (tx < nx)
        out = np.full(search.n_cells, -1, dtype=np.int64)
        out[inside] = ids[ty[inside], tx[inside]]
        return out

    neighbours = np.full((search.n_cells, 8), -1, dtype=np.int64)
    for j, (dx, dy) in enumerate(OFFSETS):
        target = at(dy, dx)
        ok = target >= 0
        ok[ok] &= walkable[target[ok]] | ~walkable[ok]
        if dx and dy:
            ok &= (at(dy, 0) >= 0) & (at(0, dx) >= 0)
        neighbours[ok, j] = target[ok]
    step_length = search.cell * np.hypot(OFFSETS[:, 0], OFFSETS[:, 1]).astype(np.float64)
    return neighbours, step_length


@njit(cache=True)
def _walk(cells, heading, budget, marks, known, neighbours, step_length, indptr, indices, frontier, goal,
          w, mean_obs, distance, confidence, noise):
    """Every particle walks ``distance`` metres more, choosing each step as the module docstring says."""
    k, max_moves = noise.shape[0], noise.shape[1]
    for p in range(k):
        budget[p] += distance
        moves = 0
        while moves < max_moves:
            here = cells[p]
            best, best_score = -1, -np.inf
            for j in range(8):
                n = neighbours[here, j]
                if n < 0:
                    continue
                length = step_length[j]
                dx = (OFFSETS[j, 0] * 1.0) * (1.0 / math.hypot(OFFSETS[j, 0], OFFSETS[j, 1]))
                dy = (OFFSETS[j, 1] * 1.0) * (1.0 / math.hypot(OFFSETS[j, 0], OFFSETS[j, 1]))
                score = w[1] * (dx * heading[p, 0] + dy * heading[p, 1])
                score += w[2] * (frontier[here] - frontier[n]) / length + w[3] * (goal[here] - goal[n]) / length
                if w[0] != 0.0:
                    gain = 0.0
                    for e in range(indptr[n], indptr[n + 1]):
                        q = indices[e]
                        if not known[q]:
                            gain += 1.0 - marks[p, q]
                    score += w[0] * gain / mean_obs
                score += w[4] * noise[p, moves, j]
                if score > best_score:
                    best, best_score = j, score
            if best < 0 or budget[p] < step_length[best]:
                break
            budget[p] -= step_length[best]
            n = neighbours[here, best]
            cells[p] = n
            norm = math.hypot(OFFSETS[best, 0], OFFSETS[best, 1])
            hx = 0.5 * heading[p, 0] + 0.5 * OFFSETS[best, 0] / norm
            hy = 0.5 * heading[p, 1] + 0.5 * OFFSETS[best, 1] / norm
            hn = math.hypot(hx, hy)
            if hn > 1e-9:
                heading[p, 0], heading[p, 1] = hx / hn, hy / hn
            for e in range(indptr[n], indptr[n + 1]):
                q = indices[e]
                if marks[p, q] < confidence:
                    marks[p, q] = confidence
            moves += 1
        if budget[p] > step_length[4]:
            budget[p] = step_length[4]  # a blocked particle does not save up a sprint
