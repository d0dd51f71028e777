"""Honest statistics of experiment results: Kaplan–Meier restricted means and paired comparisons (docs/experiments.md).

An episode that times out leaves cells never seen: its E[T] (`metrics.expected_time_exact`) is a
censored mean, a lower bound. What the data do estimate without assumptions is a *restricted*
mean, E[min(T, τ)], with τ no later than the observation ended. Here each episode's hidden cells
are survival data (first-seen time, or censored at the episode's end), weighted so that each
episode counts once (the protocol's E[T] is a mean over episodes); the Kaplan–Meier estimate of
the share still hidden, integrated to τ, is the restricted mean survival time (RMST). With every
episode observed up to τ it is the mean of the episodes' min(T, τ) means; with episodes that ended
earlier (coverage reached, a shorter timeout) Kaplan–Meier does not count their unseen cells as
found at their end, as the censored mean does::

    from experiments import stats
    times, observed, weights = stats.episode_cells(series)        # one episode's hidden cells, from its 10 Hz series
    s = stats.kaplan_meier(times, observed, weights)              # (event times, S just after each)
    stats.restricted_mean(times, observed, tau=900.0, weights=weights)
    stats.pooled_rmst([series_a, series_b, ...], tau=900.0)       # {"rmst", "ci95": (lo, hi), "hidden_at_tau", ...}
    stats.paired({0: 612.0, 1: 640.5}, {0: 702.1, 1: 698.0})     # same seeds: difference, ratio, CIs, Wilcoxon p

Cell times come from the series (``progress``, exact counts at each 0.1 s sample), each cell at
the middle of the interval in which it was first seen: within 0.05 s of the exact per-cell times.
Confidence intervals: Student t on paired differences; percentile bootstrap over episodes (or
seeds) with a fixed seed (`BOOTSTRAP_SEED`), so a report is reproducible.
"""

from __future__ import annotations

import math
from typing import Iterable

import numpy as np
from scipy import stats as sp

BOOTSTRAP_SAMPLES = 2000
BOOTSTRAP_SEED = 0
BOOTSTRAP_BATCHES = 10
PROGRESS_EPSILON = 1e-12  # fractions closer than this are equal (they are counts over the cell count)


def kaplan_meier(times, observed, weights=None) -> tuple[np.ndarray, np.ndarray]:
    """The (weighted) Kaplan–Meier estimate: distinct event times and the survival just after each.

    At each time, events leave before censorings (the usual convention: a subject censored at t was
    at risk at t).
    """
    t = np.asarray(times, dtype=np.float64)
    d = np.asarray(observed, dtype=bool)
    w = np.ones_like(t) if weights is None else np.asarray(weights, dtype=np.float64)
    if t.shape != d.shape or t.shape != w.shape or np.any(w < 0) or not np.all(np.isfinite(t)):
        raise ValueError("times, observed and weights must have one finite entry (weight >= 0) per subject")
    order = np.argsort(t, kind="stable")
    t, d, w = t[order], d[order], w[order]
    unique, first = np.unique(t, return_index=True)
    at_risk = np.cumsum(w[::-1])[::-1][first]  # weight with time >= each distinct time
    events = np.add.reduceat(w * d, first) if t.size else np.zeros(0)
    has_event = events > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = np.where(at_risk > 0, 1.0 - events / at_risk, 1.0)
    return unique[has_event], np.cumprod(factor)[has_event]


def restricted_mean(times, observed, tau: float, weights=None) -> float:
    """∫₀^τ S(t) dt of the Kaplan–Meier curve (held at its last value after the last event)."""
    event_t, survival = kaplan_meier(times, observed, weights)
    return _area(event_t, survival, tau)


def _area(event_t: np.ndarray, survival: np.ndarray, tau: float) -> float:
    keep = event_t < tau
    edges = np.concatenate([[0.0], event_t[keep], [tau]])
    levels = np.concatenate([[1.0], survival[keep]])
    return float(np.sum(np.diff(edges) * levels))


