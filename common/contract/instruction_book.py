"""The instructions one consumer holds: add and cancel events, the HMI's set, expiry, ids and answers.

The planner and the explorer both act on the person's instructions (each on the kinds whose
`common.contract.instructions.InstructionKind` names it a consumer) and keep the same books around
different effects, so the books are written once, here. The consumer supplies what is its own:
``accept(instruction, now) -> (payload, reason)`` says what it makes of a new instruction (the
planner: a source id; the explorer: the cells it covers) or why it refuses it — with a third
element, the state of the answer (the planner's ``unreachable``; else ``refused``) —, ``release(held)``
undoes that, and ``on_answer()`` runs after every answer (the explorer writes its state then)::

    book = InstructionBook("planner", keys, accept=place_source, release=remove_source, counters=core.counters)
    out = book.on_instruction(msg, now)    # an add or cancel event
    out = book.on_set(msg, now)            # the HMI's latched set: adds what is new, ends what left it
    out = book.upkeep(now, check)          # expiry; then check(held) -> '' or why it completed
    book.held                              # id -> Held(instruction, payload, inside_since), in acceptance order

The rules, the same for both consumers:

* an instruction of another consumer's kind is counted (``instructions_for_others``) and ignored;
* an id answered before (held or not) is not answered again (``instruction_repeats``): the HMI
  republishes its set every second and a restarted consumer gets it back; the last `MAX_ANSWERED`
  answers are remembered;
* an id that cannot name a status key is dropped, counted (``unanswerable_instruction_ids``);
* new instructions beyond `INSTRUCTIONS_PER_S_PER_AUTHOR` (burst `INSTRUCTION_BURST`, per ``hid``)
  are dropped unanswered, counted (``instructions_over_rate``): a flood is not amplified into as
  many answers, and an instruction still in the HMI's set is taken when the author's rate allows;
* an add that has already expired is answered ``expired``; one whose place is not valid for its
  kind (`Shape.error`, the kind's `ShapeRule`) or that ``accept`` refuses is answered ``refused``
  (or the state ``accept`` names) with the reason (``instructions_refused``); else it is held and
  answered ``accepted``;
* a cancel of a held instruction ends it as ``cancelled``; of any other, it is counted
  (``cancel_of_unknown_instruction``);
* the set is authoritative for what it predates: a held instruction missing from a set stamped at or
  after it ends as ``expired`` or ``cancelled`` (one newer than the set may not be in it yet); a set
  stamped more than `common.contract.clock.MAX_JUMP` ahead of the consumer's clock is refused and
  counted (``instruction_sets_from_the_future``): one set stamped 1e12 would otherwise end them all;
* every answer is an `InstructionStatus` on the instruction's own status key.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable

from common.contract import instructions
from common.contract.clock import MAX_JUMP
from common.contract.keys import Keys
from common.contract.messages import (INSTRUCTION_BURST, INSTRUCTIONS_PER_S_PER_AUTHOR, Instruction, InstructionSet,
                                      InstructionStatus)

log = logging.getLogger("srs.instructions")

Outputs = list[tuple[str, Any]]
MAX_ANSWERED = 10_000  # answers remembered (oldest forgotten first): the state file stays small
MAX_AUTHORS = 64  # authors with a rate of their own; any more share one
RATE_LOG_S = 10.0  # an author over its rate is logged at most this often


class AuthorRate:
    """A token bucket per author on the consumer's clock: ``per_s`` sustained, ``burst`` at once."""

    def __init__(self, per_s: float = INSTRUCTIONS_PER_S_PER_AUTHOR, burst: int = INSTRUCTION_BURST):
        self.per_s, self.burst = per_s, burst
        self._buckets: dict[str, tuple[float, float]] = {}  # author -> (tokens, time of the last refill)

    def allow(self, author: str, now: float) -> bool:
        if author not in self._buckets and len(self._buckets) >= MAX_AUTHORS:
            author = "*"
        tokens, last = self._buckets.get(author, (float(self.burst), now))
        tokens = min(float(self.burst), tokens + max(0.0, now - last) * self.per_s)  # a clock gone back refills nothing
        allowed = tokens >= 1.0
        self._buckets[author] = (tokens - 1.0 if allowed else tokens, now)
        return allowed


@dataclass
class Held:
    """An instruction a consumer accepted, and what it made of it."""

    instruction: Instruction
    payload: Any = None  # the consumer's own: the planner's source id, the explorer's cells
    inside_since: float = math.nan  # since when the robot has been inside the place (completion rules; the planner's)


