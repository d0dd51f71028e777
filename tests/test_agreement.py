"""Proposals and agreement (issue 18): the split, the proposal's life in the planner, the explorer's claim, the HMI's checks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse.csgraph import dijkstra

from services.params import load_config
from common.contract.keys import Keys
from common.contract.messages import (EpisodeState, ExplorationMap, PeopleTracks, PersonTrack, Pose2D, Proposal,
                                      ProposalAnswer, Shape, SourceSet)
from common.world.halfplane import box, clip_half_plane
from common.world.map_source import search_grid_for
from common.world.maps import load_map
from services.explorer.core import ExplorerCore
from services.hmi.core import HmiCore
from services.planner.agreement import SOURCE_PREFIX, cell_graph, split_area
from services.planner.core import PlannerCore

CFG = load_config(None, [])
KEYS = Keys()
GRID = load_map("plaza")
SEARCH = search_grid_for(GRID, CFG["search"])
WEST, EAST = (1.5, 11.0), (28.5, 11.0)  # free strips at either end of the plaza


def test_half_planes_of_a_box_are_its_two_parts():
    corners = box((0.0, 0.0, 10.0, 4.0))
    right = clip_half_plane(corners, [1.0, 0.0], 6.0)
    left = clip_half_plane(corners, [-1.0, 0.0], -6.0)
    assert Shape("polygon", points=right).area() == pytest.approx(16.0)
    assert Shape("polygon", points=left).area() == pytest.approx(24.0)
    assert clip_half_plane(corners, [1.0, 0.0], 20.0).shape == (0, 2)


def test_the_straight_split_gives_each_agent_its_side_and_follows_the_geodesic_one():
    graph = cell_graph(SEARCH)
    unexplored = np.ones(SEARCH.n_cells, dtype=bool)
    split = split_area(SEARCH, graph, unexplored, WEST, EAST, 0.7, 0.85, GRID.bounds)
    assert split is not None
    for part in (split.robot_part, split.person_part):
        assert part.error() == "" and np.all(GRID.in_bounds(part.points))
    assert bool(split.robot_part.contains(np.array(WEST))) and bool(split.person_part.contains(np.array(EAST)))
    assert split.text() == "I'll take the west part, you take the east"
    # The reference: who reaches each cell first at their speed (the geodesic split), cell by cell.
    dist = dijkstra(graph, indices=[int(SEARCH.cell_id(np.array(WEST))), int(SEARCH.cell_id(np.array(EAST)))])
    reachable = np.isfinite(dist[0])
    robot_first = dist[0] / 0.7 <= dist[1] / 0.85
    on_robot_side = split.robot_part.contains(SEARCH.centers)
    assert np.mean((robot_first == on_robot_side)[reachable]) >= split.agreement - 1e-9 >= 0.85
    assert split.robot_cells + split.person_cells == int(np.count_nonzero(reachable))
    # The robot is slower: its side is the smaller one.
    assert split.robot_cells < split.person_cells
    # With the person in the middle (plaza's origin B), who reaches first leaves the robot 29 %; balanced, the robot
    # takes its share of the speeds (45 %) within 0.1.
    middle = (21.0, 14.0)
    free = split_area(SEARCH, graph, unexplored, WEST, middle, 0.7, 0.85, GRID.bounds)
    fair = split_area(SEARCH, graph, unexplored, WEST, middle, 0.7, 0.85, GRID.bounds, balance=0.1)
    total = fair.robot_cells + fair.person_cells
    assert abs(free.robot_cells / total - 0.7 / 1.55) > 0.1 >= abs(fair.robot_cells / total - 0.7 / 1.55)
    assert fair.agreement < free.agreement
    # Nothing left, or an agent off the cells: no split.
    assert split_area(SEARCH, graph, np.zeros(SEARCH.n_cells, dtype=bool), WEST, EAST, 0.7, 0.85, GRID.bounds) is None
    assert split_area(SEARCH, graph, unexplored, (-5.0, -5.0), EAST, 0.7, 0.85, GRID.bounds) is None
    # A track just off the cells (by a block's wall, south strip) is taken to the nearest cell.
    off = (7.0, 3.4)
    assert int(SEARCH.cell_id(np.array(off))) < 0
    assert split_area(SEARCH, graph, unexplored, off, EAST, 0.7, 0.85, GRID.bounds) is not None


class Desk:
    """A planner with proposals on, fed as the simulator, tracker and explorer would."""

    def __init__(self, **params):
        p = dict(CFG["planner"], proposals=True, proposal_first=5.0, proposal_ttl=10.0, proposal_cooldown=20.0, **params)
        self.core = PlannerCore(GRID, SEARCH, KEYS, p)
        self.now = 0.0
        self.feed(EpisodeState(stamp=0.0, episode_id="e1", phase="running", elapsed=0.0))
        self.feed(Pose2D(stamp=0.0, x=WEST[0], y=WEST[1], theta=0.0))
        self.feed(ExplorationMap(stamp=0.0, grid_hash=SEARCH.hash, explored=np.zeros(SEARCH.n_cells, np.uint8),
                                 claimed=np.zeros(SEARCH.n_cells, np.uint8)))
        track = PersonTrack(track_id=1, x=EAST[0], y=EAST[1], vx=0.0, vy=0.0, confidence=1.0, state="confirmed",
                            last_detection=0.0, partner=True)
        self.feed(PeopleTracks(stamp=0.0, tracks=[track], partner_id=1, partner_seen=True))

    def feed(self, msg) -> list:
        key = {EpisodeState: KEYS.episode_state, Pose2D: KEYS.robot_pose, ExplorationMap: KEYS.explorer_map,
               PeopleTracks: KEYS.tracker_people, ProposalAnswer: KEYS.proposal_answer}[type(msg)]
        return self.core.on_message(key, msg, self.now)

    def until(self, t: float) -> list:
        out = []
        while self.now < t:
            self.now = round(self.now + 0.1, 6)
            out += self.core.agreement.tick(self.now, WEST, self.now)
        return out

    def answer(self, pid: str, answer: str, shape=None) -> list:
        return self.feed(ProposalAnswer(stamp=self.now, proposal_id=pid, hid="h1", answer=answer, shape=shape))


def _of(out, cls):
    return [m for _, m in out if isinstance(m, cls)]


def test_a_proposal_accepted_becomes_the_robots_source_and_stale_or_unknown_answers_are_refused():
    desk = Desk()
    assert desk.until(4.9) == []  # not before proposal_first
    proposal = _of(desk.until(5.2), Proposal)[0]
    assert proposal.state == "open" and proposal.id == "r1-prop1" and "you take the east" in proposal.says
    out = desk.answer("r1-prop1", "accept")
    status, agreed, sources = _of(out, type(out[0][1]))[0], _of(out, Proposal)[0], _of(out, SourceSet)[0]
    assert status.state == "taken" and agreed.state == "accepted"
    source = next(s for s in sources.sources if s.origin == "r1-prop1")
    assert source.sid == SOURCE_PREFIX + "r1-prop1" and source.sign == "repulsive" and source.nature == "cumulative"
    assert np.allclose(source.shape.points, proposal.person_part.points)
    stale = desk.answer("r1-prop1", "reject")[0][1]
    assert stale.state == "refused" and "no longer open (it is accepted)" in stale.reason
    unknown = desk.answer("r1-prop9", "accept")[0][1]
    assert unknown.state == "refused" and "no proposal 'r1-prop9'" in unknown.reason
    assert desk.core.stats()["proposals_answers_refused"] == 2
    # The robot's part searched (its cells explored): the agreement ends and what remains is split again.
    explored = (~proposal.person_part.contains(SEARCH.centers)).astype(np.uint8)
    desk.feed(ExplorationMap(stamp=desk.now, grid_hash=SEARCH.hash, explored=explored, claimed=np.zeros(SEARCH.n_cells, np.uint8)))
    states = [p.state for p in _of(desk.core.tick(desk.now), Proposal)]
    assert states[0] == "ended"
    assert SOURCE_PREFIX + "r1-prop1" not in desk.core.book


def test_a_redraw_must_be_a_valid_area_a_rejection_waits_and_an_open_proposal_expires():
    desk = Desk()
    desk.until(5.2)
    crossed = Shape("polygon", points=np.array([[20.0, 2.0], [29.0, 20.0], [29.0, 2.0], [20.0, 20.0]]))
    refused = desk.answer("r1-prop1", "redraw", crossed)[0][1]
    assert refused.state == "refused" and "crosses itself" in refused.reason
    assert desk.answer("r1-prop1", "redraw")[0][1].reason.startswith("a redraw needs")
    mine = Shape("polygon", points=np.array([[18.0, 0.5], [29.5, 0.5], [29.5, 23.5], [18.0, 23.5]]))
    out = desk.answer("r1-prop1", "redraw", mine)
    agreed = _of(out, Proposal)[0]
    assert agreed.state == "redrawn" and np.allclose(agreed.person_part.points, mine.points)
    source = next(s for s in _of(out, SourceSet)[0].sources if s.origin == "r1-prop1")
    assert np.allclose(source.shape.points, mine.points)

    desk = Desk()
    desk.until(5.2)
    assert _of(desk.answer("r1-prop1", "reject"), Proposal)[0].state == "rejected"
    assert _of(desk.until(25.0), Proposal) == []  # the cooldown
    second = _of(desk.until(25.4), Proposal)[0]
    assert second.id == "r1-prop2" and second.state == "open"
    assert [p.state for p in _of(desk.until(35.6), Proposal)] == ["expired"]
    assert desk.core.stats()["proposals_expired"] == 1


def test_the_explorer_claims_the_persons_agreed_part_while_the_agreement_holds():
    explorer = ExplorerCore(SEARCH, KEYS, dict(CFG["explorer"], persist=False), CFG["search"])
    explorer.on_message(KEYS.episode_state, EpisodeState(stamp=0.0, episode_id="e1", phase="running"), 0.0)
    part = Shape("polygon", points=np.array([[18.0, 0.5], [29.5, 0.5], [29.5, 23.5], [18.0, 23.5]]))
    agreed = Proposal(stamp=1.0, id="r1-prop1", rid="r1", state="accepted", robot_part=part, person_part=part,
                      episode_id="e1")
    out = explorer.on_message(KEYS.planner_proposal, agreed, 1.0)
    inside = part.contains(SEARCH.centers)
    assert explorer.claimed[inside].all() and not explorer.claimed[~inside].any()
    reward = next(m for k, m in out + explorer.tick(1.5) if k == KEYS.explorer_reward)
    assert float(reward.observability[inside].max()) < float(reward.observability[~inside].max())
    explorer.on_message(KEYS.planner_proposal, Proposal(stamp=2.0, id="r1-prop1", rid="r1", state="ended", robot_part=part,
                                                        person_part=part, episode_id="e1"), 2.0)
    assert not explorer.claimed.any()


def test_the_page_refuses_an_answer_to_a_proposal_it_never_showed_or_one_no_longer_open():
    hmi = HmiCore(GRID, SEARCH, KEYS, dict(CFG["hmi"], level=3, level_from_setup=False))
    assert "no proposal 'r1-prop1' was shown" in hmi.answer("r1-prop1", "accept", None, 0.0).error
    part = Shape("polygon", points=np.array([[18.0, 0.5], [29.5, 0.5], [29.5, 23.5], [18.0, 23.5]]))
    open_one = Proposal(stamp=1.0, id="r1-prop1", rid="r1", state="open", robot_part=part, person_part=part, ttl_s=30.0)
    hmi.on_message(KEYS.planner_proposal, open_one, 1.0)
    assert hmi.view(2.0).proposal.id == "r1-prop1"
    assert "unknown answer" in hmi.answer("r1-prop1", "maybe", None, 2.0).error
    result = hmi.answer("r1-prop1", "accept", None, 2.0)
    assert result.ok and result.outputs[0][0] == KEYS.proposal_answer and result.outputs[0][1].answer == "accept"
    hmi.on_message(KEYS.planner_proposal, Proposal(stamp=3.0, id="r1-prop1", rid="r1", state="expired", robot_part=part,
                                                   person_part=part), 3.0)
    assert "no longer open (it is expired)" in hmi.answer("r1-prop1", "accept", None, 3.0).error
    assert hmi.stats()["answers_refused_here"] == 3


def test_an_agreement_ends_after_its_hold_and_what_remains_is_proposed_again():
    desk = Desk(proposal_hold=20.0)
    desk.until(5.2)
    desk.answer("r1-prop1", "accept")
    assert _of(desk.until(25.0), Proposal) == []
    assert [(p.id, p.state) for p in _of(desk.until(25.4), Proposal)] == [("r1-prop1", "ended"), ("r1-prop2", "open")]
    assert SOURCE_PREFIX + "r1-prop1" not in desk.core.book


def test_when_no_line_is_that_even_the_balance_is_widened_until_one_separates_them():
    graph = cell_graph(SEARCH)
    unexplored = np.ones(SEARCH.n_cells, dtype=bool)
    near = (3.0, 11.0)  # the person next to the robot, and a balance of 0: no line is exactly that even
    assert split_area(SEARCH, graph, unexplored, WEST, near, 0.7, 0.85, GRID.bounds, balance=0.0) is None
    desk = Desk(proposal_balance=0.0)
    track = PersonTrack(track_id=1, x=near[0], y=near[1], vx=0.0, vy=0.0, confidence=1.0, state="confirmed",
                        last_detection=0.0, partner=True)
    desk.feed(PeopleTracks(stamp=0.0, tracks=[track], partner_id=1, partner_seen=True))
    proposal = _of(desk.until(5.2), Proposal)[0]
    assert bool(proposal.robot_part.contains(np.array(WEST))) and bool(proposal.person_part.contains(np.array(near)))
