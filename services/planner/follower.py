"""Following the selected path safely: pure pursuit within the Pioneer's limits, and the stops.

    follower = Follower(cfg["planner"])
    returns = scan_xy(scan)                             # the scan's returns in the robot frame
    gap = free_distance_ahead(scan, robot_radius)       # metres of free corridor straight ahead (inf: clear)
    cmd, why = follower.command(pose=(x, y, theta), path=points, returns=returns, people=[(px, py), ...], dt=0.1)

Speed is the smallest of: the limit, the braking speed towards the path's end and towards the
nearest laser return on the arc the robot is about to drive (sqrt(2 a d), `free_distance_along`:
a straight corridor checks nothing beside the robot, and an arc sweeps the returns at its side into
its footprint), a ramp near people in front (zero at
``people_stop_distance``: the robot never drives into the partner), and what keeps the
pure-pursuit turn rate within ``max_w``. Acceleration limits smooth every change except a slow-down
for safety (people, laser returns ahead), which is immediate. A heading error above ``turn_in_place_angle`` turns on the spot.

`safety_stop` names why the robot must not move at all (obstacle inside the safety distance,
stale pose or scan, e-stop, no plan); the core publishes a zero Twist then.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from common.contract.messages import LaserScan
from services.planner import kernels


@lru_cache(maxsize=8)
def _beam_directions(beams: int, angle_min: float, angle_increment: float, mount_theta: float) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of each beam's angle in the robot frame: one laser's scans share them (40 a second)."""
    angles = angle_min + angle_increment * np.arange(beams) + mount_theta
    cos, sin = np.cos(angles), np.sin(angles)
    cos.flags.writeable = sin.flags.writeable = False
    return cos, sin


def scan_xy(scan: LaserScan) -> tuple[np.ndarray, np.ndarray]:
    """x and y of the scan's valid returns in the robot frame (through the laser's mounting pose; a kernel, every scan)."""
    ranges = np.asarray(scan.ranges, dtype=np.float32)
    cos, sin = _beam_directions(len(ranges), scan.angle_min, scan.angle_increment, scan.mount_theta)
    return kernels.scan_points(ranges, float(scan.range_min), float(scan.range_max), float(scan.mount_x),
                               float(scan.mount_y), cos, sin)


def free_distance_ahead(scan: LaserScan, robot_radius: float) -> float:
    """Distance from the robot's front to the nearest return inside its width, straight ahead."""
    x, y = scan_xy(scan)
    return free_distance_along((x, y), robot_radius, 0.0)


def free_distance_along(returns: tuple[np.ndarray, np.ndarray], robot_radius: float, curvature: float) -> float:
    """Distance the robot can drive along an arc of ``curvature`` [1/m] before its disc meets a return, less a radius.

    Straight (curvature 0): the nearest return ahead inside the robot's width, less the radius. On
    an arc of radius R = 1/curvature about (0, R) in the robot frame, a return is in the swept band
    when its distance to the centre is within the robot's radius of |R|, and it is met after the arc
    length to its bearing from the centre (less the radius, as straight); only the half turn ahead counts.
    """
    x, y = returns
    if abs(curvature) < 1e-9:
        nearest = kernels.nearest_ahead(x, y, robot_radius)
        return float(nearest - robot_radius) if math.isfinite(nearest) else math.inf
    radius = 1.0 / curvature
    dy = y - radius
    in_band = np.abs(np.hypot(x, dy) - abs(radius)) <= robot_radius
    if not in_band.any():
        return math.inf
    # Bearing from the centre, measured from the robot's own (at -pi/2 for a left turn) in the turn's sense.
    sweep = np.mod(np.sign(curvature) * (np.arctan2(dy[in_band], x[in_band]) + math.copysign(math.pi / 2, curvature)),
                   2.0 * math.pi)
    ahead = sweep[sweep < math.pi]
    return float(abs(radius) * ahead.min() - robot_radius) if ahead.size else math.inf


def _lookahead_point(path: np.ndarray, xy: np.ndarray, lookahead: float) -> tuple[np.ndarray, float]:
    """The point ``lookahead`` metres along the path past the robot's closest point, and the length left."""
    a, b = path[:-1], path[1:]
    ab = b - a
    seg_len = np.linalg.norm(ab, axis=1)
    t = np.clip(np.einsum("ij,ij->i", xy - a, ab) / np.maximum(seg_len**2, 1e-12), 0.0, 1.0)
    closest = a + t[:, None] * ab
    k = int(np.argmin(np.linalg.norm(closest - xy, axis=1)))
    along = np.concatenate([[0.0], np.cumsum(seg_len)])
    s_robot = along[k] + t[k] * seg_len[k]
    remaining = along[-1] - s_robot
    s_target = min(s_robot + lookahead, along[-1])
    j = int(np.clip(np.searchsorted(along, s_target, side="right") - 1, 0, len(seg_len) - 1))
    f = (s_target - along[j]) / seg_len[j] if seg_len[j] > 0 else 0.0
    return a[j] + f * ab[j], remaining


