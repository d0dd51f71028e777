"""The report's statistics: Kaplan–Meier restricted means (checked against lifelines and by hand), paired comparisons
(against scipy), and both on real plaza episodes and in `srs report`."""

from __future__ import annotations

import argparse
import math
import warnings

import numpy as np
import pytest
from scipy import stats as sp

from experiments import cli, stats
from experiments.episode import simulate_episode
from experiments.records import read_results, read_series
from experiments.setups import EpisodeSpec

lifelines = pytest.importorskip("lifelines")
from lifelines.exceptions import StatisticalWarning  # noqa: E402
from lifelines.utils import restricted_mean_survival_time  # noqa: E402

# A hand-made censored set: ties between events, between an event and a censoring, a censoring last.
TIMES = np.array([5.0, 6.0, 6.0, 2.0, 4.0, 4.0, 8.0, 10.0, 3.0, 7.5])
OBSERVED = np.array([1, 0, 1, 1, 1, 0, 1, 0, 1, 0], dtype=bool)
WEIGHTS = np.array([1.0, 2.0, 1.0, 0.5, 1.0, 1.0, 3.0, 1.0, 1.0, 0.25])


def lifelines_rmst(times, observed, tau, weights=None) -> float:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StatisticalWarning)  # non-integer weights: its variance caveat
        fitter = lifelines.KaplanMeierFitter().fit(times, observed, weights=weights)
    return float(restricted_mean_survival_time(fitter, t=tau))


def test_restricted_mean_by_hand():
    # S = 3/4 after t=1, 1/2 after t=2, censored at 3, 0 after t=4: 1 + 0.75 + 2 x 0.5 = 2.75 up to 5.
    assert stats.restricted_mean([1.0, 2.0, 3.0, 4.0], [1, 1, 0, 1], 5.0) == pytest.approx(2.75, abs=1e-12)
    assert stats.restricted_mean([1.0, 2.0, 3.0, 4.0], [1, 1, 0, 1], 1.5) == pytest.approx(1.375, abs=1e-12)
    # Without censoring the restricted mean is the mean of min(t, tau).
    t = np.array([0.5, 2.0, 7.0, 9.0])
    assert stats.restricted_mean(t, np.ones(4, bool), 8.0) == pytest.approx(np.mean(np.minimum(t, 8.0)))


@pytest.mark.parametrize("weights", [None, WEIGHTS])
def test_kaplan_meier_and_restricted_mean_match_lifelines(weights):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StatisticalWarning)
        fitter = lifelines.KaplanMeierFitter().fit(TIMES, OBSERVED, weights=weights)
    event_t, survival = stats.kaplan_meier(TIMES, OBSERVED, weights)
    theirs = fitter.survival_function_["KM_estimate"]
    assert np.allclose(survival, theirs.loc[event_t].to_numpy(), rtol=0, atol=1e-12)
    for tau in (1.0, 3.5, 6.0, 7.0, 9.99, 12.0):
        assert stats.restricted_mean(TIMES, OBSERVED, tau, weights) == pytest.approx(
            lifelines_rmst(TIMES, OBSERVED, tau, weights), abs=1e-9)


def synthetic_series(t, p) -> dict:
    return {"t": np.asarray(t, dtype=float), "progress": np.asarray(p, dtype=float)}


def test_an_episode_series_becomes_weighted_cells_and_episodes_pool_as_in_lifelines():
    s = synthetic_series([0.0, 0.1, 0.2, 0.3], [0.2, 0.4, 0.4, 0.6])
    times, observed, weights = stats.episode_cells(s)
    assert np.allclose(times, [0.05, 0.25, 0.3]) and observed.tolist() == [True, True, False]
    assert np.allclose(weights, [0.25, 0.25, 0.5])
    assert stats.episode_restricted_mean(s, 0.3) == pytest.approx(0.05 + 0.2 * 0.75 + 0.05 * 0.5)
    with pytest.raises(ValueError, match="after the episode's end"):
        stats.episode_restricted_mean(s, 0.4)
    # Episodes of different lengths (one reached coverage early, one timed out): Kaplan–Meier over the
    # pooled cells, each episode weighing 1, is what lifelines computes on the same weighted data.
    early = synthetic_series(np.arange(0, 3.05, 0.1), np.minimum(0.1 + 0.3 * np.arange(31) / 10, 0.995))
    late = synthetic_series(np.arange(0, 8.05, 0.1), 0.05 + 0.6 * (1 - np.exp(-np.arange(81) / 30)))
    pooled = [stats.episode_cells(x) for x in (early, late, late)]
    t, d, w = (np.concatenate(parts) for parts in zip(*pooled))
    for tau in (2.0, 8.0):
        result = stats.pooled_rmst([early, late, late], tau)
        assert result["rmst"] == pytest.approx(lifelines_rmst(t, d, tau, w), abs=1e-9)
        assert result["ci95"][0] <= result["rmst"] <= result["ci95"][1] and result["n"] == 3
    # Up to the earliest end it is the mean of the episodes' restricted means; after, it is not the censored mean.
    assert stats.pooled_rmst([early, late], 3.0)["rmst"] == pytest.approx(
        np.mean([stats.episode_restricted_mean(x, 3.0) for x in (early, late)]))
    censored_mean = np.mean([stats.episode_restricted_mean(early, 3.0), stats.episode_restricted_mean(late, 8.0)])
    assert stats.pooled_rmst([early, late])["rmst"] > censored_mean + 0.01


