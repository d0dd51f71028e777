"""The director instruction policy and the participant's answers to proposals (issue 18)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from common.contract.keys import Keys
from common.contract.messages import Proposal, Shape
from common.world.halfplane import box, clip_half_plane
from common.world.map_source import search_grid_for
from common.world.maps import load_map
from experiments.episode import run_episode
from experiments.interaction import KINDS, ORDERS
from experiments.setups import EpisodeSpec
from services.hmi.participant_policy import ProposalAnswerer, path_seen, searchable
from services.hmi.view import View
from services.params import load_config

CFG = load_config(None, [])
KEYS = Keys()


def test_the_director_gives_orders_mostly_and_at_least_one_instruction_per_two_minutes():
    # Plaza is searched in ~100 s: one order per 30 s there (the default period suits campus's 20 minutes).
    row, _, extras = run_episode(EpisodeSpec("plaza", "collab_l3_director", "A", 0, 150.0), None,
                                 ["hmi.participant_order_period=30", "hmi.participant_inform_period=40"])
    counts = {k: row[f"instructions_{k}"] for k in KINDS}
    total = sum(counts.values())
    assert total == row["instructions_given"] >= row["duration"] / 120.0
    assert sum(counts[k] for k in ORDERS) >= total / 2
    # Orders are kept until done or cancelled: none of them expires.
    orders = [i for i in extras["instructions"] if i["kind"] in ORDERS and i["op"] == "add"]
    assert orders and all(i["ttl_s"] == 0.0 for i in orders)


def _view(search, **parts) -> View:
    base = View(stamp=10.0, level=3, person=None, detection_radius=5.0, robot=None,
                joint_explored=np.zeros(search.n_cells, dtype=bool), progress=0.0, episode=None)
    return replace(base, **parts)


def test_what_the_robots_whole_path_will_see_and_the_robots_agreed_part_are_left_to_it():
    grid = load_map("plaza")
    search = search_grid_for(grid, CFG["search"])
    obs = search.obs(CFG["search"]["robot_detection_radius"])
    path = np.array([[1.5, 1.5], [28.5, 1.5]])  # the whole south strip, far beyond 5 m of its start
    view = _view(search, path=path)
    seen = path_seen(view, search, obs)
    assert seen[search.cell_id(np.array([[27.0, 1.5], [3.0, 1.5]]))].all()
    mine = searchable(view, search, obs, leave_path=True)
    assert not (mine & seen).any() and mine.any()
    assert searchable(view, search, obs, leave_path=False).all()
    part = Shape("polygon", points=clip_half_plane(box(grid.bounds), [-1.0, 0.0], -15.0))  # x <= 15
    agreed = Proposal(stamp=0.0, id="r1-prop1", rid="r1", state="accepted", robot_part=part, person_part=part)
    mine = searchable(_view(search, proposal=agreed), search, obs, leave_path=False)
    assert mine.any() and (search.centers[mine, 0] <= 15.0).all()


def test_proposals_are_answered_after_the_delay_at_the_configured_rates_and_a_redraw_holds_the_target():
    grid = load_map("plaza")
    search = search_grid_for(grid, CFG["search"])
    hmi = dict(CFG["hmi"], participant_proposal_accept=0.4, participant_proposal_redraw=0.3, participant_answer_delay=4.0)
    answerer = ProposalAnswerer(KEYS, hmi, 3, search, 5.0)
    target = np.array([25.0, 11.0])
    robot_part = Shape("polygon", points=clip_half_plane(box(grid.bounds), [-1.0, 0.0], -15.0))
    person_part = Shape("polygon", points=clip_half_plane(box(grid.bounds), [1.0, 0.0], 15.0))
    answers = []
    for k in range(300):
        p = Proposal(stamp=0.0, id=f"r1-prop{k}", rid="r1", state="open", robot_part=robot_part, person_part=person_part,
                     nx=-1.0, ny=0.0, offset=-15.0, ttl_s=30.0)  # the robot west of x = 15, the person east
        assert answerer.answer(_view(search, proposal=p), target, 100.0 * k) == []  # thinking it over
        out = answerer.answer(_view(search, proposal=p), target, 100.0 * k + 4.0)
        assert len(out) == 1 and out[0][0] == KEYS.proposal_answer and out[0][1].proposal_id == p.id
        assert answerer.answer(_view(search, proposal=p), target, 100.0 * k + 5.0) == []  # answered once
        answers.append(out[0][1])
    share = {a: np.mean([x.answer == a for x in answers]) for a in ("accept", "redraw", "reject")}
    assert abs(share["accept"] - 0.4) < 0.08 and abs(share["redraw"] - 0.3) < 0.08 and abs(share["reject"] - 0.3) < 0.08
    for drawn in (a.shape for a in answers if a.answer == "redraw"):
        assert drawn.error() == "" and bool(drawn.contains(target)) and np.all(grid.in_bounds(drawn.points))
        assert drawn.area() > person_part.area()  # moved 5 m into the robot's part: the person takes more