class InstructionBook:
    """One consumer's held instructions and answers (see the module docstring)."""

    def __init__(self, consumer: str, keys: Keys, accept: Callable[[Instruction, float], tuple],
                 release: Callable[[Held], None] | None = None, on_answer: Callable[[], None] | None = None,
                 counters: Counter | None = None):
        if consumer not in instructions.CONSUMERS:
            raise ValueError(f"consumer {consumer!r} is not one of {', '.join(instructions.CONSUMERS)}")
        self.consumer = consumer
        self.keys = keys
        self.accept = accept
        self.release = release
        self.on_answer = on_answer
        self.counters = counters if counters is not None else Counter()
        self.held: dict[str, Held] = {}
        self.answered: dict[str, str] = {}  # instruction id -> the last state answered
        self.rate = AuthorRate()
        self._rate_logged = -math.inf

    def __len__(self) -> int:
        return len(self.held)

    def mine(self, instruction: Instruction) -> bool:
        """Does this consumer act on the instruction's kind, and is it for this robot (or for every robot)?"""
        spec = instructions.get(instruction.kind)
        addressed = not instruction.robot or instruction.robot == self.keys.rid
        return spec is not None and self.consumer in spec.consumers and addressed

    # --- what arrives ----------------------------------------------------------------------------

    def on_instruction(self, instruction: Instruction, now: float) -> Outputs:
        if not self.mine(instruction):
            self.counters["instructions_for_others"] += 1
            return []
        if instruction.op == "cancel":
            if instruction.id not in self.held:
                self.counters["cancel_of_unknown_instruction"] += 1
                return []
            return self.end(instruction.id, "cancelled", "cancelled by the person", now)
        return self._add(instruction, now)

    def on_set(self, active: InstructionSet, now: float) -> Outputs:
        if active.stamp > now + MAX_JUMP:
            self.counters["instruction_sets_from_the_future"] += 1
            return []
        out: Outputs = []
        listed = {i.id for i in active.instructions}
        for instruction in active.instructions:
            out += self.on_instruction(instruction, now)
        for iid in [iid for iid, h in self.held.items() if iid not in listed and h.instruction.stamp <= active.stamp]:
            ended = "expired" if self.held[iid].instruction.expired(now) else "cancelled"
            out += self.end(iid, ended, "no longer in the HMI's active set", now)
        return out

    def upkeep(self, now: float, check: Callable[[Held], str] | None = None) -> Outputs:
        """End what expired; ``check(held)`` returns why a held instruction is complete ('' if it is not)."""
        out: Outputs = []
        for iid, held in list(self.held.items()):
            if held.instruction.expired(now):
                out += self.end(iid, "expired", "its time to live is over", now)
            elif check is not None:
                reason = check(held)
                if reason:
                    out += self.end(iid, "completed", reason, now)
        return out

    # --- what the consumer does --------------------------------------------------------------------

    def end(self, iid: str, state: str, reason: str, now: float) -> Outputs:
        """Stop holding an instruction (completed, cancelled, expired) and say so."""
        held = self.held.pop(iid, None)
        if held is None:
            return []
        if self.release is not None:
            self.release(held)
        return self._answer(iid, state, reason, now)

    def clear(self) -> None:
        """Forget what is held without answering (a new episode); what was answered stays answered."""
        for held in list(self.held.values()):
            if self.release is not None:
                self.release(held)
        self.held.clear()

    def restore(self, held: list[Instruction], answered: dict[str, str], now: float) -> None:
        """Take back a saved state: the instructions in force (still accepted) and every answer given."""
        self.answered = dict(list(answered.items())[-MAX_ANSWERED:])
        for instruction in held:
            if not self.mine(instruction) or instructions.kind(instruction.kind).place_error(instruction.shape):
                continue
            payload, reason, *_ = self.accept(instruction, now)
            if not reason:
                self.held[instruction.id] = Held(instruction, payload)

    # --- internals --------------------------------------------------------------------------------

    def _add(self, instruction: Instruction, now: float) -> Outputs:
        iid = instruction.id
        if iid in self.held or iid in self.answered:
            self.counters["instruction_repeats"] += 1
            return []
        try:
            self.keys.instruction_status_for(iid)
        except ValueError as exc:
            self.counters["unanswerable_instruction_ids"] += 1
            log.warning("%s: cannot answer instruction %r: %s", self.consumer, iid[:80], exc)
            return []
        if not self.rate.allow(instruction.hid, now):
            self.counters["instructions_over_rate"] += 1
            if now - self._rate_logged >= RATE_LOG_S or now < self._rate_logged:
                self._rate_logged = now
                log.warning("%s: more than %g instructions a second from %r: dropped (%d so far)", self.consumer,
                            self.rate.per_s, instruction.hid, self.counters["instructions_over_rate"])
            return []
        if instruction.expired(now):
            return self._answer(iid, "expired", "it had expired when it arrived", now)
        reason = instructions.kind(instruction.kind).place_error(instruction.shape)
        payload, state = None, "refused"
        if not reason:
            payload, reason, *named = self.accept(instruction, now)
            state = named[0] if named else state
        if reason:
            self.counters["instructions_refused"] += 1
            return self._answer(iid, state, reason, now)
        self.held[iid] = Held(instruction, payload)
        log.info("%s: accepted %s %s", self.consumer, instruction.kind, iid)
        return self._answer(iid, "accepted", "", now)

    def _answer(self, iid: str, state: str, reason: str, now: float) -> Outputs:
        self.answered.pop(iid, None)  # re-inserted: the most recent answers are the ones kept
        self.answered[iid] = state
        while len(self.answered) > MAX_ANSWERED:
            del self.answered[next(iter(self.answered))]
        if self.on_answer is not None:
            self.on_answer()
        return [(self.keys.instruction_status_for(iid),
                 InstructionStatus(stamp=now, instruction_id=iid, consumer=self.consumer, state=state, reason=reason))]
