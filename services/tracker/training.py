"""Training the learned leg detector: labelled segments from scans, a random forest, its report.

Segments are cut and described exactly as the tracker does online (`detection.segment_scan`,
`features.segment_features`), without static removal. Where their labels come from:

* **positives** (leg_tracker's convention, Leigh et al. 2015): scans recorded so that every
  cluster inside a wedge in front of the laser (±15°, 5 m by default) is a leg. Segments whose
  centroid lies in the wedge are legs; segments outside it are *not* used (they may be anything).
* **negatives**: scans with no people in them; every segment is a non-leg.
* **background**: scans from a static laser with people walking past; segments lying on the
  steady background (beams that return the same range most of the time) are non-legs, the rest
  is not used.
* **simulated scenes**: the simulator's laser on seeded clutter layouts (`TRAINING_SEEDS` of
  `common.world.world`) on the built-in worlds, with people standing or walking about; segments
  mostly on clutter are non-legs, segments mostly on the people's legs are legs.

Files are ROS 1/2 bags or .npz (``<topic>_ranges`` etc., as ../shared/laser/leg_tracker_bsd);
``FILE:TOPIC`` picks a topic, else the file's only scan topic is taken::

    model, report = train(["positive_1.npz"], ["negative_2.npz:left_scan"], sim_layouts=20, params=cfg["tracker"])
    model.save("legs.npz")                         # report: data, cross-validation by file, ...
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common.contract.messages import LaserScan
from services.tracker.detection import segment_scan
from services.tracker.features import N_FEATURES, features_of

WEDGE_HALF_ANGLE_DEG = 15.0
WEDGE_RANGE_M = 5.0
# Background: a beam is steady when it returns within STEADY_TOLERANCE_M of its median range in
# at least STEADY_SHARE of the scans; a segment is background when BACKGROUND_SHARE of its returns are.
STEADY_TOLERANCE_M = 0.05
STEADY_SHARE = 0.7
BACKGROUND_SHARE = 0.9
# Simulated scenes: a return is on clutter (on a leg) when it is this much nearer than without it ...
CLUTTER_MARGIN_M = 0.05
SIM_SHARE = 0.5  # ... and a segment is clutter (a leg) when this share of its returns are
SIM_WORLDS = {"plaza": 18, "courtyard": 30, "campus": 80}  # world: clutter items per layout (room for them)
# Forest: small and fast to evaluate, yet enough to learn the shape of legs.
FOREST = {"n_estimators": 20, "max_depth": 12, "min_samples_leaf": 3, "max_features": "sqrt", "n_jobs": 1}


class TrainingError(ValueError):
    """Training data cannot be read or is unusable; the message names the file and the problem."""


# ----- reading scans ---------------------------------------------------------------------------------

def split_source(text: str) -> tuple[Path, str]:
    """``FILE`` or ``FILE:TOPIC`` (split at the last colon when what is before it exists)."""
    if ":" in text:
        head, tail = text.rsplit(":", 1)
        if Path(head).exists():
            return Path(head), tail
    return Path(text), ""


def read_scans(text: str) -> tuple[list[LaserScan], str, dict[str, np.ndarray]]:
    """The scans of ``FILE[:TOPIC]``, the topic used, and any extra arrays of an .npz (e.g. leg labels)."""
    path, topic = split_source(text)
    if not path.exists():
        raise TrainingError(f"{path}: no such file")
    if path.suffix.lower() == ".npz":
        return _npz_scans(path, topic)
    return _bag_scans(path, topic)


def _npz_scans(path: Path, topic: str):
    try:
        data = dict(np.load(path, allow_pickle=False))
    except (OSError, ValueError) as exc:
        raise TrainingError(f"{path}: cannot read ({exc})") from None
    topics = sorted(k[: -len("_ranges")] for k in data if k.endswith("_ranges"))
    topic = topic.lstrip("/")
    if not topic:
        if len(topics) != 1:
            raise TrainingError(f"{path}: has scan topics {', '.join(topics) or 'none'}; name one as {path}:TOPIC")
        topic = topics[0]
    if topic not in topics:
        raise TrainingError(f"{path}: no scan topic {topic!r}; it has {', '.join(topics) or 'none'}")
    try:
        ranges = np.asarray(data[f"{topic}_ranges"], dtype=np.float32)
        stamps = np.asarray(data[f"{topic}_stamp"], dtype=np.float64)
        angle_min, inc = float(data[f"{topic}_angle_min"]), float(data[f"{topic}_angle_increment"])
        range_min, range_max = float(data[f"{topic}_range_min"]), float(data[f"{topic}_range_max"])
    except KeyError as exc:
        raise TrainingError(f"{path}: topic {topic!r} lacks {exc.args[0]}") from None
    if ranges.ndim != 2 or len(stamps) != len(ranges):
        raise TrainingError(f"{path}: {topic}_ranges must be scans x beams with one stamp per scan")
    angle_max = angle_min + inc * (ranges.shape[1] - 1)
    scans = [LaserScan(stamp=float(t), angle_min=angle_min, angle_max=angle_max, angle_increment=inc,
                       range_min=range_min, range_max=range_max, ranges=r) for t, r in zip(stamps, ranges)]
    extra = {k: v for k, v in data.items() if not k.startswith(f"{topic}_")}
    return scans, topic, extra


def _bag_scans(path: Path, topic: str):
    from rosbags.highlevel import AnyReader, AnyReaderError

    from services.tracker.bag import scan_from_ros

    try:
        with AnyReader([path]) as reader:
            scan_topics = sorted({c.topic for c in reader.connections if c.msgtype == "sensor_msgs/msg/LaserScan"})
            if not topic:
                if len(scan_topics) != 1:
                    raise TrainingError(f"{path}: has scan topics {', '.join(scan_topics) or 'none'}; "
                                        f"name one as {path}:TOPIC")
                topic = scan_topics[0]
            if topic not in scan_topics:
                raise TrainingError(f"{path}: no LaserScan topic {topic!r}; it has {', '.join(scan_topics) or 'none'}")
            conns = [c for c in reader.connections if c.topic == topic]
            scans = [scan_from_ros(reader.deserialize(raw, c.msgtype)) for c, _, raw in reader.messages(connections=conns)]
    except AnyReaderError as exc:
        raise TrainingError(f"{path}: cannot read the bag ({exc})") from None
    return scans, topic, {}


# ----- labelling -------------------------------------------------------------------------------------

@dataclass
class ScanSegments:
    """The raw segments of one scan: features [S, F], centroids [S, 2] (laser frame), counts [S], returns per segment."""

    features: np.ndarray
    centroid: np.ndarray
    count: np.ndarray
    beams: list[np.ndarray]


def scan_segments(scan: LaserScan, params: dict[str, Any], pose=(0.0, 0.0, 0.0)) -> ScanSegments:
    """Every segment of ``scan`` with at least ``learned_min_points`` returns (no static removal)."""
    cut = segment_scan(scan, pose, params)
    if cut.beams.size == 0:
        return ScanSegments(np.zeros((0, N_FEATURES)), np.zeros((0, 2)), np.zeros(0, dtype=np.int64), [])
    features, geometry = features_of(cut.x, cut.y, cut.r, cut.beams, cut.starts, cut.ranges, cut.valid,
                                     scan.angle_increment, cut.laser_xy)
    ends = np.concatenate([cut.starts[1:], [len(cut.beams)]])
    count = ends - cut.starts
    centroid = geometry[:, :2]
    keep = count >= params["learned_min_points"]
    beams = [cut.beams[a:b] for a, b, k in zip(cut.starts, ends, keep) if k]
    return ScanSegments(features[keep], centroid[keep], count[keep], beams)


def in_wedge(xy: np.ndarray, half_angle_deg: float = WEDGE_HALF_ANGLE_DEG, reach: float = WEDGE_RANGE_M) -> np.ndarray:
    return (np.hypot(xy[:, 0], xy[:, 1]) <= reach) & (np.abs(np.arctan2(xy[:, 1], xy[:, 0])) <= math.radians(half_angle_deg))


def positive_segments(scans, params, half_angle_deg=WEDGE_HALF_ANGLE_DEG, reach=WEDGE_RANGE_M) -> np.ndarray:
    """Features of the segments inside the wedge (all legs)."""
    parts = []
    for scan in scans:
        seg = scan_segments(scan, params)
        parts.append(seg.features[in_wedge(seg.centroid, half_angle_deg, reach)])
    return np.vstack(parts) if parts else np.zeros((0, N_FEATURES))


def negative_segments(scans, params) -> np.ndarray:
    parts = [scan_segments(scan, params).features for scan in scans]
    return np.vstack(parts) if parts else np.zeros((0, N_FEATURES))


def background_segments(scans, params) -> np.ndarray:
    """Features of the segments on the steady background of a static laser's scans."""
    if not scans:
        return np.zeros((0, N_FEATURES))
    ranges = np.stack([np.asarray(s.ranges, dtype=np.float64) for s in scans])
    valid = np.isfinite(ranges) & (ranges > 0)
    # Median over the scans with a return (a beam that never returns has none: it is not steady).
    masked = np.ma.masked_array(ranges, ~valid)
    median = np.ma.median(masked, axis=0).filled(np.inf)
    with np.errstate(invalid="ignore"):
        on_median = valid & (np.abs(ranges - median[None, :]) <= STEADY_TOLERANCE_M)
    steady = on_median.mean(axis=0) >= STEADY_SHARE
    parts = []
    for i, scan in enumerate(scans):
        seg = scan_segments(scan, params)
        background = on_median[i] & steady
        share = np.array([background[b].mean() for b in seg.beams]) if seg.beams else np.zeros(0)
        parts.append(seg.features[share >= BACKGROUND_SHARE])
    return np.vstack(parts)


