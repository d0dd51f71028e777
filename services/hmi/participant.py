"""The virtual participant: a simulated person who searches with the robot, seeing only the page's View.

It looks at the world through the same `services.hmi.view.View` the web page draws at its level,
drives its avatar with a grid planner toward unexplored regions, prefers regions away from the
robot (and, from level 2, its planned path), and at level 3 talks to the robot the way a study
participant does — "I'm going to" its target or "avoid" the region it is about to search, and
"I've been here" for an area it cleared while the robot (its belief is shown from level 2) did not
see it clear. Which kind says what is the registry's (`InstructionKind.participant`: ``claim_target``,
``keep_robot_away``, ``report_cleared``; `common.contract.instructions`). Deterministic with a seed.

    core = ParticipantCore(grid, search, keys, cfg["hmi"], level=3, seed=7,
                           detection_radius=cfg["search"]["human_detection_radius"])
    runner = LocalRunner([sim, core]); runner.run(until=120.0, dt=0.05)   # in-process (experiments)
    # or as a process: srs participant --level 3 --seed 7

Target choice (every `REPLAN_PERIOD` s, or when the target is reached or cleared): for every
walkable cell c, gain(c) = unexplored cells visible from c (the shared observability graph times
the unexplored mask the view shows; `VisibleUnexplored` keeps it exact from the few cells that
changed since the last choice), d(c) = walking distance (Dijkstra on the 8-connected walkable
cells), near(c) = exp(-dist(c, robot and path)² / 2σ²) with σ the detection radius, and

    quick(c) = gain(c) / (d(c) + D0) / (1 + cooperative · near(c))

The best `ROUTE_CANDIDATES` cells by ``quick`` (near is evaluated only where a cell can be one of
them: its factor lies between 1/(1 + cooperative) and 1) are then scored by what the whole walk
there reveals (the unexplored cells seen from its cells, not only from its end), over the same
denominator. The current target keeps a (1 + independent) bonus: an independent person sticks to
their plan, a cooperative one steers clear of the robot. That is the ``greedy`` style, the default;
``hmi.participant_style`` picks others (a sweeper, a wanderer, a plan follower) and
``hmi.participant_speed_model`` the paper's speeds (`services.hmi.participant_styles`).
``hmi.participant_policy = "director"`` instructs like the paper's participants (orders, informative
messages sparingly, the whole shown plan), and any participant answers the robot's proposals
(`services.hmi.participant_policy`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from common.contract import instructions
from common.contract.episodes import EpisodeWatch
from common.contract.keys import Keys
from common.contract.messages import EpisodeState, HumanCommand, InstructionStatus, Shape
from common.runtime import Core, Output, Subscription
from services.hmi import kernels
from services.hmi.core import ViewInputs
from services.hmi.instructions import InstructionLimits, InstructionManager
from services.hmi.participant_policy import Director, ProposalAnswerer, searchable
from services.hmi.participant_styles import (FOLLOWER_COOPERATIVE, FOLLOWER_REACH, SWEEP_MIN_GAIN, draw_speed,
                                             resolve_style, sweep_target, wander_target)
from services.hmi.view import INSTRUCTION_LEVEL, View

REPLAN_PERIOD = 1.0  # s: a person re-thinks their target about once a second
TRAVEL_OFFSET = 1.0  # m (D0): a cell right here is not infinitely better than one a step away
ROUTE_CANDIDATES = 10  # best targets by the quick score whose whole walk is then evaluated
ROUTE_SAMPLE = 2  # every other cell of a walk is enough to know what it reveals (cells are 0.5 m, vision 5 m)
ARRIVAL_RADIUS = 0.4  # m: the target cell counts as reached
LOOKAHEAD = 2.0  # m: steer at the furthest route point within this distance that a straight walk reaches
SEGMENT_SAMPLE = 0.1  # m: spacing of the clearance checks along a shortcut
BODY_SHARE = 0.8  # of the walking clearance a shortcut must keep
STUCK_WINDOW = 1.0  # s
STUCK_DISTANCE = 0.2  # m walked in STUCK_WINDOW below which the participant is stuck
TURN_ROUND = 1.2  # s: reversing from 1 m/s at the simulator's 2 m/s² takes 1 s and nets no distance
SLOW_DOWN = 0.5  # m: approach the final waypoint gently instead of overshooting it
MIN_GAIN_CELLS = 1  # a target must still show at least this many unexplored cells
BEEN_HERE_MIN_CELLS = 24  # ~6 m² with 0.5 m cells: smaller unseen clearings are not worth telling
BEEN_HERE_SPREAD_PERCENTILE = 80  # the circle covers most of the clearing, not its stray cells
GOING_TO_TTL = 60.0  # s: a claim lasts about as long as the walk to it


class Walker:
    """Walking distances and paths over the walkable search cells (8-connected, no corner cutting)."""

    def __init__(self, grid, search, clearance: float):
        self.grid, self.search = grid, search
        centers = search.centers
        walkable = grid.clearance_at(centers) >= clearance
        if not walkable.any():
            walkable = np.ones(search.n_cells, dtype=bool)
        self.walkable = walkable
        ny, nx = search.shape
        ids = np.full(search.shape, -1, dtype=np.int64)
        ids.flat[search.flat] = np.where(walkable, np.arange(search.n_cells), -1)
        rows, cols, weights = [], [], []
        iy, ix = np.divmod(search.flat, nx)
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            ty, tx = iy + dy, ix + dx
            inside = (ty >= 0) & (ty < ny) & (tx >= 0) & (tx < nx)
            target = np.full(search.n_cells, -1, dtype=np.int64)
            target[inside] = ids[ty[inside], tx[inside]]
            ok = walkable & (target >= 0)
            if dx and dy:  # a diagonal step needs both orthogonal neighbours: never cut a wall's corner
                side_a = np.full(search.n_cells, -1, dtype=np.int64)
                side_b = np.full(search.n_cells, -1, dtype=np.int64)
                in_a = (iy + dy < ny) & (iy + dy >= 0)
                in_b = (ix + dx < nx) & (ix + dx >= 0)
                side_a[in_a] = ids[iy[in_a] + dy, ix[in_a]]
                side_b[in_b] = ids[iy[in_b], ix[in_b] + dx]
                ok &= (side_a >= 0) & (side_b >= 0)
            src = np.flatnonzero(ok)
            rows.append(src)
            cols.append(target[src])
            weights.append(np.full(src.size, search.cell * math.hypot(dx, dy)))
        r, c, w = (np.concatenate(a) for a in (rows, cols, weights))
        self.graph = sparse.coo_matrix((np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))),
                                       shape=(search.n_cells, search.n_cells)).tocsr()

    def nearest_walkable(self, xy) -> int:
        own = int(self.search.cell_id(np.asarray(xy, dtype=float)))
        if own >= 0 and self.walkable[own]:
            return own
        candidates = np.flatnonzero(self.walkable)
        return int(candidates[np.argmin(np.linalg.norm(self.search.centers[candidates] - np.asarray(xy), axis=1))])

    def from_cell(self, cell: int) -> tuple[np.ndarray, np.ndarray]:
        """Walking distances to every cell (inf where unreachable) and the predecessor tree."""
        # The graph holds both directions of every step: as a directed graph scipy skips building its transpose.
        dist, pred = dijkstra(self.graph, directed=True, indices=cell, return_predecessors=True)
        return dist, pred

    @staticmethod
    def route(pred: np.ndarray, target: int) -> list[int]:
        cells = [target]
        while pred[cells[-1]] >= 0:
            cells.append(int(pred[cells[-1]]))
        return cells[::-1]


class VisibleUnexplored:
    """gain = A·u, A the observability graph and u the 0/1 unexplored mask, updated from the cells that changed.

    A change of u at cell j changes gain by ±1 on the cells that see j, which (A is symmetric) are
    A's row j: an update touches only the rows of the changed cells instead of all of A's ~10^7
    campus entries, and the first starts from everything explored (gain 0) with every unexplored
    cell changed, which is cheaper than the product itself (SciPy casts A's ~10^7 booleans to
    float64 for it). A's stored entries are all 1 (a visibility graph) and the counts are integers
    held exactly in float64, so every update equals ``obs @ u.astype(float64)`` (the definition) bit
    for bit.
    """

    def __init__(self, obs):
        self.obs = obs
        self.unexplored: np.ndarray | None = None
        self.gain: np.ndarray | None = None

    def update(self, unexplored: np.ndarray) -> np.ndarray:
        """The gain for this unexplored mask (bool [n_cells]); read-only, valid until the next update."""
        if self.unexplored is None:
            self.gain = np.zeros(unexplored.size)
            changed = np.flatnonzero(unexplored)
        else:
            changed = np.flatnonzero(unexplored != self.unexplored)
        if changed.size:
            kernels.add_rows(self.obs.indptr, self.obs.indices, changed, np.where(unexplored[changed], 1.0, -1.0),
                             self.gain)
        self.unexplored = unexplored.copy()
        return self.gain


class ParticipantBehaviour:
    """The decisions of one simulated person, from Views to commands and instruction requests."""

    def __init__(self, grid, search, hmi: dict, detection_radius: float, seed: int = 0, robot_radius: float = 5.0):
        self.grid, self.search = grid, search
        self.style = resolve_style(hmi["participant_style"], seed)
        self.speed_model = hmi["participant_speed_model"]
        self.constant_speed = float(hmi["participant_speed"])
        # Its own stream: drawing speeds must not change the choices' tie-breaks (the default draws none).
        self.speed_rng = np.random.default_rng([seed, 1])
        self.speed = draw_speed(self.speed_model, self.constant_speed, self.speed_rng)
        following = self.style == "plan_follower"
        self.cooperative = FOLLOWER_COOPERATIVE if following else float(hmi["participant_cooperative"])
        self.independent = float(hmi["participant_independent"])
        self.instruct_period = float(hmi["participant_instruct_period"])
        self.avoid_probability = float(hmi["participant_avoid_probability"])
        self.max_radius = float(hmi["max_radius"])
        self.min_radius = float(hmi["min_radius"])
        self.radius = float(detection_radius)
        self.near_sigma = self.radius * (FOLLOWER_REACH if following else 1.0)
        # Beyond near_cutoff, cooperative·near(c) < 2^-54: 1 + cooperative·near rounds to exactly 1, so the
        # search for the nearest robot or path point may stop there without changing any choice.
        exponent = 54.0 * math.log(2.0) + math.log(self.cooperative) if self.cooperative > 0 else 0.0
        self.near_cutoff = self.near_sigma * math.sqrt(2.0 * max(exponent, 0.0))
        self.away_min = 1.0 / (1.0 + self.cooperative)  # away(c) when c is right at the robot
        self.rng = np.random.default_rng(seed)
        self.walker = Walker(grid, search, float(hmi["participant_clearance"]))
        # Shortcuts between waypoints may pass a little closer to walls than the cell centres do.
        self.body_clearance = BODY_SHARE * float(hmi["participant_clearance"])
        self.obs = search.obs(self.radius)
        self.visible_unexplored = VisibleUnexplored(self.obs)
        self.director = Director(self, hmi, seed) if hmi["participant_policy"] == "director" else None
        self.obs_robot = search.obs(robot_radius) if self.director is not None else None
        self.reset()

    def restart_timers(self) -> None:
        """The clock jumped: what was due at a time of the old clock is due now."""
        self.next_replan = self.next_instruction = self.careful_until = -math.inf
        self.progress_mark = None
        if self.director is not None:
            self.director.restart_timers()

    def reset(self) -> None:
        self.target: int | None = None
        self.route: np.ndarray | None = None  # [k, 2] waypoints
        self.next_replan = -math.inf
        self.next_instruction = -math.inf
        self.cleared_unseen = np.zeros(self.search.n_cells, dtype=bool)  # cleared by me, not in the robot's belief
        self.announced_target: int | None = None
        self.claim_id: str | None = None
        self.last_said = ""
        self.replans = 0
        self.progress_mark: tuple[float, np.ndarray] | None = None  # (from when, where) progress is measured
        self.target_changed = False
        self.careful_until = -math.inf
        self.stuck_events = 0
        if self.director is not None:
            self.director.reset()

    # --- choosing where to go ------------------------------------------------------------------------

    def _near_robot(self, view: View, cells: np.ndarray) -> np.ndarray:
        """near(c) on ``cells`` (bool [n_cells]); 0 elsewhere and beyond `near_cutoff`."""
        near = np.zeros(self.search.n_cells)
        points = []
        if view.robot is not None:
            points.append([[view.robot.x, view.robot.y]])
        if view.path is not None and len(view.path):
            points.append(view.path)
        if not points or self.cooperative <= 0.0:
            return near  # with nothing to stay away from, or no wish to, every cell's away factor is 1
        distance, _ = cKDTree(np.concatenate(points, axis=0)).query(self.search.centers[cells],
                                                                    distance_upper_bound=self.near_cutoff)
        near[cells] = np.exp(-distance**2 / (2 * self.near_sigma**2))
        return near

    def _candidates(self, view: View, gain: np.ndarray, dist: np.ndarray) -> tuple[list[int], np.ndarray]:
        """The best `ROUTE_CANDIDATES` cells by quick (+ the current target if choosable) and their away factors.

        quick = base·away·tie_break with away in [away_min, 1] (rounding is monotone, so the bounds
        hold for the computed numbers too): a cell whose quick with away = 1 is below the
        ROUTE_CANDIDATES-th best quick with away = away_min cannot be a candidate, and near(c) is
        evaluated only on the cells that can.
        """
        n = self.search.n_cells
        choosable = self.walker.walkable & np.isfinite(dist) & (gain >= MIN_GAIN_CELLS)
        base = gain / (dist + TRAVEL_OFFSET)
        # A hair of seeded noise breaks ties the same way in every run with this seed.
        tie_break = 1.0 + 1e-6 * self.rng.random(n)
        upper = base * tie_break
        upper[~choosable] = 0.0
        contenders = choosable.copy()
        if np.count_nonzero(choosable) > ROUTE_CANDIDATES:
            lower = base * self.away_min * tie_break
            lower[~choosable] = 0.0
            contenders &= upper >= np.partition(lower, n - ROUTE_CANDIDATES)[n - ROUTE_CANDIDATES]
            if self.target is not None and choosable[self.target]:
                contenders[self.target] = True
        away = 1.0 / (1.0 + self.cooperative * self._near_robot(view, contenders))  # read on contenders only
        quick = np.zeros(n)
        quick[contenders] = base[contenders] * away[contenders] * tie_break[contenders]
        candidates = [int(c) for c in np.argsort(-quick)[:ROUTE_CANDIDATES] if quick[c] > 0]
        if self.target is not None and quick[self.target] > 0 and self.target not in candidates:
            candidates.append(self.target)
        return candidates, away

    def choose_target(self, view: View, here: int) -> None:
        # What the robot will search (its shown path, with the director; its part of an agreement) is left to it.
        unexplored = searchable(view, self.search, self.obs_robot, self.director is not None)
        gain = self.visible_unexplored.update(unexplored)
        dist, pred = self.walker.from_cell(here)
        if self.style in ("sweeper", "wanderer"):
            best = self._styled_target(gain, dist)
            if best < 0:
                self.target, self.route = None, None
                return
            best_route = Walker.route(pred, best)
        else:
            candidates, away = self._candidates(view, gain, dist)
            if not candidates:
                self.target, self.route = None, None
                return
            best, best_score, best_route = None, -1.0, None
            for cell in candidates:
                route = Walker.route(pred, cell)
                score = self._route_gain(route, unexplored) / (dist[cell] + TRAVEL_OFFSET) * away[cell]
                if cell == self.target:
                    score *= 1.0 + self.independent  # sticking to one's plan
                if score > best_score:
                    best, best_score, best_route = cell, score, route
        if best != self.target:
            self.replans += 1
            self.target_changed = True
            self.speed = draw_speed(self.speed_model, self.constant_speed, self.speed_rng)
        self.target = best
        self.route = self.search.centers[best_route]

    def _styled_target(self, gain: np.ndarray, dist: np.ndarray) -> int:
        """The sweeper's or the wanderer's target (`services.hmi.participant_styles`); -1: nothing to do."""
        reachable = self.walker.walkable & np.isfinite(dist)
        if self.style == "sweeper":
            return sweep_target(self.search, reachable & (gain >= SWEEP_MIN_GAIN), self.radius)
        if self.target is not None and reachable[self.target]:
            return self.target  # a wanderer keeps going until it gets there
        if not np.any(reachable & (gain >= MIN_GAIN_CELLS)):
            return -1  # nothing left to find: a wanderer stops too
        return wander_target(reachable, gain, self.rng)

    def _route_gain(self, route: list[int], unexplored: np.ndarray) -> int:
        """Unexplored cells seen along the walk to a target, not only from it: a walk down an unseen passage pays."""
        rows = np.array(route[::ROUTE_SAMPLE] + [route[-1]], dtype=np.int64)
        return kernels.route_gain(self.obs.indptr, self.obs.indices, rows, unexplored)

    # --- walking ---------------------------------------------------------------------------------------

    def _steer(self, here_xy: np.ndarray, now: float) -> tuple[float, float]:
        route = self.route
        # Drop waypoints already passed, then steer at the furthest one still in line of sight.
        d = np.linalg.norm(route - here_xy, axis=1)
        nearest = int(np.argmin(d))
        route = route[nearest:]
        self.route = route
        within = []
        for point in ([] if now < self.careful_until else route[1:]):
            if np.linalg.norm(point - here_xy) > LOOKAHEAD:
                break
            within.append(point)
        fitting = self._fitting_prefix(here_xy, within)
        aim = within[fitting - 1] if fitting else route[0]
        delta = aim - here_xy
        distance = float(np.hypot(*delta))
        if distance < 1e-6:
            return 0.0, 0.0
        speed = self.speed if len(route) > 1 or distance > SLOW_DOWN else self.speed * distance / SLOW_DOWN
        return float(delta[0] / distance * speed), float(delta[1] / distance * speed)

    def _check_progress(self, here_xy: np.ndarray, now: float) -> None:
        """Walked less than STUCK_DISTANCE in STUCK_WINDOW (a wall's corner held us): walk cell by cell for a while."""
        if self.target_changed:
            # A new target may lie behind: braking and walking back nets no distance for about
            # TURN_ROUND, so progress is measured towards the new target after that.
            self.target_changed = False
            self.progress_mark = (now + TURN_ROUND, here_xy)
            return
        if self.progress_mark is None or now < self.progress_mark[0] - TURN_ROUND:  # first tick, or a new clock
            self.progress_mark = (now, here_xy)
            return
        if now <= self.progress_mark[0]:
            self.progress_mark = (self.progress_mark[0], here_xy)
            return
        if now - self.progress_mark[0] >= STUCK_WINDOW:
            if np.hypot(*(here_xy - self.progress_mark[1])) < STUCK_DISTANCE:
                self.careful_until = now + STUCK_WINDOW
                self.stuck_events += 1
            self.progress_mark = (now, here_xy)

    def _fitting_prefix(self, p: np.ndarray, targets: list[np.ndarray]) -> int:
        """How many of the first targets q the straight walk p -> q reaches with the body clear of walls.

        (A point's line of sight is not enough at corners.) The walks are sampled every
        `SEGMENT_SAMPLE` and looked up on the clearance raster in one kernel call per tick.
        """
        if not targets:
            return 0
        ox, oy = self.grid.origin
        return kernels.fitting_prefix(self.grid.clearance, float(ox), float(oy), float(self.grid.resolution),
                                      float(p[0]), float(p[1]), np.asarray(targets, dtype=np.float64).reshape(-1, 2),
                                      SEGMENT_SAMPLE, np.float32(self.body_clearance))

    def act(self, view: View, now: float) -> tuple[float, float]:
        """The velocity command for this view (zero when there is nothing to do or nobody to move)."""
        if view.person is None or view.joint_explored is None:
            return 0.0, 0.0
        here_xy = np.array([view.person.x, view.person.y])
        self._remember_clearing(view, here_xy)
        reached = self.target is not None and np.hypot(*(self.search.centers[self.target] - here_xy)) < ARRIVAL_RADIUS
        if self.target is None or reached or now >= self.next_replan:
            if reached:
                self.target = None
            self.choose_target(view, self.walker.nearest_walkable(here_xy))
            self.next_replan = now + REPLAN_PERIOD
        if self.route is None:
            return 0.0, 0.0
        self._check_progress(here_xy, now)
        return self._steer(here_xy, now)

    # --- talking to the robot (level 3) ---------------------------------------------------------------

    def _remember_clearing(self, view: View, here_xy: np.ndarray) -> None:
        own = int(self.search.cell_id(here_xy))
        if own < 0:
            return
        seen = self.obs.indices[self.obs.indptr[own]:self.obs.indptr[own + 1]]
        self.cleared_unseen[seen] = True
        if view.robot_explored is not None:
            self.cleared_unseen &= ~view.robot_explored

    def instructions(self, view: View, now: float, manager: InstructionManager) -> Output:
        """At most one instruction per period, the way a participant talks to the robot.

        Two things are worth saying: where I am heading (a new target: "I'm going to" it, or "avoid"
        it so the robot searches elsewhere) and where I have been unseen ("I've been here"). When
        both are due they take turns.
        """
        if view.level >= INSTRUCTION_LEVEL and self.director is not None:
            return self.director.instructions(view, now, manager)
        if view.level < INSTRUCTION_LEVEL or now < self.next_instruction or view.person is None:
            return []
        due = []
        if self.target is not None and self.target != self.announced_target:
            due.append(self._claim)
        if view.robot_explored is not None and np.count_nonzero(self.cleared_unseen) >= BEEN_HERE_MIN_CELLS:
            due.append(self._been_here)
        if len(due) == 2 and self.last_said == due[0].__name__:
            due.reverse()
        for say in due:
            outputs = say(view, now, manager)
            if outputs:
                self.last_said = say.__name__
                self.next_instruction = now + self.instruct_period
                return outputs
        return []

    def _claim(self, view: View, now: float, manager: InstructionManager) -> Output:
        outputs: Output = []
        if self.claim_id is not None and self.claim_id in {e.instruction.id for e in manager.active()}:
            outputs += manager.cancel(self.claim_id, now).outputs  # the old target is no longer mine
        x, y = (float(v) for v in self.search.centers[self.target])
        use = "keep_robot_away" if self.rng.random() < self.avoid_probability else "claim_target"
        kind = instructions.for_participant(use)
        if kind is None:  # no registered kind says this
            return outputs
        radius = float(np.clip(self.radius, self.min_radius, self.max_radius))
        result = manager.add(kind.name, Shape("circle", x=x, y=y, r=radius), now, view.level, ttl_s=GOING_TO_TTL)
        if not result.ok:
            return outputs
        self.claim_id = result.instruction.id
        self.announced_target = self.target
        return outputs + list(result.outputs)

    def _been_here(self, view: View, now: float, manager: InstructionManager) -> Output:
        kind = instructions.for_participant("report_cleared")
        if kind is None:
            return []
        cells = self.search.centers[self.cleared_unseen]
        centre = cells.mean(axis=0)
        spread = float(np.percentile(np.linalg.norm(cells - centre, axis=1), BEEN_HERE_SPREAD_PERCENTILE))
        shape = Shape("circle", x=float(centre[0]), y=float(centre[1]), r=float(np.clip(spread, self.min_radius, self.max_radius)))
        result = manager.add(kind.name, shape, now, view.level)
        if not result.ok:
            return []
        self.cleared_unseen[shape.contains(self.search.centers)] = False
        return list(result.outputs)


class ParticipantCore(Core):
    """The virtual participant as a Core: Views in, HumanCommand (and at level 3 instructions) out."""

    name = "participant"

    def __init__(self, grid, search, keys: Keys, hmi: dict, level: int, seed: int = 0,
                 detection_radius: float = 5.0, tick_hz: float = 10.0, id_prefix: str | None = None,
                 person: str | None = None, robot_radius: float = 5.0):
        if level not in (1, 2, 3):
            raise ValueError(f"participant level {level!r}: expected 1, 2 or 3")
        self.keys, self.level, self.search = keys, level, search
        self.tick_hz = tick_hz
        self.detection_radius = detection_radius
        self.inputs = ViewInputs(keys, person or hmi["person"])
        self.behaviour = ParticipantBehaviour(grid, search, hmi, detection_radius, seed, robot_radius)
        self.answerer = ProposalAnswerer(keys, hmi, seed, search, detection_radius)
        self.manager = InstructionManager(grid, keys, InstructionLimits.from_section(hmi),
                                          id_prefix=id_prefix or f"{keys.hid}-p{seed}")
        self.subscriptions = self.inputs.subscriptions() + [
            Subscription(keys.instruction_status, InstructionStatus, latest_only=False)]
        self.episode = EpisodeWatch()
        self._first_episode = True
        self.last_view: View | None = None
        self.counters = {"ticks": 0, "moving_ticks": 0}

    def on_message(self, key: str, msg, now: float) -> Output:
        if isinstance(msg, InstructionStatus):
            return self.manager.on_status(msg, now)
        verdict = self.episode.update(msg) if isinstance(msg, EpisodeState) else ""
        if verdict == "ignored":  # an idle simulator, a late message, another run's: not this episode
            return []
        self.inputs.update(key, msg)
        if verdict == "new":
            first = self._first_episode
            self._first_episode = False
            self.behaviour.reset()
            self.answerer.reset()
            if not first:
                return self.manager.clear(now)
        return []

    def _running(self) -> bool:
        episode = self.inputs.episode
        return episode is None or episode.phase == "running"

    def on_clock_jump(self, now: float) -> Output:
        self.behaviour.restart_timers()
        return self.manager.restart_timers(now)

    def on_stop(self, now: float) -> Output:
        """Leaving: the avatar stops now, not after the simulator's watchdog."""
        return [(self.keys.human_cmd_vel, HumanCommand(stamp=float(now), vx=0.0, vy=0.0))]

    def tick(self, now: float) -> Output:
        self.counters["ticks"] += 1
        view = self.inputs.view(self.level, self.search, self.manager.entries(), self.detection_radius, now)
        self.last_view = view
        outputs: Output = []
        vx = vy = 0.0
        if self._running():
            vx, vy = self.behaviour.act(view, now)
            if self.level >= INSTRUCTION_LEVEL:
                outputs += self.behaviour.instructions(view, now, self.manager)
                target = self.behaviour.target
                outputs += self.answerer.answer(view, None if target is None else self.search.centers[target], now)
        if vx or vy:
            self.counters["moving_ticks"] += 1
        outputs.append((self.keys.human_cmd_vel, HumanCommand(stamp=float(now), vx=vx, vy=vy)))
        if self.level >= INSTRUCTION_LEVEL:
            outputs += self.manager.tick(now)
        return outputs

    def active_instruction_count(self) -> int:
        """How many of the participant's instructions are in force now (0 below level 3: it gives none)."""
        return len(self.manager.active()) if self.level >= INSTRUCTION_LEVEL else 0

    def stats(self) -> dict:
        return dict(self.counters, replans=self.behaviour.replans, stuck=self.behaviour.stuck_events,
                    **{f"instructions_{k}": v for k, v in self.manager.stats().items()},
                    **{f"answers_{k}": v for k, v in self.answerer.counters.items()})
