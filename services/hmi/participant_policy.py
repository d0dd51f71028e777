"""How the virtual participant talks to the robot: the ``director`` instruction policy and its answers to proposals.

The paper's participants mostly gave direct orders — go to / pass through — that sent the robot
where they were not going ("the robot takes the hallway"), and used the informative messages
sparingly. ``hmi.participant_policy = "director"`` does that at level 3 (``announce``, the default,
is the original policy in `services.hmi.participant`):

* **orders**: when no order of its own is in force and ``participant_order_period`` has passed, an
  order to the best place for the robot that the person is not going to: among the walkable cells
  the view shows unexplored, farther than 2r from the person, its target and its route (r its
  sight radius) and not in the person's agreed part, the one maximising

      robot_score(c) = gain(c) / (1 + |c − robot| / ORDER_REACH)

  (gain = unexplored cells visible from c, ``ORDER_CANDIDATES`` cells evaluated). It is
  "pass through" with probability ``participant_pass_probability``, else "go to"; both last until
  done. An order whose place the view shows searched (``ORDER_DONE_SHARE`` of its cells) is
  cancelled: the robot need not go there any more;
* **informative messages**, at most one per ``participant_inform_period``, taking turns: "I've
  been here" (an area the robot's belief misses, ``BEEN_HERE_CELLS`` cells at least), "avoid" the
  stretch of its own walk nearest to the end of the robot's shown path when that end is within 3r of it
  (its target is never on the path: the path's cells are left to the robot), "I'm going to" a target farther than
  ``GOING_TO_DISTANCE``;
* **the whole shown plan** (from level 2, also without instructions): the cells the robot's path
  will see (its points every ``PATH_SAMPLE`` m, the robot's sight radius) are left to the robot
  when the person picks its own target (`searchable`), unless that leaves less than
  ``MIN_SEARCHABLE`` cells.

Whatever the policy, a participant answers the robot's proposals (`ProposalAnswerer`): after
``participant_answer_delay`` s, accept with probability ``participant_proposal_accept``, redraw
with ``participant_proposal_redraw`` (its part: the proposal's half-plane moved so that its target
is inside it with 2r to spare, or 5 m further if it already was), else reject; an agreement in force
keeps its own search inside its part (`searchable`). It reads only its View (level 3).
"""

from __future__ import annotations

import math

import numpy as np

from common.contract import instructions
from common.contract.messages import ProposalAnswer, Shape
from common.world.halfplane import box, clip_half_plane
from services.hmi import kernels

ORDER_CANDIDATES = 300  # unexplored walkable cells evaluated for an order (a seeded draw)
ORDER_REACH = 20.0  # m: a place this far from the robot is worth half one at the robot
ORDER_RADIUS = {"go_to": 2.0, "pass_through": 2.5}  # m
ORDER_DONE_SHARE = 0.9  # of an order's cells searched: it is cancelled
ORDER_MIN_GAIN = 40  # unexplored cells (10 m²) a place must show to be worth an order
BEEN_HERE_CELLS = 40
GOING_TO_DISTANCE = 15.0  # m
PATH_SAMPLE = 1.0  # m
MIN_SEARCHABLE = 40  # cells
REDRAW_SHIFT = 5.0  # m
# In sight radii: where the robot's path ends this near my walk it will search what I am about to (within r the rule
# never fired on campus: the director's orders and the path's cells left to the robot keep them apart).
AVOID_REACH = 3.0
AGREED = ("accepted", "redrawn")


def path_seen(view, search, obs_robot) -> np.ndarray:
    """bool [n_cells]: the cells the robot's shown path will see (its points every PATH_SAMPLE m)."""
    seen = np.zeros(search.n_cells, dtype=bool)
    if view.path is None or len(view.path) < 1:
        return seen
    points = [view.path[0]]
    for a, b in zip(view.path[:-1], view.path[1:]):
        steps = max(1, int(math.ceil(np.hypot(*(b - a)) / PATH_SAMPLE)))
        points.extend(a + (b - a) * (np.arange(1, steps + 1)[:, None] / steps))
    cells = np.unique(search.cell_id(np.asarray(points)))
    for c in cells[cells >= 0]:
        seen[obs_robot.indices[obs_robot.indptr[c]:obs_robot.indptr[c + 1]]] = True
    return seen


