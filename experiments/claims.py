"""The claims `srs report` checks, each a paired comparison on the same seeds with a CI and a test of difference.

* the paper's: at origins A and C, each collaborative level beats the best individual setup;
* the search reward's effectiveness: SRS robot-only E[T] ≤ 0.85 × nearest frontier and ≤ 0.95 ×
  greedy next-best-view (at every origin with both).

Episodes of the two setups are paired by seed. Each gives its E[min(T, τ)] over its hidden cells,
with τ the latest time at which every episode of the setups compared was still running
(`stats.common_horizon`): nothing after an episode's end is assumed, so a timed-out (censored)
episode is compared with the others on what was observed; the share of cells still unseen at τ
says how much the horizon cuts off. Then (`stats.paired`) the mean difference with its Student t
95 % CI, the ratio of means with a bootstrap 95 % CI, and the two-sided Wilcoxon signed-rank p::

    lines = claims_section(rows, series)     # Markdown table + a verdict per claim
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from experiments import stats

INDIVIDUAL = ("robot_only", "person_only")
COLLABORATIVE = ("collab_l1", "collab_l2", "collab_l3")
TARGET_ORIGINS = ("A", "C")
EFFECTIVENESS = (("frontier", 0.85, "nearest frontier"), ("nbv", 0.95, "greedy next-best-view"))
# Issue 18, at every origin: instructions must not slow the pair down (L3 ≤ L1), proposals must speed it up (≤ 0.9 × L1).
AGAINST_L1 = (("collab_l3", 1.0), ("collab_l3_director", 1.0), ("collab_l3_proposals", 0.9),
              ("collab_l3_proposals_choosy", 0.9))


@dataclass(frozen=True)
class Claim:
    origin: str
    a: str
    b: str
    target: float | None  # the ratio a/b must not exceed it; None: a must be below b
    tau: float
    unseen_a: float  # mean share of hidden cells still unseen at tau
    unseen_b: float
    comparison: dict


def _episodes(rows: list[dict], series: dict, setup: str, origin: str) -> dict[int, dict]:
    return {int(r["seed"]): series[r["episode"]] for r in rows
            if r["setup"] == setup and r["origin"] == origin and r["episode"] in series}


def _unseen_at(s: dict, tau: float) -> float:
    p = s["progress"]
    k = max(int(np.searchsorted(s["t"], tau, side="right")) - 1, 0)
    return float((1.0 - p[k]) / (1.0 - p[0])) if p[0] < 1.0 else 0.0


def compare(rows: list[dict], series: dict, origin: str, a: str, b: str, target: float | None,
            tau: float | None = None) -> Claim | None:
    """a against b at the origin on the seeds both have, at τ (default: their common horizon); None without pairs."""
    ea, eb = _episodes(rows, series, a, origin), _episodes(rows, series, b, origin)
    seeds = sorted(set(ea) & set(eb))
    if not seeds:
        return None
    tau = stats.common_horizon([*(ea[k] for k in seeds), *(eb[k] for k in seeds)]) if tau is None else tau
    va = {k: stats.episode_restricted_mean(ea[k], tau) for k in seeds}
    vb = {k: stats.episode_restricted_mean(eb[k], tau) for k in seeds}
    return Claim(origin, a, b, target, tau, float(np.mean([_unseen_at(ea[k], tau) for k in seeds])),
                 float(np.mean([_unseen_at(eb[k], tau) for k in seeds])), stats.paired(va, vb))


def claims(rows: list[dict], series: dict) -> list[Claim]:
    """Every claim these results can speak to."""
    out = []
    for origin in TARGET_ORIGINS:
        for setup in COLLABORATIVE:
            teams = [_episodes(rows, series, s, origin) for s in (setup, *INDIVIDUAL)]
            if not all(teams):
                continue
            tau = stats.common_horizon([s for team in teams for s in team.values()])
            # The best individual setup at this horizon (chosen on its mean, then compared pair by pair).
            best = min(INDIVIDUAL, key=lambda s: np.mean([stats.episode_restricted_mean(x, tau)
                                                          for x in _episodes(rows, series, s, origin).values()]))
            claim = compare(rows, series, origin, setup, best, None, tau)
            if claim is not None:
                out.append(claim)
    for origin in sorted({r["origin"] for r in rows}):
        for baseline, target, _ in EFFECTIVENESS:
            claim = compare(rows, series, origin, "robot_only", baseline, target)
            if claim is not None:
                out.append(claim)
        for setup, target in AGAINST_L1:
            claim = compare(rows, series, origin, setup, "collab_l1", target)
            if claim is not None:
                out.append(claim)
    return out


def verdict(claim: Claim) -> str:
    c = claim.comparison
    point_only = " (point estimate only: one pair)" if c["n"] < 2 else ""
    if claim.target is None:
        if not c["diff"] < 0:
            return "NOT met"
        if c["n"] >= 2 and c["diff_ci95"][1] < 0:
            return "met (95 % CI of the difference below 0)"
        return "not shown: lower on average, the 95 % CI includes 0" if c["n"] >= 2 else f"met{point_only}"
    if not c["ratio"] <= claim.target:
        return "NOT met"
    if c["n"] >= 2 and c["ratio_ci95"][1] <= claim.target:
        return f"met (95 % CI of the ratio ≤ {claim.target})"
    return f"not shown: the 95 % CI of the ratio reaches above {claim.target}" if c["n"] >= 2 else f"met{point_only}"


def _ci(pair: tuple[float, float], digits: int) -> str:
    return "" if not all(math.isfinite(v) for v in pair) else f" [{pair[0]:.{digits}f}, {pair[1]:.{digits}f}]"


def claims_section(rows: list[dict], series: dict) -> list[str]:
    """The report's claims table and its reading; [] when the results hold no comparable setups."""
    found = claims(rows, series)
    if not found:
        return []
    lines = ["Each claim pairs the two setups' episodes by seed and compares E[min(T, τ)], τ the latest time every "
             "episode compared was still running (a timed-out episode is not extrapolated; 'unseen at τ' is the share "
             "of hidden cells not yet seen then). Difference: mean with Student t 95 % CI; ratio of means: bootstrap "
             "95 % CI; p: two-sided Wilcoxon signed-rank (docs/experiments.md).", "",
             "| claim | origin | pairs | τ (s) | A (s) [unseen at τ] | B (s) [unseen at τ] | A − B (s) [95 % CI] "
             "| A / B [95 % CI] | target | Wilcoxon p | verdict |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for claim in found:
        c = claim.comparison
        names = {b: n for b, _, n in EFFECTIVENESS}
        what = (f"{claim.a} < best individual ({claim.b})" if claim.target is None
                else f"{claim.a} vs {names[claim.b]} ({claim.b})" if claim.b in names else f"{claim.a} vs {claim.b}")
        lines.append(
            f"| {what} | {claim.origin} | {c['n']} | {claim.tau:.0f} | {c['mean_a']:.1f} [{100 * claim.unseen_a:.0f} %] "
            f"| {c['mean_b']:.1f} [{100 * claim.unseen_b:.0f} %] | {c['diff']:.1f}{_ci(c['diff_ci95'], 1)} "
            f"| {c['ratio']:.3f}{_ci(c['ratio_ci95'], 3)} | {'< 1' if claim.target is None else f'≤ {claim.target}'} "
            f"| {c['p_wilcoxon']:.3g} | {verdict(claim)} |")
    return lines
