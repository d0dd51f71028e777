"""Proposals and agreement (level 3, beyond the paper; DESIGN.md §2.5b): the robot proposes a split of the area.

Why the planner's side: an accepted split is a source (the planner owns the sources and the
plan); the planner already has the robot's pose, the partner's track and — with proposals on — the
explorer's belief, which is all a split is made of. The explorer is told by the same latched
`Proposal`: it treats the person's agreed part as claimed (belief 0), so the search reward leaves it.

**The split** (`split_area`, pure). U = the cells the robot's belief leaves unexplored (not explored,
not claimed) that are reachable: connected to the robot's cell over the explorable cells. d_r, d_h =
geodesic distances (Dijkstra over the 8-connected search cells) from the robot and the person (its
last tracked position); each cell goes to whoever reaches it first at their speed:

    V_r = { c ∈ U : d_r(c) / v_r ≤ d_h(c) / v_h }        (the geodesic Voronoi split of the remaining area)

People need a split they can read ("I'll take the east, you take the west"), so the proposal is a
straight line n·p = o: for each of ``DIRECTIONS`` directions n, the offset o maximising the
agreement with V_r,

    A(n, o) = |{c ∈ V_r : n·c > o}| + |{c ∈ U ∖ V_r : n·c ≤ o}|

(one sweep over the sorted projections per direction), with the robot on its side (n·robot > o) and
the person on theirs, and the work balanced: the robot's share of U within ``proposal_balance`` of
v_r / (v_r + v_h) (the geodesic split alone gave the robot 73 % of campus from origin B, where the
person starts in a small zone: the person finished its part and waited). The parts are the map's bounds clipped by the half-planes (convex polygons).

**Its life** (`AgreementDesk`): no proposal before ``proposal_first`` s of the episode; an open one
expires after ``proposal_ttl``; after a rejection or an expiry the next waits ``proposal_cooldown``.
Accept: the person's part becomes a repulsive, cumulative source of density ``agreement_amplitude``
over the person's part (the robot stays out of it unless told: a go-to's reward is far larger);
redraw: the person's own polygon is their part (the robot's part is then the rest of the map). The
agreement ends when either part has less than ``proposal_renew_share`` of its unexplored cells left,
or after ``proposal_hold`` s (the robot cannot see what the person searched out of its sight, so its
belief of the person's part goes stale, and residual cells the robot cannot see from where it can
drive would hold it in a done part), and a new split of what remains is proposed at once; or with
the episode. An answer to an unknown
proposal, or to one no longer open, is refused with the reason (``ProposalStatus``).

    desk = AgreementDesk(grid, search, keys, cfg["planner"], book)
    desk.on_map(exploration_map); desk.on_people(tracks); desk.on_answer(answer, now)
    desk.tick(now, robot_xy, elapsed)      # -> [(keys.planner_proposal, Proposal), ...]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import dijkstra

from common.contract.geometry import MIN_POLYGON_POINTS
from common.contract.keys import Keys
from common.contract.messages import ExplorationMap, PeopleTracks, Proposal, ProposalAnswer, ProposalStatus, Shape
from common.runtime.core import Output
from common.world.halfplane import box as bounds_box, clip_half_plane
from services.planner.sources import Dynamics, Source, make_model

NEAREST_CELL = 2.0  # m: an agent's position off the search cells (a track by a wall) is taken to the nearest within this
DIRECTIONS = 16  # candidate split directions over the full circle (22.5° apart)
SOURCE_PREFIX = "agreement-"
COMPASS = ("east", "north-east", "north", "north-west", "west", "south-west", "south", "south-east")


@dataclass(frozen=True)
class Split:
    nx: float
    ny: float
    offset: float
    robot_part: Shape
    person_part: Shape
    robot_cells: int  # unexplored reachable cells on each side
    person_cells: int
    agreement: float  # share of U on the side the geodesic split gives it

    def text(self) -> str:
        return f"I'll take the {compass(self.nx, self.ny)} part, you take the {compass(-self.nx, -self.ny)}"


def compass(nx: float, ny: float) -> str:
    return COMPASS[int(round(math.atan2(ny, nx) / (math.pi / 4))) % 8]


def cell_graph(search) -> sparse.csr_matrix:
    """The 8-connected graph of the explorable search cells (edge weights in metres)."""
    ny, nx = search.shape
    ids = np.full(search.shape, -1, dtype=np.int64)
    ids.flat[search.flat] = np.arange(search.n_cells)
    iy, ix = np.divmod(search.flat, nx)
    rows, cols, weights = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        ty, tx = iy + dy, ix + dx
        inside = (ty >= 0) & (ty < ny) & (tx >= 0) & (tx < nx)
        target = np.full(search.n_cells, -1, dtype=np.int64)
        target[inside] = ids[ty[inside], tx[inside]]
        src = np.flatnonzero(target >= 0)
        rows.append(src)
        cols.append(target[src])
        weights.append(np.full(src.size, search.cell * math.hypot(dx, dy)))
    r, c, w = (np.concatenate(a) for a in (rows, cols, weights))
    return sparse.coo_matrix((np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))),
                             shape=(search.n_cells, search.n_cells)).tocsr()


def _nearest_cell(search, xy, within: float = NEAREST_CELL) -> int:
    """The search cell at xy, else the nearest one within ``within`` m (a track by a wall may be off the cells); -1."""
    xy = np.asarray(xy, dtype=float)
    own = int(search.cell_id(xy))
    if own >= 0:
        return own
    d = np.hypot(search.centers[:, 0] - xy[0], search.centers[:, 1] - xy[1])
    best = int(np.argmin(d))
    return best if d[best] <= within else -1


def split_area(search, graph, unexplored: np.ndarray, robot_xy, person_xy, v_robot: float, v_person: float,
               bounds, balance: float = 1.0) -> Split | None:
    """The straight split of the unexplored reachable cells that best follows the geodesic one (module docstring).

    None when the robot or the person is off the cells, nothing is left, or no line separates them.
    """
    r_cell, h_cell = (_nearest_cell(search, p) for p in (robot_xy, person_xy))
    if r_cell < 0 or h_cell < 0:
        return None
    dist = dijkstra(graph, directed=True, indices=[r_cell, h_cell])
    cells = np.flatnonzero(unexplored & np.isfinite(dist[0]))
    if cells.size == 0:
        return None
    robot_first = dist[0, cells] / v_robot <= dist[1, cells] / v_person
    xy = search.centers[cells]
    robot, person = np.asarray(robot_xy, dtype=float), np.asarray(person_xy, dtype=float)
    best = None
    for k in range(DIRECTIONS):
        angle = 2.0 * math.pi * k / DIRECTIONS
        n = np.array([math.cos(angle), math.sin(angle)])
        proj = xy @ n
        order = np.argsort(proj, kind="stable")
        sorted_proj, mine = proj[order], robot_first[order]
        # Offset between sorted cells i-1 and i: cells [0, i) on the person's side, [i, m) on the robot's.
        person_right = np.concatenate([[0], np.cumsum(~mine)])  # person's cells among the first i
        robot_right = np.concatenate([[0], np.cumsum(mine[::-1])])[::-1]  # robot's cells among those from i on
        score = person_right + robot_right
        cuts = np.concatenate([[sorted_proj[0] - 1.0], (sorted_proj[:-1] + sorted_proj[1:]) / 2, [sorted_proj[-1] + 1.0]])
        ok = (robot @ n > cuts) & (person @ n <= cuts)
        ok[0] = ok[-1] = False  # a split that gives one of them nothing is no split
        ok[1:-1] &= sorted_proj[:-1] < sorted_proj[1:]  # never through cells: each is on one side only
        # Equal work: the robot's share of the cells within `balance` of its share of the speed.
        robot_share = (cells.size - np.arange(cells.size + 1)) / cells.size
        ok &= np.abs(robot_share - v_robot / (v_robot + v_person)) <= balance
        if not ok.any():
            continue
        i = int(np.argmax(np.where(ok, score, -1)))
        if best is None or score[i] > best[0]:
            best = (int(score[i]), n, float(cuts[i]), cells.size - i, i)
    if best is None:
        return None
    score, n, offset, robot_cells, person_cells = best
    corners = bounds_box(bounds, search.grid.resolution / 2)
    robot_poly, person_poly = clip_half_plane(corners, n, offset), clip_half_plane(corners, -n, -offset)
    if len(robot_poly) < MIN_POLYGON_POINTS or len(person_poly) < MIN_POLYGON_POINTS:
        return None
    return Split(float(n[0]), float(n[1]), offset, Shape("polygon", points=robot_poly), Shape("polygon", points=person_poly),
                 robot_cells, person_cells, score / cells.size)


def agreement_source(proposal: Proposal, amplitude: float) -> Source:
    """The person's agreed part as the planner's source: repulsive, cumulative, generation and selection."""
    return Source(SOURCE_PREFIX + proposal.id, make_model("uniform"), "repulsive", "both", "cumulative", amplitude,
                  proposal.person_part, Dynamics("static"), origin=proposal.id)


class AgreementDesk:
    """The robot's side of proposals: when to propose, the answers, the agreement as a source (module docstring)."""

    def __init__(self, grid, search, keys: Keys, p: dict, book, person_speed: float = 0.85):
        self.grid, self.search, self.keys, self.p, self.book = grid, search, keys, p, book
        self.graph = cell_graph(search)
        self.person_speed = person_speed
        self.counters = {"proposed": 0, "accepted": 0, "redrawn": 0, "rejected": 0, "expired": 0, "ended": 0,
                         "answers_refused": 0}
        self.reset("")

    def reset(self, episode_id: str) -> None:
        self.episode_id = episode_id
        self.current: Proposal | None = None  # the latest proposal (open, in force, or finished)
        self.known: dict[str, str] = {}  # every proposal id made -> its last state
        self.unexplored: np.ndarray | None = None
        self.person_xy: tuple[float, float] | None = None
        self.next_proposal = -math.inf
        self.number = 0

    # --- inputs --------------------------------------------------------------------------------
    def on_map(self, msg: ExplorationMap) -> None:
        if msg.grid_hash == self.search.hash and msg.explored.shape == (self.search.n_cells,) \
                and msg.claimed.shape == (self.search.n_cells,):
            self.unexplored = (msg.explored == 0) & (msg.claimed == 0)
            if self.current is not None and self.current.state in ("accepted", "redrawn"):
                # The person's agreed part is claimed by the explorer: its cells count as unexplored here.
                self.unexplored |= (msg.explored == 0) & self._inside(self.current.person_part)

    def on_people(self, msg: PeopleTracks) -> None:
        partner = next((t for t in msg.tracks if t.track_id == msg.partner_id), None) if msg.partner_id >= 0 else None
        if partner is not None and math.isfinite(partner.x) and math.isfinite(partner.y):
            self.person_xy = (float(partner.x), float(partner.y))

    def _inside(self, shape: Shape) -> np.ndarray:
        return shape.contains(self.search.centers)

    def on_answer(self, msg: ProposalAnswer, now: float) -> Output:
        """Take an answer to the open proposal, or refuse it with the reason."""
        current = self.current
        why = ""
        if msg.proposal_id not in self.known:
            why = f"no proposal {msg.proposal_id!r} was made"
        elif current is None or msg.proposal_id != current.id or current.state != "open":
            why = f"proposal {msg.proposal_id!r} is no longer open (it is {self.known[msg.proposal_id]})"
        elif msg.answer == "redraw":
            why = self._drawing_error(msg.shape)
        if why:
            self.counters["answers_refused"] += 1
            return [self._status(msg, "refused", why, now)]
        if msg.answer == "reject":
            self.next_proposal = now + self.p["proposal_cooldown"]
            return [self._status(msg, "taken", "", now), self._publish(replace(current, state="rejected", stamp=now))]
        if msg.answer == "accept":
            agreed = replace(current, state="accepted", stamp=now)
        else:
            everything = Shape("polygon", points=bounds_box(self.grid.bounds, self.grid.resolution / 2))
            agreed = replace(current, state="redrawn", stamp=now, person_part=msg.shape, robot_part=everything)
        if self.unexplored is not None:
            inside = self._inside(agreed.person_part)
            agreed = replace(agreed, person_cells=int(np.count_nonzero(self.unexplored & inside)),
                             robot_cells=int(np.count_nonzero(self.unexplored & ~inside)))
        self.book.put(agreement_source(agreed, self.p["agreement_amplitude"]))
        return [self._status(msg, "taken", "", now), self._publish(agreed)]

    def _drawing_error(self, shape: Shape | None) -> str:
        if shape is None or shape.kind != "polygon":
            return "a redraw needs the part you take, drawn as an area (a polygon)"
        why = shape.error()
        if why:
            return why
        if not np.all(self.grid.in_bounds(shape.points)):
            return "the part you drew reaches outside the map"
        if not np.any(self._inside(shape)):
            return "the part you drew covers no searchable ground"
        return ""

    # --- the clock -----------------------------------------------------------------------------
    def tick(self, now: float, robot_xy, elapsed: float) -> Output:
        current = self.current
        if current is not None and current.state == "open":
            if now >= current.stamp + current.ttl_s:
                self.next_proposal = now + self.p["proposal_cooldown"]
                return [self._publish(replace(current, state="expired", stamp=now))]
            return []
        if current is not None and current.state in ("accepted", "redrawn"):
            hold = self.p["proposal_hold"]
            if not (self._agreement_done() or (hold > 0 and now >= current.stamp + hold)):
                return []
            self.book.remove(SOURCE_PREFIX + current.id)
            out = [self._publish(replace(current, state="ended", stamp=now))]
            self.next_proposal = now  # what remains is split again at once
            return out + self._propose(now, robot_xy)
        if elapsed < self.p["proposal_first"] or now < self.next_proposal:
            return []
        return self._propose(now, robot_xy)

    def _agreement_done(self) -> bool:
        """Either part has less than proposal_renew_share of the unexplored cells it had when agreed."""
        if self.unexplored is None:
            return False
        inside = self._inside(self.current.person_part)
        share = self.p["proposal_renew_share"]
        person_left = np.count_nonzero(self.unexplored & inside)
        robot_left = np.count_nonzero(self.unexplored & ~inside)
        return person_left < share * max(self.current.person_cells, 1) or robot_left < share * max(self.current.robot_cells, 1)

    def _propose(self, now: float, robot_xy) -> Output:
        if self.unexplored is None or self.person_xy is None or robot_xy is None:
            return []
        if np.count_nonzero(self.unexplored) < self.p["proposal_min_cells"]:
            return []
        # The balance is widened (doubled) until a line separates the two: from some places none is that even
        # (campus C at 915a718: one proposal in 1200 s, then none).
        balance, split = self.p["proposal_balance"], None
        while split is None:
            split = split_area(self.search, self.graph, self.unexplored, robot_xy, self.person_xy, self.p["max_v"],
                               self.person_speed, self.grid.bounds, balance)
            if balance >= 1.0:
                break
            balance = min(1.0, 2.0 * balance if balance > 0 else 0.05)
        if split is None or min(split.robot_cells, split.person_cells) < self.p["proposal_min_cells"] / 4:
            self.next_proposal = now + self.p["proposal_cooldown"]
            return []
        self.number += 1
        proposal = Proposal(stamp=float(now), id=f"{self.keys.rid}-prop{self.number}", rid=self.keys.rid, state="open",
                            robot_part=split.robot_part, person_part=split.person_part, nx=split.nx, ny=split.ny,
                            offset=split.offset, says=split.text(), ttl_s=float(self.p["proposal_ttl"]),
                            robot_cells=split.robot_cells, person_cells=split.person_cells, episode_id=self.episode_id)
        return [self._publish(proposal)]

    def _publish(self, proposal: Proposal) -> tuple[str, Proposal]:
        self.current = proposal
        self.known[proposal.id] = proposal.state
        self.counters["proposed" if proposal.state == "open" else proposal.state] += 1
        return (self.keys.planner_proposal, proposal)

    def _status(self, msg: ProposalAnswer, state: str, reason: str, now: float) -> tuple[str, ProposalStatus]:
        return (self.keys.proposal_status, ProposalStatus(stamp=float(now), proposal_id=msg.proposal_id, hid=msg.hid,
                                                          answer=msg.answer, state=state, reason=reason))

    def end_episode(self, now: float) -> Output:
        """A new episode: the agreement in force ends and nothing is proposed until proposal_first."""
        out: Output = []
        if self.current is not None and self.current.state in ("open", "accepted", "redrawn"):
            self.book.remove(SOURCE_PREFIX + self.current.id)
            out.append(self._publish(replace(self.current, state="ended", stamp=now)))
        return out
