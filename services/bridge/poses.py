"""The robot's pose in the map at any stamp, from a localiser's corrections and odometry (pure).

A localiser (amcl, slam_toolbox) publishes slowly and only on updates; odometry is fast and smooth
but drifts. As in ROS's TF tree, the pose of the base in the map at time t is

    map->base(t) = map->odom(latest correction at or before t) ∘ odom->base(t interpolated)

`PoseEstimator` keeps short histories of both and answers `pose_at(t)` for each scan's stamp::

    est = PoseEstimator(source="amcl")
    est.add_odom(t, x, y, theta)            # from /odom (or TF odom->base_link)
    est.add_map_pose(t, x, y, theta)        # from /amcl_pose: turned into a map->odom correction
    est.add_map_odom(t, x, y, theta)        # from TF map->odom
    est.pose_at(scan.stamp)                 # (x, y, theta) or None

Sources: "amcl" (corrections from PoseWithCovarianceStamped), "tf" (corrections from TF map->odom),
"odom" (no localiser: the odom frame is the map, e.g. a recorded bag with odometry only).
"""

from __future__ import annotations

import bisect
import math
from collections import deque

POSE_SOURCES = ("amcl", "tf", "odom")


def wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def compose(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """a ∘ b: the pose b (expressed in frame a) expressed in a's parent frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap(a[2] + b[2]))


def inverse(a: tuple[float, float, float]) -> tuple[float, float, float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], wrap(-a[2]))


class PoseHistory:
    """Stamped planar poses, kept for `horizon` seconds, interpolated linearly (heading on the short arc)."""

    def __init__(self, horizon: float = 5.0, max_extrapolation: float = 0.5):
        self.horizon = horizon
        self.max_extrapolation = max_extrapolation
        self._t: deque[float] = deque()
        self._p: deque[tuple[float, float, float]] = deque()

    def __len__(self) -> int:
        return len(self._t)

    def add(self, t: float, pose: tuple[float, float, float]) -> None:
        if self._t and t < self._t[-1]:
            # Time went backwards (a replayed bag looping, a restarted driver): start over.
            self._t.clear()
            self._p.clear()
        self._t.append(t)
        self._p.append(pose)
        while self._t and self._t[0] < t - self.horizon:
            self._t.popleft()
            self._p.popleft()

    def latest(self) -> tuple[float, tuple[float, float, float]] | None:
        return (self._t[-1], self._p[-1]) if self._t else None

    def at(self, t: float, hold: bool = False) -> tuple[float, float, float] | None:
        """Pose at t: interpolated inside the history; up to max_extrapolation past the newest sample
        extrapolated along the last motion, before the oldest held; with hold=True the nearest sample
        at any distance (slow localiser corrections)."""
        if not self._t:
            return None
        ts = self._t
        if t >= ts[-1]:
            if hold:
                return self._p[-1]
            if t - ts[-1] > self.max_extrapolation:
                return None
            if len(ts) < 2 or ts[-1] <= ts[-2]:
                return self._p[-1]
            # Carry the last motion forward: a scan usually arrives before the odometry after its stamp.
            return self._lerp(ts[-2], self._p[-2], ts[-1], self._p[-1], t)
        if t <= ts[0]:
            return self._p[0] if hold or ts[0] - t <= self.max_extrapolation else None
        i = bisect.bisect_right(ts, t)
        return self._lerp(ts[i - 1], self._p[i - 1], ts[i], self._p[i], t)

    @staticmethod
    def _lerp(t0: float, p0: tuple, t1: float, p1: tuple, t: float) -> tuple[float, float, float]:
        f = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
        return (p0[0] + f * (p1[0] - p0[0]), p0[1] + f * (p1[1] - p0[1]), wrap(p0[2] + f * wrap(p1[2] - p0[2])))


class PoseEstimator:
    """map->base at a stamp from corrections (map->odom) and odometry (odom->base)."""

    def __init__(self, source: str = "amcl", horizon: float = 5.0, max_extrapolation: float = 0.5):
        if source not in POSE_SOURCES:
            raise ValueError(f"pose source {source!r}: use one of {', '.join(POSE_SOURCES)}")
        self.source = source
        self.odom = PoseHistory(horizon, max_extrapolation)
        self.corrections = PoseHistory(horizon=max(horizon, 60.0), max_extrapolation=max_extrapolation)
        self._map_poses = PoseHistory(horizon, max_extrapolation)  # amcl poses when there is no odometry

    def add_odom(self, t: float, x: float, y: float, theta: float) -> None:
        self.odom.add(t, (x, y, theta))

    def add_map_odom(self, t: float, x: float, y: float, theta: float) -> None:
        self.corrections.add(t, (x, y, theta))

    def add_map_pose(self, t: float, x: float, y: float, theta: float) -> None:
        """A localiser's map->base estimate at t: stored as the correction map->odom at t."""
        self._map_poses.add(t, (x, y, theta))
        odom = self.odom.at(t)
        if odom is not None:
            self.corrections.add(t, compose((x, y, theta), inverse(odom)))

    def pose_at(self, t: float) -> tuple[float, float, float] | None:
        if self.source == "odom":
            return self.odom.at(t)
        odom = self.odom.at(t)
        correction = self.corrections.at(t, hold=True)
        if odom is not None and correction is not None:
            return compose(correction, odom)
        if self.source == "amcl" and correction is None:
            # No odometry to carry the localiser's estimate forward (none at all, or none yet at its
            # stamp): hold the estimate itself.
            return self._map_poses.at(t, hold=True)
        return None