def searchable(view, search, obs_robot, leave_path: bool) -> np.ndarray:
    """The unexplored cells the person chooses its own target among (module docstring)."""
    unexplored = ~view.joint_explored
    mine = unexplored.copy()
    if view.proposal is not None and view.proposal.state in AGREED:
        mine &= view.proposal.person_part.contains(search.centers)
    if leave_path:
        mine &= ~path_seen(view, search, obs_robot)
    return mine if np.count_nonzero(mine) >= MIN_SEARCHABLE else unexplored


class Director:
    """The ``director`` instruction policy (module docstring); one per participant."""

    def __init__(self, behaviour, hmi: dict, seed: int):
        self.b = behaviour
        self.order_period = float(hmi["participant_order_period"])
        self.inform_period = float(hmi["participant_inform_period"])
        self.pass_probability = float(hmi["participant_pass_probability"])
        self.rng = np.random.default_rng([seed, 2])  # its own stream: the walk's choices stay as they were
        self.reset()

    def reset(self) -> None:
        self.order_id: str | None = None
        self.order_cells: np.ndarray | None = None
        self.next_order = -math.inf
        self.next_inform = -math.inf
        self.last_inform = ""
        self.announced: int | None = None

    def restart_timers(self) -> None:
        self.next_order = self.next_inform = -math.inf

    def instructions(self, view, now: float, manager) -> list:
        if view.person is None or view.joint_explored is None:
            return []
        out = self._order_upkeep(view, now, manager)
        if self.order_id is None and now >= self.next_order:
            out += self._order(view, now, manager)
        if now >= self.next_inform:
            out += self._inform(view, now, manager)
        return out

    # --- orders -------------------------------------------------------------------------------
    def _order_upkeep(self, view, now: float, manager) -> list:
        if self.order_id is None:
            return []
        if self.order_id not in {e.instruction.id for e in manager.active()}:
            self.order_id = None  # done, refused or unreachable: the next one after the period
            return []
        cells = self.order_cells
        if cells.size and np.mean(view.joint_explored[cells]) >= ORDER_DONE_SHARE:
            out = list(manager.cancel(self.order_id, now).outputs)
            self.order_id = None
            return out
        return []

    def _order(self, view, now: float, manager) -> list:
        place = self._order_place(view)
        self.next_order = now + self.order_period
        if place is None:
            return []
        kind = "pass_through" if self.rng.random() < self.pass_probability else "go_to"
        if instructions.get(kind) is None:
            return []
        x, y = (float(v) for v in self.b.search.centers[place])
        shape = Shape("circle", x=x, y=y, r=ORDER_RADIUS[kind])
        result = manager.add(kind, shape, now, view.level)
        if not result.ok:
            return []
        self.order_id = result.instruction.id
        self.order_cells = np.flatnonzero(shape.contains(self.b.search.centers))
        return list(result.outputs)

    def _order_place(self, view) -> int | None:
        b, search = self.b, self.b.search
        centers = search.centers
        unexplored = ~view.joint_explored
        here = np.array([view.person.x, view.person.y])
        keep_clear = [here[None, :]]
        if b.target is not None:
            keep_clear.append(centers[b.target][None, :])
        if b.route is not None and len(b.route):
            keep_clear.append(b.route)
        clear = np.concatenate(keep_clear)
        cells = np.flatnonzero(unexplored & b.walker.walkable)
        if view.proposal is not None and view.proposal.state in AGREED:
            cells = cells[~view.proposal.person_part.contains(centers[cells])]
        if cells.size == 0 or view.robot is None:
            return None
        if cells.size > ORDER_CANDIDATES:
            cells = np.sort(self.rng.choice(cells, ORDER_CANDIDATES, replace=False))
        far = np.min(np.linalg.norm(centers[cells][:, None, :] - clear[None, :, :], axis=2), axis=1) > 2.0 * b.radius
        cells = cells[far]
        if cells.size == 0:
            return None
        gain = np.array([kernels.route_gain(b.obs.indptr, b.obs.indices, np.array([c], dtype=np.int64), unexplored)
                         for c in cells], dtype=float)
        robot = np.array([view.robot.x, view.robot.y])
        score = gain / (1.0 + np.linalg.norm(centers[cells] - robot, axis=1) / ORDER_REACH)
        score[gain < ORDER_MIN_GAIN] = 0.0
        best = int(np.argmax(score))
        return int(cells[best]) if score[best] > 0 else None

    # --- informative messages, sparingly -------------------------------------------------------
    def _inform(self, view, now: float, manager) -> list:
        order = ["been_here", "avoid", "going_to"]
        if self.last_inform in order:
            k = order.index(self.last_inform) + 1
            order = order[k:] + order[:k]
        for what in order:
            out = getattr(self, f"_{what}")(view, now, manager)
            if out:
                self.last_inform = what
                self.next_inform = now + self.inform_period
                return out
        return []

    def _been_here(self, view, now: float, manager) -> list:
        b = self.b
        if view.robot_explored is None or np.count_nonzero(b.cleared_unseen) < BEEN_HERE_CELLS:
            return []
        return b._been_here(view, now, manager)

    def _target_circle(self) -> Shape | None:
        b = self.b
        if b.target is None:
            return None
        x, y = (float(v) for v in b.search.centers[b.target])
        return Shape("circle", x=x, y=y, r=float(np.clip(b.radius, b.min_radius, b.max_radius)))

    def _avoid(self, view, now: float, manager) -> list:
        """The robot's shown path ends near my walk (within AVOID_REACH): "avoid" the stretch of it nearest to that end."""
        b = self.b
        if b.route is None or not len(b.route) or view.path is None or not len(view.path):
            return []
        d = np.hypot(b.route[:, 0] - view.path[-1, 0], b.route[:, 1] - view.path[-1, 1])
        nearest = int(np.argmin(d))
        if d[nearest] > AVOID_REACH * b.radius:
            return []
        x, y = (float(v) for v in b.route[nearest])
        shape = Shape("circle", x=x, y=y, r=float(np.clip(b.radius, b.min_radius, b.max_radius)))
        result = manager.add("avoid", shape, now, view.level)
        return list(result.outputs) if result.ok else []

    def _going_to(self, view, now: float, manager) -> list:
        shape = self._target_circle()
        if shape is None or self.b.target == self.announced:
            return []
        if np.hypot(view.person.x - shape.x, view.person.y - shape.y) < GOING_TO_DISTANCE:
            return []
        result = manager.add("going_to", shape, now, view.level)
        if not result.ok:
            return []
        self.announced = self.b.target
        return list(result.outputs)


