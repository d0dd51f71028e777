"""Motion against the recent scans: was a point seen free a moment ago? (far people, `far_by_motion`).

Beyond the range where legs can be told from posts by shape, what marks a person is that they
move into space that was empty: a return now at a point the laser *saw through* a moment ago
(the beam at its bearing, from the laser's pose then, reached farther) is something that moved
there. A static thing is never seen through: newly in view (out of occlusion, or a new aspect
while the robot drives) its point was hidden or hit before, not free. Every earlier scan is
judged from its own laser pose, so ego-motion is undone exactly as far as the poses are right::

    recent = RecentScans(cfg["tracker"])
    moved = recent.free_before(points_xy, stamp)   # [N] bool, before this scan is added
    recent.add(scan, laser_pose)

A new candidate counts as moved when, in each of the scans `LOOKS` × `far_lookback` before
(0.5 to 1.5 s: longer than a walking foot stays on the ground), the beam nearest its bearing and
both neighbours returned at least `far_free_margin` beyond it (a no-return counts as beyond).
Three beams and five looks, because a thin static post far away falls between beams now and
then: at 17 m a chair leg is missed by a 0.25° beam more often than hit, but not five times in a
row. A blob beside a person already followed need only have been seen through once, by the
nearest beam (``strict=False``).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from common.contract.messages import LaserScan

LOOKS = (1.0, 1.5, 2.0, 2.5, 3.0)  # how far back to look, in far_lookback


class RecentScans:
    def __init__(self, params: dict[str, Any]):
        self.lookback = params["far_lookback"]
        self.margin = params["far_free_margin"]
        self.scans: deque[tuple[float, tuple[float, float, float], float, float, np.ndarray]] = deque()

    def add(self, scan: LaserScan, laser_pose: tuple[float, float, float]) -> None:
        ranges = np.asarray(scan.ranges, dtype=np.float64)
        beyond = np.where(scan.valid_returns(), ranges, np.inf)  # a no-return saw through to the laser's range
        self.scans.append((scan.stamp, laser_pose, scan.angle_min, scan.angle_increment, beyond))
        while self.scans and scan.stamp - self.scans[0][0] > (LOOKS[-1] + 0.5) * self.lookback:
            self.scans.popleft()

    def free_before(self, xy: np.ndarray, stamp: float, strict: bool = True, returns_only: bool = False,
                    size: np.ndarray | None = None) -> np.ndarray:
        """[N] True where the look backs saw through the point (False without the earlier scans).

        strict: every look back, three beams (a new candidate); else any look back, the nearest beam
        (a blob beside a person already followed: still moving). returns_only: only beams that returned
        from beyond count (real lasers miss dark and shiny furniture now and then: a no-return there
        is not free space). size [N]: how wide each thing is now [m]; a look counts only where its beams
        were dense enough to hit a thing that wide (spaced at most 3/4 of it): a chair leg far away
        falls between beams, and would seem to have moved there.
        """
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        moved = np.full(len(xy), strict)
        for look in LOOKS:
            then = self._scan_near(stamp - look * self.lookback)
            if then is None:
                if strict:
                    return np.zeros(len(xy), dtype=bool)
                continue
            _, (lx, ly, lth), angle_min, increment, beyond = then
            dx, dy = xy[:, 0] - lx, xy[:, 1] - ly
            bearing = (np.arctan2(dy, dx) - lth + np.pi) % (2 * np.pi) - np.pi  # in the laser's frame then
            beam = np.rint((bearing - angle_min) / increment).astype(np.int64)
            n = len(beyond)
            inside = (beam >= 1) & (beam < n - 1)
            b = np.clip(beam, 1, n - 2)
            reach = np.minimum(np.minimum(beyond[b - 1], beyond[b]), beyond[b + 1]) if strict else beyond[b]
            if returns_only:  # a no-return may be a dark or shiny surface, not free space
                reach = np.where(np.isfinite(beyond[b - 1]) & np.isfinite(beyond[b]) & np.isfinite(beyond[b + 1]), reach, 0.0)
            distance = np.hypot(dx, dy)
            seen_through = inside & (reach >= distance + self.margin)
            if size is not None:
                seen_through &= distance * abs(increment) <= 0.75 * size
            moved = moved & seen_through if strict else moved | seen_through
        return moved

    def _scan_near(self, stamp: float):
        """The kept scan nearest ``stamp`` if within a quarter look back of it."""
        best = min(self.scans, key=lambda s: abs(s[0] - stamp), default=None)
        return best if best is not None and abs(best[0] - stamp) <= 0.25 * self.lookback else None

    def clear(self) -> None:
        self.scans.clear()
