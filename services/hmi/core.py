"""The HMI's pure core: the topics a person's view is made of, the instruction manager, teleop limits.

`ViewInputs` keeps the latest message of each topic the view is built from (the simulator's truth,
the robot's pose, the explorer's belief, the planner's path and sources, the episode state); the web
server (`HmiCore`) and the virtual participant (`services.hmi.participant`) both use it, so they
see exactly the same thing at a level.

    core = HmiCore(grid, search, keys, cfg["hmi"], detection_radius=cfg["search"]["human_detection_radius"])
    runner = LocalRunner([sim, core])           # or over the bus, with the web page (services.hmi.node)
    core.view(now)                              # the current View (services.hmi.view)
    core.command(0.4, -0.2, now)                # -> [(keys.human_cmd_vel, HumanCommand)], clamped to max_speed
    core.place("go_to", Shape("circle", x=5, y=5, r=1), now)   # -> Result (ok, error, outputs)
    core.that_is_me(4, now)                     # -> [(keys.tracker_partner, PartnerChoice)] ("that's me")
"""

from __future__ import annotations

import math

from common.contract.episodes import EpisodeWatch
from common.contract.keys import Keys
from common.contract.messages import (
    EpisodeState,
    ExplorationMap,
    HumanCommand,
    InstructionStatus,
    Path,
    PeopleTracks,
    Pose2D,
    Proposal,
    ProposalAnswer,
    ProposalStatus,
    Shape,
    SourceSet,
    Truth,
)
from common.runtime import Core, Output, Subscription
from services.hmi.instructions import InstructionLimits, InstructionManager, Result
from services.hmi.partner import PartnerWatch
from services.hmi.view import View, build_view, level_for


class ViewInputs:
    """The latest message of each topic a View is made of."""

    def __init__(self, keys: Keys, person: str = "partner"):
        self.keys = keys
        self.person = person  # the truth's pid of the person this view is for
        self.topics = {
            keys.sim_truth: Truth,
            keys.robot_pose: Pose2D,
            keys.explorer_map: ExplorationMap,
            keys.planner_path: Path,
            keys.planner_sources: SourceSet,
            keys.episode_state: EpisodeState,
            keys.planner_proposal: Proposal,
        }
        self.latest: dict[str, object] = {}
        self.answer: ProposalStatus | None = None  # the planner's verdict on this person's last answer

    def subscriptions(self) -> list[Subscription]:
        return [Subscription(key, cls, latest_only=True, fetch_latest=True) for key, cls in self.topics.items()] + [
            Subscription(self.keys.proposal_status, ProposalStatus, latest_only=False)]

    def update(self, key: str, msg: object) -> bool:
        """Keep msg if it is one of the view's topics; True when it was."""
        if key == self.keys.proposal_status and isinstance(msg, ProposalStatus):
            if msg.hid == self.keys.hid:  # another person's answer is not ours to show
                self.answer = msg
            return True
        if key in self.topics and isinstance(msg, self.topics[key]):
            self.latest[key] = msg
            return True
        return False

    @property
    def episode(self) -> EpisodeState | None:
        return self.latest.get(self.keys.episode_state)

    def view(self, level: int, search, instructions=(), detection_radius: float = 5.0, now: float | None = None,
             partner=None) -> View:
        get = self.latest.get
        k = self.keys
        return build_view(level=level, search=search, truth=get(k.sim_truth), robot_pose=get(k.robot_pose),
                          explorer_map=get(k.explorer_map), path=get(k.planner_path), episode=get(k.episode_state),
                          instructions=instructions, sources=get(k.planner_sources), detection_radius=detection_radius,
                          now=now, partner_status=partner, person_pid=self.person, proposal=get(k.planner_proposal),
                          proposal_answer=self.answer)

    def answer_proposal(self, proposal_id: str, answer: str, shape: Shape | None, level: int, now: float) -> Result:
        """The person's answer to the open proposal, checked against what the person sees; the planner decides.

        Refused here with the reason (and nothing published): below level 3, an id the person was never shown, a
        proposal no longer open, an unknown answer, a redraw that is not a valid area.
        """
        shown = self.latest.get(self.keys.planner_proposal)
        why = ""
        if level < 3:
            why = f"proposals are answered at communication level 3 (this page is at level {level})"
        elif answer not in ("accept", "reject", "redraw"):
            why = f"unknown answer {answer!r}: accept, reject or redraw"
        elif shown is None or proposal_id != shown.id:
            why = f"no proposal {proposal_id!r} was shown to you"
        elif shown.state != "open":
            why = f"proposal {proposal_id!r} is no longer open (it is {shown.state})"
        elif answer == "redraw" and (shape is None or shape.kind != "polygon"):
            why = "a redraw needs the part you take, drawn as an area"
        elif answer == "redraw" and shape.error():
            why = shape.error()
        if why:
            return Result(False, why)
        msg = ProposalAnswer(stamp=float(now), proposal_id=proposal_id, hid=self.keys.hid, answer=answer,
                             shape=shape if answer == "redraw" else None)
        return Result(True, "", None, [(self.keys.proposal_answer, msg)])


def clamp_speed(vx: float, vy: float, max_speed: float) -> tuple[float, float]:
    """The command scaled down (direction kept) to at most max_speed; non-numbers become a stop."""
    if not (math.isfinite(vx) and math.isfinite(vy)):
        return 0.0, 0.0
    speed = math.hypot(vx, vy)
    if speed > max_speed:
        return vx * max_speed / speed, vy * max_speed / speed
    return vx, vy


