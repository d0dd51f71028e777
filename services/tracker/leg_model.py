"""The learned leg classifier: a random forest as plain arrays, evaluated by a numba kernel.

scikit-learn trains the forest (`services.tracker.training`); what ships and what the tracker
loads is only its trees as arrays in an .npz (no pickle: ``np.load(allow_pickle=False)``), with a
format version, the feature names it was trained on and a JSON summary of its training::

    model = load_leg_model()                      # the shipped services/tracker/models/legs.npz
    p = model.probability(features)               # [S] P(leg) per segment (features: FEATURES order)
    model = LegModel.from_forest(forest, meta)    # a fitted sklearn RandomForestClassifier
    model.save("my_legs.npz")

A tree walks left when ``float32(feature) <= threshold``, as scikit-learn does (it predicts on
float32 inputs), so `probability` equals ``forest.predict_proba(X)[:, 1]`` (tested). Node indices
of a child are always larger than its parent's (checked at load), so every walk ends at a leaf.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from services.tracker.features import FEATURES, N_FEATURES

FORMAT = "srs-leg-forest"
FORMAT_VERSION = 1
SHIPPED_MODEL = Path(__file__).resolve().parent / "models" / "legs.npz"


class LegModelError(ValueError):
    """A leg model file cannot be used; the message names the file and what is wrong."""


@njit(cache=True)
def forest_probability(X, roots, feature, threshold, left, right, leaf_p, out):
    """Mean leaf probability over the trees for each row of X [N, F]; out [N]."""
    n_trees = roots.shape[0]
    for i in range(X.shape[0]):
        total = 0.0
        for t in range(n_trees):
            node = roots[t]
            while left[node] >= 0:
                if np.float32(X[i, feature[node]]) <= threshold[node]:
                    node = left[node]
                else:
                    node = right[node]
            total += leaf_p[node]
        out[i] = total / n_trees


@dataclass
class LegModel:
    """A forest of binary trees over FEATURES; children and roots are absolute node indices."""

    roots: np.ndarray  # int64 [T]
    feature: np.ndarray  # int64 [N] (leaves: -1)
    threshold: np.ndarray  # float64 [N]
    left: np.ndarray  # int64 [N] (leaves: -1)
    right: np.ndarray  # int64 [N]
    leaf_p: np.ndarray  # float64 [N]: P(leg) of the training samples reaching the node
    meta: dict[str, Any] = field(default_factory=dict)
    source: str = ""

    @property
    def trees(self) -> int:
        return len(self.roots)

    @property
    def nodes(self) -> int:
        return len(self.feature)

    def probability(self, features: np.ndarray) -> np.ndarray:
        X = np.ascontiguousarray(features, dtype=np.float64).reshape(-1, N_FEATURES)
        out = np.empty(len(X))
        if len(X):
            forest_probability(X, self.roots, self.feature, self.threshold, self.left, self.right, self.leaf_p, out)
        return out

    @classmethod
    def from_forest(cls, forest, meta: dict[str, Any] | None = None) -> "LegModel":
        """The arrays of a fitted sklearn RandomForestClassifier with classes [0, 1] (1 = leg)."""
        if list(forest.classes_) != [0, 1]:
            raise ValueError(f"the forest's classes are {list(forest.classes_)}, expected [0, 1]")
        parts: dict[str, list[np.ndarray]] = {k: [] for k in ("feature", "threshold", "left", "right", "leaf_p")}
        roots = []
        offset = 0
        for estimator in forest.estimators_:
            tree = estimator.tree_
            leaf = tree.children_left < 0
            value = tree.value[:, 0, :]
            roots.append(offset)
            parts["feature"].append(np.where(leaf, -1, tree.feature))
            parts["threshold"].append(np.where(leaf, 0.0, tree.threshold))
            parts["left"].append(np.where(leaf, -1, tree.children_left + offset))
            parts["right"].append(np.where(leaf, -1, tree.children_right + offset))
            parts["leaf_p"].append(value[:, 1] / value.sum(axis=1))
            offset += tree.node_count
        arrays = {k: np.concatenate(v) for k, v in parts.items()}
        return cls(roots=np.asarray(roots, dtype=np.int64), feature=arrays["feature"].astype(np.int64),
                   threshold=arrays["threshold"].astype(np.float64), left=arrays["left"].astype(np.int64),
                   right=arrays["right"].astype(np.int64), leaf_p=arrays["leaf_p"].astype(np.float64),
                   meta=dict(meta or {}))

    def save(self, path: str | Path) -> None:
        np.savez_compressed(path, format=np.array(FORMAT), version=np.array(FORMAT_VERSION),
                            features=np.array(FEATURES), roots=self.roots.astype(np.int32),
                            feature=self.feature.astype(np.int8), threshold=self.threshold,
                            left=self.left.astype(np.int32), right=self.right.astype(np.int32),
                            leaf_p=self.leaf_p, meta=np.array(json.dumps(self.meta, sort_keys=True)))


def load_leg_model(path: str | Path | None = None) -> LegModel:
    """Load and check a leg model file (default: the shipped one)."""
    path = Path(path) if path else SHIPPED_MODEL
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise LegModelError(f"{path}: leg model not found") from None
    except (OSError, ValueError) as exc:
        raise LegModelError(f"{path}: not a leg model file ({exc})") from None
    needed = {"format", "version", "features", "roots", "feature", "threshold", "left", "right", "leaf_p", "meta"}
    missing = sorted(needed - set(arrays))
    if missing:
        raise LegModelError(f"{path}: not a leg model file (missing {', '.join(missing)})")
    if str(arrays["format"]) != FORMAT or int(arrays["version"]) != FORMAT_VERSION:
        raise LegModelError(f"{path}: format {arrays['format']} version {arrays['version']}, "
                            f"this tracker reads {FORMAT} version {FORMAT_VERSION}")
    if tuple(str(f) for f in arrays["features"]) != FEATURES:
        raise LegModelError(f"{path}: trained on features {list(arrays['features'])}, this tracker computes "
                            f"{list(FEATURES)}: retrain it with `srs track train`")
    model = LegModel(roots=arrays["roots"].astype(np.int64), feature=arrays["feature"].astype(np.int64),
                     threshold=arrays["threshold"].astype(np.float64), left=arrays["left"].astype(np.int64),
                     right=arrays["right"].astype(np.int64), leaf_p=arrays["leaf_p"].astype(np.float64),
                     meta=json.loads(str(arrays["meta"])), source=str(path))
    problem = _structure_error(model)
    if problem:
        raise LegModelError(f"{path}: {problem}")
    return model


def _structure_error(m: LegModel) -> str:
    """What makes the arrays unusable as a forest ('' if nothing): walks must end, indices stay in range."""
    n = m.nodes
    if m.trees == 0 or n == 0:
        return "no trees"
    if not all(a.shape == (n,) for a in (m.threshold, m.left, m.right, m.leaf_p)):
        return "node arrays of different lengths"
    if np.any(m.roots < 0) or np.any(m.roots >= n):
        return "a tree root outside the nodes"
    inner = m.left >= 0
    index = np.arange(n)
    if np.any(inner & ((m.left <= index) | (m.right <= index) | (m.left >= n) | (m.right >= n))):
        return "a child index not after its parent (the walk might not end)"
    if np.any(~inner & (m.right >= 0)):
        return "a node with one child"
    if np.any(inner & ((m.feature < 0) | (m.feature >= N_FEATURES))):
        return f"a split on a feature outside 0..{N_FEATURES - 1}"
    if not (np.all(np.isfinite(m.threshold)) and np.all((m.leaf_p >= 0) & (m.leaf_p <= 1))):
        return "non-finite thresholds or probabilities outside [0, 1]"
    return ""
