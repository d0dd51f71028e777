"""People detection in one 2D laser scan: static removal, segmentation, leg classification, pairing.

The pipeline (numba loops over the scan's returns, `services.tracker.kernels`, and vectorised NumPy)::

    returns   ranges inside [range_min, range_max] (REP-117: 0, ±inf, NaN are no-returns)
    static    with a map and the laser's map pose, a return within `static_tolerance` of a blocked
              map pixel is background (clearance transform at the hit point) — the cure for the
              "ghost people along walls" of classifiers that do not know the map
    segments  consecutive returns break where they are farther apart than
              jump_base + jump_per_m * range (the beam spread grows with range) or where a
              background return lies between them
    legs      detector = "learned": the leg model's probability (`leg_model`, a random forest over the
              shape features of `features`, numba) for segments narrow enough and with enough returns;
              detector = "geometric": hand-tuned thresholds (`LEG_RULES`, each a named rule) on point
              count, width, fitted-circle radius, curvature, occluded edges
    people    legs closer than `leg_pair_distance` pair greedily (nearest first) into a person at
              their midpoint, except legs nearest to two different predicted tracks (people side by
              side); unpaired legs stay single-leg detections (the other leg is occluded)
    far       with `far_by_motion` and a map: beyond `far_min_range` shape says nothing (1-2 beams a
              leg), so every blob there at most `far_max_width` wide — all its returns in mapped free
              space, static removal has dropped the rest, and no person the legs gave — is a
              candidate (blobs within `leg_pair_distance` pair) if the recent scans saw through its place (it moved there:
              `services.tracker.motion`; unmapped clutter that stays put never is seen through);
              ``det.far`` marks them, and the tracker confirms tracks born from them only once
              they have moved `far_confirm_travel` (`services.tracker.tracking`); the leg
              detector's own far people stay as they are

    detector = LegDetector(cfg["tracker"])
    det = detector.detect(scan, laser_pose=(x, y, theta), grid=grid)   # grid=None: no static removal
    det.legs          # [L, 2] leg centres, in the frame of laser_pose (map frame, or laser frame with (0, 0, 0))
    det.people        # [P, 2] person positions; det.single [P] True for single-leg detections

Positions are the centroid of a leg's returns: the label convention of the real data (leg_tracker's
cluster centres) and within a few centimetres of the leg's axis at the ranges that matter.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from common.contract.messages import LaserScan
from services.tracker import kernels
from services.tracker.features import FEATURES, LEG_DIAMETER_M, features_of
from services.tracker.leg_model import LegModel, load_leg_model
from services.tracker.motion import FAR_LOOKS, RecentScans

# Straight-line residuals below this are sensor noise, whatever the segment's shape (metres).
RANGE_NOISE_M = 0.005
# A neighbouring return this much nearer than a segment's edge hides part of the segment.
OCCLUSION_MARGIN_M = 0.1
# Width, curvature and circle fits mean something from this many returns on; fewer pass unjudged.
SHAPE_MIN_POINTS = 3


@dataclass
class Segments:
    """Per-segment features of one scan (arrays of length S)."""

    count: np.ndarray  # returns in the segment
    centroid: np.ndarray  # [S, 2], output frame
    width: np.ndarray  # first to last return [m]
    mean_range: np.ndarray  # [m]
    radius: np.ndarray  # fitted circle radius [m] (inf when the points are collinear)
    curvature: np.ndarray  # RMS line residual / that of a leg-sized arc with this chord (0: straight, ~1: a leg)
    occluded_edges: np.ndarray  # 0, 1 or 2 edges behind a nearer neighbouring return
    expected_points: np.ndarray  # beams a leg at this range spans

    def __len__(self) -> int:
        return len(self.count)


@dataclass
class Detections:
    """What one scan shows: legs and people, in the frame of the laser pose passed to detect()."""

    legs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    people: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    single: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    far: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))  # people[i] is a far blob (needs motion)
    moved: np.ndarray | None = None  # confirm_moves: people[i] stands where the recent scans saw through
    strength: np.ndarray | None = None  # confirm_moves: leg probability of people[i] (its surer leg; 1: the rules')
    segments: Segments | None = None  # the geometric detector's per-segment features (None with the learned one)
    static_returns: int = 0
    returns: int = 0


# Leg rules by name: each takes (features, params) and says which segments may be legs.
# Shape rules judge only segments with enough returns to have a shape (far legs get 1-2 beams).
def _shaped(s: Segments) -> np.ndarray:
    return s.count >= SHAPE_MIN_POINTS


LEG_RULES: dict[str, Callable[[Segments, dict[str, Any]], np.ndarray]] = {
    "enough_points": lambda s, p: s.count >= np.clip(np.ceil(p["leg_min_beam_fraction"] * s.expected_points),
                                                     1, p["segment_min_points"]),
    "not_too_many_points": lambda s, p: s.count <= p["segment_max_points"],
    "narrow": lambda s, p: s.width <= p["leg_max_width"],
    "wide_enough": lambda s, p: ~_shaped(s) | (s.width >= p["leg_min_width"]),
    "in_range": lambda s, p: s.mean_range <= p["leg_max_range"],
    "curved": lambda s, p: ~_shaped(s) | (s.curvature >= p["leg_min_curvature"]),
    "radius": lambda s, p: ~_shaped(s) | (s.radius <= p["leg_max_radius"]),
    "visible": lambda s, p: s.occluded_edges <= p["leg_max_occluded_edges"],
}


class BackgroundModel:
    """Static background learnt from the scans themselves, for when there is no map.

    A cell of a fixed-frame grid (centred on the first point it sees) is background once it has
    been hit without a break longer than `background_gap` for `background_time` seconds: walls and
    furniture are hit scan after scan, a walking person's legs leave a cell within a second. A
    return is background when its cell or one of the 8 around it is (odometry drift, beam jitter).
    A person standing still that long is absorbed too: the price of not knowing the map.
    """

    def __init__(self, params: dict[str, Any]):
        self.cell = params["background_cell"]
        self.hold = params["background_time"]
        self.gap = params["background_gap"]
        self.size = max(3, int(round(params["background_extent"] / self.cell)))
        self.origin: np.ndarray | None = None
        self.streak_start = np.full((self.size, self.size), np.inf)
        self.last_hit = np.full((self.size, self.size), -np.inf)
        self._neighbours = np.array([dy * self.size + dx for dy in (-1, 0, 1) for dx in (-1, 0, 1)])

    def update(self, xy: np.ndarray, stamp: float) -> np.ndarray:
        """Record the returns xy [N, 2] of a scan at ``stamp``; True where a return is background."""
        if self.origin is None:
            self.origin = xy.mean(axis=0) - 0.5 * self.size * self.cell if len(xy) else None
            if self.origin is None:
                return np.zeros(0, dtype=bool)
        ij = np.floor((xy - self.origin) / self.cell).astype(np.int64)
        inside = np.all((ij >= 1) & (ij < self.size - 1), axis=1)
        static = np.zeros(len(xy), dtype=bool)
        flat = ij[inside, 1] * self.size + ij[inside, 0]
        last_hit, streak_start = self.last_hit.ravel(), self.streak_start.ravel()
        broken = stamp - last_hit[flat] > self.gap
        streak_start[flat[broken]] = stamp
        last_hit[flat] = stamp
        around = flat[None, :] + self._neighbours[:, None]  # [9, n]: the cell and the 8 around it
        near = (stamp - last_hit[around] <= self.gap) & (stamp - streak_start[around] >= self.hold)
        static[inside] = near.any(axis=0)
        return static


@dataclass
class ScanCut:
    """The returns of one scan that are not background, in beam order, cut into segments."""

    beams: np.ndarray  # beam index of each kept return
    r: np.ndarray  # its range [m]
    x: np.ndarray  # its position in the output frame
    y: np.ndarray
    starts: np.ndarray  # index (into the kept returns) of each segment's first return
    ranges: np.ndarray  # the whole scan's ranges (float64), for the segments' edges
    valid: np.ndarray  # the whole scan's valid returns
    laser_xy: tuple[float, float]  # the laser's position in the output frame
    static_returns: int = 0
    returns: int = 0


def segment_scan(scan: LaserScan, laser_pose, p: dict[str, Any], grid=None,
                 background: BackgroundModel | None = None) -> ScanCut:
    """Drop background returns (map or learnt background) and cut the rest into segments.

    The loops over returns are `services.tracker.kernels` (numba); the beam directions' cos and sin NumPy.
    """
    # Returns beyond leg range cannot be legs; dropping them also keeps map lookups in range.
    ranges, valid, beams = kernels.scan_returns(np.asarray(scan.ranges, dtype=np.float32), scan.range_min,
                                                scan.range_max, p["leg_max_range"])
    lx, ly, lth = laser_pose
    empty = np.zeros(0)
    if beams.size == 0:
        return ScanCut(beams, empty, empty, empty, np.zeros(0, dtype=np.int64), ranges, valid, (lx, ly),
                       returns=int(valid.sum()))
    world_angles = scan.angle_min + scan.angle_increment * beams + lth
    r = ranges[beams]
    x = lx + r * np.cos(world_angles)
    y = ly + r * np.sin(world_angles)
    if grid is not None and p["static_removal"]:
        ox, oy = grid.origin
        static = kernels.static_on_map(grid.clearance, float(ox), float(oy), float(grid.resolution), x, y,
                                       np.float32(p["static_tolerance"]))
    elif background is not None:
        static = background.update(np.stack([x, y], axis=1), scan.stamp)
    else:
        static = np.zeros(beams.size, dtype=bool)
    # Background returns between two kept returns split them.
    keep, starts = kernels.cut(x, y, r, static, float(p["jump_base"]), float(p["jump_per_m"]))
    return ScanCut(beams[keep], r[keep], x[keep], y[keep], starts, ranges, valid, (lx, ly),
                   beams.size - keep.size, int(valid.sum()))


class LegDetector:
    """Detects legs and people in LaserScans with the ``[tracker]`` thresholds.

    ``detector = "learned"`` classifies segments with the leg model (`services.tracker.leg_model`;
    ``leg_model`` names its file, "" the one shipped), ``"geometric"`` with `LEG_RULES`.
    """

    def __init__(self, params: dict[str, Any], model: LegModel | None = None):
        self.params = dict(params)
        if model is None and params["detector"] == "learned":
            model = load_leg_model(params["leg_model"] or None)
        self.model = model if params["detector"] == "learned" else None
        self.last_probability = np.zeros(0)  # the learned model's leg probability per segment of the last scan

    def detect(self, scan: LaserScan, laser_pose: tuple[float, float, float] = (0.0, 0.0, 0.0), grid=None,
               background: BackgroundModel | None = None, anchors: np.ndarray | None = None,
               recent: RecentScans | None = None, followed: np.ndarray | None = None) -> Detections:
        """Detect legs and people; positions in the frame laser_pose is given in.

        grid: the map for static removal; background: a learnt background used instead (no map);
        anchors: predicted track positions [T, 2]: legs nearest to different tracks are not paired;
        recent: with far_by_motion and a map, the recent scans that must have seen through a far blob's place
        strictly, or once, within gate_max_distance of ``followed`` [F, 2] (confirmed tracks' predictions: a
        person already tracked need prove less); with confirm_moves, the recent scans that tell which people
        moved (``det.moved``: a leg of theirs stands where the scans a moment ago saw through).
        """
        p = self.params
        cut = segment_scan(scan, laser_pose, p, grid, background)
        result = Detections(static_returns=cut.static_returns, returns=cut.returns)
        if cut.beams.size == 0:
            return result
        if self.model is not None:
            legs, leg_probability, leg_width = self._learned_legs(cut, scan.angle_increment)
        else:
            segments = self._features(cut.starts, cut.beams, cut.r, cut.x, cut.y, cut.ranges, cut.valid,
                                      scan.angle_increment)
            is_leg = np.ones(len(segments), dtype=bool)
            for rule in LEG_RULES.values():
                is_leg &= rule(segments, p)
            legs, result.segments = segments.centroid[is_leg], segments
            leg_probability, leg_width = np.ones(len(legs)), segments.width[is_leg]
        owner = None
        if anchors is not None and len(anchors) and len(legs):
            d = np.hypot(legs[:, None, 0] - anchors[None, :, 0], legs[:, None, 1] - anchors[None, :, 1])
            nearest = np.argmin(d, axis=1)
            owner = np.where(d[np.arange(len(legs)), nearest] <= p["leg_owner_radius"], nearest, -1)
        people, single, members = pair_legs_members(legs, p["leg_pair_distance"], owner)
        far = np.zeros(len(people), dtype=bool)
        if p["confirm_moves"] > 0:
            # Did the person move there? A leg where the recent scans saw through (ego-motion undone
            # by the poses) moved; furniture never does. Legs, not the pair's midpoint, which lies in
            # the gap between two chair legs that beams pass through. Index -1: no second leg.
            leg_moved = recent.free_before(legs, scan.stamp, returns_only=True, size=leg_width) \
                if recent is not None and len(legs) else np.zeros(len(legs), dtype=bool)
            result.moved = np.append(leg_moved, False)[members].any(axis=1)
            result.strength = np.append(leg_probability, 0.0)[members].max(axis=1)
        if p["far_by_motion"] and grid is not None:
            blobs = far_blobs(cut, p, recent, scan.stamp, followed)
            blob_people, _ = pair_legs(blobs, p["leg_pair_distance"])
            if len(people) and len(blob_people):  # a person the leg detector found is not a far blob too
                d = np.hypot(blob_people[:, None, 0] - people[None, :, 0], blob_people[:, None, 1] - people[None, :, 1])
                blob_people = blob_people[d.min(axis=1) > p["leg_pair_distance"]]
            far = np.concatenate([far, np.ones(len(blob_people), dtype=bool)])
            if result.moved is not None:  # a far blob is judged by its own rule (tracks born from it must travel)
                result.moved = np.concatenate([result.moved, np.zeros(len(blob_people), dtype=bool)])
                result.strength = np.concatenate([result.strength, np.zeros(len(blob_people))])
            people = np.vstack([people, blob_people])
            single = np.concatenate([single, np.ones(len(blob_people), dtype=bool)])
        result.legs, result.people, result.single, result.far = legs, people, single, far
        return result

    def _learned_legs(self, cut: ScanCut, angle_increment: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centroids of the segments the model calls legs, their probability and width; the forest only
        judges plausible candidates."""
        p = self.params
        features, geometry = features_of(cut.x, cut.y, cut.r, cut.beams, cut.starts, cut.ranges, cut.valid,
                                         angle_increment, cut.laser_xy)
        count, mean_range = geometry[:, 2], geometry[:, 3]
        candidate = ((count >= p["learned_min_points"]) & (count <= p["segment_max_points"])
                     & (mean_range <= p["leg_max_range"]) & (features[:, FEATURES.index("width")] <= p["leg_max_width"]))
        probability = np.zeros(len(count))
        probability[candidate] = self.model.probability(features[candidate])
        self.last_probability = probability
        leg = candidate & (probability >= p["leg_probability"])
        return geometry[leg, :2], probability[leg], features[leg, FEATURES.index("width")]

    @staticmethod
    def _features(starts, beams, r, x, y, ranges, valid, angle_increment) -> Segments:
        n = len(beams)
        ends = np.concatenate([starts[1:], [n]]) - 1
        count = (ends - starts + 1).astype(np.int64)

        # Per-segment sums in two batched reduceat calls (one per pass), not one call per quantity.
        sx, sy, sr = np.add.reduceat(np.stack([x, y, r]), starts, axis=1)
        mx, my, mean_range = sx / count, sy / count, sr / count
        # Centred coordinates keep the sums well conditioned far from the origin (map frame).
        seg_of = np.repeat(np.arange(len(starts)), count)
        u, v = x - mx[seg_of], y - my[seg_of]
        z = u * u + v * v
        suu, svv, suv, suz, svz, sz = np.add.reduceat(np.stack([u * u, v * v, u * v, u * z, v * z, z]), starts, axis=1) / count
        # Smallest eigenvalue of the 2x2 covariance: mean squared distance to the best line.
        half_trace = 0.5 * (suu + svv)
        disc = np.sqrt(np.maximum(0.25 * (suu - svv) ** 2 + suv * suv, 0.0))
        line_rms = np.sqrt(np.maximum(half_trace - disc, 0.0))
        width = np.hypot(x[ends] - x[starts], y[ends] - y[starts])
        # RMS residual of an arc of the leg radius with this chord: ~ sagitta / 3 (uniform samples).
        leg_radius = 0.06
        half_chord = np.minimum(0.5 * width, leg_radius)
        sagitta = leg_radius - np.sqrt(leg_radius ** 2 - half_chord ** 2)
        curvature = line_rms / (sagitta / 3.0 + RANGE_NOISE_M)
        # Kåsa circle fit in centred coordinates: u² + v² = 2 a u + 2 b v + c.
        det = suu * svv - suv * suv
        with np.errstate(divide="ignore", invalid="ignore"):
            a = 0.5 * (suz * svv - svz * suv) / det
            b = 0.5 * (svz * suu - suz * suv) / det
            radius = np.sqrt(a * a + b * b + sz)
        radius = np.where(np.isfinite(radius) & (count >= SHAPE_MIN_POINTS), radius, np.inf)
        # An edge is occluded when the beam just outside it returned nearer than the edge itself.
        occluded = np.zeros(len(starts), dtype=np.int64)
        for edge, step in ((beams[starts], -1), (beams[ends], 1)):
            neighbour = np.minimum(np.maximum(edge + step, 0), len(ranges) - 1)  # 3x cheaper than np.clip here
            nearer = valid[neighbour] & (ranges[neighbour] < ranges[edge] - OCCLUSION_MARGIN_M) & (neighbour != edge)
            occluded += nearer
        expected = LEG_DIAMETER_M / np.maximum(mean_range * abs(angle_increment), 1e-9)
        return Segments(count=count, centroid=np.stack([mx, my], axis=1), width=width, mean_range=mean_range,
                        radius=radius, curvature=curvature, occluded_edges=occluded, expected_points=expected)


