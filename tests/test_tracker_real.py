"""The detector and tracker on real laser data (../shared/laser/leg_tracker_bsd, skipped when absent).

positive_1-4: every cluster inside a ±15° / 5 m wedge was auto-labelled as a leg (leg_tracker's
training set), so recall counts every label and precision counts our legs inside that wedge.
demo_stationary: people walk past a static laser; no map, so the learnt background must keep
tracks off the walls and furniture, and people must keep one track while they cross the view.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.contract.config import load_config
from common.contract.keys import Keys
from common.contract.messages import LaserScan, Pose2D
from services.tracker import params as _params  # noqa: F401  (declares [tracker])
from services.tracker.core import TrackerCore
from services.tracker.detection import LegDetector
from tests.shared_data import shared_path

MATCH_M = 0.15
# The settings every issue-13 target is measured with (docs/tracker.md): the learned detector at a low
# threshold, and tracks confirmed only on evidence a person gives (motion, or sure legs with a map).
REAL_SETTINGS = {"detector": "learned", "leg_probability": 0.2, "confirm_moves": 2}
WEDGE_RANGE_M = 5.0
WEDGE_HALF_ANGLE = math.radians(15.0)


def config() -> dict:
    return load_config(None, [], sections=["tracker"])["tracker"]


def npz_scans(name: str):
    data = np.load(shared_path(f"laser/leg_tracker_bsd/npz/{name}.npz"))
    prefix = [k[: -len("_ranges")] for k in data.files if k.endswith("_ranges")][0]
    ranges = data[f"{prefix}_ranges"]
    meta = {f: float(data[f"{prefix}_{f}"]) for f in ("angle_min", "angle_max", "angle_increment", "range_min", "range_max")}
    scans = [LaserScan(stamp=float(s), ranges=r, **meta) for s, r in zip(data[f"{prefix}_stamp"], ranges)]
    return scans, data


def in_wedge(xy: np.ndarray) -> np.ndarray:
    return (np.hypot(xy[:, 0], xy[:, 1]) <= WEDGE_RANGE_M) & (np.abs(np.arctan2(xy[:, 1], xy[:, 0])) <= WEDGE_HALF_ANGLE)


def min_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    if len(b) == 0:
        return np.full(len(a), np.inf)
    return np.hypot(*(a[:, None, :] - b[None, :, :]).transpose(2, 0, 1)).min(axis=1)


@pytest.mark.parametrize("name", [f"positive_{i}_extracted" for i in (1, 2, 3, 4)])
def test_leg_recall_and_precision_on_labelled_real_scans(name):
    scans, data = npz_scans(name)
    labels, label_scan = data["legs_xy"], data["legs_scan_index"]
    detector = LegDetector(config())
    found = labelled = true_pos = in_wedge_dets = 0
    for i, scan in enumerate(scans):
        legs = detector.detect(scan).legs
        truth = labels[label_scan == i]
        labelled += len(truth)
        found += int(np.sum(min_distances(truth, legs) <= MATCH_M))
        wedge = legs[in_wedge(legs)] if len(legs) else legs
        in_wedge_dets += len(wedge)
        true_pos += int(np.sum(min_distances(wedge, truth) <= MATCH_M))
    recall, precision = found / labelled, true_pos / in_wedge_dets
    print(f"{name}: leg recall {recall:.3f} ({labelled} labels), precision in the wedge {precision:.3f}")
    assert recall >= 0.90 and precision >= 0.80


@pytest.mark.parametrize("settings", [{}, REAL_SETTINGS], ids=["defaults", "real_settings"])
def test_stationary_demo_no_tracks_on_background_and_people_keep_their_tracks(settings):
    scans, data = npz_scans("demo_stationary_simple_environment")
    core = TrackerCore(dict(config(), **settings), Keys(), grid=None)
    core.on_message(core.keys.robot_pose, Pose2D(stamp=0.0, x=0.0, y=0.0, theta=0.0, frame_id="laser"), 0.0)
    # Static background, from the data itself: beams that return in ≥ 80 % of the scans, at their median range.
    ranges = data["scan_ranges"]
    returns = np.isfinite(ranges) & (ranges > 0)
    steady = returns.mean(axis=0) >= 0.8
    med = np.array([np.median(ranges[returns[:, j], j]) for j in np.flatnonzero(steady)])
    ang = scans[0].angles()[steady]
    background = np.stack([med * np.cos(ang), med * np.sin(ang)], axis=1)
    t0 = scans[0].stamp
    life: dict[int, list[float]] = {}
    on_background: dict[int, int] = {}
    confirmed_scans: dict[int, int] = {}
    for scan in scans:
        out = core.process_scan(scan)
        for t in out.tracks:
            if t.state == "tentative":
                continue
            span = life.setdefault(t.track_id, [scan.stamp, scan.stamp])
            span[1] = scan.stamp
            if scan.stamp - t0 > 5.0:
                confirmed_scans[t.track_id] = confirmed_scans.get(t.track_id, 0) + 1
                if min_distances(np.array([[t.x, t.y]]), background)[0] <= MATCH_M:
                    on_background[t.track_id] = on_background.get(t.track_id, 0) + 1
    lives = np.array([b - a for a, b in life.values()])
    ghost = {k: n / confirmed_scans[k] for k, n in on_background.items() if n / confirmed_scans[k] > 0.5}
    print(f"demo_stationary: {len(lives)} confirmed tracks, median life {np.median(lives):.1f} s, "
          f"background share per track {sorted(round(n / confirmed_scans[k], 2) for k, n in on_background.items())}")
    assert core.stats()["scans"] == len(scans)
    assert not ghost, f"tracks sitting on static background: {ghost}"
    assert np.median(lives) >= 2.0 and len(lives) >= 8  # the people walking past are still tracked


NPZ = "laser/leg_tracker_bsd/npz"


@pytest.fixture(scope="module")
def learned_report():
    """Train as the shipped model was (fewer simulated layouts, to be quick) and report, rear_scan held out."""
    from services.tracker.training import train

    files = {name: str(shared_path(f"{NPZ}/{name}.npz")) for name in
             ("positive_1_extracted", "positive_2_extracted", "positive_3_extracted", "positive_4_extracted",
              "negative_2", "demo_stationary_simple_environment")}
    _, report = train([files[f"positive_{i}_extracted"] for i in (1, 2, 3, 4)], [files["negative_2"] + ":left_scan"],
                      [files["demo_stationary_simple_environment"]], sim_layouts=20,
                      params=dict(config(), **REAL_SETTINGS),
                      evaluate=[files["negative_2"] + ":rear_scan"])
    return report


def test_learned_leg_recall_cross_validated_by_file(learned_report):
    """Train on three positive files (and every negative), count the fourth file's labelled legs found.

    At the real settings' threshold (0.2) every held-out file reaches the issue's 0.93 (0.93-0.99;
    at the old 0.5, 0.78-0.96): what a low threshold lets through is left to the tracker, which
    confirms a track only on evidence a person gives (the next test).
    """
    cv = learned_report["cross_validation"]["by_group"]
    recall = {name: row["label_recall"] for name, row in cv.items() if "label_recall" in row}
    print("learned label recall by held-out file:", recall)
    assert learned_report["threshold"] == REAL_SETTINGS["leg_probability"]
    assert len(recall) == 4 and all(row["split"] == "by file" for name, row in cv.items() if name in recall)
    assert min(recall.values()) >= 0.93


def test_learned_detector_confirms_no_phantoms_on_held_out_negative_scans(learned_report):
    """negative_2's /rear_scan (never trained on): rooms, no people, a moving platform, no odometry.

    The issue asks for <= 0.05 confirmed people per scan with the model and threshold of the recall
    test. In the laser frame the furniture moves with the platform and passes for people (~1 per
    scan, with the geometric rules too); with the laser's pose from its scans (`srs track
    --scan-odometry`) and tracks confirmed only once their legs stood where the scans a moment ago
    saw through, none is.
    """
    row = learned_report["tracker_on_held_out_negatives"]["negative_2.npz:rear_scan"]
    print("confirmed phantoms per scan on rear_scan:", row)
    assert row["confirmed_per_scan"] > 0.5 and row["geometric_confirmed_per_scan"] > 0.5  # laser frame: furniture moves
    assert row["scan_odometry_confirmed_per_scan"] <= 0.05 and row["confirm_moves"] == REAL_SETTINGS["confirm_moves"]


def test_the_shipped_model_and_its_report_agree_on_the_real_data():
    """The shipped report's numbers are what the shipped model does on the held-out rear_scan."""
    import json

    from services.tracker.leg_model import SHIPPED_MODEL, load_leg_model
    from services.tracker.training import confirmed_per_scan, load_source

    report = json.loads(SHIPPED_MODEL.with_suffix(".json").read_text())
    rear = load_source(str(shared_path(f"{NPZ}/negative_2.npz")) + ":rear_scan", "negative")
    shipped = report["tracker_on_held_out_negatives"]["negative_2.npz:rear_scan"]
    settings = dict(config(), detector="learned", leg_probability=report["threshold"], confirm_moves=shipped["confirm_moves"])
    for scan_odometry, key in ((False, "confirmed"), (True, "scan_odometry_confirmed")):
        per_scan, ids = confirmed_per_scan(rear.scans, settings, load_leg_model(), scan_odometry=scan_odometry)
        assert (round(per_scan, 4), ids) == (shipped[f"{key}_per_scan"], shipped[f"{key}_tracks"])