def episode_cells(series: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One episode's hidden cells as survival data, weights summing to 1: (times, observed, weights).

    From the sampled joint progress p(t): p(tₖ) − p(tₖ₋₁) of the cells was first seen in
    (tₖ₋₁, tₖ] (at its middle here); 1 − p(end) is censored at the end; both over 1 − p(0).
    Empty when nothing was hidden at the start.
    """
    t = np.asarray(series["t"], dtype=np.float64)
    p = np.asarray(series["progress"], dtype=np.float64)
    hidden = 1.0 - p[0] if p.size else 0.0
    if hidden <= PROGRESS_EPSILON:
        return np.zeros(0), np.zeros(0, dtype=bool), np.zeros(0)
    gained = np.diff(p)
    seen = gained > PROGRESS_EPSILON
    times = np.concatenate([(t[:-1] + t[1:])[seen] / 2.0, [t[-1]]])
    observed = np.concatenate([np.ones(int(seen.sum()), dtype=bool), [False]])
    weights = np.concatenate([gained[seen], [max(1.0 - p[-1], 0.0)]]) / hidden
    return times, observed, weights


def episode_restricted_mean(series: dict[str, np.ndarray], tau: float) -> float:
    """One episode's E[min(T, τ)] over its hidden cells (τ at most its end: nothing is extrapolated)."""
    if tau > float(series["t"][-1]) + 1e-9:
        raise ValueError(f"tau {tau:.1f} s is after the episode's end {float(series['t'][-1]):.1f} s")
    times, observed, weights = episode_cells(series)
    return restricted_mean(times, observed, tau, weights) if times.size else 0.0


def pooled_rmst(series_list: list[dict[str, np.ndarray]], tau: float | None = None) -> dict[str, float]:
    """The Kaplan–Meier RMST over the hidden cells of several episodes (each counting once), with a bootstrap CI.

    τ defaults to the longest episode. Returns rmst, ci95 (low, high; over episodes resampled),
    hidden_at_tau (the estimated share still hidden at τ), tau and n.
    """
    cells = [episode_cells(s) for s in series_list]
    cells = [c for c in cells if c[0].size]
    if not cells:
        return {"rmst": math.nan, "ci95": (math.nan, math.nan), "hidden_at_tau": math.nan, "tau": math.nan, "n": 0}
    tau = max(float(c[0].max()) for c in cells) if tau is None else float(tau)
    # Every episode's events and at-risk weights on one grid of times: resampling episodes is then a matrix product.
    grid = np.unique(np.concatenate([c[0] for c in cells]))
    grid = grid[grid <= tau]
    events = np.zeros((len(cells), grid.size))
    at_risk = np.zeros((len(cells), grid.size))
    for i, (t, d, w) in enumerate(cells):
        index = np.searchsorted(grid, t)
        inside = index < grid.size
        np.add.at(events[i], index[inside & d], w[inside & d])
        # At risk at grid time g: the weight of the cells with time >= g.
        order = np.argsort(t)
        cumulative = np.concatenate([[0.0], np.cumsum(w[order])])
        at_risk[i] = cumulative[-1] - cumulative[np.searchsorted(t[order], grid, side="left")]

    def rmst_of(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e, r = counts @ events, counts @ at_risk
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.cumprod(np.where(r > 0, 1.0 - e / r, 1.0), axis=-1)
        widths = np.diff(np.concatenate([[0.0], grid, [tau]]))
        levels = np.concatenate([np.ones(s.shape[:-1] + (1,)), s], axis=-1)
        return levels @ widths, s[..., -1] if grid.size else np.ones(s.shape[:-1])

    rmst, hidden = rmst_of(np.ones(len(cells)))
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    counts = rng.multinomial(len(cells), np.full(len(cells), 1.0 / len(cells)), size=BOOTSTRAP_SAMPLES)
    # In batches: a batch is batch × grid floats (a 900 s episode has ~9,000 grid times).
    boot = np.concatenate([rmst_of(batch.astype(np.float64))[0] for batch in np.array_split(counts, BOOTSTRAP_BATCHES)])
    ci = tuple(float(v) for v in np.percentile(boot, [2.5, 97.5])) if len(cells) > 1 else (math.nan, math.nan)
    return {"rmst": float(rmst), "ci95": ci, "hidden_at_tau": float(hidden), "tau": tau, "n": len(cells)}


def paired(a: dict, b: dict) -> dict[str, float]:
    """A against B on the keys (seeds) both have: means, a − b with a t CI, a/b with a bootstrap CI, Wilcoxon p.

    The Wilcoxon signed-rank test (two-sided) drops zero differences; with none left, p = 1.
    CIs need at least two pairs (NaN otherwise).
    """
    keys = sorted(set(a) & set(b))
    x = np.array([a[k] for k in keys], dtype=np.float64)
    y = np.array([b[k] for k in keys], dtype=np.float64)
    n = len(keys)
    out = {"n": n, "mean_a": math.nan, "mean_b": math.nan, "diff": math.nan, "diff_ci95": (math.nan, math.nan),
           "ratio": math.nan, "ratio_ci95": (math.nan, math.nan), "p_wilcoxon": math.nan}
    if n == 0:
        return out
    d = x - y
    out.update(mean_a=float(x.mean()), mean_b=float(y.mean()), diff=float(d.mean()))
    out["ratio"] = float(x.mean() / y.mean()) if y.mean() > 0 else math.nan
    if n > 1:
        half = float(sp.t.ppf(0.975, n - 1) * d.std(ddof=1) / math.sqrt(n))
        out["diff_ci95"] = (out["diff"] - half, out["diff"] + half)
        picks = np.random.default_rng(BOOTSTRAP_SEED).integers(0, n, size=(BOOTSTRAP_SAMPLES, n))
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = x[picks].mean(axis=1) / y[picks].mean(axis=1)
        ratios = ratios[np.isfinite(ratios)]
        if ratios.size:
            out["ratio_ci95"] = tuple(float(v) for v in np.percentile(ratios, [2.5, 97.5]))
    nonzero = d[np.abs(d) > PROGRESS_EPSILON * max(1.0, float(np.abs(y).max()))]
    out["p_wilcoxon"] = float(sp.wilcoxon(nonzero).pvalue) if nonzero.size else 1.0
    return out


def common_horizon(series_list: Iterable[dict[str, np.ndarray]]) -> float:
    """The latest τ at which every one of the episodes was still observed: the earliest end."""
    ends = [float(s["t"][-1]) for s in series_list]
    return min(ends) if ends else math.nan
