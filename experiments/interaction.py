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

import math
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


def _mean(values) -> float:
    values = [float(v) for v in values if isinstance(v, (int, float)) and math.isfinite(float(v))]
    return sum(values) / len(values) if values else math.nan


def report_lines(rows: list[dict], ordered) -> list[str]:
    """`srs report`'s table of what was said, per setup with a person at level 3 ([] when none)."""
    said = [r for r in rows if r["setup"].startswith("collab_l3") and isinstance(r.get("instructions_go_to"), (int, float))
            and math.isfinite(float(r["instructions_go_to"]))]
    if not said:
        return []
    lines = ["Instructions per 2 minutes of episode (all episodes of the setup: their count over their duration), "
             "the share of direct orders (go to, pass through), and the robot's proposals by outcome (summed).", "",
             "| setup | n | per 2 min | " + " | ".join(KINDS) + " | orders (%) | robot idle (%) | proposals | accepted "
             "| redrawn | rejected | expired | answers refused | agreement (% of time) |",
             "|---|---|---|" + "---|" * len(KINDS) + "---|---|---|---|---|---|---|---|---|"]
    for setup in ordered(r["setup"] for r in said):
        chosen = [r for r in said if r["setup"] == setup]
        minutes2 = sum(float(r["duration"]) for r in chosen) / 120.0
        counts = {k: sum(float(r[f"instructions_{k}"]) for r in chosen) for k in KINDS}
        total = sum(counts.values())
        orders = sum(counts[k] for k in ORDERS)

        def total_s(name: str) -> int:
            return int(sum(float(r[name]) for r in chosen))

        agreed = 100.0 * sum(float(r["agreement_s"]) for r in chosen) / max(sum(float(r["duration"]) for r in chosen), 1e-9)
        lines.append(f"| {setup} | {len(chosen)} | {total / minutes2:.2f} | "
                     + " | ".join(f"{counts[k] / minutes2:.2f}" for k in KINDS)
                     + f" | {100.0 * orders / total if total else math.nan:.0f} | {_mean(r['robot_idle'] for r in chosen):.1f} "
                     f"| {total_s('proposals_made')} | {total_s('proposals_accepted')} | {total_s('proposals_redrawn')} "
                     f"| {total_s('proposals_rejected')} | {total_s('proposals_expired')} | {total_s('answers_refused')} "
                     f"| {agreed:.0f} |")
    return lines