class HmiCore(Core):
    """What the web server runs: the view inputs, the instructions and the person's commands."""

    name = "hmi"

    def __init__(self, grid, search, keys: Keys, hmi: dict, detection_radius: float = 5.0, id_prefix: str | None = None,
                 study=None):
        self.grid, self.search, self.keys, self.hmi = grid, search, keys, hmi
        self.study = study  # study mode's records (`services.hmi.study.Study`): told of every message
        self.drove = False  # a command went out in the person's name: leaving stops the avatar
        self.tick_hz = float(hmi["view_hz"])
        self.detection_radius = detection_radius
        self.inputs = ViewInputs(keys, hmi["person"])
        self.manager = InstructionManager(grid, keys, InstructionLimits.from_section(hmi), id_prefix=id_prefix)
        # The page (not the participant) also tells the person whether the robot knows who they are.
        self.partner = PartnerWatch(hmi["partner_lost_after"], hmi["partner_min_confidence"])
        self.subscriptions = self.inputs.subscriptions() + [
            Subscription(keys.instruction_status, InstructionStatus, latest_only=False),
            Subscription(keys.tracker_people, PeopleTracks, latest_only=True)]
        self.episode = EpisodeWatch()
        self._first_episode = True
        self.counters = {"commands": 0, "commands_clamped": 0, "placed": 0, "refused_here": 0, "answers": 0,
                         "answers_refused_here": 0}
        # Messages from the robot's side (its pose, the truth around it, its belief and plan): the page's server
        # watches this grow to tell the person when the link to the robot is lost.
        self.robot_keys = frozenset((keys.robot_pose, keys.sim_truth, keys.explorer_map, keys.planner_path))
        self.heard_from_robot = 0

    @property
    def level(self) -> int:
        episode = self.inputs.episode
        return level_for(episode.setup if episode else None, self.hmi["level"], self.hmi["level_from_setup"])

    def on_message(self, key: str, msg, now: float) -> Output:
        if self.study is not None:
            self.study.on_message(key, msg, now)
        if key in self.robot_keys:
            self.heard_from_robot += 1
        if isinstance(msg, InstructionStatus):
            return self.manager.on_status(msg, now)
        if isinstance(msg, PeopleTracks):
            self.partner.update(msg, now)
            return []
        verdict = self.episode.update(msg) if isinstance(msg, EpisodeState) else ""
        if verdict == "ignored":  # an idle simulator, a late message, another run's: not the person's episode
            return []
        self.inputs.update(key, msg)
        if verdict == "new":
            first = self._first_episode
            self._first_episode = False
            self.partner.reset()
            if not first:  # a new episode starts with no instructions from the last one
                return self.manager.clear(now)
        return []

    def tick(self, now: float) -> Output:
        return self.manager.tick(now)

    def on_clock_jump(self, now: float) -> Output:
        return self.manager.restart_timers(now)

    def on_stop(self, now: float) -> Output:
        """Leaving: a page that drove leaves the avatar stopped (a spectator's page publishes nothing)."""
        return self.stop(now) if self.drove else []

    def view(self, now: float | None = None) -> View:
        partner = self.partner.status(now) if now is not None else None
        return self.inputs.view(self.level, self.search, self.manager.entries(), self.detection_radius, now, partner)

    # --- the person's actions ----------------------------------------------------------------------

    def command(self, vx: float, vy: float, now: float) -> Output:
        self.counters["commands"] += 1
        self.drove = True
        cvx, cvy = clamp_speed(float(vx), float(vy), self.hmi["max_speed"])
        if (cvx, cvy) != (vx, vy):
            self.counters["commands_clamped"] += 1
        return [(self.keys.human_cmd_vel, HumanCommand(stamp=float(now), vx=cvx, vy=cvy))]

    def stop(self, now: float) -> Output:
        return [(self.keys.human_cmd_vel, HumanCommand(stamp=float(now), vx=0.0, vy=0.0))]

    def place(self, kind: str, shape: Shape, now: float, ttl_s: float | None = None, robot: str = "") -> Result:
        result = self.manager.add(kind, shape, now, self.level, ttl_s, robot=robot)
        self.counters["placed" if result.ok else "refused_here"] += 1
        return result

    def cancel(self, instruction_id: str, now: float) -> Result:
        return self.manager.cancel(instruction_id, now)

    def that_is_me(self, track_id, now: float) -> Output:
        """The person names their own track ("that's me"): a PartnerChoice for the tracker; ValueError if it is not one
        the robot sees now."""
        choice = self.partner.choose(track_id, now, f"hmi/{self.keys.hid}")
        self.counters["partner_named"] = self.counters.get("partner_named", 0) + 1
        return [(self.keys.tracker_partner, choice)]

    def answer(self, proposal_id: str, answer: str, shape: Shape | None, now: float) -> Result:
        result = self.inputs.answer_proposal(proposal_id, answer, shape, self.level, now)
        self.counters["answers" if result.ok else "answers_refused_here"] += 1
        return result

    def estop(self, latched: bool, now: float) -> Output:
        return self.manager.estop(latched, now)

    def stats(self) -> dict:
        return dict(self.counters, level=self.level, **{f"instructions_{k}": v for k, v in self.manager.stats().items()})
