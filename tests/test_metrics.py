"""Experiment metrics against hand-computed series (experiments.metrics; definitions in docs/experiments.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from experiments import metrics


def test_expected_time_of_a_linear_progress_curve_is_half_the_clearing_time():
    # p rises linearly from p0 = 0.2 to 1 over T = 100 s: ∫(1 - p) dt / (1 - p0) = T / 2.
    t = np.linspace(0.0, 100.0, 1001)
    p = 0.2 + 0.8 * t / 100.0
    assert metrics.expected_time(t, p) == pytest.approx(50.0, rel=1e-9)
    # Stopping at 60 s (p = 0.68): ∫₀⁶⁰ 0.8 (1 - t/100) dt / 0.8 = 60 - 18 = 42.
    stop = t <= 60.0
    assert metrics.expected_time(t[stop], p[stop]) == pytest.approx(42.0, rel=1e-9)


def test_exact_expected_time_from_first_seen_times():
    # 10 cells: 2 seen at t = 0, 8 first seen at 10, 20, ..., 80 s: E[T] = mean(10..80) = 45.
    first = np.array([0.0, 0.0, 10, 20, 30, 40, 50, 60, 70, 80])
    assert metrics.expected_time_exact(first, horizon=100.0) == pytest.approx(45.0)
    # Two cells never seen, censored at the horizon 90 s: mean(10..60, 90, 90) = (210 + 180) / 8.
    first[-2:] = np.inf
    assert metrics.expected_time_exact(first, horizon=90.0) == pytest.approx(390.0 / 8)
    assert metrics.expected_time_exact(np.zeros(5), horizon=10.0) == 0.0


def test_exact_and_sampled_expected_time_agree_on_a_fine_step_curve():
    rng = np.random.default_rng(0)
    first = np.concatenate([np.zeros(50), rng.uniform(0.0, 200.0, 950)])
    t = np.arange(0.0, 200.01, 0.01)
    p = metrics.progress_at(first, t)
    assert p[0] == pytest.approx(0.05)
    assert p[-1] == pytest.approx(1.0)
    assert metrics.expected_time(t, p) == pytest.approx(metrics.expected_time_exact(first, 200.0), abs=0.02)


def test_progress_counts_cells_first_seen_at_or_before_t_and_masks_contributions():
    first = np.array([0.0, 1.0, 2.0, np.inf])
    assert metrics.progress_at(first, [0.0, 0.5, 1.0, 5.0]).tolist() == [0.25, 0.25, 0.5, 0.75]
    robot = np.array([True, False, True, False])
    assert metrics.progress_at(first, [0.0, 1.0, 2.0], robot).tolist() == [0.25, 0.25, 0.5]


def test_time_to_level():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    p = np.array([0.1, 0.4, 0.6, 0.95])
    assert metrics.time_to(t, p, 0.5) == 2.0
    assert metrics.time_to(t, p, 0.9) == 3.0
    assert math.isnan(metrics.time_to(t, p, 0.99))


def test_physical_limit():
    # 1000 m² hidden of 1100, r = 5 m, robot 0.7 + person 1.0 m/s: 1000 / (4 * 5 * 1.7).
    assert metrics.physical_limit(1100.0, 100.0, 5.0, [0.7, 1.0]) == pytest.approx(1000.0 / 34.0)
    assert metrics.physical_limit(100.0, 100.0, 5.0, [1.0]) == 0.0
    assert metrics.physical_limit(100.0, 0.0, 5.0, []) == math.inf
    # One radius per agent: robot r = 5 m at 0.7 m/s, person r = 3 m at 1 m/s -> 4 * (3.5 + 3) = 26.
    assert metrics.physical_limit(1100.0, 100.0, [5.0, 3.0], [0.7, 1.0]) == pytest.approx(1000.0 / 26.0)


def test_activity_means_new_area_within_the_window():
    t = np.arange(0.0, 10.0, 1.0)
    c = np.array([0, 1, 1, 1, 1, 2, 2, 2, 2, 2], dtype=float)
    # window 2 s: active at t where c(t) > c(t - 2) (before the start: c(0)).
    assert metrics.activity(t, c, 2.0).tolist() == [False, True, True, False, False, True, True, False, False, False]
    assert metrics.activity(t, c, 0.5).tolist() == [False, True, False, False, False, True, False, False, False, False]


def test_fluency_of_constructed_activity_flags():
    robot = np.array([1, 1, 1, 1, 0, 0, 1, 1, 0, 0], dtype=bool)
    person = np.array([1, 1, 0, 0, 0, 1, 1, 1, 1, 0], dtype=bool)
    f = metrics.fluency(robot, person)
    assert f["robot_idle"] == pytest.approx(40.0)
    assert f["person_idle"] == pytest.approx(40.0)
    assert f["concurrent"] == pytest.approx(40.0)  # samples 0, 1, 6, 7
    assert f["functional_delay"] == pytest.approx(20.0)  # samples 4, 9
    alone = metrics.fluency(robot, None)
    assert alone["robot_idle"] == pytest.approx(40.0) and alone["functional_delay"] == pytest.approx(40.0)
    assert math.isnan(alone["person_idle"]) and math.isnan(alone["concurrent"])


def test_speeds_and_path_length():
    t = np.arange(0.0, 5.0, 1.0)
    xy = np.array([[0, 0], [1, 0], [2, 0], [2, 0], [2, 0]], dtype=float)
    assert metrics.path_length(xy) == pytest.approx(2.0)
    mean, moving = metrics.speeds(t, xy, 0.05)
    assert mean == pytest.approx(0.5)
    assert moving == pytest.approx(1.0)


def test_summary_mean_std_and_student_ci():
    s = metrics.summary([1.0, 2.0, 3.0, math.nan])
    assert s["n"] == 3 and s["mean"] == pytest.approx(2.0) and s["std"] == pytest.approx(1.0)
    assert s["ci95"] == pytest.approx(4.302652729911275 / math.sqrt(3))
    assert metrics.summary([])["n"] == 0
