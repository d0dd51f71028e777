"""The tracker's pure core: laser scans + robot pose in, people tracks (partner flagged) out.

    core = TrackerCore(cfg["tracker"], keys, grid=load_map("plaza"))   # grid=None: no static removal
    runner = LocalRunner([sim, core]) ...                              # or over the bus: services.tracker.node
    core.set_partner(track_id)                                         # the HMI names the partner

Per scan (published at scan rate on ``keys.tracker_people``, one PeopleTracks per processed scan):
the laser's map pose is the robot pose at the scan's stamp composed with the scan's mount pose
(the simulator stamps pose and scan alike; a scan that arrives before its pose waits for it, at
most until the next scan; poses of a localiser at another rate are interpolated). `LegDetector`
finds people, `MultiTracker` updates the tracks, `PartnerIdentifier` says which one is the
partner. Other robots of a team are never people: the returns within ``robot_mask_radius`` of
another robot's latest pose (``{ns}/robot/*/pose``, at most ``robot_mask_age`` old) are removed
from the scan before detection. A new episode on ``keys.episode_state`` (`common.contract.episodes.EpisodeWatch`: not an
idle simulator, a late message or another run's) resets the tracks and looks for the partner
beside the robot again.

Bad input never crashes the core and never leaks NaN: scans whose beam count disagrees with their
angles, scans before any pose, and scans or poses out of sequence — stamped back, or more than
`common.contract.clock.MAX_JUMP` ahead — are dropped and counted in `stats()` (and logged the
1st, 10th, 100th... time); a track whose state stops being finite is deleted and counted. A jump
that the next stamps confirm (`StampGuard`: a restarted simulator or localiser) is followed: the
pose history starts over, and after a jump of more than `RESTART_AFTER_JUMP` the tracks too, so
one scan stamped 1e9 costs one scan, never the episode.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import deque
from typing import Any

import numpy as np

from common.contract.clock import StampGuard
from common.contract.episodes import EpisodeWatch
from common.contract.keys import Keys
from common.contract.messages import EpisodeState, LaserScan, PartnerChoice, PeopleTracks, PersonTrack, Pose2D
from common.runtime.core import Core, Output, Subscription
from services.tracker.detection import BackgroundModel, Detections, LegDetector
from services.tracker.leg_model import LegModel
from services.tracker.motion import RecentScans
from services.tracker.partner import PartnerIdentifier
from services.tracker.reach import Reachability
from services.tracker.tracking import MultiTracker

log = logging.getLogger("srs.tracker")

# Poses kept to find the one at a scan's stamp: 2 s of a 50 Hz localiser.
POSE_HISTORY = 100
# A pose this much older than a scan still counts as the scan's own (clock rounding between publishers).
POSE_STAMP_SLACK_S = 1e-6
# A confirmed jump of the scans' time by more than this [s] starts the tracks over (a new run); a
# smaller one (a simulator resumed from its last checkpoint) keeps them.
RESTART_AFTER_JUMP = 10.0


class TrackerCore(Core):
    name = "tracker"
    tick_hz = 0.0  # publishes once per processed scan

    def __init__(self, params: dict[str, Any], keys: Keys, grid=None, leg_model: LegModel | None = None):
        self.params = dict(params)
        self.keys = keys
        self.grid = grid if params["static_removal"] else None
        # leg_model: a model in memory instead of the file tracker.leg_model names (training evaluates one).
        self.detector = LegDetector(self.params, leg_model)
        # Without a map, motion is what tells people from leg-like background.
        travel = 0.0 if self.grid is not None else params["unmapped_confirm_travel"]
        # With confirm_moves a track must show motion; with a map, sure legs standing still will do too.
        self.tracker = MultiTracker(self.params, require_travel=travel, require_moves=params["confirm_moves"],
                                    allow_static=self.grid is not None)
        reach = None
        if params["partner_reacquire"] == "reachable" and self.grid is not None:
            reach = Reachability(self.grid, params["partner_reach_cell"])
        self.partner = PartnerIdentifier(self.params, reach)
        self.partner.tracker = self.tracker
        self.background = BackgroundModel(self.params) if self.grid is None and params["learn_background"] else None
        # Recent scans: far people by motion (a map), or the motion a track must show to be confirmed (no map).
        far = params["far_by_motion"] and self.grid is not None
        self.recent = RecentScans(self.params) if far or params["confirm_moves"] > 0 else None
        self.subscriptions = [
            Subscription(keys.robot_scan, LaserScan, latest_only=True),
            Subscription(keys.robot_pose, Pose2D, latest_only=True),
            Subscription(keys.episode_state, EpisodeState, latest_only=True, fetch_latest=True),
            Subscription(keys.tracker_partner, PartnerChoice, latest_only=True),
            Subscription(keys.team_poses, Pose2D, latest_only=True),  # after our own pose: the others
        ]
        self.team_poses: dict[str, Pose2D] = {}  # the other robots' latest poses
        self.poses: deque[Pose2D] = deque(maxlen=POSE_HISTORY)
        self.pending_scan: LaserScan | None = None
        self.episode = EpisodeWatch()
        self.scan_stamps = StampGuard()
        self.pose_stamps = StampGuard()
        self.last_detections = Detections()
        self.counters = {"scans": 0, "published": 0, "dropped_inconsistent": 0, "dropped_out_of_sequence": 0,
                         "dropped_no_pose": 0, "tracks_nonfinite": 0, "episodes": 0, "scan_time_jumps": 0,
                         "poses_out_of_sequence": 0, "pose_time_jumps": 0, "bad_partner_choice": 0,
                         "robot_returns_masked": 0}

    # --- Core interface ---------------------------------------------------------------------------

    def on_message(self, key: str, msg: Any, now: float) -> Output:
        if key == self.keys.robot_pose:
            last = self.poses[-1] if self.poses else None
            if last is not None and (last.stamp, last.x, last.y, last.theta) == (msg.stamp, msg.x, msg.y, msg.theta):
                # Over the bus our own pose also comes through the team's subscription: once is enough.
                return []
            if not self._add_pose(msg, now):
                return []
            if self.pending_scan is not None and msg.stamp >= self.pending_scan.stamp - POSE_STAMP_SLACK_S:
                return self._publish(self._process(self._take_pending()))
            return []
        if key != self.keys.robot_pose and key.endswith("/pose"):
            rid = self.keys.robot_of(key, "robot_pose")
            if rid is not None and all(math.isfinite(v) for v in (msg.x, msg.y, msg.stamp)):
                self.team_poses[rid] = msg
            return []
        if key == self.keys.tracker_partner:
            if msg.track_id < 0:
                self._drop("bad_partner_choice", f"partner choice {msg.track_id}: track ids are >= 0")
            else:
                self.set_partner(msg.track_id)
            return []
        if key == self.keys.episode_state:
            if self.episode.update(msg) == "new":
                self.reset(msg.stamp - msg.elapsed)
            return []
        if key == self.keys.robot_scan:
            if not self._accept(msg, now):
                return []
            out: Output = []
            if self.pending_scan is not None:  # no newer pose came: the held scan goes with the latest one
                held = self._take_pending()
                if self.poses:
                    out += self._publish(self._process(held))
                else:
                    self._drop("dropped_no_pose", f"scan at {held.stamp}: no robot pose yet")
            if self.poses and self.poses[-1].stamp >= msg.stamp - POSE_STAMP_SLACK_S:
                out += self._publish(self._process(msg))
            else:
                self.pending_scan = msg  # its pose (same stamp in the simulator) is on its way
            return out
        return []

    def stats(self) -> dict[str, Any]:
        return dict(self.counters, **self.episode.counters, tracks=len(self.tracker.tracks), merges=self.tracker.merges,
                    partner_id=self.partner.partner_id, partner_reacquisitions=self.partner.reacquisitions,
                    partner_switches=self.partner.switches, partner_undone=self.partner.undone)

    # --- API --------------------------------------------------------------------------------------

    def reset(self, stamp: float | None = None) -> None:
        """Forget every track and look for the partner anew from ``stamp`` (a new episode)."""
        self.tracker.reset()
        self.partner.start_episode(stamp)
        if self.background is not None:
            self.background = BackgroundModel(self.params)
        if self.recent is not None:
            self.recent.clear()
        self.scan_stamps.reset()
        self.pending_scan = None  # a scan of the old episode is not tracked into the new one
        self.counters["episodes"] += 1

    def set_partner(self, track_id: int) -> None:
        self.partner.set_partner(track_id)

    def process_scan(self, scan: LaserScan) -> PeopleTracks | None:
        """Detect and track in one scan now, with the pose at its stamp as well as known so far.

        None when the scan is dropped (counted in stats). ``on_message`` waits for the scan's pose
        instead when it has not arrived yet.
        """
        if not self._accept(scan):
            return None
        if not self.poses:
            return self._drop("dropped_no_pose", f"scan at {scan.stamp}: no robot pose yet")
        return self._process(scan)

    def pose_at(self, stamp: float) -> Pose2D:
        """The robot pose at ``stamp``: interpolated between the poses around it, else the nearest one."""
        poses = self.poses
        after = next((i for i, p in enumerate(poses) if p.stamp >= stamp), None)
        if after is None:
            return poses[-1]
        if after == 0 or poses[after].stamp == stamp:
            return poses[after]
        a, b = poses[after - 1], poses[after]
        f = (stamp - a.stamp) / (b.stamp - a.stamp)
        turn = (b.theta - a.theta + math.pi) % (2 * math.pi) - math.pi
        return Pose2D(stamp=stamp, x=a.x + f * (b.x - a.x), y=a.y + f * (b.y - a.y), theta=a.theta + f * turn,
                      frame_id=b.frame_id)

    # --- helpers ----------------------------------------------------------------------------------

    def _accept(self, scan: LaserScan, now: float | None = None) -> bool:
        problem = scan.consistency_error()
        if problem:
            self._drop("dropped_inconsistent", f"scan at {scan.stamp}: {problem}")
            return False
        last = self.scan_stamps.last
        verdict = self.scan_stamps.check(scan.stamp, now)
        if verdict == "refused":
            self._drop("dropped_out_of_sequence", f"scan at {scan.stamp:.6g} s: out of sequence after {last:.6g} s")
            return False
        if verdict == "jump":
            self.counters["scan_time_jumps"] += 1
            log.info("the scans' time jumped from %.3f to %.3f s: following it", last, scan.stamp)
            self.pending_scan = None
            if abs(scan.stamp - last) > RESTART_AFTER_JUMP:
                self.reset(scan.stamp)
                self.scan_stamps.check(scan.stamp)
        return True

    def _add_pose(self, pose: Pose2D, now: float | None = None) -> bool:
        last = self.pose_stamps.last
        verdict = self.pose_stamps.check(pose.stamp, now)
        if verdict == "refused":
            self._drop("poses_out_of_sequence", f"pose at {pose.stamp:.6g} s: out of sequence after {last:.6g} s")
            return False
        if verdict == "jump":
            self.counters["pose_time_jumps"] += 1  # a localiser restart: start the history over
            self.poses.clear()
        self.poses.append(pose)
        return True

    def _take_pending(self) -> LaserScan:
        scan, self.pending_scan = self.pending_scan, None
        return scan

    def _publish(self, tracks: PeopleTracks) -> Output:
        return [(self.keys.tracker_people, tracks)]

    def _process(self, scan: LaserScan) -> PeopleTracks:
        self.counters["scans"] += 1
        pose = self.pose_at(scan.stamp)
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        laser_pose = (pose.x + c * scan.mount_x - s * scan.mount_y, pose.y + s * scan.mount_x + c * scan.mount_y,
                      pose.theta + scan.mount_theta)
        if self.team_poses:
            scan = self._mask_robots(scan, laser_pose)
        anchors = self.tracker.predicted_positions(scan.stamp)
        followed = None
        if self.recent is not None and self.grid is not None and self.params["far_by_motion"]:
            followed = anchors[[t.state != "tentative" for t in self.tracker.tracks]] if len(anchors) else anchors
        det = self.detector.detect(scan, laser_pose, self.grid, self.background, anchors=anchors, recent=self.recent,
                                   followed=followed)
        self.last_detections = det
        if self.recent is not None:
            self.recent.add(scan, laser_pose)
        self.tracker.protected_id = self.partner.partner_id
        self.tracker.step(scan.stamp, det.people, det.single, det.far, det.moved, det.strength)
        self._drop_nonfinite_tracks()
        self.partner.update(scan.stamp, self.tracker.tracks, (pose.x, pose.y))
        self.counters["published"] += 1
        return self._message(scan.stamp, pose.frame_id)

    def _mask_robots(self, scan: LaserScan, laser_pose) -> LaserScan:
        """The scan without the returns on the other robots' bodies (their latest fresh poses)."""
        age, radius = self.params["robot_mask_age"], self.params["robot_mask_radius"]
        robots = [(p.x, p.y) for p in self.team_poses.values() if abs(scan.stamp - p.stamp) <= age]
        if not robots or radius <= 0.0:
            return scan
        ranges = np.asarray(scan.ranges, dtype=np.float64)
        angles = laser_pose[2] + scan.angles()
        with np.errstate(invalid="ignore"):
            x, y = laser_pose[0] + ranges * np.cos(angles), laser_pose[1] + ranges * np.sin(angles)
        hit = np.zeros(ranges.size, dtype=bool)
        for rx, ry in robots:
            hit |= np.isfinite(ranges) & (np.hypot(x - rx, y - ry) < radius)
        if not hit.any():
            return scan
        self.counters["robot_returns_masked"] += int(np.count_nonzero(hit))
        masked = np.array(scan.ranges, dtype=np.float32)
        masked[hit] = np.inf
        return dataclasses.replace(scan, ranges=masked)

    def _drop(self, counter: str, why: str) -> None:
        self.counters[counter] += 1
        count = self.counters[counter]
        if count in (1, 10, 100) or count % 1000 == 0:  # a stream of bad scans is not a stream of log lines
            log.warning("dropped %s (%d so far)", why, count)
        return None

    def _drop_nonfinite_tracks(self) -> None:
        tracks = self.tracker.tracks
        if not tracks:
            return
        # One check over all states at once (per-track np.all calls cost more than the tracking itself).
        finite = np.isfinite(np.stack([t.x for t in tracks])).all(axis=1) & \
            np.isfinite(np.stack([t.P for t in tracks])).all(axis=(1, 2))
        if not finite.all():
            self.counters["tracks_nonfinite"] += int(np.count_nonzero(~finite))
            self.tracker.tracks = [t for t, ok in zip(tracks, finite) if ok]

    def _message(self, stamp: float, frame_id: str) -> PeopleTracks:
        partner_id = self.partner.partner_id
        tracks = [
            PersonTrack(track_id=t.id, x=float(t.x[0]), y=float(t.x[1]), vx=float(t.x[2]), vy=float(t.x[3]),
                        covariance=t.P.copy(), confidence=self.tracker.confidence(t, stamp), state=t.state,
                        last_detection=float(t.last_detection), partner=t.id == partner_id)
            for t in self.tracker.tracks
        ]
        return PeopleTracks(stamp=stamp, tracks=tracks, frame_id=frame_id, partner_id=partner_id,
                            partner_seen=self.partner.seen, partner_confidence=self.partner.confidence)
