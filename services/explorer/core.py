"""The explorer core: the robot's belief of what has been searched, and the search reward it implies.

Pure (no bus, no wall clock, no threads; DESIGN.md §3). It owns, per search-grid cell:

* ``explored`` bits (`common.contract.messages`) — EXPLORED_BY_ROBOT: seen by the robot (obs of
  its pose, robot radius); EXPLORED_BY_PARTNER: inferred from the partner (obs of the partner's
  position, person radius, only while the tracker really sees it: a detection updated its track
  within ``partner_seen_window`` of the message stamp — a coasting track infers nothing, paper
  Fig. 2b; with ``partner_inference = false``, an ablation, the core does not subscribe to the
  tracks at all); EXPLORED_BY_INSTRUCTION: inside an instruction whose kind's belief effect is
  ``explored`` ("I've already been here");
* ``claimed`` — cells inside an instruction whose kind's effect is ``claim`` ("I'm going to this
  place"): belief 0 while the claim lasts, released on cancel or expiry; and cells of the person's
  part of an agreed split (the planner's latched `Proposal`, accepted or redrawn: level 3 with
  ``planner.proposals``), while the agreement holds;
* EXPLORED_BY_TEAM — observed by another robot of a team (``team``, `services.explorer.team`: each
  explorer publishes its robot's observations on ``keys.explorer_observed`` and ORs the others');

and from them the belief B (uniform over cells neither explored nor claimed) and the reward
fields O, I, S, R. With ``theory_of_mind`` (DESIGN.md §2.5b) the person's part is a probability:
q_h = 1 on the partner and instruction bits, else the prediction of
`services.explorer.partner_belief` (walked forward before each publication, corrected by every
sighting, by the robot not seeing the partner, and pulled by "I'm going to"), and the reward's
belief is B ∝ (1 − robot bit)(1 − q_h)(1 − claimed) (`services.explorer.reward`); the reward (`services.explorer.reward`, DESIGN.md §2.4). The explorer acts on the kinds that
declare a belief effect (`common.contract.instructions`) and ignores the others; every one it acts
on is answered on its status key (accepted, refused with a reason, expired, cancelled), with the
bookkeeping shared with the planner (`common.contract.instruction_book`). A new episode resets
the belief, and only a new episode: `common.contract.episodes.EpisodeWatch` decides, so an idle
simulator (restarted after a crash), a late message or another run's while this one still runs
changes nothing (counted).

The state is written through a `StateStore` before every publication that changes it and at once
after an instruction is answered, so whatever the explorer has published or answered survives a
crash. It is adopted at construction when the file is for the same grid; the first episode state
then keeps it (same episode) or resets it (another episode, or another run's: the restored one's
run has not been heard since).

    core = ExplorerCore(search, keys, cfg["explorer"], cfg["search"], store=StateStore(path))
    runner = LocalRunner([core]); runner.publish(keys.robot_pose, Pose2D(stamp=0.0, x=5, y=5, theta=0))
    runner.step(0.1); runner.latest[keys.explorer_map].progress
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from typing import Any, Callable

import numpy as np

from common.contract import instructions
from common.contract.episodes import EpisodeWatch
from common.contract.instruction_book import InstructionBook
from common.contract.keys import Keys, key_matches
from common.contract.messages import (EXPLORED_BY_INSTRUCTION, EXPLORED_BY_PARTNER, EXPLORED_BY_ROBOT, EXPLORED_BY_TEAM,
                                      PROBABILITY_SCALE, EpisodeState, ExplorationMap, Instruction, InstructionSet,
                                      PeopleTracks, Pose2D, Proposal, RewardField, TeamObservations)
from common.runtime.core import Core, Output, Subscription
from common.world.search_grid import SearchGrid
from services.explorer.partner_belief import PartnerBelief
from services.explorer.reward import LEVELS, SearchFields, SearchReward, quantise
from services.explorer.state import ExplorerState, StateStore
from services.explorer.team import TeamMerge

log = logging.getLogger("srs.explorer")

# ExplorationMap.contributions: the explored fraction by who contributed it.
CONTRIBUTION_BITS = {"robot": EXPLORED_BY_ROBOT, "partner": EXPLORED_BY_PARTNER, "instruction": EXPLORED_BY_INSTRUCTION}
CONSUMER = "explorer"


class ExplorerCore(Core):
    """The exploration belief and the search reward (see the module docstring)."""

    name = "explorer"

    def __init__(self, search: SearchGrid, keys: Keys, params: dict[str, Any], search_params: dict[str, Any],
                 store: StateStore | None = None, timer: Callable[[], float] | None = None):
        self.search = search
        self.timer = timer  # the node injects time.perf_counter to measure reward updates (stats only)
        self.keys = keys
        self.params = dict(params)
        self.robot_radius = float(search_params["robot_detection_radius"])
        self.human_radius = float(search_params["human_detection_radius"])
        self.store = store
        # Ticks drive expiry and coalesced publications, so they run at the faster of the two rates.
        self.tick_hz = max(params["publish_hz"], params["max_publish_hz"])
        self.subscriptions = [
            # Every pose and every track message observes: skipping one would leave a gap in the swept area.
            # Handling one is cheap (marks only; the reward is updated once per publication).
            Subscription(keys.robot_pose, Pose2D, latest_only=False, fetch_latest=True),
            Subscription(keys.tracker_people, PeopleTracks, latest_only=False),
            Subscription(keys.hmi_instructions, InstructionSet, latest_only=True, fetch_latest=True),
            Subscription(keys.hmi_instruction, Instruction, latest_only=False),
            Subscription(keys.episode_state, EpisodeState, latest_only=True, fetch_latest=True),
            Subscription(keys.planner_proposal, Proposal, latest_only=True, fetch_latest=True),
        ]
        self._handlers: dict[str, Callable[[Any, float], Output]] = {
            keys.robot_pose: self._on_pose,
            keys.tracker_people: self._on_people,
            keys.hmi_instructions: self._on_instruction_set,
            keys.hmi_instruction: self._on_instruction,
            keys.episode_state: self._on_episode,
            keys.planner_proposal: self._on_proposal,
        }
        self.team = TeamMerge(search, keys) if params["team"] else None
        if self.team is not None:
            self.subscriptions.append(Subscription(self.team.pattern, TeamObservations, latest_only=True, fetch_latest=True))
        if not params["partner_inference"]:
            # The ablation: the explorer never hears of the partner's track, so nothing is inferred from it.
            self.subscriptions = [s for s in self.subscriptions if s.key != keys.tracker_people]
            del self._handlers[keys.tracker_people]
        self.counters: Counter = Counter()
        # The instructions in force; each one's payload is the explorable cells its place covers.
        self.instruction_book = InstructionBook(CONSUMER, keys, accept=self._area_cells, on_answer=self._instructions_changed,
                                                counters=self.counters)
        self.reward = SearchReward(search.obs(self.robot_radius), params["w_o"], params["w_i"])
        search.obs(self.human_radius)  # built (or loaded) now rather than at the first sighting
        self.partner = PartnerBelief(search, params, self.human_radius) if params["theory_of_mind"] else None
        self._robot_view = np.empty(0, np.int64)  # what the robot sees now: where the partner is not, if unseen
        self._partner_seen_at = -math.inf
        self.last_update_ms = 0.0
        self._last_publish = -math.inf
        self._publish_pending = False
        self._save_pending = False
        self._save_urgent = False
        self.episode = EpisodeWatch()
        self.explored = np.zeros(search.n_cells, dtype=np.uint8)
        self.claimed = np.zeros(search.n_cells, dtype=bool)
        self.agreed = np.zeros(search.n_cells, dtype=bool)  # the person's part of the agreement in force
        self.fields: SearchFields | None = None
        self._restore()
        self._update_reward(0.0)  # no clock before the first message; no partner seen yet either

    # ----- the Core interface ---------------------------------------------------------------------
    def on_message(self, key: str, msg: Any, now: float) -> Output:
        if self.team is not None and key_matches(self.team.pattern, key):
            return self._on_team(key, msg, now)
        handler = self._handlers.get(key)
        if handler is None:
            self.counters["unexpected_key"] += 1
            return []
        self.counters[f"received.{key.rsplit('/', 1)[-1]}"] += 1
        return handler(msg, now) + self._after_change(now)

    def tick(self, now: float) -> Output:
        out = self.instruction_book.upkeep(now)
        out += self._after_change(now)
        # Half a tick early rather than a tick late: the heartbeat period must never exceed 1 / publish_hz.
        published = any(key == self.keys.explorer_map for key, _ in out)
        if not published and _due(now, self._last_publish, 1.0 / self.params["publish_hz"] - 0.5 / self.tick_hz):
            if self._save_pending:
                self._save()
            out += self._publication(now)
        return out

    def stats(self) -> dict[str, Any]:
        return {"episode_id": self.episode_id, **self.episode.counters, "progress": self.progress, "claimed_cells": int(self.claimed.sum()),
                "active_instructions": len(self.instruction_book),
                "team_cells": int(np.count_nonzero(self.explored & EXPLORED_BY_TEAM)),
                "last_update_ms": round(self.last_update_ms, 3), "state_writes": self.store.writes if self.store else 0,
                **dict(self.counters)}

    @property
    def episode_id(self) -> str:
        """The episode the belief belongs to ('' before the first)."""
        return self.episode.episode_id

    @property
    def progress(self) -> float:
        return float(np.count_nonzero(self.explored)) / max(self.search.n_cells, 1)

    # ----- observations -----------------------------------------------------------------------------
    def _on_pose(self, pose: Pose2D, now: float) -> Output:
        if pose.frame_id != "map":
            return self._reject("pose", f"frame {pose.frame_id!r}, expected 'map'")
        if not self.search.grid.point_in_bounds(pose.x, pose.y):
            return self._reject("pose", f"({pose.x:.2f}, {pose.y:.2f}) is outside the map")
        self._robot_view = self.search.visible_from((pose.x, pose.y), self.robot_radius)
        self._mark(self._robot_view, EXPLORED_BY_ROBOT)
        return []

    def _on_people(self, tracks: PeopleTracks, now: float) -> Output:
        if tracks.frame_id != "map":
            return self._reject("people", f"frame {tracks.frame_id!r}, expected 'map'")
        if not tracks.partner_seen or tracks.partner_id < 0:
            self.counters["partner_not_seen"] += 1
            return []
        partner = next((t for t in tracks.tracks if t.track_id == tracks.partner_id), None)
        if partner is None:
            return self._reject("people", f"partner_id {tracks.partner_id} is not among the tracks")
        fresh = abs(tracks.stamp - partner.last_detection) <= self.params["partner_seen_window"]
        if partner.state == "coasting" or not fresh:
            # Flagged as seen, but no detection backs it: inferring from a predicted position would invent coverage.
            self.counters["partner_not_detected"] += 1
            return []
        if not self.search.grid.point_in_bounds(partner.x, partner.y):
            return self._reject("people", f"partner at ({partner.x:.2f}, {partner.y:.2f}) is outside the map")
        self._mark(self.search.visible_from((partner.x, partner.y), self.human_radius), EXPLORED_BY_PARTNER)
        self._partner_seen_at = now
        if self.partner is not None:
            try:
                self.partner.seen((partner.x, partner.y), (partner.vx, partner.vy), now)
            except ValueError as exc:  # in bounds but off the explorable cells (inside a wall's cell)
                return self._reject("partner_belief", str(exc))
            self._changed(urgent=False)
        return []

    def _on_team(self, key: str, msg: TeamObservations, now: float) -> Output:
        cells, why = self.team.merge(self.keys.robot_of(key, "explorer_observed"), msg, self.episode_id)
        if cells is None:
            # Its own set comes back on the bus (and in process): nothing to do, and no publication at a new moment.
            if why != "own":
                self.counters["team_ignored" if why == "episode" else "rejected.team"] += 1
            return []
        self.counters["team_sets"] += 1
        self._mark(cells, EXPLORED_BY_TEAM)
        return self._after_change(now)

    def _mark(self, cells: np.ndarray, bit: int) -> None:
        if cells.size and not np.all(self.explored[cells] & bit):
            self.explored[cells] |= bit
            self._changed(urgent=False)

    # ----- instructions ---------------------------------------------------------------------------------
    @property
    def answered(self) -> dict[str, str]:
        """Every instruction id answered, with the last state (kept in the state file: never answered twice)."""
        return self.instruction_book.answered

    def _on_instruction(self, instruction: Instruction, now: float) -> Output:
        return self.instruction_book.on_instruction(instruction, now)

    def _on_instruction_set(self, active: InstructionSet, now: float) -> Output:
        return self.instruction_book.on_set(active, now)

    def _instructions_changed(self) -> None:
        """After every answer: the effects of what is in force, written at once (the person was told)."""
        self._apply_instruction_effects()
        self._changed(urgent=True)

    def _on_proposal(self, proposal: Proposal, now: float) -> Output:
        """An agreed split claims the person's part for as long as it holds; any other state releases it."""
        agreed = proposal.state in ("accepted", "redrawn") and proposal.episode_id in ("", self.episode_id)
        why = proposal.person_part.error() if agreed else ""
        if why:
            return self._reject("proposal", why)
        cells = proposal.person_part.contains(self.search.centers) if agreed else np.zeros(self.search.n_cells, dtype=bool)
        if not np.array_equal(cells, self.agreed):
            self.agreed = cells
            self._instructions_changed()
        return []

    def _apply_instruction_effects(self) -> None:
        """Claims and instruction marks are the union of the instructions in force, by their kind's belief effect."""
        self.claimed[:] = self.agreed
        self.explored &= np.uint8(~EXPLORED_BY_INSTRUCTION & 0xFF)
        for held in self.instruction_book.held.values():
            effect = instructions.kind(held.instruction.kind).belief
            if effect == "claim":
                self.claimed[held.payload] = True
            elif effect == "explored":
                self.explored[held.payload] |= EXPLORED_BY_INSTRUCTION
        if self.partner is not None:
            # "I'm going to" is where the person is heading: it pulls the prediction (not a certainty).
            self.partner.set_goal(np.flatnonzero(self.claimed))

    def _area_cells(self, instruction: Instruction, now: float) -> tuple[np.ndarray, str]:
        """The explorable cells a place covers, or the reason it is refused."""
        shape = instruction.shape
        low, high = self.params["instruction_min_radius"], self.params["instruction_max_radius"]
        if shape.kind == "circle" and not low <= shape.r <= high:
            return np.empty(0, np.int64), f"radius {shape.r:.2f} m is outside [{low:g}, {high:g}] m"
        cx, cy = shape.centroid()
        if not self.search.grid.in_bounds((cx, cy)):
            x0, y0, x1, y1 = self.search.grid.bounds
            return np.empty(0, np.int64), (f"the place's centre ({cx:.2f}, {cy:.2f}) is outside the map "
                                           f"[{x0:.1f}, {x1:.1f}] x [{y0:.1f}, {y1:.1f}]")
        cells = np.flatnonzero(shape.contains(self.search.centers))
        if cells.size == 0:
            return cells, "the place covers no explorable cell"
        return cells, ""

    # ----- episodes and persistence --------------------------------------------------------------------
    def _on_episode(self, episode: EpisodeState, now: float) -> Output:
        was = self.episode_id
        verdict = self.episode.update(episode)
        if verdict == "ignored":
            return []
        if verdict == "same":
            return []
        log.info("episode %r: belief reset (was %r)", episode.episode_id, was)
        self.explored[:] = 0
        if self.team is not None:
            self.team.clear()
        if self.partner is not None:
            self.partner.reset()
        self.instruction_book.clear()
        self.agreed[:] = False
        self._apply_instruction_effects()
        self.counters["episode_resets"] += 1
        self._changed(urgent=True)
        if self.team is not None:  # the others' sets of this episode that came before it did
            for rid, msg in self.team.waiting_for(self.episode_id):
                cells, _ = self.team.merge(rid, msg, self.episode_id)
                if cells is not None:
                    self.counters["team_sets"] += 1
                    self._mark(cells, EXPLORED_BY_TEAM)
        return []

    def _restore(self) -> None:
        saved = self.store.load() if self.store else None
        if saved is None:
            return
        if saved.grid_hash != self.search.hash or saved.explored.shape != (self.search.n_cells,):
            log.warning("state file %s is for another grid: starting fresh", self.store.path)
            return
        self.episode = EpisodeWatch(saved.episode_id, restored=True)
        self.explored = saved.explored.copy()
        self.instruction_book.restore(saved.instructions, saved.answered, now=0.0)
        self._apply_instruction_effects()
        if self.partner is not None and saved.partner_searched.shape == (self.search.n_cells,):
            self.partner.restore(saved.partner_searched.astype(np.float64) / PROBABILITY_SCALE)
        self.counters["restored"] += 1
        log.info("restored episode %r from %s: %.1f %% explored", self.episode_id, self.store.path, 100 * self.progress)

    def on_clock_jump(self, now: float) -> Output:
        self._last_publish = -math.inf  # publish on the new clock at once
        return []

    def _changed(self, urgent: bool) -> None:
        self._publish_pending = True
        self._save_pending = True
        # An answered instruction is written at once: the person was told, so it must survive a crash.
        self._save_urgent = self._save_urgent or urgent

    def _after_change(self, now: float) -> Output:
        publish = self._publish_pending and _due(now, self._last_publish, 1.0 / self.params["max_publish_hz"])
        # Written before it is published: what others have seen is what a restart gets back.
        if self._save_pending and (publish or self._save_urgent):
            self._save()
        return self._publication(now) if publish else []

    def _save(self) -> None:
        self._save_pending = self._save_urgent = False
        if self.store is None:
            return
        held = [h.instruction for h in self.instruction_book.held.values()]
        try:
            self.store.save(ExplorerState(self.episode_id, self.search.hash, self.explored, held, self.answered,
                                          self._partner_searched_bytes()))
        except OSError as exc:
            self.counters["state_write_errors"] += 1
            log.warning("cannot write the state file %s: %s", self.store.path, exc)

    # ----- publication --------------------------------------------------------------------------------
    def partner_searched(self, certain_only: bool = False) -> np.ndarray:
        """q_h as the last reward update used it (float64 [n_cells]): 1 where certain, else the prediction (if any).

        ``certain_only``: the seen-only belief (the paper's), whether or not a prediction is kept.
        """
        certain = (self.explored & (EXPLORED_BY_PARTNER | EXPLORED_BY_INSTRUCTION)) != 0
        if self.partner is None or certain_only:
            return certain.astype(np.float64)
        return np.maximum(certain, self.partner.probability())

    def _to_search(self, now: float) -> np.ndarray:
        """u_q of the reward: the paper's 0/1 (without theory of mind) or (1 − robot)(1 − q_h)(1 − claimed)."""
        if self.partner is None:
            return ((self.explored == 0) & ~self.claimed).astype(np.int64) * LEVELS
        certain = (self.explored & (EXPLORED_BY_PARTNER | EXPLORED_BY_INSTRUCTION)) != 0
        unseen = now - self._partner_seen_at > self.params["partner_seen_window"]
        robots = EXPLORED_BY_ROBOT | EXPLORED_BY_TEAM
        self.partner.advance(now, certain | ((self.explored & robots) != 0), self._robot_view if unseen else None)
        robot = (self.explored & robots) == 0
        return quantise(robot * (1.0 - self.partner_searched()) * ~self.claimed)

    def _update_reward(self, now: float) -> SearchFields:
        started = self.timer() if self.timer is not None else 0.0
        if self.reward.set_weights(self._to_search(now)) or self.fields is None:
            self.fields = self.reward.fields()
            if self.timer is not None:
                self.last_update_ms = (self.timer() - started) * 1e3
        return self.fields

    def _publication(self, now: float) -> Output:
        self._publish_pending = False
        self._last_publish = now
        fields = self._update_reward(now)
        n = max(self.search.n_cells, 1)
        contributions = {name: float(np.count_nonzero(self.explored & bit)) / n for name, bit in CONTRIBUTION_BITS.items()}
        if self.team is not None and self.team.observed:
            contributions["team"] = float(np.count_nonzero(self.explored & EXPLORED_BY_TEAM)) / n
        belief = ExplorationMap(stamp=now, grid_hash=self.search.hash, explored=self.explored.copy(),
                                claimed=self.claimed.astype(np.uint8), progress=self.progress,
                                contributions=contributions, episode_id=self.episode_id,
                                partner_searched=self._partner_searched_bytes())
        reward = RewardField(stamp=now, grid_hash=self.search.hash, reward=fields.reward.astype(np.float32),
                             observability=fields.observability.astype(np.float32),
                             isolation=fields.isolation.astype(np.float32), episode_id=self.episode_id)
        out = [(self.keys.explorer_map, belief), (self.keys.explorer_reward, reward)]
        if self.team is not None:
            out.append((self.keys.explorer_observed, self.team.message(self.explored, now, self.episode_id)))
        return out

    def _partner_searched_bytes(self) -> np.ndarray:
        """q_h as ExplorationMap.partner_searched carries it: round(PROBABILITY_SCALE·q_h), empty without theory of mind."""
        if self.partner is None:
            return np.zeros(0, dtype=np.uint8)
        return np.rint(self.partner_searched() * PROBABILITY_SCALE).astype(np.uint8)

    def _reject(self, what: str, reason: str) -> Output:
        self.counters[f"rejected.{what}"] += 1
        if self.counters[f"rejected.{what}"] <= 3:
            log.warning("%s message rejected: %s", what, reason)
        return []


def _due(now: float, last: float, period: float) -> bool:
    # A clock that went back (a new simulated episode) makes everything due again.
    return now - last >= period or now < last
