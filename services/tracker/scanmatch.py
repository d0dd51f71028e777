"""Laser odometry: the laser's motion from its own scans, for recordings without odometry.

A tracker in the laser frame of a moving platform sees every piece of furniture move, so "a
person is something that moves" means nothing there. With the laser's pose in a fixed frame,
static things are static again. This estimates that pose by matching each scan to a key scan,
point to line (Censi's PL-ICP without its closed form; Gauss-Newton on the residuals)::

    odometry = ScanOdometry()
    pose = odometry.update(scan)          # (x, y, theta) of the laser in the frame of its first scan

Per scan: the returns within `MAX_RANGE_M` are the points; each is paired with its nearest key
point (a KD-tree, within `PAIR_DISTANCE_M`) whose line — through the key point's neighbours in
beam order, if they are within `NORMAL_SPAN_M` of each other — gives the residual nᵀ(R p + t − q).
Pairs farther than three median residuals (plus 1 cm) are outliers (people, newly seen surfaces).
The start guess is the last pose plus the last step (constant velocity). A new key scan is taken
when the laser has moved `KEY_STEP_M` or turned `KEY_TURN_RAD` from the last one, so the error
grows with the path, not with the number of scans.

Measured on leg_tracker's negative_2 (two lasers on one platform, 435 scans each, matched
independently): their yaw steps agree to 0.0026 rad RMS per scan (the platform turns 0.04 rad
per scan on average), ~1.7 ms CPU per 768-beam scan. Offline only: a live robot has odometry.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from common.contract.messages import LaserScan

MAX_RANGE_M = 10.0  # farther returns are sparse and their lines poorly known
PAIR_DISTANCE_M = 0.5  # a point's key partner is at most this far (after the guess)
NORMAL_SPAN_M = 0.3  # a key point's neighbours in beam order this close define its line
KEY_STEP_M = 0.3
KEY_TURN_RAD = 0.15
ITERATIONS = 15
MIN_PAIRS = 20  # fewer pairs: the match is not trusted, the guess stands


def _points(scan: LaserScan) -> np.ndarray:
    ranges = np.asarray(scan.ranges, dtype=np.float64)
    angles = scan.angle_min + scan.angle_increment * np.arange(len(ranges))
    ok = scan.valid_returns() & (ranges <= MAX_RANGE_M)
    r, a = ranges[ok], angles[ok]
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


def _lines(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals [N, 2] of the key points' lines, and which points have one."""
    along = np.zeros_like(points)
    if len(points) >= 2:
        along[1:-1] = points[2:] - points[:-2]
        along[0], along[-1] = points[1] - points[0], points[-1] - points[-2]
    span = np.hypot(along[:, 0], along[:, 1])
    good = (span > 1e-6) & (span <= NORMAL_SPAN_M)
    normals = np.stack([-along[:, 1], along[:, 0]], axis=1)
    normals[good] /= span[good, None]
    return normals, good


def _rotation(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def match(key: np.ndarray, normals: np.ndarray, good: np.ndarray, tree: cKDTree, points: np.ndarray,
          guess: np.ndarray) -> tuple[np.ndarray, int]:
    """The pose (x, y, θ) of ``points``'s scan in the key scan's frame, from ``guess``; and the pairs used."""
    x = np.array(guess, dtype=np.float64)
    used = 0
    for _ in range(ITERATIONS):
        q = points @ _rotation(x[2]).T + x[:2]
        dist, j = tree.query(q, distance_upper_bound=PAIR_DISTANCE_M)
        paired = np.isfinite(dist)
        paired[paired] = good[j[paired]]
        if paired.sum() < MIN_PAIRS:
            break
        qq, n = q[paired], normals[j[paired]]
        e = np.einsum("ij,ij->i", qq - key[j[paired]], n)
        inlier = np.abs(e) <= 3.0 * np.median(np.abs(e)) + 0.01
        used = int(inlier.sum())
        qq, n, e = qq[inlier], n[inlier], e[inlier]
        # d e / d(tx, ty, θ) for a rotation about the laser's position x[:2].
        J = np.stack([n[:, 0], n[:, 1], n[:, 1] * (qq[:, 0] - x[0]) - n[:, 0] * (qq[:, 1] - x[1])], axis=1)
        step = np.linalg.solve(J.T @ J + 1e-6 * np.eye(3), -J.T @ e)
        x += step
        if np.abs(step).max() < 1e-5:
            break
    return x, used


class ScanOdometry:
    """The laser's pose from its scans, scan after scan (see the module docstring)."""

    def __init__(self):
        self.pose = np.zeros(3)
        self.step = np.zeros(3)  # the last scan-to-scan motion, in the fixed frame
        self.key: tuple[np.ndarray, np.ndarray, np.ndarray, cKDTree, np.ndarray] | None = None
        self.failed = 0  # scans whose match had too few pairs (the constant-velocity guess was kept)

    def update(self, scan: LaserScan) -> tuple[float, float, float]:
        points = _points(scan)
        if self.key is None:
            if len(points) >= MIN_PAIRS:
                self._take_key(points)
            return tuple(float(v) for v in self.pose)
        key, normals, good, tree, key_pose = self.key
        guess = self.pose + self.step
        rot = _rotation(key_pose[2])
        relative = np.array([*(rot.T @ (guess[:2] - key_pose[:2])), guess[2] - key_pose[2]])
        relative, used = match(key, normals, good, tree, points, relative) if len(points) else (relative, 0)
        if used < MIN_PAIRS:
            self.failed += 1
        new = np.array([*(rot @ relative[:2] + key_pose[:2]), key_pose[2] + relative[2]])
        self.step, self.pose = new - self.pose, new
        if math.hypot(relative[0], relative[1]) > KEY_STEP_M or abs(relative[2]) > KEY_TURN_RAD:
            self._take_key(points)
        return tuple(float(v) for v in self.pose)

    def _take_key(self, points: np.ndarray) -> None:
        if len(points) < MIN_PAIRS:
            return
        normals, good = _lines(points)
        self.key = (points, normals, good, cKDTree(points), self.pose.copy())
