"""What was said in an episode (issue 18): instructions by kind, proposals by outcome, and the report's table of them."""

from __future__ import annotations

import math

import numpy as np

from common.contract.keys import Keys
from common.contract.messages import Instruction, Proposal, ProposalStatus, Shape
from experiments.interaction import FIELDS, InteractionLog, report_lines
from experiments.records import RESULT_FIELDS

KEYS = Keys()
PART = Shape("polygon", points=np.array([[0.0, 0.0], [5.0, 0.0], [5.0, 5.0]]))


def test_the_log_counts_instructions_by_kind_and_proposals_by_outcome_with_the_agreements_time():
    clock = [0.0]
    log = InteractionLog(KEYS, lambda: clock[0])
    circle = Shape("circle", x=1.0, y=1.0, r=1.0)
    for kind, op in (("go_to", "add"), ("go_to", "cancel"), ("pass_through", "add"), ("been_here", "add")):
        log.tap(KEYS.hmi_instruction, Instruction(id="i", hid="h1", kind=kind, op=op, shape=circle), 0.0)

    def proposal(state):
        return Proposal(stamp=clock[0], id="r1-prop1", rid="r1", state=state, robot_part=PART, person_part=PART)

    log.tap(KEYS.planner_proposal, proposal("open"), 0.0)
    clock[0] = 10.0
    log.tap(KEYS.planner_proposal, proposal("accepted"), 10.0)
    log.tap(KEYS.proposal_status, ProposalStatus(stamp=10.0, proposal_id="x", hid="h1", answer="accept", state="refused",
                                                 reason="no proposal 'x' was made"), 10.0)
    clock[0] = 40.0
    log.tap(KEYS.planner_proposal, proposal("ended"), 40.0)
    clock[0] = 50.0
    log.tap(KEYS.planner_proposal, proposal("redrawn"), 50.0)
    clock[0] = 60.0
    row = log.row()
    assert set(FIELDS) <= set(RESULT_FIELDS) and set(row) == set(FIELDS)
    assert (row["instructions_go_to"], row["instructions_pass_through"], row["instructions_been_here"]) == (1, 1, 1)
    assert row["instructions_avoid"] == row["instructions_going_to"] == 0
    assert (row["proposals_made"], row["proposals_accepted"], row["proposals_ended"], row["proposals_redrawn"]) == (1, 1, 1, 1)
    assert row["answers_refused"] == 1 and math.isclose(row["agreement_s"], 30.0 + 10.0)


def test_the_report_gives_instructions_per_two_minutes_by_kind_and_the_share_of_orders():
    base = {k: 0 for k in FIELDS}
    rows = [dict(base, setup="collab_l3_director", duration=240.0, robot_idle=20.0, instructions_go_to=3,
                 instructions_pass_through=1, instructions_been_here=2, instructions_avoid=1, instructions_going_to=1,
                 proposals_made=2, proposals_accepted=1, agreement_s=120.0),
            dict(base, setup="collab_l1", duration=240.0, robot_idle=30.0)]
    lines = report_lines(rows, lambda names: sorted(set(names)))
    (line,) = [x for x in lines if x.startswith("| collab_l3_director")]
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[:8] == ["collab_l3_director", "1", "4.00", "1.50", "0.50", "0.50", "0.50", "1.00"]
    assert cells[8] == "50" and cells[10:12] == ["2", "1"] and cells[-1] == "50"
    assert report_lines([rows[1]], sorted) == []  # nothing said at level 1
