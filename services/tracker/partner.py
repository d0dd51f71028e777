"""Which track is the partner: found at the episode start, kept through occlusions, re-acquired safely.

Rules (all thresholds in ``[tracker]``):

* **Start**: the person stands beside the robot when the search begins. During the first
  `partner_search_time` seconds of an episode, the partner is the confirmed track that has been
  beside the robot most: within `partner_search_radius`, time weighted by nearness (the nearest at
  the first scan; a passer-by who happens to be close at the start walks on and loses). After that
  window the choice stands. `set_partner(track_id)` names it instead (the HMI).
* **Keep**: identity rides on the track itself; the tracker's gating and global assignment on a
  constant-velocity prediction keep it through crossings (motion consistency, no appearance) and
  a coasting track keeps it through short occlusions.
* **Re-acquire**: once the partner's track has gone without a detection, a *different* track may
  take over only if it was born after the partner's last detection, within
  `partner_reacquire_time` of it, and near where the partner would be: its birth position within
  ``min(partner_reacquire_radius + partner_reacquire_speed * Δt, partner_reacquire_max_radius)``
  of the partner's last position extrapolated for ``min(Δt, partner_prediction_horizon)``, Δt being
  the time from the partner's last detection to the new track's birth. A passer-by whose track
  already existed elsewhere while the partner was lost never qualifies. The re-acquired track
  takes over the partner's track id (`MultiTracker.take_over`): one person, one id, for every
  consumer of the tracks.

    partner = PartnerIdentifier(cfg["tracker"])
    partner.start_episode(stamp)
    partner.update(stamp, tracker.tracks, robot_xy)   # after each tracker step
    partner.partner_id, partner.seen
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from services.tracker.tracking import Track


class PartnerIdentifier:
    def __init__(self, params: dict[str, Any]):
        self.p = dict(params)
        # The partner as last detected: position and velocity (for re-acquisition); stamp in start_episode.
        self.last_seen_xy = np.zeros(2)
        self.last_seen_v = np.zeros(2)
        self.reacquisitions = 0
        self.tracker = None  # the MultiTracker whose ids we rename on re-acquisition (set by the core)
        self.start_episode(None)

    def start_episode(self, stamp: float | None) -> None:
        """Forget the partner; look for the person beside the robot from ``stamp`` on (None: next update)."""
        self.partner_id, self.seen, self.episode_start = -1, False, stamp
        self.requested_id: int | None = None
        self.lost_id = -1  # the partner's last track id, kept after its track is deleted
        self.named = False  # set_partner() was applied: the start rule no longer decides
        self.beside: dict[int, float] = {}  # track id -> time beside the robot since the start, weighted by nearness
        self.last_update: float | None = None
        self.last_seen_stamp: float | None = None

    def set_partner(self, track_id: int) -> None:
        """Name the partner's track (applied at the next update if that track exists)."""
        self.requested_id = int(track_id)

    def update(self, stamp: float, tracks: list[Track], robot_xy) -> None:
        if self.episode_start is None:
            self.episode_start = stamp
        by_id = {t.id: t for t in tracks}
        if self.requested_id is not None and self.requested_id in by_id:
            self._adopt(by_id[self.requested_id])
            self.requested_id = None
            self.named = True
        if not self.named and stamp - self.episode_start <= self.p["partner_search_time"]:
            self._score_beside(stamp, tracks, np.asarray(robot_xy, dtype=float))
        partner = by_id.get(self.partner_id)
        if partner is None and self.partner_id >= 0:
            self.partner_id = -1  # its track was deleted; re-acquisition may still find the person (lost_id)
        if partner is not None and partner.updated_now:
            self._remember(partner)
        elif self.last_seen_stamp is not None:
            candidate = self._reacquire_candidate(stamp, tracks)
            if candidate is not None:
                if self.partner_id >= 0 or self.lost_id >= 0:
                    candidate = self._keep_id(candidate, by_id)
                self._adopt(candidate)
                self.reacquisitions += 1
        partner = by_id.get(self.partner_id)
        self.seen = bool(partner is not None and partner.updated_now)
        self.last_update = stamp

    def _keep_id(self, candidate: Track, by_id: dict[int, Track]) -> Track:
        """The re-acquired track continues under the partner's old id (the old track, if coasting, goes)."""
        old_id = self.partner_id if self.partner_id >= 0 else self.lost_id
        if self.tracker is not None:
            self.tracker.take_over(old_id, candidate)
            by_id.pop(candidate.id, None)
            by_id[old_id] = candidate
        return candidate

    def _adopt(self, track: Track) -> None:
        self.partner_id = track.id
        self.lost_id = track.id
        if track.updated_now:
            self._remember(track)

    def _remember(self, track: Track) -> None:
        self.last_seen_stamp = track.last_detection
        self.last_seen_xy = track.x[:2].copy()
        self.last_seen_v = track.x[2:].copy()

    def _score_beside(self, stamp: float, tracks: list[Track], robot_xy: np.ndarray) -> None:
        """Who has been beside the robot most since the start: the partner stays, a passer-by walks on.

        Each confirmed or coasting track within partner_search_radius earns dt * (1 - d / radius) per
        update; the best score so far is the partner (the nearest wins the first scan).
        """
        radius = self.p["partner_search_radius"]
        dt = stamp - self.last_update if self.last_update is not None else 0.0
        best, best_key = None, None
        for t in tracks:
            if t.state == "tentative":
                continue
            d = math.hypot(t.x[0] - robot_xy[0], t.x[1] - robot_xy[1])
            if d <= radius:
                self.beside[t.id] = self.beside.get(t.id, 0.0) + dt * (1.0 - d / radius)
            key = (self.beside.get(t.id, -1.0), -d)
            if (t.id in self.beside) and (best_key is None or key > best_key):
                best, best_key = t, key
        if best is not None and best.id != self.partner_id:
            self._adopt(best)

    def _reacquire_candidate(self, stamp: float, tracks: list[Track]) -> Track | None:
        p = self.p
        lost_at = self.last_seen_stamp
        if stamp - lost_at > p["partner_reacquire_time"]:
            return None
        best, best_d = None, math.inf
        for t in tracks:
            if t.id == self.partner_id or t.state != "confirmed" or t.born <= lost_at:
                continue
            dt = t.born - lost_at
            predicted = self.last_seen_xy + self.last_seen_v * min(dt, p["partner_prediction_horizon"])
            radius = min(p["partner_reacquire_radius"] + p["partner_reacquire_speed"] * dt, p["partner_reacquire_max_radius"])
            d = math.hypot(*(t.birth_xy - predicted))
            if d <= radius and d < best_d:
                best, best_d = t, d
        return best
