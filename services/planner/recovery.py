"""Recovery when the robot makes no progress: back off or turn briefly, avoid the target a while, replan.

A robot with a plan that does not get closer to its target — pinned against something the map does
not show, boxed in by people, pushing into a corner the follower cannot leave — would otherwise
wait there. `Recovery` watches the length of path left to the target (along the path, so a detour
around a wall is progress): each tick the decrease since the last tick is added up, a new path (a
replan) only restarts the comparison, and once the sum reaches ``stuck_progress`` the robot is
making progress. ``stuck_time`` without progress while it has a plan and may move starts a
recovery:

1. the target is marked unreachable for ``unreachable_time`` (ends within ``unreachable_radius``
   of it are not selected: `blocked`);
2. for ``recovery_time`` the robot backs off at ``recovery_speed`` when the laser shows room
   behind it (``safety_distance`` plus the distance it backs off; a laser that does not look back
   shows none), else turns on the spot at ``recovery_turn_rate`` towards the side with more room;
3. then the planner replans at once.

The planner core and the baselines (`experiments.baselines`) use it alike::

    rec = Recovery(cfg["planner"])
    if rec.watch(now, path_id, remaining):          # True once: no progress for stuck_time
        rec.start(now, target_xy, room_behind, turn_sign)
    if rec.active(now): v, w = rec.command(dt)
    rec.blocked(now)                                # [K, 2] targets to avoid
"""

from __future__ import annotations

import math

import numpy as np

from services.planner.follower import scan_xy

# A beam within ~8 degrees of straight back counts as seeing behind the robot.
REAR_COS = 0.99


def room_around(scan, robot_radius: float) -> tuple[float, float]:
    """(free distance behind the robot's back inside its width, +1 / -1: the side with more room, left / right).

    A laser that does not look straight back (a 270 degree scanner) shows no room behind: 0.
    """
    pts = np.column_stack(scan_xy(scan))
    angles = scan.angle_min + scan.angle_increment * np.arange(len(scan.ranges)) + scan.mount_theta
    sees_back = bool(np.any(np.cos(angles) <= -REAR_COS))
    behind = pts[(pts[:, 0] < 0.0) & (np.abs(pts[:, 1]) <= robot_radius)]
    if not sees_back:
        back = 0.0
    else:
        back = math.inf if behind.size == 0 else float(-behind[:, 0].max() - robot_radius)
    left, right = pts[pts[:, 1] > 0.0], pts[pts[:, 1] < 0.0]
    near_left = float(np.hypot(*left.T).min()) if left.size else math.inf
    near_right = float(np.hypot(*right.T).min()) if right.size else math.inf
    return back, 1.0 if near_left >= near_right else -1.0


class Recovery:
    """The progress watchdog, the manoeuvre in progress and the targets marked unreachable."""

    def __init__(self, params: dict):
        self.p = params
        self.reset()

    def reset(self) -> None:
        """Forget everything (a new episode)."""
        self.idle()
        self.until = -math.inf
        self.mode = ""
        self.turn_sign = 1.0
        self.v = self.w = 0.0
        self.marks: list[tuple[float, float, float]] = []  # (x, y, until)

    def idle(self) -> None:
        """No plan, or the robot must stand still for another reason: no progress is expected."""
        self.since = math.nan
        self.path_id = None
        self.last = math.nan
        self.progress = 0.0

    def watch(self, now: float, path_id, remaining: float) -> bool:
        """Whether ``stuck_time`` passed without progress along the path (counted once: it restarts the watch)."""
        if math.isnan(self.since):
            self.since, self.progress = now, 0.0
        if path_id != self.path_id or not math.isfinite(self.last):
            self.path_id, self.last = path_id, remaining
        self.progress += self.last - remaining
        self.last = remaining
        if self.progress >= self.p["stuck_progress"]:
            self.since, self.progress = now, 0.0
            return False
        if now - self.since < self.p["stuck_time"]:
            return False
        self.idle()
        return True

    def start(self, now: float, target, room_behind: float, turn_sign: float) -> str:
        """Mark the target, begin the manoeuvre; returns what the robot does ('backing off' or 'turning')."""
        p = self.p
        if target is not None:
            self.marks.append((float(target[0]), float(target[1]), now + p["unreachable_time"]))
        self.until = now + p["recovery_time"]
        backing = room_behind - p["safety_distance"] >= p["recovery_speed"] * p["recovery_time"]
        self.mode = "backing off" if backing else "turning"
        self.turn_sign = turn_sign
        self.v = self.w = 0.0
        return self.mode

    def active(self, now: float) -> bool:
        return now < self.until

    def finish(self) -> None:
        """End the manoeuvre now (its time is up, or the robot must stop)."""
        self.until = -math.inf
        self.mode = ""
        self.v = self.w = 0.0

    def command(self, dt: float, room_behind: float) -> tuple[float, float]:
        """(v, w) of the manoeuvre within the acceleration limits; backing off turns to turning when the room behind ends."""
        p = self.p
        if self.mode == "backing off" and room_behind <= p["safety_distance"]:
            self.mode, self.v = "turning", 0.0
        v_want, w_want = (-p["recovery_speed"], 0.0) if self.mode == "backing off" else \
            (0.0, self.turn_sign * min(p["recovery_turn_rate"], p["max_w"]))
        dv, dw = p["max_accel"] * dt, p["max_alpha"] * dt
        self.v = float(np.clip(v_want, self.v - dv, self.v + dv))
        self.w = float(np.clip(w_want, self.w - dw, self.w + dw))
        return self.v, self.w

    def blocked(self, now: float) -> np.ndarray:
        """[K, 2] the targets still marked unreachable (expired marks are dropped)."""
        self.marks = [m for m in self.marks if m[2] > now]
        return np.array([m[:2] for m in self.marks], dtype=float).reshape(-1, 2)

    def near_blocked(self, points: np.ndarray, now: float) -> np.ndarray:
        """Per point, whether it lies within ``unreachable_radius`` of a marked target."""
        marks = self.blocked(now)
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(marks) == 0:
            return np.zeros(len(points), dtype=bool)
        d = np.linalg.norm(points[:, None, :] - marks[None, :, :], axis=2)
        return d.min(axis=1) <= self.p["unreachable_radius"]
