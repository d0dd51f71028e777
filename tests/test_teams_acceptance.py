"""Issue 19's acceptance in process, on plaza: two robots search faster than one, and a team that loses a robot finishes.

Lockstep episodes (deterministic) end at 90 % coverage (``sim.coverage_target=0.9``), so the time
measured is the team's time to 90 %. The campus protocol (origins A/B/C, 3 seeds) is an
`srs experiment` run, quoted in docs/experiments.md.
"""

from __future__ import annotations

import pytest

from experiments.episode import simulate_episode
from experiments.setups import EpisodeSpec

TO_90 = ["sim.coverage_target=0.9"]
ORIGINS = ("A", "B", "C")


@pytest.fixture(scope="module")
def times() -> dict:
    out = {}
    for setup in ("robot_only", "robots2"):
        for origin in ORIGINS:
            row, _, extras, _ = simulate_episode(EpisodeSpec("plaza", setup, origin, 0, 400.0), None, TO_90)
            assert row["end"] == "coverage", (setup, origin, row["p_end"])
            out[setup, origin] = (row, extras)
    return out


def test_two_robots_reach_90_percent_in_at_most_0_6_of_the_time_of_one(times):
    one = {o: times["robot_only", o][0]["time_to_90"] for o in ORIGINS}
    two = {o: times["robots2", o][0]["time_to_90"] for o in ORIGINS}
    assert sum(two.values()) <= 0.6 * sum(one.values()), (one, two)
    assert all(two[o] <= 0.7 * one[o] for o in ORIGINS), (one, two)
    for origin in ORIGINS:
        row, extras = times["robots2", origin]
        shares = dict(part.split("=") for part in row["agent_contributions"].split(";"))
        assert set(shares) == {"r1", "r2"} and all(float(v) > 0.3 for v in shares.values())  # both searched
        assert row["robots"] == 2 and row["collisions"] == 0
        stats = extras["stats"]
        assert stats["explorer"]["team_cells"] > 0 and stats["explorer:r2"]["team_cells"] > 0


def test_with_one_robot_killed_the_other_keeps_searching_and_the_team_finishes(times):
    spec = EpisodeSpec("plaza", "robots2", "A", 0, 400.0)
    row, _, extras, truth = simulate_episode(spec, None, TO_90, drop_robot=("r2", 30.0))
    assert extras["dropped"] == pytest.approx(30.0, abs=0.05)
    assert row["end"] == "coverage" and row["p_end"] >= 0.9
    team, alone = times["robots2", "A"][0]["time_to_90"], times["robot_only", "A"][0]["time_to_90"]
    assert team < row["time_to_90"] <= alone * 1.05  # slower than the whole team, no slower than one robot
    # Robot 2 saw nothing after it went; robot 1's explorer kept its observations and took over.
    r2_cells = truth.first_seen_agents & 2
    assert truth.first_seen_time[r2_cells != 0].max() <= 30.0
    assert extras["stats"]["explorer"]["team_cells"] > 0 and "explorer:r2" in extras["stats"]
