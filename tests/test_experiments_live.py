"""`srs experiment --live`: one short plaza episode through the real services over Zenoh (launched processes)."""

from __future__ import annotations

import csv

import pytest

from experiments.records import read_series
from tests.test_experiments import srs

pytestmark = pytest.mark.slow


def test_live_episode_is_recorded_from_the_bus(tmp_path):
    out = tmp_path / "live"
    assert srs("experiment", "--live", "--world", "plaza", "--setups", "collab_l3", "--origins", "A",
               "--episodes", "1", "--timeout", "12", "--out", str(out), "--log-level", "WARNING",
               "--set", "experiment.live_speed=4.0") == 0
    with open(out / "results.csv", newline="") as f:
        (row,) = list(csv.DictReader(f))
    assert row["live"] == "1" and row["end"] == "timeout"
    assert float(row["duration"]) == pytest.approx(12.0, abs=0.2)
    assert float(row["p0"]) < float(row["p_end"])
    assert float(row["robot_contribution"]) > 0 and float(row["person_contribution"]) > 0
    assert 0 < float(row["expected_time"]) <= 12.0
    series = read_series(out / "episodes" / "collab_l3__A__s0.csv")
    assert len(series["t"]) >= 80  # ~10 Hz from the Truth stream
    assert series["progress"][-1] == pytest.approx(float(row["p_end"]))


def test_a_baseline_runs_live_as_its_own_service(tmp_path):
    out = tmp_path / "live"
    assert srs("experiment", "--live", "--world", "plaza", "--setups", "frontier", "--origins", "A", "--episodes", "1",
               "--timeout", "12", "--out", str(out), "--log-level", "WARNING", "--set", "experiment.live_speed=4.0") == 0
    with open(out / "results.csv", newline="") as f:
        (row,) = list(csv.DictReader(f))
    assert row["live"] == "1" and row["setup"] == "frontier"
    assert float(row["p0"]) < float(row["p_end"]) and float(row["robot_contribution"]) > 0
    assert float(row["robot_speed"]) > 0.1 and float(row["collisions"]) == 0
