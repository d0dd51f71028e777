"""Study mode: a participant's session — counterbalanced setups, episodes per origin, the two questions.

`StudyPlan` is the pure schedule; `Study` keeps the records. A session is: demographics (age,
self-rated robotics knowledge 1-7, as the paper reports), then for each setup in the
participant's counterbalanced order one task-mode episode per origin — with the same object seed
for an origin in every setup, so setups are compared on the same hidden objects — then the
paper's two 7-point questions. Pause and resume are the page's episode buttons.

    plan = StudyPlan(order_index=2)               # the third row of the balanced Latin square
    plan.current()                                # ("collab_l2", "A", seed) for the next episode
    study = Study("study/", grid, search)         # `srs hmi --study study/`
    reply, control = study.handle({"action": "begin", "participant": "p07", "age": 31, "knowledge": 4}, now)

Records go to ``<folder>/<participant>-<UTC time>/`` (a new folder per session; files are created
exclusively and only appended to, so nothing is ever overwritten):

    session.json          participant, age, knowledge, setup order, seeds, world
    records.jsonl         {"type": "episode" | "survey" | "instruction", "participant", "setup", "level", ...}
    episodes.csv          one row per episode (`EPISODE_FIELDS`, named as the experiments' results.csv)
    surveys.csv           one row per setup: efficiency, changed_plans (1-7)
    episode-<id>.rrd      one Rerun recording per episode (the node's `common.viz.recorder.EpisodeRecorder`)

The survey keys match `experiments.report.SURVEY_QUESTIONS`, so ``srs report`` reads study folders.
"""

from __future__ import annotations

import csv
import json
import math
import re
import time
from dataclasses import dataclass
from pathlib import Path

from common.contract.messages import ControlReply, ControlRequest, EpisodeState, Instruction
from services.hmi.view import SETUP_LEVELS

# The setups a participant takes part in (robot_only needs nobody at the screen).
STUDY_SETUPS = ("person_only", "collab_l1", "collab_l2", "collab_l3")
STUDY_ORIGINS = ("A", "B", "C")
SEED_BASE = 1000  # the object seed of origin k is SEED_BASE + k, in every setup and for every participant
EPISODE_TIMEOUT = 600.0  # s, as the simulator's default
QUESTIONS = (("efficiency", "Did you perceive the robot's plan as efficient?"),
             ("changed_plans", "How much did you change your plans because of the robot's actions?"))
EPISODE_FIELDS = ("participant", "episode", "world", "setup", "origin", "seed", "mode", "end", "duration", "timeout",
                  "p_end", "found_time", "found_by", "instructions_given")
_PARTICIPANT_ID = re.compile(r"^[A-Za-z0-9_-]{1,32}$")


def williams_square(n: int) -> list[list[int]]:
    """A balanced Latin square (Williams design) for an even n: each item in each position once, and each
    item follows every other item once — order and carry-over effects are balanced over n participants."""
    first = [0]
    low, high = 1, n - 1
    while len(first) < n:
        first.append(low)
        low += 1
        if len(first) < n:
            first.append(high)
            high -= 1
    return [[(item + row) % n for item in first] for row in range(n)]


@dataclass
class StudyPlan:
    """Which episode comes next for one participant."""

    order_index: int
    setup_index: int = 0
    origin_index: int = 0
    awaiting_survey: bool = False

    @property
    def order(self) -> list[str]:
        rows = williams_square(len(STUDY_SETUPS))
        return [STUDY_SETUPS[i] for i in rows[self.order_index % len(rows)]]

    @property
    def done(self) -> bool:
        return self.setup_index >= len(STUDY_SETUPS)

    def current(self) -> tuple[str, str, int]:
        origin = STUDY_ORIGINS[self.origin_index]
        return self.order[self.setup_index], origin, SEED_BASE + self.origin_index

    def episode_done(self) -> None:
        self.origin_index += 1
        if self.origin_index >= len(STUDY_ORIGINS):
            self.origin_index = 0
            self.awaiting_survey = True

    def survey_done(self) -> None:
        self.awaiting_survey = False
        self.setup_index += 1


class StudyError(ValueError):
    """A study request that cannot be honoured; the text is shown on the page."""


