"""Issue 15's restructuring changes no behaviour: three plaza episodes match the recorded reference."""

from __future__ import annotations

import json

import pytest

from tests.behaviour_reference import EPISODES, REFERENCE, run_reference_episode


@pytest.fixture(scope="module")
def reference() -> dict:
    return json.loads(REFERENCE.read_text())


@pytest.mark.parametrize("setup,origin,seed,overrides", EPISODES, ids=[f"{s}-{o}" for s, o, _, _ in EPISODES])
def test_episode_matches_the_reference(reference, setup, origin, seed, overrides):
    expected = next(e for e in reference["episodes"] if (e["setup"], e["origin"], e["seed"]) == (setup, origin, seed))
    got = run_reference_episode(setup, origin, seed, overrides)
    assert got["row"] == expected["row"], f"result row differs from the reference of {reference['commit']}"
    assert len(got["first_seen_time"]) == len(expected["first_seen_time"])
    differing = [i for i, (a, b) in enumerate(zip(got["first_seen_time"], expected["first_seen_time"])) if a != b]
    assert not differing, f"{len(differing)} cells first seen at other times, e.g. cell {differing[0]}"
    assert got["first_seen_by"] == expected["first_seen_by"]


def test_the_reference_names_its_commit(reference):
    assert len(reference["commit"]) == 40 and reference["seconds"] == 120.0
    assert [(e["setup"], e["origin"], e["seed"]) for e in reference["episodes"]] == [(s, o, seed) for s, o, seed, _ in EPISODES]
    # The episodes did something: the reference is not an empty run.
    assert all(e["row"]["p_end"] > e["row"]["p0"] for e in reference["episodes"])