def path_remaining(path: np.ndarray, xy) -> float:
    """Length of the path left past the robot's closest point on it (the distance to the end for a single point)."""
    path = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    xy = np.asarray(xy, dtype=np.float64)
    if len(path) < 2:
        return float(np.linalg.norm(path[-1] - xy))
    return _lookahead_point(path, xy, 0.0)[1]


class Follower:
    def __init__(self, params: dict):
        self.p = params
        self.v = 0.0
        self.w = 0.0

    def reset(self) -> None:
        self.v = self.w = 0.0

    def stop(self) -> tuple[float, float]:
        """A stop for safety: immediate, no ramp."""
        self.v = self.w = 0.0
        return 0.0, 0.0

    def command(self, pose, path: np.ndarray, returns, people, dt: float) -> tuple[tuple[float, float], str]:
        """(v, w) towards the path and what limits it ('following', 'arrived', 'turning', 'people', 'obstacle').

        returns: the latest scan's returns in the robot frame (`scan_xy`), None before the first scan.
        """
        p = self.p
        x, y, theta = pose
        xy = np.array([x, y])
        path = np.asarray(path, dtype=np.float64)
        if len(path) < 2:
            path = np.vstack([xy, path.reshape(-1, 2)])
        target, remaining = _lookahead_point(path, xy, p["lookahead"])
        to_end = float(np.linalg.norm(path[-1] - xy))
        if to_end <= p["goal_tolerance"]:
            return self._ramp(0.0, 0.0, dt), "arrived"
        dx, dy = target - xy
        c, s = math.cos(theta), math.sin(theta)
        fx, fy = c * dx + s * dy, -s * dx + c * dy  # target in the robot frame
        alpha = math.atan2(fy, fx)
        why = "following"
        distance = max(math.hypot(fx, fy), 1e-6)
        curvature = 2.0 * math.sin(alpha) / distance
        turning = abs(alpha) > p["turn_in_place_angle"]
        # Turning on the spot, the robot still coasts along its current arc until the ramp has stopped it.
        arc = (self.w / self.v if self.v > 1e-6 else 0.0) if turning else curvature
        gap = math.inf if returns is None else free_distance_along(returns, p["robot_radius"], arc)
        # Safety limits (people, laser returns ahead) cut the speed at once; the rest ramps.
        v_obstacle = math.sqrt(2.0 * p["max_accel"] * max(gap - p["safety_distance"], 0.0)) if math.isfinite(gap) else math.inf
        v_safe = min(self._people_limit(xy, theta, people), v_obstacle)
        if turning:
            v_want = 0.0
            w_want = math.copysign(p["max_w"], alpha) * min(1.0, abs(alpha) / p["turn_in_place_angle"])
            why = "turning"
        else:
            v_want = p["max_v"]
            v_brake = math.sqrt(2.0 * p["max_accel"] * max(min(remaining, to_end + p["lookahead"]), 0.0))
            v_want = min(v_want, v_brake)
            if v_obstacle < v_want:
                v_want, why = v_obstacle, "obstacle"
            v_people = self._people_limit(xy, theta, people)
            if v_people < v_want:
                v_want, why = v_people, "people"
            if abs(curvature) * v_want > p["max_w"]:
                v_want = p["max_w"] / abs(curvature)
            w_want = v_want * curvature
            if v_want < 0.05 and abs(alpha) > 0.1:
                # Too slow to steer by moving (braking near the end, or a person ahead): align on the spot.
                w_want = math.copysign(min(p["max_w"], 2.0 * abs(alpha)), alpha)
        return self._ramp(v_want, w_want, dt, v_safe), why

    def _people_limit(self, xy, theta, people) -> float:
        p = self.p
        limit = math.inf
        c, s = math.cos(theta), math.sin(theta)
        span = max(p["people_slow_distance"] - p["people_stop_distance"], 1e-6)
        for px, py in people:
            dx, dy = px - xy[0], py - xy[1]
            if c * dx + s * dy <= 0.0:
                continue  # behind: driving on moves away from them
            d = math.hypot(dx, dy)
            limit = min(limit, p["max_v"] * min(max((d - p["people_stop_distance"]) / span, 0.0), 1.0))
        return limit

    def _ramp(self, v: float, w: float, dt: float, v_safe: float = math.inf) -> tuple[float, float]:
        p = self.p
        dv, dw = p["max_accel"] * dt, p["max_alpha"] * dt
        self.v = min(float(np.clip(v, self.v - dv, self.v + dv)), v_safe)
        self.w = float(np.clip(w, self.w - dw, self.w + dw))
        self.v = float(np.clip(self.v, 0.0, p["max_v"]))
        self.w = float(np.clip(self.w, -p["max_w"], p["max_w"]))
        return self.v, self.w
