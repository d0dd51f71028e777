"""The experiment metrics as pure functions of recorded series (DESIGN.md §2.6; docs/experiments.md).

    from experiments import metrics
    p = metrics.progress_at(first_seen_time, t)                 # explored fraction at each t (exact)
    metrics.expected_time_exact(first_seen_time, horizon=T)     # E[T] from per-cell first-seen times
    metrics.expected_time(t, p)                                 # E[T] from a sampled curve (trapezoids)
    metrics.time_to(t, p, 0.9)                                  # first time p >= 90 % (NaN if never)
    metrics.physical_limit(area, area0, radius, [0.7, 1.0])     # (A - A0) / (4 r Σv)
    active = metrics.activity(t, contribution, window=2.0)      # adding new explored area in (t - w, t]
    metrics.fluency(robot_active, person_active)                # idle / concurrent / functional delay, %
    metrics.summary(values)                                     # mean, std, 95 % CI half-width, n

Times are seconds from the episode start; fractions are of the explorable cells. Cells seen at
t = 0 have first-seen time 0, cells never seen +inf.
"""

from __future__ import annotations

import math
from typing import Iterable

import numpy as np
from scipy import stats

# Two sampled values closer than this are equal (the contributions are counts divided by n_cells).
ACTIVITY_EPSILON = 1e-12


def progress_at(first_seen_time: np.ndarray, t: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Fraction of all cells first seen at or before each time in t (optionally only the cells in mask count)."""
    first = np.asarray(first_seen_time, dtype=np.float64)
    n = first.size
    seen = np.sort(first if mask is None else first[np.asarray(mask, dtype=bool)])
    return np.searchsorted(seen, np.asarray(t, dtype=np.float64), side="right") / max(n, 1)


def expected_time_exact(first_seen_time: np.ndarray, horizon: float) -> float:
    """E[T] = ∫₀^T (1 − p(t)) dt / (1 − p(0)) for the step curve of first-seen times, censored at ``horizon``.

    With the object uniform over the cells hidden at t = 0, this is the mean over those cells of
    min(first-seen time, horizon): exact, no sampling error. 0 when nothing is hidden at the start.
    """
    first = np.asarray(first_seen_time, dtype=np.float64)
    hidden = first[first > 0.0]
    if hidden.size == 0:
        return 0.0
    return float(np.mean(np.minimum(hidden, horizon)))


def expected_time(t: np.ndarray, p: np.ndarray) -> float:
    """E[T] = ∫ (1 − p) dt / (1 − p(t₀)) over a sampled curve (trapezoids); 0 when p(t₀) = 1."""
    t = np.asarray(t, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64)
    if t.size < 2 or p[0] >= 1.0:
        return 0.0
    area = float(np.sum(np.diff(t) * ((1.0 - p[1:]) + (1.0 - p[:-1])) / 2.0))
    return area / (1.0 - float(p[0]))


def time_to(t: np.ndarray, p: np.ndarray, level: float) -> float:
    """The first sampled time at which p reaches level; NaN if it never does."""
    reached = np.flatnonzero(np.asarray(p) >= level - 1e-12)
    return float(np.asarray(t)[reached[0]]) if reached.size else math.nan


def physical_limit(area_m2: float, area0_m2: float, radius, speeds: Iterable[float]) -> float:
    """The lower bound E[T] ≥ (A − A₀) / (4·Σ rᵢ·vᵢ) (with one radius r for all: (A − A₀) / (4·r·Σv)).

    Agents sweep at most 2·Σ rᵢvᵢ m²/s, so the hidden area is cleared no sooner than (A − A₀)/(2·Σ rᵢvᵢ)
    and, with p rising at most linearly, E[T] (the area under 1 − p, normalised) is at least half that.
    ``radius`` is one radius or one per agent (as many as speeds).
    """
    v = np.asarray(list(speeds), dtype=np.float64)
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64), v.shape)
    sweep = float(np.sum(r * v))
    if sweep <= 0:
        return math.inf
    return max(area_m2 - area0_m2, 0.0) / (4.0 * sweep)


def activity(t: np.ndarray, contribution: np.ndarray, window: float) -> np.ndarray:
    """active(tᵢ) = contribution(tᵢ) > contribution(tᵢ − window): the agent added new explored area lately.

    ``contribution`` is the agent's share of the joint explored area (cells it saw first), a
    non-decreasing series; before the first sample it counts as its first value.
    """
    t = np.asarray(t, dtype=np.float64)
    c = np.asarray(contribution, dtype=np.float64)
    # The value at t - window: the last sample at or before it (a step curve, like the counts it comes from).
    before = np.searchsorted(t, t - window, side="right") - 1
    earlier = c[np.clip(before, 0, None)]
    return c > earlier + ACTIVITY_EPSILON


def fluency(robot_active: np.ndarray | None, person_active: np.ndarray | None) -> dict[str, float]:
    """Hoffman-style fluency over equally spaced samples, in % of the episode time.

    robot_idle: the robot not active; person_idle: the person not active; concurrent: both active;
    functional_delay: neither active. An agent that does not take part makes its idle % and the
    joint measures NaN (they mean nothing without it), except that functional delay with one agent
    is that agent's idle time.
    """
    robot = None if robot_active is None else np.asarray(robot_active, dtype=bool)
    person = None if person_active is None else np.asarray(person_active, dtype=bool)
    out = {"robot_idle": math.nan, "person_idle": math.nan, "concurrent": math.nan, "functional_delay": math.nan}
    present = [a for a in (robot, person) if a is not None]
    if not present or present[0].size == 0:
        return out
    if robot is not None:
        out["robot_idle"] = 100.0 * float(np.mean(~robot))
    if person is not None:
        out["person_idle"] = 100.0 * float(np.mean(~person))
    if robot is not None and person is not None:
        out["concurrent"] = 100.0 * float(np.mean(robot & person))
        out["functional_delay"] = 100.0 * float(np.mean(~robot & ~person))
    else:
        out["functional_delay"] = 100.0 * float(np.mean(~present[0]))
    return out


def path_length(xy: np.ndarray) -> float:
    """Length of a polyline [k, 2]; NaN rows (agent absent) are skipped."""
    xy = np.asarray(xy, dtype=np.float64)
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    if len(xy) < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))


def speeds(t: np.ndarray, xy: np.ndarray, moving_speed: float) -> tuple[float, float]:
    """(mean speed over the whole series, mean speed over the intervals faster than moving_speed)."""
    t = np.asarray(t, dtype=np.float64)
    xy = np.asarray(xy, dtype=np.float64)
    if t.size < 2 or not np.all(np.isfinite(xy)):
        return math.nan, math.nan
    step = np.hypot(*np.diff(xy, axis=0).T)
    dt = np.diff(t)
    total = float(np.sum(dt))
    moving = step > moving_speed * dt
    mean = float(np.sum(step)) / total if total > 0 else math.nan
    moving_mean = float(np.sum(step[moving]) / np.sum(dt[moving])) if moving.any() else 0.0
    return mean, moving_mean


def summary(values: Iterable[float]) -> dict[str, float]:
    """mean, sample std, 95 % confidence half-width (Student t) and n of the finite values."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    n = int(v.size)
    if n == 0:
        return {"mean": math.nan, "std": math.nan, "ci95": math.nan, "n": 0}
    std = float(np.std(v, ddof=1)) if n > 1 else 0.0
    ci = float(stats.t.ppf(0.975, n - 1) * std / math.sqrt(n)) if n > 1 else math.nan
    return {"mean": float(np.mean(v)), "std": std, "ci95": ci, "n": n}
