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
  consumer of the tracks. That is ``partner_reacquire = "nearby"``.
* **Re-identify anywhere** (``partner_reacquire = "reachable"``, given the map): after any time
  out of sight, a confirmed track born after the partner's last detection is a candidate when
  its birth point is within reach — geodesic distance on the map (`services.tracker.reach`) from
  where the partner was last seen at most ``partner_top_speed · Δt + partner_reach_slack``.
  Candidates are weighed by likelihood: reaching their birth point faster than the partner
  walked is less likely (Gaussian in the excess speed, `partner_pace_sigma`), and so is walking
  at another pace than the partner did (the laser's one gait cue; judged in full after
  `partner_pace_time` of walking). The likeliest is adopted under the partner's id once its share
  of the likelihood (below) reaches `partner_adopt_confidence` — every other newcomer since the
  loss, gone or out of reach, counts as a stranger of weight `partner_stranger_weight` against
  it, so in a crowd nobody is taken on reach alone — and for `partner_review_time` the choice is
  reviewed every scan: a candidate `partner_switch_ratio` times likelier (and with that share) takes over (the wrongly adopted track gets a new id), and a choice whose
  likelihood falls below `partner_reject_likelihood` is undone (the partner is lost again, since
  the original loss).
* **Confidence** (``confidence``, in [0, 1], carried by PeopleTracks.partner_confidence): 1 for
  a partner followed since the start or named; after a re-identification the chosen
  candidate's share of the likelihood among the candidates, "not back yet" (weight 0.5, fading
  over the review time) and the strangers; 0 with no partner.

    partner = PartnerIdentifier(cfg["tracker"], reach=Reachability(grid, cell))   # reach: "reachable" only
    partner.start_episode(stamp)
    partner.update(stamp, tracks, robot_xy)   # after each tracker step
    partner.partner_id, partner.seen, partner.confidence
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from services.tracker.tracking import Track


# A track moving at least this fast [m/s] is walking: its pace counts.
WALKING_MPS = 0.3
# The likelihood that the partner is not among the candidates yet, at the re-identification.
NOT_BACK_WEIGHT = 0.5


