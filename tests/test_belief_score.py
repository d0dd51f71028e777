"""The experiment's Brier scores of the robot's belief of the person's search (experiments.belief_score)."""

from __future__ import annotations

import math

from experiments.episode import simulate_episode
from experiments.setups import EpisodeSpec

BEHAVIOUR = ("p_end", "expected_time", "robot_contribution", "person_contribution", "robot_idle", "duration")


def test_brier_scores_are_measured_and_never_fed_back():
    spec = EpisodeSpec("plaza", "collab_l1_tom", "A", 0, 40.0)
    rows = [simulate_episode(spec, None, [f"experiment.belief_period={p}"])[0] for p in (5.0, 0.5)]
    for row in rows:
        assert row["theory_of_mind"] is True and row["participant_style"] == "greedy"
        for name in ("brier", "brier_seen_only", "brier_isotropic"):
            assert 0.0 <= row[name] <= 1.0
        assert row["brier"] < row["brier_seen_only"]  # the prediction says something the sightings do not
    # Sampling ten times as often (and the isotropic shadow core fed every message) changes nothing the agents did.
    assert all(rows[0][k] == rows[1][k] for k in BEHAVIOUR)


def test_without_theory_of_mind_the_belief_is_the_seen_only_one():
    row = simulate_episode(EpisodeSpec("plaza", "collab_l1_no_tom", "B", 1, 30.0))[0]
    assert row["theory_of_mind"] is False and row["brier"] == row["brier_seen_only"]
    assert math.isnan(row["brier_isotropic"])
    alone = simulate_episode(EpisodeSpec("plaza", "robot_only", "B", 1, 10.0))[0]
    assert math.isnan(alone["brier"]) and alone["participant_style"] == ""