def _whole(value, name: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise StudyError(f"{name} must be a whole number from {lo} to {hi}, got {value!r}")
    return value


class Study:
    """The records of study sessions in one folder (see the module docstring)."""

    def __init__(self, folder: str | Path, grid, search):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.world = grid.name
        self.session: Path | None = None
        self.participant = ""
        self.plan: StudyPlan | None = None
        self.pending_episode = ""  # the episode we started and wait to finish
        self.instructions_in_episode = 0
        self.message = ""

    # --- what the page asks -----------------------------------------------------------------------

    def handle(self, request: dict, now: float) -> tuple[dict, ControlRequest | None]:
        """(the state for the page, a control request to send to the simulator or None)."""
        action = request.get("action")
        try:
            if action == "begin":
                self._begin(request)
            elif action == "start":
                control = self._start()  # sets the message when it cannot start
                return self.state(), control
            elif action == "answer":
                self._answer(request, now)
            elif action != "state":
                raise StudyError(f"unknown study action {action!r}")
            self.message = ""
        except StudyError as exc:
            self.message = str(exc)
        return self.state(), None

    def on_control_reply(self, reply: ControlReply | None) -> None:
        if reply is not None and reply.ok and reply.state is not None:
            self.pending_episode = reply.state.episode_id
            self.instructions_in_episode = 0
            self.message = ""
        else:
            self.message = "the simulator did not start the episode: " + (reply.message if reply else "no answer")

    def on_message(self, key: str, msg, now: float) -> None:
        if isinstance(msg, EpisodeState) and self.pending_episode and msg.episode_id == self.pending_episode \
                and msg.phase == "finished":
            self._episode_finished(msg, now)

    def on_instruction(self, instruction: Instruction, now: float) -> None:
        if self.plan is None or self.plan.done or not self.pending_episode:
            return
        self.instructions_in_episode += 1
        setup = self.plan.current()[0]
        shape = instruction.shape
        self._append_jsonl({"type": "instruction", "participant": self.participant, "setup": setup,
                            "level": SETUP_LEVELS.get(setup), "episode": self.pending_episode, "t": now,
                            "instruction": {"id": instruction.id, "kind": instruction.kind, "ttl_s": instruction.ttl_s,
                                            "shape": {"kind": shape.kind, "x": shape.x, "y": shape.y, "r": shape.r,
                                                      "points": shape.points.tolist()}}})

    def recording_folder(self) -> Path | None:
        """Where the episode recordings go: the folder of the session in progress, None before a participant has
        begun and once the study is complete (read from the node's recording thread; an attribute read is atomic)."""
        plan = self.plan
        return self.session if plan is not None and not plan.done else None

    def state(self) -> dict:
        out = {"type": "study", "active": self.plan is not None, "message": self.message, "questions": QUESTIONS}
        if self.plan is not None:
            out.update(participant=self.participant, order=self.plan.order, done=self.plan.done,
                       awaiting_survey=self.plan.awaiting_survey, running=bool(self.pending_episode),
                       folder=str(self.session))
            if not self.plan.done:
                setup, origin, seed = self.plan.current()
                out.update(setup=setup, origin=origin, seed=seed, setup_number=self.plan.setup_index + 1,
                           setups=len(STUDY_SETUPS), episode_number=self.plan.origin_index + 1, episodes=len(STUDY_ORIGINS))
        return out

    # --- the steps ------------------------------------------------------------------------------------

    def _begin(self, request: dict) -> None:
        if self.plan is not None and not self.plan.done:
            raise StudyError(f"participant {self.participant} is still in the study")
        participant = request.get("participant")
        if not isinstance(participant, str) or not _PARTICIPANT_ID.match(participant):
            raise StudyError("participant id: 1-32 letters, digits, '-' or '_'")
        age = _whole(request.get("age"), "age", 10, 120)
        knowledge = _whole(request.get("knowledge"), "robotics knowledge", 1, 7)
        order_index = sum(1 for p in self.folder.iterdir() if (p / "session.json").exists())
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        session = self.folder / f"{participant}-{stamp}"
        suffix = 1
        while session.exists():  # two sessions in one second: never reuse a folder
            session = self.folder / f"{participant}-{stamp}-{suffix}"
            suffix += 1
        session.mkdir()
        plan = StudyPlan(order_index)
        with open(session / "session.json", "x") as f:
            json.dump({"participant": participant, "age": age, "knowledge": knowledge, "order_index": order_index,
                       "setup_order": plan.order, "origins": list(STUDY_ORIGINS),
                       "seeds": {o: SEED_BASE + i for i, o in enumerate(STUDY_ORIGINS)}, "world": self.world,
                       "started_utc": stamp}, f, indent=2)
        with open(session / "episodes.csv", "x", newline="") as f:
            csv.writer(f).writerow(EPISODE_FIELDS)
        with open(session / "surveys.csv", "x", newline="") as f:
            csv.writer(f).writerow(["participant", "setup", "level", *[q for q, _ in QUESTIONS]])
        self.session, self.participant, self.plan = session, participant, plan
        self.pending_episode = ""

    def _start(self) -> ControlRequest | None:
        if self.plan is None:
            self.message = "begin the study first (participant id, age, knowledge)"
            return None
        if self.plan.done or self.plan.awaiting_survey:
            self.message = "answer the questions first" if self.plan.awaiting_survey else "the study is complete"
            return None
        if self.pending_episode:
            self.message = "the episode is still running"
            return None
        setup, origin, seed = self.plan.current()
        return ControlRequest(op="reset", origin=origin, seed=seed, setup=setup, mode="task", timeout=EPISODE_TIMEOUT)

    def _episode_finished(self, state: EpisodeState, now: float) -> None:
        setup, origin, seed = self.plan.current()
        end = "found" if state.found else ("timeout" if state.elapsed >= state.timeout - 1e-6 else "stopped")
        row = {"participant": self.participant, "episode": state.episode_id, "world": state.world or self.world,
               "setup": setup, "origin": origin, "seed": seed, "mode": state.mode, "end": end, "duration": state.elapsed,
               "timeout": state.timeout, "p_end": state.progress,
               "found_time": state.found_time if math.isfinite(state.found_time) else "",
               "found_by": state.found_by, "instructions_given": self.instructions_in_episode}
        self._append_jsonl({"type": "episode", "level": SETUP_LEVELS.get(setup), "t": now, **row})
        with open(self.session / "episodes.csv", "a", newline="") as f:
            csv.writer(f).writerow([row[k] for k in EPISODE_FIELDS])
        self.pending_episode = ""
        self.plan.episode_done()

    def _answer(self, request: dict, now: float) -> None:
        if self.plan is None or not self.plan.awaiting_survey:
            raise StudyError("no questions are waiting for an answer")
        answers = {q: _whole(request.get(q), label, 1, 7) for q, label in QUESTIONS}
        setup = self.plan.current()[0]
        level = SETUP_LEVELS.get(setup)
        self._append_jsonl({"type": "survey", "participant": self.participant, "setup": setup, "level": level, "t": now,
                            "answers": answers})
        with open(self.session / "surveys.csv", "a", newline="") as f:
            csv.writer(f).writerow([self.participant, setup, level if level else "", *answers.values()])
        self.plan.survey_done()

    def _append_jsonl(self, record: dict) -> None:
        with open(self.session / "records.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")