def sim_segments(seeds, params: dict[str, Any], people: int = 4, scans_per_layout: int = 8,
                 worlds=SIM_WORLDS) -> tuple[np.ndarray, np.ndarray, int]:
    """Features and labels of simulated segments: clutter (0) and people's legs (1), on seeded clutter layouts.

    Each layout (one seed) is generated clutter on one of ``worlds`` (name: items); each scan puts
    ``people`` people (legs as the simulator draws them) around a laser looking at the clutter, with
    a 1081-beam (the simulator's) or a 768-beam laser. Segments mostly on walls are not used.
    """
    from common.world.world import generate_clutter, load_world, world_with_clutter
    from services.sim.laser import Laser, LaserSpec
    from services.tracker.synthetic import legs_of

    specs = (LaserSpec(), LaserSpec(beams=768, range_max=11.0))
    features, labels, scans = [], [], 0
    for k, seed in enumerate(seeds):
        name = list(worlds)[k % len(worlds)]
        walls = load_world(name).walls
        world = world_with_clutter(walls, generate_clutter(walls, seed, worlds[name]), "all")
        rng = np.random.default_rng([seed, 5])
        targets = world.circles()[:, :2]
        for n in range(scans_per_layout):
            spec = specs[n % len(specs)]
            pose = _pose_near(world.physical, targets[rng.integers(len(targets))], rng)
            if pose is None:
                continue
            legs = legs_of(_people_around(world.physical, pose, people, rng))
            clutter = Laser(world.walls, spec, world.circles(), world.segments())
            bare = Laser(world.walls, spec).distances(pose)
            no_people = clutter.distances(pose)
            exact = clutter.distances(pose, legs)
            scan = spec.message(clutter.scan(pose, legs, rng), 0.0, 0.025)
            on_legs = exact < no_people - CLUTTER_MARGIN_M
            on_clutter = ~on_legs & (exact < bare - CLUTTER_MARGIN_M)
            seg = scan_segments(scan, params, pose)
            for beams, f in zip(seg.beams, seg.features):
                if on_legs[beams].mean() >= SIM_SHARE:
                    features.append(f)
                    labels.append(1)
                elif on_clutter[beams].mean() >= SIM_SHARE:
                    features.append(f)
                    labels.append(0)
            scans += 1
    X = np.array(features).reshape(-1, N_FEATURES)
    return X, np.array(labels, dtype=np.int64), scans


