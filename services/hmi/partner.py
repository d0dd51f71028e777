"""Whether the robot knows who its partner is, as the person's page tells them, and "that's me".

The tracker flags the partner's track and says how sure it is (PeopleTracks.partner_id,
partner_confidence). Out of the robot's sight the track ends, and a passer-by can be taken for the
partner after a separation: the person should know, and can name themselves. `PartnerWatch` keeps
what the page needs — is the partner identified, since when not, and the tracks the robot sees now,
so the person can pick theirs — and checks a choice before it goes to the tracker as a PartnerChoice::

    watch = PartnerWatch(lost_after=3.0, min_confidence=0.5)
    watch.update(tracks, now)              # every PeopleTracks
    status = watch.status(now)             # PartnerStatus or None (no tracker heard yet)
    choice = watch.choose(4, now, "hmi/h1")   # PartnerChoice, or ValueError with the reason

The partner counts as identified while the tracker names a track with at least ``min_confidence``;
the page says "lost" only after ``lost_after`` seconds without one, so a flicker of the tracker is not
shown as a loss.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.contract.messages import PartnerChoice, PeopleTracks


@dataclass(frozen=True)
class TrackSeen:
    track_id: int
    x: float
    y: float


@dataclass(frozen=True)
class PartnerStatus:
    identified: bool  # the tracker names a partner track, sure enough
    confidence: float  # the tracker's partner_confidence (0 without a partner)
    lost: bool  # not identified for at least lost_after
    lost_for_s: float  # time since the partner was last identified (0 while identified; inf: never since start)
    tracks: tuple[TrackSeen, ...]  # the tracks in the latest message, to pick one's own from


class PartnerWatch:
    """The partner's identification as the tracker reports it, over time (module docstring)."""

    def __init__(self, lost_after: float, min_confidence: float):
        self.lost_after = float(lost_after)
        self.min_confidence = float(min_confidence)
        self.latest: PeopleTracks | None = None
        self.identified_at = -math.inf
        self.heard_at = -math.inf

    def reset(self) -> None:
        """A new episode: nothing is known of the tracker's partner yet."""
        self.latest, self.identified_at, self.heard_at = None, -math.inf, -math.inf

    def update(self, tracks: PeopleTracks, now: float) -> None:
        if self.heard_at == -math.inf:
            self.identified_at = now  # the loss is counted from the first message, not from the start of time
        self.latest, self.heard_at = tracks, now
        if self._identified(tracks):
            self.identified_at = now

    def status(self, now: float) -> PartnerStatus | None:
        if self.latest is None:
            return None
        identified = self._identified(self.latest)
        lost_for = 0.0 if identified else max(now - self.identified_at, 0.0)
        tracks = tuple(TrackSeen(int(t.track_id), float(t.x), float(t.y)) for t in self.latest.tracks
                       if math.isfinite(t.x) and math.isfinite(t.y))
        confidence = float(self.latest.partner_confidence) if self.latest.partner_id >= 0 else 0.0
        return PartnerStatus(identified, confidence, not identified and lost_for >= self.lost_after, lost_for, tracks)

    def choose(self, track_id, now: float, source: str) -> PartnerChoice:
        """The person says track ``track_id`` is them; only a track the robot sees now can be named."""
        if isinstance(track_id, bool) or not isinstance(track_id, int):
            raise ValueError(f"track_id must be a whole number, not {track_id!r}")
        seen = [t.track_id for t in self.latest.tracks] if self.latest is not None else []
        if track_id not in seen:
            listed = ", ".join(f"#{t}" for t in seen) or "none"
            raise ValueError(f"the robot does not see a track #{track_id} now (it sees {listed})")
        return PartnerChoice(stamp=float(now), track_id=track_id, source=source)

    def _identified(self, tracks: PeopleTracks) -> bool:
        return tracks.partner_id >= 0 and tracks.partner_confidence >= self.min_confidence