def far_blobs(cut: ScanCut, p: dict[str, Any], recent: RecentScans | None = None, stamp: float = 0.0,
              followed: np.ndarray | None = None) -> np.ndarray:
    """Centroids [B, 2] of the segments beyond `far_min_range` at most `far_max_width` wide.

    With ``recent``: only those most of whose returns the recent scans saw through (strictly; once
    for a segment within gate_max_distance of a ``followed`` track). Returns, not centroids: the
    centroid of two static posts lies in the gap between them, which beams do pass through.
    """
    if cut.starts.size == 0:
        return np.zeros((0, 2))
    n = len(cut.beams)
    ends = np.concatenate([cut.starts[1:], [n]]) - 1
    count = ends - cut.starts + 1
    sx, sy, sr = np.add.reduceat(np.stack([cut.x, cut.y, cut.r]), cut.starts, axis=1)
    width = np.hypot(cut.x[ends] - cut.x[cut.starts], cut.y[ends] - cut.y[cut.starts])
    keep = (sr / count > p["far_min_range"]) & (width <= p["far_max_width"]) & (count <= p["segment_max_points"])
    centroids = np.stack([sx / count, sy / count], axis=1)
    if recent is None or not keep.any():
        return centroids[keep]
    segments = np.flatnonzero(keep)
    returns = np.repeat(keep, count)
    xy = np.stack([cut.x[returns], cut.y[returns]], axis=1)
    sub_starts = np.concatenate([[0], np.cumsum(count[segments])[:-1]])
    # A far person is hidden behind nearer people and things in some of the looks (more so from a driving
    # robot): FAR_LOOKS of them must see through, and none may have seen something there.
    moved = np.add.reduceat(recent.free_before(xy, stamp, looks=FAR_LOOKS).astype(np.int64), sub_starts)
    ok = 2 * moved > count[segments]
    if followed is not None and len(followed):
        c = centroids[segments]
        beside = np.min(np.hypot(c[:, None, 0] - followed[None, :, 0], c[:, None, 1] - followed[None, :, 1]),
                        axis=1) <= p["gate_max_distance"]
        if beside.any():
            once = np.add.reduceat(recent.free_before(xy, stamp, strict=False).astype(np.int64), sub_starts)
            ok |= beside & (2 * once > count[segments])
    return centroids[segments[ok]]


