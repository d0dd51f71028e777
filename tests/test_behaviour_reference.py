"""Refactorings and speed-ups change no behaviour: the plaza and campus episodes match their recorded references."""

from __future__ import annotations

import pytest

from tests.behaviour_reference import NEWER_FIELDS, REFERENCES, run_reference_episode

CASES = [(ref.world, *episode) for ref in REFERENCES.values() for episode in ref.episodes]


@pytest.fixture(scope="module")
def recorded() -> dict:
    return {world: ref.load() for world, ref in REFERENCES.items()}


@pytest.mark.parametrize("world,setup,origin,seed,overrides", CASES, ids=[f"{w}-{s}-{o}" for w, s, o, _, _ in CASES])
def test_episode_matches_the_reference(recorded, world, setup, origin, seed, overrides):
    reference = recorded[world]
    expected = next(e for e in reference["episodes"] if (e["setup"], e["origin"], e["seed"]) == (setup, origin, seed))
    got = run_reference_episode(world, REFERENCES[world].seconds, setup, origin, seed, overrides)
    row = {k: v for k, v in got["row"].items() if k in expected["row"] or k not in NEWER_FIELDS}
    assert row == expected["row"], f"result row differs from the reference of {reference['commit']}"
    assert len(got["first_seen_time"]) == len(expected["first_seen_time"])
    differing = [i for i, (a, b) in enumerate(zip(got["first_seen_time"], expected["first_seen_time"])) if a != b]
    assert not differing, f"{len(differing)} cells first seen at other times, e.g. cell {differing[0]}"
    assert got["first_seen_by"] == expected["first_seen_by"]


@pytest.mark.parametrize("world", sorted(REFERENCES))
def test_the_reference_names_its_commit(recorded, world):
    reference, declared = recorded[world], REFERENCES[world]
    assert len(reference["commit"]) == 40 and reference["world"] == world and reference["seconds"] == declared.seconds
    assert [(e["setup"], e["origin"], e["seed"], e["overrides"]) for e in reference["episodes"]] == \
        [(s, o, seed, list(ov)) for s, o, seed, ov in declared.episodes]
    # The episodes did something: the reference is not an empty run.
    assert all(e["row"]["p_end"] > e["row"]["p0"] for e in reference["episodes"])
