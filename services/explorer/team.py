"""Robots share their search exactly (issue 19): each explorer publishes what its robot observed, and ORs the others'.

A robot's own observations are the cells with EXPLORED_BY_ROBOT: obs of its poses, known
exactly (robots are machines: no inference). The explorer publishes all of them, packed, as
`TeamObservations` on ``keys.explorer_observed`` (latched) with each map publication, and
subscribes to ``{ns}/explorer/*/observed``. The belief of robot a is then

    explored_a(c) ∋ EXPLORED_BY_TEAM  ⇔  ∃ b ≠ a : c ∈ observed_b

where observed_b is the last set heard from b in the current episode: sets only grow within an
episode, so the last one holds every earlier one and a message lost or replaced (latest-only
delivery) loses nothing. A robot that drops off keeps counting with what it last sent; one that
comes back (or joins late) gets everybody's latest set by the latched query, and the others get
its own full set with its next publication. People are still inferred by each robot from its own
laser and tracker (EXPLORED_BY_PARTNER); only the robots' own observations are exchanged.

A set for another grid, of another episode than this explorer's, or of a robot id that is its own
is ignored and counted; ``[explorer] team = false`` neither publishes nor merges (an ablation). The
latest set of another episode is kept per robot (at most `MAX_WAITING` robots) and merged if that
episode becomes this explorer's: at an episode's start a robot may hear the others before it hears
the episode itself, and their next sets could be a second away.

    team = TeamMerge(search, keys)
    team.message(explored, now, episode_id)           # what to publish
    team.merge(rid, msg, episode_id) -> cells | why   # the cells another robot observed, or why it is ignored
    team.waiting_for(episode_id) -> [(rid, msg)]      # sets that came before this explorer knew their episode
"""

from __future__ import annotations

import numpy as np

from common.contract.keys import Keys
from common.contract.messages import EXPLORED_BY_ROBOT, TeamObservations
from common.world.search_grid import SearchGrid

MAX_WAITING = 16  # robots whose set of another episode is kept for when that episode begins here


class TeamMerge:
    """The other robots' last observation sets of this episode (see the module docstring)."""

    def __init__(self, search: SearchGrid, keys: Keys):
        self.search = search
        self.keys = keys
        self.pattern = keys.team_observed
        self.observed: dict[str, np.ndarray] = {}  # robot id -> bool [n_cells], its last set
        self.waiting: dict[str, TeamObservations] = {}  # robot id -> its latest set of another episode

    def clear(self) -> None:
        self.observed.clear()

    def waiting_for(self, episode_id: str) -> list[tuple[str, TeamObservations]]:
        """The kept sets of ``episode_id`` (taken: each is merged once), in arrival order."""
        ready = [(rid, msg) for rid, msg in self.waiting.items() if msg.episode_id == episode_id]
        for rid, _ in ready:
            del self.waiting[rid]
        return ready

    def message(self, explored: np.ndarray, now: float, episode_id: str) -> TeamObservations:
        own = (explored & EXPLORED_BY_ROBOT) != 0
        return TeamObservations(stamp=now, rid=self.keys.rid, grid_hash=self.search.hash, n_cells=self.search.n_cells,
                                observed=np.packbits(own), episode_id=episode_id)

    def merge(self, rid: str | None, msg: TeamObservations, episode_id: str) -> tuple[np.ndarray | None, str]:
        """(the cells robot ``rid`` has observed, '') or (None, why the set is ignored)."""
        if rid is None or rid != msg.rid:
            return None, f"robot id {msg.rid!r} does not match its key's ({rid!r})"
        if rid == self.keys.rid:
            return None, "own"
        if msg.grid_hash != self.search.hash or msg.n_cells != self.search.n_cells:
            return None, f"robot {rid}'s set is for another search grid ({msg.grid_hash[:12]}, {msg.n_cells} cells)"
        if msg.observed.size != (self.search.n_cells + 7) // 8:
            return None, f"robot {rid}'s set has {msg.observed.size} bytes, expected {(self.search.n_cells + 7) // 8}"
        if msg.episode_id != episode_id:
            self.waiting.pop(rid, None)
            self.waiting[rid] = msg  # re-inserted: the oldest robot's goes first when there are too many
            while len(self.waiting) > MAX_WAITING:
                self.waiting.pop(next(iter(self.waiting)))
            return None, "episode"
        seen = np.unpackbits(msg.observed, count=self.search.n_cells).astype(bool)
        self.observed[rid] = seen
        return np.flatnonzero(seen), ""