class PartnerIdentifier:
    def __init__(self, params: dict[str, Any], reach=None):
        self.p = dict(params)
        self.reach = reach  # a Reachability on the map: re-identification anywhere (partner_reacquire = "reachable")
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
        self._reach_from = None  # the last-seen point the reach field was started from
        self.newcomers: set[int] = set()  # ids of the tracks confirmed since the partner's loss
        self.switches = self.undone = 0
        self.lost_id = -1  # the partner's last track id, kept after its track is deleted
        self.named = False  # set_partner() was applied: the start rule no longer decides
        self.beside: dict[int, float] = {}  # track id -> time beside the robot since the start, weighted by nearness
        self.last_update: float | None = None
        self.last_seen_stamp: float | None = None
        self.confidence = 0.0
        self.pace = {}  # track id -> (mean walking speed, walking time) [m/s, s]
        self.partner_pace: float | None = None
        self.lost: tuple | None = None  # the loss a re-identification came after: (stamp, xy, v); None: not under review
        self.reidentified_at = -math.inf

    def set_partner(self, track_id: int) -> None:
        """Name the partner's track (applied at the next update if that track exists)."""
        self.requested_id = int(track_id)

    def update(self, stamp: float, tracks: list[Track], robot_xy) -> None:
        if self.episode_start is None:
            self.episode_start = stamp
        self._update_paces(stamp, tracks)
        by_id = {t.id: t for t in tracks}
        if self.requested_id is not None and self.requested_id in by_id:
            self._adopt(by_id[self.requested_id])
            self.requested_id = None
            self.named = True
            self.confidence, self.lost = 1.0, None
        if self.reach is not None:
            self._update_reachable(stamp, tracks, by_id, np.asarray(robot_xy, dtype=float))
            return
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

    # --- re-identification anywhere (partner_reacquire = "reachable") -------------------------------

    def _update_reachable(self, stamp: float, tracks: list[Track], by_id: dict[int, Track], robot_xy) -> None:
        if not self.named and stamp - self.episode_start <= self.p["partner_search_time"]:
            self._score_beside(stamp, tracks, robot_xy)
            if self.partner_id >= 0:
                self.confidence = 1.0
        partner = by_id.get(self.partner_id)
        if partner is None and self.partner_id >= 0:
            self.partner_id = -1
        if partner is not None and partner.updated_now and self.lost is None:
            self._remember(partner)
            self._walked(partner)
            self.newcomers.clear()
        if self.lost is not None and stamp - self.reidentified_at <= self.p["partner_review_time"]:
            self._review(stamp, tracks, by_id)
        elif self.lost is not None:  # the review is over: the choice stands
            self.lost = None
            partner = by_id.get(self.partner_id)
            if partner is not None and partner.updated_now:
                self._remember(partner)
        if self.partner_id < 0 and self.last_seen_stamp is not None and self.lost is None:
            loss = (self.last_seen_stamp, self.last_seen_xy.copy(), self.last_seen_v.copy())
            scored = self._candidates(loss, tracks)
            if scored:
                best, likelihood = max(scored, key=lambda c: c[1])
                share = self._share(stamp, likelihood, scored, fresh_loss=True)
                if share >= self.p["partner_adopt_confidence"]:
                    self._reidentify(stamp, best, by_id, loss)
                    self.confidence = share
        partner = by_id.get(self.partner_id)
        self.seen = bool(partner is not None and partner.updated_now)
        if self.partner_id < 0:
            self.confidence = 0.0
        self.last_update = stamp

    def _review(self, stamp: float, tracks: list[Track], by_id: dict[int, Track]) -> None:
        """Weigh the chosen track against the other candidates again: switch, undo or keep."""
        scored = self._candidates(self.lost, tracks)
        mine = next((lk for t, lk in scored if t.id == self.partner_id), None)
        if mine is None:  # the chosen track is gone: the partner is lost again, since the original loss
            self._undo(by_id, keep_track=False)
            return
        others = [(t, lk) for t, lk in scored if t.id != self.partner_id]
        best = max(others, key=lambda c: c[1], default=None)
        if best is not None and best[1] > self.p["partner_switch_ratio"] * mine and \
                self._share(stamp, best[1], scored) >= self.p["partner_adopt_confidence"]:
            loss = self.lost
            self._undo(by_id, keep_track=True)
            self._reidentify(stamp, best[0], by_id, loss)
            self.switches += 1
            self.confidence = self._share(stamp, best[1], scored)
        elif mine < self.p["partner_reject_likelihood"]:
            self._undo(by_id, keep_track=True)
        else:
            self.confidence = self._share(stamp, mine, scored)

    def _reidentify(self, stamp: float, track: Track, by_id: dict[int, Track], loss: tuple) -> None:
        if self.lost_id >= 0:
            pace = self.pace.pop(track.id, (0.0, 0.0))
            self.newcomers.discard(track.id)
            track = self._keep_id(track, by_id)
            self.pace[track.id] = pace
            self.newcomers.add(track.id)
        self.partner_id = track.id
        self.lost_id = track.id
        self.lost, self.reidentified_at = loss, stamp
        self.reacquisitions += 1

    def _undo(self, by_id: dict[int, Track], keep_track: bool) -> None:
        """The chosen track was not the partner: it gets an id of its own; the partner is lost since ``self.lost``."""
        track = by_id.get(self.partner_id)
        if keep_track and track is not None and self.tracker is not None:
            by_id.pop(track.id, None)
            self.newcomers.discard(track.id)
            track.id = self.tracker.next_id
            self.newcomers.add(track.id)
            self.tracker.next_id += 1
            by_id[track.id] = track
            self.pace[track.id] = self.pace.pop(self.partner_id, (0.0, 0.0))
        self.last_seen_stamp, self.last_seen_xy, self.last_seen_v = self.lost[0], self.lost[1].copy(), self.lost[2].copy()
        self.partner_id, self.lost = -1, None
        self.undone += 1

    def _candidates(self, loss: tuple, tracks: list[Track]) -> list[tuple[Track, float]]:
        """Confirmed tracks born after the loss within reach of where the partner was, with their likelihood."""
        p = self.p
        lost_at, lost_xy, _ = loss
        fresh = [t for t in tracks if t.state != "tentative" and t.born > lost_at]
        self.newcomers.update(t.id for t in fresh)
        if not fresh:
            return []
        key = (float(lost_xy[0]), float(lost_xy[1]))
        if self._reach_from != key:  # a new loss: distances from where the partner was last seen
            self.reach.start(lost_xy)
            self._reach_from = key
        dt = np.array([t.born - lost_at for t in fresh])
        limit = p["partner_top_speed"] * float(dt.max()) + p["partner_reach_slack"]
        d = self.reach.distance(np.stack([t.birth_xy for t in fresh]), limit)
        walk = self.partner_pace if self.partner_pace is not None else 1.0
        out = []
        for t, dist, elapsed in zip(fresh, d, dt):
            if dist > p["partner_top_speed"] * elapsed + p["partner_reach_slack"]:
                continue
            excess = max(0.0, (dist - p["partner_reach_slack"]) / max(elapsed, 1e-6) - walk)
            likelihood = math.exp(-0.5 * (excess / p["partner_pace_sigma"]) ** 2)
            pace, walked = self.pace.get(t.id, (0.0, 0.0))
            if walked > 0 and self.partner_pace is not None:
                weight = min(1.0, walked / p["partner_pace_time"])
                likelihood *= math.exp(-0.5 * weight * ((pace - self.partner_pace) / p["partner_pace_sigma"]) ** 2)
            out.append((t, likelihood))
        return out

    def _share(self, stamp: float, likelihood: float, scored: list[tuple[Track, float]], fresh_loss: bool = False) -> float:
        """The candidate's share of the likelihood among the candidates, "not back yet" (fading over the
        review) and every other newcomer since the loss who has gone or is out of reach (a stranger each)."""
        fade = 1.0 if fresh_loss else math.exp(-(stamp - self.reidentified_at) / max(self.p["partner_review_time"], 1e-9))
        strangers = len(self.newcomers - {t.id for t, _ in scored})
        total = sum(lk for _, lk in scored) + NOT_BACK_WEIGHT * fade + self.p["partner_stranger_weight"] * strangers
        return float(min(1.0, max(0.0, likelihood / total))) if total > 0 else 0.0

    def _update_paces(self, stamp: float, tracks: list[Track]) -> None:
        """Each walking track's mean walking speed so far (the partner's is kept in partner_pace)."""
        if self.reach is None:
            return
        dt = 0.0 if self.last_update is None else max(0.0, stamp - self.last_update)
        alive = set()
        for t in tracks:
            alive.add(t.id)
            speed = math.hypot(t.x[2], t.x[3])
            if t.updated_now and t.state != "tentative" and speed >= WALKING_MPS and dt > 0:
                pace, walked = self.pace.get(t.id, (0.0, 0.0))
                walked += dt
                self.pace[t.id] = (pace + (speed - pace) * dt / walked, walked)
        self.pace = {k: v for k, v in self.pace.items() if k in alive}

    def _walked(self, partner: Track) -> None:
        """The partner's pace, from their own track while they are followed (not under review)."""
        pace, walked = self.pace.get(partner.id, (0.0, 0.0))
        if walked >= 1.0:
            self.partner_pace = pace

    # --- helpers ------------------------------------------------------------------------------------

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