def _pose_near(physical, target, rng, tries=50):
    """A free laser pose 1-8 m from target, facing it within ±90°."""
    for _ in range(tries):
        d, a = rng.uniform(1.0, 8.0), rng.uniform(-math.pi, math.pi)
        xy = np.asarray(target) + d * np.array([math.cos(a), math.sin(a)])
        if physical.in_bounds(xy[None])[0] and physical.clearance_at(xy[None])[0] >= 0.4:
            facing = math.atan2(target[1] - xy[1], target[0] - xy[0]) + rng.uniform(-math.pi / 2, math.pi / 2)
            return float(xy[0]), float(xy[1]), facing
    return None


def _people_around(physical, pose, count, rng, tries=200) -> np.ndarray:
    """Up to ``count`` people (x, y, heading, gait phase) in free space 0.8-15 m in front of the laser."""
    placed: list[np.ndarray] = []
    for _ in range(tries):
        if len(placed) == count:
            break
        d, a = rng.uniform(0.8, 15.0), pose[2] + rng.uniform(-2.0, 2.0)
        xy = np.array([pose[0] + d * math.cos(a), pose[1] + d * math.sin(a)])
        if not physical.in_bounds(xy[None])[0] or physical.clearance_at(xy[None])[0] < 0.35:
            continue
        if any(math.dist(xy, q[:2]) < 0.6 for q in placed):
            continue
        placed.append(np.array([xy[0], xy[1], rng.uniform(-math.pi, math.pi), rng.uniform(0, 2 * math.pi)]))
    return np.array(placed).reshape(-1, 4)


