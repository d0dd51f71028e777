"""What the person and the robot said to each other in an episode: instructions by kind, proposals and answers.

A tap on the episode's messages (`experiments.episode`) fills the result row's interaction columns:

    instructions_<kind>     instructions given of each built-in kind (go_to, pass_through, avoid, going_to, been_here)
    proposals_made          proposals the robot made (Proposal in state open)
    proposals_accepted / _redrawn / _rejected / _expired / _ended      how they finished
    answers_refused         answers the planner refused (unknown or stale proposal, a bad drawing)
    agreement_s             seconds an agreement (accepted or redrawn) was in force

    log = InteractionLog(keys); runner.taps.append(log.tap); ...; row.update(log.row(elapsed_now))
"""

from __future__ import annotations

from typing import Any

from common.contract.instructions import BUILT_IN
from common.contract.messages import Instruction, Proposal, ProposalStatus

KINDS = tuple(k.name for k in BUILT_IN)
ENDINGS = ("accepted", "redrawn", "rejected", "expired", "ended")
FIELDS = (*(f"instructions_{k}" for k in KINDS), "proposals_made", *(f"proposals_{s}" for s in ENDINGS),
          "answers_refused", "agreement_s")
ORDERS = ("go_to", "pass_through")  # the direct orders (the rest inform)


class InteractionLog:
    def __init__(self, keys, clock):
        self.keys, self.clock = keys, clock  # clock(): the episode's elapsed time
        self.counts = dict.fromkeys(FIELDS, 0)
        self.counts["agreement_s"] = 0.0
        self.agreed_since: float | None = None
        self.events: list[dict[str, Any]] = []  # proposals and answers, for the episode's record

    def tap(self, key: str, msg: Any, now: float) -> None:
        t = self.clock()
        if key == self.keys.hmi_instruction and isinstance(msg, Instruction) and msg.op == "add":
            name = f"instructions_{msg.kind}"
            if name in self.counts:
                self.counts[name] += 1
        elif key == self.keys.planner_proposal and isinstance(msg, Proposal):
            self.events.append({"t": t, "proposal": msg.id, "state": msg.state, "says": msg.says,
                                "robot_cells": msg.robot_cells, "person_cells": msg.person_cells})
            self.counts["proposals_made" if msg.state == "open" else f"proposals_{msg.state}"] += 1
            if msg.state in ("accepted", "redrawn"):
                self.agreed_since = t
            elif self.agreed_since is not None:
                self.counts["agreement_s"] += t - self.agreed_since
                self.agreed_since = None
        elif key == self.keys.proposal_status and isinstance(msg, ProposalStatus):
            self.events.append({"t": t, "proposal": msg.proposal_id, "answer": msg.answer, "verdict": msg.state,
                                "reason": msg.reason})
            if msg.state == "refused":
                self.counts["answers_refused"] += 1

    def row(self) -> dict[str, Any]:
        out = dict(self.counts)
        if self.agreed_since is not None:
            out["agreement_s"] += self.clock() - self.agreed_since
        return out