def pair_legs(legs: np.ndarray, max_distance: float, owner: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pair legs greedily, nearest pair first, if ≤ max_distance apart; returns (people [P, 2], single [P]).

    owner [L]: the track each leg is nearest to (-1: none); legs of two different tracks never pair,
    which keeps people walking side by side apart.
    """
    people, single, _ = pair_legs_members(legs, max_distance, owner)
    return people, single


def pair_legs_members(legs: np.ndarray, max_distance: float, owner: np.ndarray | None = None):
    """`pair_legs`, and the legs of each person [P, 2] (indices into ``legs``; the second -1 for a single leg)."""
    n = len(legs)
    if n == 0:
        return np.zeros((0, 2)), np.zeros(0, dtype=bool), np.zeros((0, 2), dtype=np.int64)
    d = np.hypot(legs[:, None, 0] - legs[None, :, 0], legs[:, None, 1] - legs[None, :, 1])
    iu, ju = np.triu_indices(n, k=1)
    close = d[iu, ju] <= max_distance
    if owner is not None:
        close &= (owner[iu] == owner[ju]) | (owner[iu] < 0) | (owner[ju] < 0)
    iu, ju = iu[close], ju[close]
    order = np.argsort(d[iu, ju], kind="stable")
    used = np.zeros(n, dtype=bool)
    people: list[np.ndarray] = []
    single: list[bool] = []
    members: list[tuple[int, int]] = []
    for i, j in zip(iu[order], ju[order]):  # few candidate pairs: a handful of people per scan
        if not used[i] and not used[j]:
            used[i] = used[j] = True
            people.append(0.5 * (legs[i] + legs[j]))
            single.append(False)
            members.append((int(i), int(j)))
    for i in np.flatnonzero(~used):
        people.append(legs[i])
        single.append(True)
        members.append((int(i), -1))
    return (np.asarray(people, dtype=np.float64).reshape(-1, 2), np.asarray(single, dtype=bool),
            np.asarray(members, dtype=np.int64).reshape(-1, 2))
