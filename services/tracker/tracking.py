"""Multi-person tracking: constant-velocity Kalman filters, Mahalanobis gating, global assignment.

Each track's state is ``[x, y, vx, vy]`` in one fixed frame (the map frame online, odom or laser
offline). Per scan::

    predict   x ← F x, P ← F P Fᵀ + Q  (continuous white-noise acceleration, density `process_noise`)
    gate      d² = νᵀ S⁻¹ ν ≤ gate_chi2 and |ν| ≤ gate_max_distance, with S = H P Hᵀ + R(detection)
    assign    scipy.optimize.linear_sum_assignment on d² (one detection per track, globally best)
    update    Kalman update with the detection's noise (paired legs are sharper than a single leg)
    birth     an unassigned detection farther than `min_track_separation` from every track starts a
              tentative track
    life      tentative → confirmed once it has `confirm_hits` detections in its last `confirm_window`
              scans (and, if `require_travel` > 0, has moved that far: background never walks; with
              `require_moves`, that many of its detections stood where the recent scans saw through, or,
              ``allow_static`` (a map), `confirm_hits` of the last `confirm_window` were sure legs, and
              a confirmed track with neither for `evidence_time` is tentative again, and one not seen
              walking that long is reported confirmed only on a sure leg (else coasting); a
              track born from a far blob must have moved `far_confirm_travel` and be
              `far_confirm_time` old);
              confirmed → coasting on a miss; coasting → confirmed on a hit; deleted after
              `coast_time` without detection or when its position sigma exceeds `max_position_sigma`;
              a tentative track missed `tentative_max_misses` scans in a row is deleted.
    merge     two tracks within `merge_distance` for `merge_time` are one person whose detections
              split: the younger goes (`protected_id`, the partner's, lives on in the survivor)

    tracker = MultiTracker(cfg["tracker"])
    assigned = tracker.step(stamp, people_xy, single_leg_mask)   # track id per detection, -1 = none
    for t in tracker.tracks: t.id, t.x, t.P, t.state
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

# Cost given to gated-out pairs so the assignment never prefers them (any finite value > the gate works).
FORBIDDEN = 1e6


@dataclass
class Track:
    id: int
    x: np.ndarray  # [x, y, vx, vy]
    P: np.ndarray  # 4x4
    born: float
    birth_xy: np.ndarray
    last_detection: float
    state: str = "tentative"
    history: int = 1  # bit i set: detected i scans ago (bit 0 = this scan)
    misses: int = 0  # scans in a row without a detection
    travelled: float = 0.0  # farthest distance from the birth position [m]
    updated_now: bool = True  # a detection updated it in the latest scan
    needs_travel: float = 0.0  # born from a far blob: confirmed only once it has moved this far [m]
    moves: int = 0  # detections that stood where the recent scans saw through (moved there)
    last_evidence: float = 0.0  # when a detection of it last moved or was a sure leg (require_moves)
    walked_at: float = -math.inf  # when a detection of it last moved (or was a far blob)
    sure: int = 0  # bit i set: a sure leg (probability >= static_confirm_probability) i scans ago, as ``history``

    @property
    def xy(self) -> np.ndarray:
        return self.x[:2]

    @property
    def position_sigma(self) -> float:
        return math.sqrt(max(self.P[0, 0], self.P[1, 1]))


class MultiTracker:
    """All people tracks in one frame; ``step`` once per scan with that scan's person detections."""

    def __init__(self, params: dict[str, Any], require_travel: float = 0.0, require_moves: int = 0,
                 allow_static: bool = False):
        self.p = dict(params)
        self.require_travel = require_travel
        self.require_moves = require_moves
        self.allow_static = allow_static  # with require_moves: sure legs confirm a track that has not moved
        self.tracks: list[Track] = []
        self.next_id = 1
        self.last_stamp: float | None = None
        self.protected_id = -1  # a merge keeps this id (the partner's) on the surviving track
        self._close_since: dict[tuple[int, int], float] = {}  # track id pair -> since when they overlap
        self.merges = 0

    def reset(self) -> None:
        self.tracks, self.next_id, self.last_stamp = [], 1, None
        self.protected_id, self._close_since = -1, {}

    # --- one scan ---------------------------------------------------------------------------------

    def step(self, stamp: float, people: np.ndarray, single: np.ndarray, far: np.ndarray | None = None,
             moved: np.ndarray | None = None, strength: np.ndarray | None = None) -> np.ndarray:
        """Advance to ``stamp`` and absorb the detections; returns the track id of each detection (-1 none).

        far [P]: detections that are far blobs (no shape evidence): tracks born from them must move
        `far_confirm_travel` before they are confirmed, and survive `far_max_misses` misses meanwhile.
        moved [P]: detections standing where the recent scans saw through; with ``require_moves`` a
        track is confirmed only once that many of its detections were, or (``allow_static``) once
        `confirm_hits` of its last `confirm_window` had a ``strength`` [P] (leg probability) of
        `static_confirm_probability`: the N-of-M rule the detector at that threshold would give.
        """
        dt = 0.0 if self.last_stamp is None else max(0.0, stamp - self.last_stamp)
        self.last_stamp = stamp
        self._predict(dt)
        people = np.asarray(people, dtype=np.float64).reshape(-1, 2)
        meas_var = np.where(np.asarray(single, dtype=bool), self.p["leg_meas_sigma"], self.p["person_meas_sigma"]) ** 2
        track_of_det = np.full(len(people), -1, dtype=np.int64)
        det_of_track = self._associate(people, meas_var)
        matched = np.flatnonzero(det_of_track >= 0)
        if matched.size:
            self._update([self.tracks[i] for i in matched], people[det_of_track[matched]], meas_var[det_of_track[matched]])
        window_mask = (1 << max(self.p["confirm_window"], 1)) - 1
        for ti, track in enumerate(self.tracks):
            dj = det_of_track[ti]
            track.history = (track.history << 1) & window_mask
            track.sure = (track.sure << 1) & window_mask
            track.updated_now = bool(dj >= 0)
            if dj >= 0:
                track.history |= 1
                track.misses = 0
                track.last_detection = stamp
                track.moves += int(moved is not None and moved[dj])
                track.sure |= int(strength is not None and strength[dj] >= self.p["static_confirm_probability"])
                # A far blob was seen through to be one (its own rule): evidence, not a move of a leg track.
                if (moved is not None and moved[dj]) or (far is not None and far[dj]):
                    track.walked_at = stamp
                if track.walked_at == stamp or track.sure & 1:
                    track.last_evidence = stamp
                track_of_det[dj] = track.id
            else:
                track.misses += 1
        self._advance_states(stamp)
        self._merge_duplicates(stamp)
        self._birth(stamp, people, meas_var, track_of_det, far, moved, strength)
        return track_of_det

    # --- Kalman filter ----------------------------------------------------------------------------

    def _predict(self, dt: float) -> None:
        if not self.tracks or dt <= 0:
            return
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        # Continuous white-noise acceleration (spectral density q): the same motion model at any scan rate.
        q = self.p["process_noise"]
        q1 = q * np.array([[dt ** 3 / 3.0, dt ** 2 / 2.0], [dt ** 2 / 2.0, dt]])
        Q = np.zeros((4, 4))
        Q[np.ix_([0, 2], [0, 2])] = q1
        Q[np.ix_([1, 3], [1, 3])] = q1
        X = np.stack([t.x for t in self.tracks])
        P = np.stack([t.P for t in self.tracks])
        X = X @ F.T
        P = F @ P @ F.T + Q
        for t, x, cov in zip(self.tracks, X, P):
            t.x, t.P = x, cov

    def _update(self, tracks: list[Track], z: np.ndarray, var: np.ndarray) -> None:
        """Kalman update of several tracks at once, each with its detection z [K, 2] and noise var [K]."""
        X = np.stack([t.x for t in tracks])  # [K, 4]
        P = np.stack([t.P for t in tracks])  # [K, 4, 4]
        S = P[:, :2, :2] + var[:, None, None] * np.eye(2)
        a, b, c, d = S[:, 0, 0], S[:, 0, 1], S[:, 1, 0], S[:, 1, 1]
        det = a * d - b * c
        S_inv = np.stack([np.stack([d, -b], axis=-1), np.stack([-c, a], axis=-1)], axis=-2) / det[:, None, None]
        K = P[:, :, :2] @ S_inv  # [K, 4, 2]
        X = X + np.einsum("kij,kj->ki", K, z - X[:, :2])
        P = P - K @ P[:, :2, :]  # (I - K H) P
        P = 0.5 * (P + P.transpose(0, 2, 1))
        speed = np.hypot(X[:, 2], X[:, 3])
        too_fast = speed > self.p["max_speed"]
        X[too_fast, 2:] *= (self.p["max_speed"] / speed[too_fast])[:, None]
        for t, x, cov in zip(tracks, X, P):
            t.x, t.P = x, cov
            t.travelled = max(t.travelled, math.hypot(x[0] - t.birth_xy[0], x[1] - t.birth_xy[1]))

    def _associate(self, people: np.ndarray, meas_var: np.ndarray) -> np.ndarray:
        """Detection index per track (-1 = none), globally optimal on gated Mahalanobis distances."""
        det_of_track = np.full(len(self.tracks), -1, dtype=np.int64)
        if not self.tracks or len(people) == 0:
            return det_of_track
        X = np.stack([t.x[:2] for t in self.tracks])  # [T, 2]
        Ppos = np.stack([t.P[:2, :2] for t in self.tracks])  # [T, 2, 2]
        nu = people[None, :, :] - X[:, None, :]  # [T, D, 2]
        S = Ppos[:, None, :, :] + meas_var[None, :, None, None] * np.eye(2)  # [T, D, 2, 2]
        a, b, d = S[..., 0, 0], S[..., 0, 1], S[..., 1, 1]
        det = a * d - b * b
        nx, ny = nu[..., 0], nu[..., 1]
        d2 = (d * nx * nx - 2 * b * nx * ny + a * ny * ny) / det
        euclid = np.hypot(nx, ny)
        allowed = (d2 <= self.p["gate_chi2"]) & (euclid <= self.p["gate_max_distance"])
        cost = np.where(allowed, d2, FORBIDDEN)
        rows, cols = linear_sum_assignment(cost)
        ok = allowed[rows, cols]
        det_of_track[rows[ok]] = cols[ok]
        return det_of_track

    # --- life cycle -------------------------------------------------------------------------------

    def _advance_states(self, stamp: float) -> None:
        p = self.p
        keep: list[Track] = []
        for t in self.tracks:
            hits = bin(t.history).count("1")
            if t.state == "tentative":
                if t.misses > (p["far_max_misses"] if t.needs_travel > 0 else p["tentative_max_misses"]):
                    continue
                if hits >= p["confirm_hits"] and t.travelled >= max(self.require_travel, t.needs_travel) and \
                        self._shows_a_person(t) and (t.needs_travel <= 0 or stamp - t.born >= p["far_confirm_time"]):
                    t.state = "confirmed"
            elif self.require_moves > 0 and stamp - t.last_evidence > p["evidence_time"]:
                # No motion and no sure leg for this long: a track left on clutter by a person walking past.
                t.state, t.moves, t.sure = "tentative", 0, 0
            elif t.updated_now and (self.require_moves <= 0 or t.sure & 1 or stamp - t.walked_at <= p["evidence_time"]):
                t.state = "confirmed"  # (with require_moves: seen walking lately, or a sure leg now, as the old rule)
            else:
                t.state = "coasting"
                if stamp - t.last_detection > p["coast_time"] or t.position_sigma > p["max_position_sigma"]:
                    continue
            keep.append(t)
        self.tracks = keep

    def _shows_a_person(self, t: Track) -> bool:
        """Evidence only a person gives: it moved (`require_moves` times), or, if allowed, it stood on sure legs;
        a track born from far blobs has the far rule's instead (it must travel `far_confirm_travel`)."""
        return self.require_moves <= 0 or t.moves >= self.require_moves or t.needs_travel > 0 or \
            (self.allow_static and bin(t.sure).count("1") >= self.p["confirm_hits"])

    def _merge_duplicates(self, stamp: float) -> None:
        """Two tracks on one person (split detections) take turns at its detections and never die:
        once they have overlapped for merge_time, the younger goes (its id survives if protected)."""
        if len(self.tracks) < 2 or self.p["merge_distance"] <= 0:
            self._close_since.clear()
            return
        X = np.stack([t.x[:2] for t in self.tracks])
        d = np.hypot(X[:, None, 0] - X[None, :, 0], X[:, None, 1] - X[None, :, 1])
        close = {(self.tracks[i].id, self.tracks[j].id) for i, j in zip(*np.nonzero(np.triu(d < self.p["merge_distance"], 1)))}
        self._close_since = {pair: self._close_since.get(pair, stamp) for pair in close}
        by_id = {t.id: t for t in self.tracks}
        removed: list[Track] = []
        touched: set[int] = set()
        for (a, b), since in sorted(self._close_since.items()):
            if stamp - since < self.p["merge_time"] or a in touched or b in touched:
                continue
            old, young = sorted((by_id[a], by_id[b]), key=lambda t: (t.born, t.id))
            touched.update((a, b))
            if young.id == self.protected_id:
                old.id = young.id  # the survivor carries the protected identity on
            removed.append(young)
        if removed:
            self.merges += len(removed)
            self.tracks = [t for t in self.tracks if not any(t is r for r in removed)]
            self._close_since = {k: v for k, v in self._close_since.items() if k[0] not in touched and k[1] not in touched}

    def _birth(self, stamp: float, people: np.ndarray, meas_var: np.ndarray, track_of_det: np.ndarray,
               far: np.ndarray | None, moved: np.ndarray | None = None, strength: np.ndarray | None = None) -> None:
        free = np.flatnonzero(track_of_det < 0)
        if free.size == 0:
            return
        sep = self.p["min_track_separation"]
        existing = np.array([t.x[:2] for t in self.tracks]).reshape(-1, 2)
        for j in free:
            z = people[j]
            if len(existing) and np.min(np.hypot(*(existing - z).T)) < sep:
                continue
            P = np.diag([meas_var[j], meas_var[j], self.p["initial_speed_sigma"] ** 2, self.p["initial_speed_sigma"] ** 2])
            # Velocity starts at zero with a wide sigma: a new person may walk any way.
            track = Track(id=self.next_id, x=np.array([z[0], z[1], 0.0, 0.0]), P=P, born=stamp,
                          birth_xy=z.copy(), last_detection=stamp, last_evidence=stamp,
                          walked_at=stamp if (moved is not None and moved[j]) or (far is not None and far[j]) else -math.inf,
                          moves=int(moved is not None and moved[j]),
                          sure=int(strength is not None and strength[j] >= self.p["static_confirm_probability"]),
                          needs_travel=self.p["far_confirm_travel"] if far is not None and far[j] else 0.0)
            self.next_id += 1
            self.tracks.append(track)
            track_of_det[j] = track.id
            existing = np.vstack([existing, z[None]])
            if self.p["confirm_hits"] <= 1 and self.require_travel <= 0 and track.needs_travel <= 0 and \
                    self._shows_a_person(track):
                track.state = "confirmed"

    def predicted_positions(self, stamp: float) -> np.ndarray:
        """Where the tracks will be at ``stamp`` [T, 2] (constant velocity), without changing them."""
        if not self.tracks:
            return np.zeros((0, 2))
        dt = 0.0 if self.last_stamp is None else max(0.0, stamp - self.last_stamp)
        X = np.stack([t.x for t in self.tracks])
        return X[:, :2] + dt * X[:, 2:]

    def take_over(self, old_id: int, track: Track) -> None:
        """``track`` continues the identity ``old_id`` (the partner re-acquired): any track still holding it goes."""
        self.tracks = [t for t in self.tracks if t.id != old_id or t is track]
        track.id = old_id

    def confidence(self, track: Track, stamp: float) -> float:
        """Share of the recent scans that saw the track, fading while it coasts."""
        window = max(self.p["confirm_window"], 1)
        seen = bin(track.history).count("1") / window
        fade = 1.0 if track.updated_now else max(0.0, 1.0 - (stamp - track.last_detection) / max(self.p["coast_time"], 1e-9))
        return float(min(1.0, seen) * fade)
