"""The learned leg detector: people among clutter in simulated scans, `srs track train` end to end."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from app.cli import main
from common.contract.config import load_config
from common.world.clutter import make_items
from common.world.maps import OccupancyGrid
from common.world.world import TRAINING_SEEDS, world_with_clutter
from services.sim.laser import Laser, LaserSpec
from services.tracker import params as _params  # noqa: F401  (declares [tracker])
from services.tracker.detection import LegDetector
from services.tracker.synthetic import legs_of
from tests.test_tracker_cli import read_csv, srs, write_bag


def cfg(*overrides: str) -> dict:
    return load_config(None, list(overrides), sections=["tracker"])["tracker"]


def open_room(width=24.0, height=16.0) -> OccupancyGrid:
    return OccupancyGrid(free=np.ones((round(height / 0.1), round(width / 0.1)), dtype=bool), resolution=0.1,
                         origin=(0.0, 0.0), name="room")


# A cafe corner the model never saw (it was trained on generated layouts, TRAINING_SEEDS): two sets,
# a loose chair, a bin, a bench and a bollard, unmapped, 2-7 m in front of the laser at (2, 8).
CORNER = (make_items("cafe", 6.0, 10.0, theta=0.3) + make_items("cafe", 8.5, 5.5, chairs=2, theta=-0.4)
          + make_items("chair", 5.0, 7.0, theta=1.1) + make_items("bin", 7.5, 8.2)
          + make_items("bench", 9.0, 12.0, theta=-0.2, mapped=False) + make_items("bollard", 4.2, 5.0, mapped=False))
PEOPLE = np.array([[6.8, 7.4, 1.0, 0.7], [4.5, 11.5, -0.5, 2.0], [10.5, 9.6, 3.0, 0.0]])  # x, y, heading, gait phase
LASER = (2.0, 8.0, 0.0)


def corner_scan(seed: int):
    world = world_with_clutter(open_room(), CORNER, "all")
    spec = LaserSpec()
    ranges = Laser(world.walls, spec, world.circles(), world.segments()).scan(LASER, legs_of(PEOPLE),
                                                                              np.random.default_rng(seed))
    return world, spec.message(ranges, 0.1 * seed, 0.025)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_learned_detector_finds_the_people_and_not_the_furniture(seed):
    world, scan = corner_scan(seed)
    detector = LegDetector(cfg('tracker.detector="learned"'))
    learned = detector.detect(scan, LASER, world.map)
    geometric = LegDetector(cfg()).detect(scan, LASER, world.map)
    people = PEOPLE[:, :2]

    def found(points):
        return int(np.sum(np.hypot(*(people[:, None, :] - points[None]).transpose(2, 0, 1)).min(axis=1) < 0.3)) \
            if len(points) else 0

    def false(points):
        d = np.hypot(*(points[:, None, :] - people[None]).transpose(2, 0, 1)).min(axis=1) if len(points) else []
        return int(np.sum(np.asarray(d) >= 0.5))

    assert found(learned.people) == 3
    assert false(learned.people) <= 1
    assert false(geometric.people) >= 3  # the furniture does fool the hand-tuned rules
    # The forest judged only plausible segments (narrow enough, enough returns); the others read 0.
    assert 0 < np.count_nonzero(detector.last_probability) < len(detector.last_probability)


def test_the_detector_is_chosen_in_config_and_a_missing_model_is_a_clear_error(tmp_path):
    assert LegDetector(cfg()).model is None
    assert LegDetector(cfg('tracker.detector="learned"')).model is not None
    from services.tracker.leg_model import LegModelError

    with pytest.raises(LegModelError, match="leg model not found"):
        LegDetector(cfg('tracker.detector="learned"', f'tracker.leg_model="{tmp_path / "none.npz"}"'))


def write_scans_npz(path, scans, topic="scan") -> None:
    np.savez(path, **{f"{topic}_ranges": np.stack([s.ranges for s in scans]),
                      f"{topic}_stamp": np.array([s.stamp for s in scans]),
                      f"{topic}_angle_min": scans[0].angle_min, f"{topic}_angle_increment": scans[0].angle_increment,
                      f"{topic}_range_min": scans[0].range_min, f"{topic}_range_max": scans[0].range_max})


def furniture_scans(count: int):
    """Scans of the cafe corner without people, from poses around it (negatives)."""
    world = world_with_clutter(open_room(), CORNER, "all")
    spec, rng = LaserSpec(), np.random.default_rng(4)
    laser = Laser(world.walls, spec, world.circles(), world.segments())
    scans = []
    for k in range(count):
        pose = (rng.uniform(1.0, 3.0), rng.uniform(4.0, 12.0), rng.uniform(-0.5, 0.5))
        scans.append(spec.message(laser.scan(pose, rng=rng), 0.1 * k, 0.025))
    return scans


def test_srs_track_train_on_a_bag_and_an_npz_then_srs_track_uses_the_model(tmp_path, capsys):
    bag = tmp_path / "walk.bag"
    write_bag(bag, 1)  # a person walking 6-7 m ahead of a driving robot, alone in a ±20° wedge
    negatives = tmp_path / "furniture.npz"
    write_scans_npz(negatives, furniture_scans(40))
    model, report = tmp_path / "legs.npz", tmp_path / "legs.json"
    assert main(["track", "train", "--positives", f"{bag}:/scan", "--negatives", str(negatives), "--wedge", "20,8",
                 "--evaluate", str(negatives), "--out", str(model)]) == 1  # evaluated files must be held out
    assert "must not be trained on" in capsys.readouterr().err
    assert main(["track", "train", "--positives", f"{bag}:/scan", "--negatives", str(negatives), "--wedge", "20,8",
                 "--out", str(model)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["model"] == str(model) and summary["trees"] > 0
    written = json.loads(report.read_text())
    assert written["data"]["walk.bag:/scan"]["legs"] >= 80 and written["data"]["furniture.npz:scan"]["non_legs"] > 200
    assert written["wedge"] == {"half_angle_deg": 20.0, "range_m": 8.0} and written["command"].startswith("srs track train")
    assert set(written["cross_validation"]["by_group"]) == {"walk.bag:/scan", "furniture.npz:scan"}
    out = tmp_path / "tracks.csv"
    done = srs("track", str(bag), "--scan-topic", "/scan", "--odom-topic", "/odom", "--out", str(out),
               "--set", 'tracker.detector="learned"', "--set", f'tracker.leg_model="{model}"')
    assert done.returncode == 0, done.stderr
    _, rows = read_csv(out)
    assert len({r["track_id"] for r in rows}) >= 1 and len(rows) > 30


def test_srs_track_train_names_what_is_wrong(tmp_path, capsys):
    negatives = tmp_path / "n.npz"
    write_scans_npz(negatives, furniture_scans(3), topic="front")
    assert main(["track", "train", "--positives", f"{negatives}:rear", "--out", str(tmp_path / "m.npz")]) == 1
    assert "no scan topic 'rear'; it has front" in capsys.readouterr().err
    assert main(["track", "train", "--positives", str(negatives), "--out", str(tmp_path / "m.npz")]) == 1
    assert "needs both legs and non-legs" in capsys.readouterr().err
    assert main(["track", "train", "--positives", str(tmp_path / "absent.bag"), "--out", str(tmp_path / "m.npz")]) == 1
    assert "no such file" in capsys.readouterr().err
    assert main(["track", "train", "--positives", str(negatives), "--wedge", "15", "--out", str(tmp_path / "m.npz")]) == 2
    assert "--wedge '15': expected DEG,M" in capsys.readouterr().err
    assert not (tmp_path / "m.npz").exists()


def test_simulated_training_scenes_use_the_training_seeds_only():
    from services.tracker.training import sim_segments

    X, y, scans = sim_segments(TRAINING_SEEDS[:2], cfg(), scans_per_layout=4)
    assert scans == 8 and 0 < y.sum() < len(y) and np.all(np.isfinite(X))
    assert math.isclose(X.shape[1], 14)