class ProposalAnswerer:
    """Answers the robot's open proposals at configured rates (module docstring)."""

    def __init__(self, keys, hmi: dict, seed: int, search, radius: float):
        self.keys, self.search, self.radius = keys, search, radius
        self.accept = float(hmi["participant_proposal_accept"])
        self.redraw = float(hmi["participant_proposal_redraw"])
        self.delay = float(hmi["participant_answer_delay"])
        self.rng = np.random.default_rng([seed, 3])
        self.reset()

    def reset(self) -> None:
        self.seen: dict[str, float] = {}  # proposal id -> when it was first seen open
        self.answered: set[str] = set()
        self.counters = {"accept": 0, "reject": 0, "redraw": 0}

    def answer(self, view, target_xy, now: float) -> list:
        p = view.proposal
        if view.level < 3 or p is None or p.state != "open" or p.id in self.answered:
            return []
        first = self.seen.setdefault(p.id, now)
        if now < first + self.delay:
            return []
        self.answered.add(p.id)
        draw = self.rng.random()
        kind = "accept" if draw < self.accept else "redraw" if draw < self.accept + self.redraw else "reject"
        shape = self._redrawn(p, target_xy) if kind == "redraw" else None
        if kind == "redraw" and shape is None:
            kind = "accept"
        self.counters[kind] += 1
        return [(self.keys.proposal_answer, ProposalAnswer(stamp=float(now), proposal_id=p.id, hid=self.keys.hid,
                                                           answer=kind, shape=shape))]

    def _redrawn(self, p, target_xy) -> Shape | None:
        """The person's part: the proposal's half-plane n·q <= o', moved to hold its target with 2r to spare."""
        n = np.array([p.nx, p.ny])
        offset = p.offset + REDRAW_SHIFT
        if target_xy is not None:
            offset = max(offset, float(np.asarray(target_xy) @ n) + 2.0 * self.radius)
        grid = self.search.grid
        corners = clip_half_plane(box(grid.bounds, grid.resolution / 2), -n, -offset)
        return Shape("polygon", points=corners) if len(corners) >= 3 else None