# ----- training, cross-validation, report ------------------------------------------------------------

@dataclass
class Source:
    """One file's scans and how to label them."""

    text: str  # FILE[:TOPIC] as given
    role: str  # "positive", "negative" or "background"
    name: str  # FILE's name[:TOPIC], the cross-validation group
    scans: list[LaserScan]
    labels: tuple[np.ndarray, np.ndarray] | None = None  # positives with leg labels: (legs_xy, legs_scan_index)


def load_source(text: str, role: str) -> Source:
    scans, topic, extra = read_scans(text)
    if not scans:
        raise TrainingError(f"{text}: no scans")
    path, _ = split_source(text)
    labels = (extra["legs_xy"], extra["legs_scan_index"]) if role == "positive" and "legs_xy" in extra else None
    return Source(text, role, f"{path.name}:{topic}", scans, labels)


def source_segments(source: Source, params: dict[str, Any], wedge=(WEDGE_HALF_ANGLE_DEG, WEDGE_RANGE_M)):
    """(X, y) of a source's labelled segments."""
    if source.role == "positive":
        X = positive_segments(source.scans, params, *wedge)
        return X, np.ones(len(X), dtype=np.int64)
    X = negative_segments(source.scans, params) if source.role == "negative" else background_segments(source.scans, params)
    return X, np.zeros(len(X), dtype=np.int64)


def group_weights(y: np.ndarray, group: np.ndarray) -> np.ndarray:
    """Sample weights: legs and non-legs weigh the same in total, shared equally by the groups that have them.

    So one file with many segments (a long negative recording) does not drown the others, and the
    simulated legs do not dilute the real ones.
    """
    w = np.zeros(len(y))
    for label in (0, 1):
        names = np.unique(group[y == label])
        for name in names:
            sel = (y == label) & (group == name)
            w[sel] = 1.0 / (len(names) * np.count_nonzero(sel))
    return w * len(y) / 2.0


def fit_forest(X: np.ndarray, y: np.ndarray, group: np.ndarray, seed: int = 0):
    from sklearn.ensemble import RandomForestClassifier

    if len(set(y.tolist())) < 2:
        raise TrainingError("training needs both legs and non-legs (give positives and negatives)")
    return RandomForestClassifier(random_state=seed, **FOREST).fit(X, y, sample_weight=group_weights(y, group))


def label_recall(source: Source, model, params: dict[str, Any], threshold: float, match_m: float = 0.15) -> float:
    """Share of a labelled positive file's legs with a detected leg (p >= threshold) within match_m."""
    labels, index = source.labels
    found = 0
    for k, scan in enumerate(source.scans):
        truth = labels[index == k]
        if not len(truth):
            continue
        seg = scan_segments(scan, params)
        legs = seg.centroid[model.probability(seg.features) >= threshold]
        if len(legs):
            d = np.hypot(truth[:, None, 0] - legs[None, :, 0], truth[:, None, 1] - legs[None, :, 1])
            found += int(np.count_nonzero(d.min(axis=1) <= match_m))
    return found / max(len(labels), 1)


