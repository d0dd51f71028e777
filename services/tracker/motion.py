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
row. A far blob needs only `FAR_LOOKS` of the five, if none saw something at its place: from a
driving robot a far person is often hidden behind nearer people and things in a look or two (a
look that says nothing), while a thin post is hit now and then (a look that says "something is
there"). A blob beside a person already followed need only have been seen through once, by the
nearest beam (``strict=False``).
"""

from __future__ import annotations

from bisect import bisect_left
from collections import deque
from typing import Any

import numpy as np

from common.contract.messages import LaserScan
from services.tracker import kernels

LOOKS = (1.0, 1.5, 2.0, 2.5, 3.0)  # how far back to look, in far_lookback
FAR_LOOKS = 3  # a far blob: this many looks saw through (the others hidden behind nearer things), none hit


class RecentScans:
    def __init__(self, params: dict[str, Any]):
        self.lookback = params["far_lookback"]
        self.margin = params["far_free_margin"]
        # (stamp, laser pose, angle_min, increment, reach with no-returns as inf, reach with no-returns as 0)
        self.scans: deque[tuple[float, tuple[float, float, float], float, float, np.ndarray, np.ndarray]] = deque()
        self.stamps: deque[float] = deque()

    def add(self, scan: LaserScan, laser_pose: tuple[float, float, float]) -> None:
        ranges = np.asarray(scan.ranges, dtype=np.float64)
        valid = scan.valid_returns()
        beyond = np.where(valid, ranges, np.inf)  # a no-return saw through to the laser's range ...
        returned = np.where(valid, ranges, 0.0)  # ... or (returns_only) saw nothing
        self.scans.append((scan.stamp, laser_pose, scan.angle_min, scan.angle_increment, beyond, returned))
        self.stamps.append(scan.stamp)
        while self.scans and scan.stamp - self.scans[0][0] > (LOOKS[-1] + 0.5) * self.lookback:
            self.scans.popleft()
            self.stamps.popleft()

    def free_before(self, xy: np.ndarray, stamp: float, strict: bool = True, returns_only: bool = False,
                    size: np.ndarray | None = None, looks: int = len(LOOKS)) -> np.ndarray:
        """[N] True where the look backs saw through the point (False without the earlier scans).

        strict: every look back, three beams (a new candidate); else any look back, the nearest beam
        (a blob beside a person already followed: still moving). returns_only: only beams that returned
        from beyond count (real lasers miss dark and shiny furniture now and then: a no-return there
        is not free space). size [N]: how wide each thing is now [m]; a look counts only where its beams
        were dense enough to hit a thing that wide (spaced at most 3/4 of it): a chair leg far away
        falls between beams, and would seem to have moved there. looks: how many of the looks must have
        seen through (strictly; the rest said nothing: hidden behind nearer things, or out of view).
        """
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        x, y = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])
        size = np.zeros(0) if size is None else np.asarray(size, dtype=np.float64)
        through = np.zeros(len(xy), dtype=np.int64)
        hit = np.zeros(len(xy), dtype=bool)
        done = 0
        for look in LOOKS:
            then = self._scan_near(stamp - look * self.lookback)
            if then is None:
                if strict:
                    return np.zeros(len(xy), dtype=bool)
                continue
            _, (lx, ly, lth), angle_min, increment, beyond, returned = then
            # A no-return may be a dark or shiny surface, not free space (returns_only).
            seen = kernels.look_through(x, y, lx, ly, lth, angle_min, increment,
                                        returned if returns_only else beyond, self.margin, strict, size)
            through += seen > 0
            hit |= seen < 0
            done += 1
            if strict and not np.any(~hit & (through + len(LOOKS) - done >= looks)):
                break  # no point can pass any more
        if strict:  # ``looks`` of them saw through, and none saw something there
            return (through >= looks) & ~hit
        return through > 0

    def _scan_near(self, stamp: float):
        """The kept scan nearest ``stamp`` if within a quarter look back of it."""
        i = bisect_left(self.stamps, stamp)
        near = [k for k in (i - 1, i) if 0 <= k < len(self.stamps)]
        if not near:
            return None
        best = self.scans[min(near, key=lambda k: abs(self.stamps[k] - stamp))]
        return best if abs(best[0] - stamp) <= 0.25 * self.lookback else None

    def clear(self) -> None:
        self.scans.clear()
        self.stamps.clear()
