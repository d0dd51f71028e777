"""The learned leg model: the numba forest equals scikit-learn's, its file is safe, checked and quick to load."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from services.tracker.features import FEATURES, N_FEATURES, features_of
from services.tracker.leg_model import (FORMAT, FORMAT_VERSION, SHIPPED_MODEL, LegModel, LegModelError,
                                        load_leg_model)
from services.tracker.training import FOREST, fit_forest


def toy_data(n: int = 3000, seed: int = 0):
    """Features with a learnable rule and label noise, on scales like the real ones."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, N_FEATURES)) * rng.uniform(0.01, 3.0, N_FEATURES)
    y = ((X[:, 1] > 0.0) ^ (X[:, 5] * X[:, 3] > 0.0) ^ (rng.random(n) < 0.1)).astype(np.int64)
    group = np.where(np.arange(n) % 3 == 0, "a", "b")
    return X, y, group


def test_the_numba_forest_equals_sklearn_predict_proba_on_the_training_features():
    X, y, group = toy_data()
    forest = fit_forest(X, y, group)
    model = LegModel.from_forest(forest)
    assert model.trees == FOREST["n_estimators"]
    np.testing.assert_allclose(model.probability(X), forest.predict_proba(X)[:, 1], rtol=0, atol=1e-12)
    # Features on a split threshold in float32 go the way sklearn sends them (it predicts on float32).
    thresholds = model.threshold[model.left >= 0]
    on_split = np.tile(X[:50], (1, 1))
    on_split[:, model.feature[model.left >= 0][:50] % N_FEATURES] = thresholds[:50, None].T
    np.testing.assert_allclose(model.probability(on_split), forest.predict_proba(on_split)[:, 1], rtol=0, atol=1e-12)


def test_save_and_load_round_trip_exactly(tmp_path):
    X, y, group = toy_data(800)
    model = LegModel.from_forest(fit_forest(X, y, group), {"threshold": 0.5})
    model.save(tmp_path / "m.npz")
    loaded = load_leg_model(tmp_path / "m.npz")
    assert loaded.meta == {"threshold": 0.5} and loaded.source == str(tmp_path / "m.npz")
    np.testing.assert_array_equal(loaded.probability(X), model.probability(X))


def test_the_shipped_model_loads_well_under_a_second_with_its_report():
    started = time.perf_counter()
    model = load_leg_model()
    assert time.perf_counter() - started < 0.3
    assert model.source == str(SHIPPED_MODEL) and model.trees > 0
    report = json.loads(SHIPPED_MODEL.with_suffix(".json").read_text())
    assert report["features"] == list(FEATURES) and report["nodes"] == model.nodes and report["trees"] == model.trees
    assert report["threshold"] == model.meta["threshold"]
    assert {"cross_validation", "data", "feature_importance", "command"} <= set(report)
    assert SHIPPED_MODEL.stat().st_size < 400_000


def write_model(path, **changes):
    X, y, group = toy_data(300)
    model = LegModel.from_forest(fit_forest(X, y, group))
    model.save(path)
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    arrays.update(changes)
    np.savez(path, **arrays)
    return arrays


@pytest.mark.parametrize("change, problem", [
    ({"version": np.array(FORMAT_VERSION + 1)}, f"this tracker reads {FORMAT} version {FORMAT_VERSION}"),
    ({"format": np.array("something-else")}, "this tracker reads"),
    ({"features": np.array(FEATURES[::-1])}, "retrain it with `srs track train`"),
    ({"leaf_p": np.full(3, 0.5)}, "node arrays of different lengths"),
])
def test_a_model_that_does_not_fit_this_tracker_is_refused(tmp_path, change, problem):
    write_model(tmp_path / "m.npz", **change)
    with pytest.raises(LegModelError, match=problem):
        load_leg_model(tmp_path / "m.npz")


def test_a_forest_whose_walks_might_not_end_is_refused(tmp_path):
    arrays = write_model(tmp_path / "m.npz")
    left = arrays["left"].copy()
    inner = np.flatnonzero(left >= 0)
    left[inner[-1]] = inner[-1]  # a node that is its own child: a walk would loop
    write_model(tmp_path / "m.npz", left=left)
    with pytest.raises(LegModelError, match="a child index not after its parent"):
        load_leg_model(tmp_path / "m.npz")


def test_files_that_are_not_models_are_refused_without_unpickling(tmp_path):
    with pytest.raises(LegModelError, match="leg model not found"):
        load_leg_model(tmp_path / "absent.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(LegModelError, match="not a leg model file"):
        load_leg_model(tmp_path / "junk.npz")
    # An object array would need pickle to load: refused, never executed.
    np.savez(tmp_path / "pickled.npz", format=np.array([{"a": 1}], dtype=object))
    with pytest.raises(LegModelError, match="not a leg model file"):
        load_leg_model(tmp_path / "pickled.npz")
    np.savez(tmp_path / "partial.npz", format=np.array(FORMAT))
    with pytest.raises(LegModelError, match="missing"):
        load_leg_model(tmp_path / "partial.npz")


def test_features_of_a_leg_arc_and_of_a_wall():
    """A circle's arc has its radius and curvature; a straight run has none, and its edges' gaps are measured."""
    inc = np.radians(0.25)
    beams = np.arange(380, 421)
    angles = -np.pi / 2 + inc * beams
    # A wall at x = 3 m, with a leg of radius 0.06 standing 1 m in front of it.
    wall = 3.0 / np.cos(angles)
    ranges = np.full(1081, np.inf)
    ranges[beams] = wall
    leg = np.array([2.0, 0.35])
    d = np.column_stack([np.cos(angles), np.sin(angles)])
    along = d @ leg
    across2 = np.sum(leg ** 2) - along ** 2
    hit = across2 <= 0.06 ** 2
    ranges[beams[hit]] = along[hit] - np.sqrt(0.06 ** 2 - across2[hit])
    valid = np.isfinite(ranges)
    idx = beams[hit]
    r = ranges[idx]
    a = -np.pi / 2 + inc * idx
    f = features_of(r * np.cos(a), r * np.sin(a), r, idx, np.array([0]), ranges, valid, inc, (0.0, 0.0))[0][0]
    named = dict(zip(FEATURES, f))
    assert named["radius"] == pytest.approx(0.06, abs=0.005) and named["circularity"] < 1e-3
    behind = min(ranges[idx[0] - 1] - ranges[idx[0]], ranges[idx[-1] + 1] - ranges[idx[-1]])  # the wall, ~1 m back
    assert named["convexity"] > 0.005 and named["edge_gap_near"] == pytest.approx(behind) and 0.9 < behind < 1.1
    assert named["mean_curvature"] == pytest.approx(1 / 0.06, rel=0.2)
    straight = beams[:15]
    r = wall[:15]
    a = -np.pi / 2 + inc * straight
    f = features_of(r * np.cos(a), r * np.sin(a), r, straight, np.array([0]), ranges, valid, inc, (0.0, 0.0))[0][0]
    named = dict(zip(FEATURES, f))
    assert named["linearity"] < 1e-9 and named["radius"] == 2.0 and abs(named["convexity"]) < 1e-9
    assert named["edge_gap_far"] == 2.0  # no return beyond the first beam: open