def test_paired_comparison_matches_scipy():
    a = {0: 610.0, 1: 640.5, 2: 598.2, 3: 700.1, 4: 655.0}
    b = {0: 702.1, 1: 698.0, 2: 690.7, 3: 705.3, 4: 640.0, 9: 1.0}  # seed 9 has no pair: left out
    c = stats.paired(a, b)
    x, y = np.array([a[k] for k in range(5)]), np.array([b[k] for k in range(5)])
    ci = sp.ttest_rel(x, y).confidence_interval()
    assert c["n"] == 5 and c["diff"] == pytest.approx(np.mean(x - y))
    assert c["diff_ci95"] == pytest.approx((ci.low, ci.high))
    assert c["p_wilcoxon"] == pytest.approx(sp.wilcoxon(x, y).pvalue)
    assert c["ratio"] == pytest.approx(x.mean() / y.mean()) and c["ratio_ci95"][0] < c["ratio"] < c["ratio_ci95"][1]
    same = stats.paired({0: 5.0, 1: 6.0}, {0: 5.0, 1: 6.0})  # bit-identical setups (L1 and L2 can be)
    assert same["p_wilcoxon"] == 1.0 and same["diff_ci95"] == (0.0, 0.0)
    one = stats.paired({0: 5.0}, {0: 6.0})
    assert one["n"] == 1 and all(math.isnan(v) for v in one["diff_ci95"] + one["ratio_ci95"])


def test_a_real_episode_restricted_mean_agrees_with_its_exact_cell_times():
    """The series-based estimate against the simulator's exact per-cell first-seen times (lifelines on those)."""
    spec = EpisodeSpec("plaza", "collab_l1", "A", 0, 15.0)
    row, series, _, truth = simulate_episode(spec)
    hidden = truth.first_seen_time[truth.first_seen_time > 0]
    seen = np.isfinite(hidden)
    exact = lifelines_rmst(np.where(seen, hidden, row["duration"]), seen, row["duration"])
    assert exact == pytest.approx(row["expected_time"], abs=1e-9)  # all censored at the end: the censored mean
    assert stats.episode_restricted_mean(series, row["duration"]) == pytest.approx(exact, abs=0.05)
    assert stats.episode_restricted_mean(series, 7.0) == pytest.approx(
        lifelines_rmst(np.where(seen, hidden, row["duration"]), seen, 7.0), abs=0.05)


def srs(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="srs")
    cli.register(parser.add_subparsers())
    args = parser.parse_args(list(argv))
    return args.func(args)


def test_the_report_shows_restricted_means_and_paired_claims_with_cis(tmp_path):
    out = tmp_path / "results"
    assert srs("experiment", "--world", "plaza", "--setups", "robot_only,person_only,collab_l1,frontier,nbv",
               "--origins", "A", "--episodes", "2", "--timeout", "12", "--out", str(out), "--jobs", "2") == 0
    assert srs("report", str(out)) == 0
    report = (out / "report.md").read_text()
    claims = [line for line in report.splitlines() if line.startswith(("| collab_l1 <", "| robot_only vs"))]
    assert len(claims) == 3, report
    assert claims[0].startswith("| collab_l1 < best individual (")
    assert claims[1].startswith("| robot_only vs nearest frontier (frontier) | A | 2 | 12 |") and "≤ 0.85" in claims[1]
    assert claims[2].startswith("| robot_only vs greedy next-best-view (nbv) | A | 2 | 12 |") and "≤ 0.95" in claims[2]
    rows = {(r["setup"], r["seed"]): r for r in read_results(out)}
    ratio = (np.mean([rows["robot_only", s]["expected_time"] for s in (0, 1)])
             / np.mean([rows["frontier", s]["expected_time"] for s in (0, 1)]))
    cells = claims[1].split(" | ")
    assert float(cells[7].split()[0]) == pytest.approx(ratio, abs=0.002)  # all timed out at τ: the censored means
    assert cells[8] == "≤ 0.85" and cells[10].rstrip(" |") in ("NOT met", "met (95 % CI of the ratio ≤ 0.85)",
                                                               "not shown: the 95 % CI of the ratio reaches above 0.85")
    assert float(cells[9]) == pytest.approx(stats.paired(
        {s: stats.episode_restricted_mean(read_series(out / "episodes" / f"robot_only__A__s{s}.csv"), 12.0) for s in (0, 1)},
        {s: stats.episode_restricted_mean(read_series(out / "episodes" / f"frontier__A__s{s}.csv"), 12.0) for s in (0, 1)},
    )["p_wilcoxon"], rel=1e-3)
    survival = [line for line in report.splitlines() if line.startswith("| robot_only | A | 2 | 2 |")]
    assert len(survival) == 1
    censored_mean, rmst = survival[0].split(" | ")[4:6]
    assert float(rmst.split()[0]) == pytest.approx(float(censored_mean), abs=0.1) and "[" in rmst