def confirmed_per_scan(scans: list[LaserScan], params: dict[str, Any], model=None,
                       scan_odometry: bool = False) -> tuple[float, int]:
    """Confirmed tracks per scan (and distinct confirmed ids) of the tracker without a map, in the laser
    frame or (``scan_odometry``) at the laser's pose matched from its scans, as ``srs track --scan-odometry``."""
    from common.contract.keys import Keys
    from common.contract.messages import Pose2D
    from services.tracker.core import TrackerCore
    from services.tracker.scanmatch import ScanOdometry

    core = TrackerCore(params, Keys(), grid=None, leg_model=model)
    matcher = ScanOdometry() if scan_odometry else None
    confirmed, ids = 0, set()
    for scan in scans:
        x, y, theta = matcher.update(scan) if matcher is not None else (0.0, 0.0, 0.0)
        core.on_message(core.keys.robot_pose, Pose2D(stamp=scan.stamp, x=x, y=y, theta=theta, frame_id="laser"),
                        scan.stamp)
        out = core.process_scan(scan)
        if out is None:
            continue
        seen = [t.track_id for t in out.tracks if t.state == "confirmed"]
        confirmed += len(seen)
        ids.update(seen)
    return confirmed / len(scans), len(ids)


def train(positives, negatives, background=(), sim_layouts: int = 0, params: dict[str, Any] | None = None,
          evaluate=(), wedge=(WEDGE_HALF_ANGLE_DEG, WEDGE_RANGE_M), seed: int = 0,
          log=lambda text: None) -> tuple[Any, dict[str, Any]]:
    """Train a leg model on the files (and ``sim_layouts`` simulated layouts); returns (LegModel, report).

    Cross-validation leaves out one group at a time (a file, or half the simulated layouts) and judges
    the model trained on the rest at ``params["leg_probability"]``; a file that is the only one of its
    kind (legs or non-legs) is judged in halves instead. ``evaluate`` files (no people in
    them, never trained on) are run through the tracker with the final model.
    """
    import sklearn

    from common.world.world import TRAINING_SEEDS
    from services.tracker.features import FEATURES
    from services.tracker.leg_model import LegModel

    threshold = params["leg_probability"]
    sources = [load_source(t, "positive") for t in positives] + [load_source(t, "negative") for t in negatives] + \
        [load_source(t, "background") for t in background]
    groups: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    counts: dict[str, dict[str, Any]] = {}
    for source in sources:
        X, y = source_segments(source, params, wedge)
        groups[source.name] = (X, y)
        counts[source.name] = {"role": source.role, "file": source.text, "scans": len(source.scans),
                               "legs": int(y.sum()), "non_legs": int(len(y) - y.sum())}
        log(f"{source.name}: {len(source.scans)} scans, {int(y.sum())} legs, {int(len(y) - y.sum())} non-legs")
    # The simulated layouts in two groups (even and odd seeds): cross-validation then judges layouts not trained on.
    for half, seeds in enumerate((list(TRAINING_SEEDS[:sim_layouts:2]), list(TRAINING_SEEDS[1:sim_layouts:2]))):
        if not seeds:
            continue
        name = f"simulated_{'ab'[half]}"
        X, y, n_scans = sim_segments(seeds, params)
        groups[name] = (X, y)
        counts[name] = {"role": "simulated", "seeds": seeds, "worlds": SIM_WORLDS, "scans": n_scans,
                        "legs": int(y.sum()), "non_legs": int(len(y) - y.sum())}
        log(f"{name}: {len(seeds)} layouts, {n_scans} scans, {int(y.sum())} legs, {int(len(y) - y.sum())} non-legs")

    labels_seen = {int(v) for _, y in groups.values() for v in np.unique(y)}
    if labels_seen != {0, 1}:
        raise TrainingError("training needs both legs and non-legs (give positives and negatives)")

    def stack(names):
        return (np.vstack([groups[n][0] for n in names]), np.concatenate([groups[n][1] for n in names]),
                np.concatenate([np.full(len(groups[n][1]), n) for n in names]))

    cv: dict[str, dict[str, Any]] = {}
    pooled_y, pooled_p = [], []
    for held in groups:
        X, y, group = stack([n for n in groups if n != held])
        Xh, yh = groups[held]
        model = None
        if len(set(y.tolist())) == 2:
            model = LegModel.from_forest(fit_forest(X, y, group, seed))
            p = model.probability(Xh)
        else:
            # The only file of its kind: each half (in recording order) judged by a model trained on the other.
            half = len(yh) // 2
            p = np.empty(len(yh))
            for test, train_part in ((slice(0, half), slice(half, None)), (slice(half, None), slice(0, half))):
                forest = fit_forest(np.vstack([X, Xh[train_part]]), np.concatenate([y, yh[train_part]]),
                                    np.concatenate([group, np.full(len(yh[train_part]), held)]), seed)
                p[test] = LegModel.from_forest(forest).probability(Xh[test])
        pooled_y.append(yh)
        pooled_p.append(p)
        row: dict[str, Any] = {"split": "by file" if model is not None else "halves of the file"}
        if yh.sum():
            row["leg_recall"] = round(float(np.mean(p[yh == 1] >= threshold)), 4)
        if (yh == 0).any():
            row["false_legs_per_scan"] = round(float(np.sum(p[yh == 0] >= threshold)) / counts[held]["scans"], 4)
        source = next((s for s in sources if s.name == held), None)
        if model is not None and source is not None and source.labels is not None:
            row["label_recall"] = round(label_recall(source, model, params, threshold), 4)
        cv[held] = row
        log(f"held out {held}: {row}")
    y_all, p_all = np.concatenate(pooled_y), np.concatenate(pooled_p)
    detected = p_all >= threshold
    pooled = {"precision": round(float(np.sum(detected & (y_all == 1)) / max(np.sum(detected), 1)), 4),
              "recall": round(float(np.sum(detected & (y_all == 1)) / max(np.sum(y_all == 1), 1)), 4)}
    X, y, group = stack(list(groups))
    forest = fit_forest(X, y, group, seed)
    report: dict[str, Any] = {
        "format": "srs-leg-forest training report", "features": list(FEATURES), "threshold": threshold,
        "forest": {k: v for k, v in FOREST.items() if k != "n_jobs"}, "seed": seed,
        "sklearn": sklearn.__version__, "wedge": {"half_angle_deg": wedge[0], "range_m": wedge[1]},
        "min_points": params["learned_min_points"], "data": counts,
        "cross_validation": {"by_group": cv, "pooled_segments": pooled},
        "feature_importance": {f: round(float(v), 4) for f, v in zip(FEATURES, forest.feature_importances_)},
    }
    model = LegModel.from_forest(forest, {"threshold": threshold, "trained_on": sorted(groups),
                                          "cross_validation": pooled})
    report["nodes"], report["trees"] = model.nodes, model.trees
    if evaluate:
        report["tracker_on_held_out_negatives"] = {}
        learned = dict(params, detector="learned")
        geometric = dict(params, detector="geometric")
        for text in evaluate:
            source = load_source(text, "negative")
            if source.name in groups:
                raise TrainingError(f"{text}: evaluated files must not be trained on")
            per_scan, ids = confirmed_per_scan(source.scans, learned, model)
            base, base_ids = confirmed_per_scan(source.scans, geometric)
            row = {"scans": len(source.scans), "confirmed_per_scan": round(per_scan, 4), "confirmed_tracks": ids,
                   "geometric_confirmed_per_scan": round(base, 4), "geometric_confirmed_tracks": base_ids}
            # As `srs track --scan-odometry` runs: the laser's pose from its scans, and (with
            # confirm_moves) people must move before they are confirmed.
            moving, moving_ids = confirmed_per_scan(source.scans, learned, model, scan_odometry=True)
            row.update(scan_odometry_confirmed_per_scan=round(moving, 4), scan_odometry_confirmed_tracks=moving_ids,
                       confirm_moves=params["confirm_moves"])
            report["tracker_on_held_out_negatives"][source.name] = row
            log(f"tracker on {source.name}: {per_scan:.3f} confirmed per scan ({ids} tracks), with scan odometry "
                f"{moving:.3f} ({moving_ids}); geometric {base:.3f}")
    return model, report
