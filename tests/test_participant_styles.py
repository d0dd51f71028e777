"""The virtual participant's search styles and speeds (services.hmi.participant_styles) on the plaza world."""

from __future__ import annotations

import numpy as np
import pytest

from common.runtime import LocalRunner
from services.hmi.participant_styles import STYLES, draw_speed, resolve_style, sweep_target
from tests.test_participant import DT, KEYS, episode, participant, participant_world


@pytest.fixture(scope="module")
def world():
    return participant_world("plaza")


def walk(world, style: str, seconds: float = 60.0, **hmi):
    sim = episode(world, "person_only", "A")
    person = participant(world, level=1, participant_style=style, **hmi)
    track = []
    runner = LocalRunner([sim, person])
    runner.taps.append(lambda k, m, t: track.append((m.vx, m.vy)) if k == KEYS.human_cmd_vel else None)
    runner.run(until=seconds, dt=DT)
    return sim, person, np.array(track)


@pytest.mark.parametrize("style", STYLES)
def test_every_style_searches(world, style):
    sim, person, _ = walk(world, style)
    assert sim.progress - sim.progress_at_start > 0.1, f"{style}: {sim.progress:.3f}"
    assert sim.counters["person_contacts"] == 0


def test_styles_walk_differently(world):
    tracks = {style: walk(world, style, 20.0)[2] for style in ("greedy", "sweeper", "wanderer")}
    assert not np.allclose(tracks["greedy"], tracks["sweeper"])
    assert not np.allclose(tracks["greedy"], tracks["wanderer"])


def test_the_paper_speeds(world):
    rng = np.random.default_rng(0)
    speeds = np.array([draw_speed("paper", 1.0, rng) for _ in range(2000)])
    assert speeds.mean() == pytest.approx(0.83, abs=0.02) and speeds.max() <= 1.0 and speeds.min() >= 0.5
    assert draw_speed("constant", 0.7, rng) == 0.7
    _, person, track = walk(world, "greedy", 30.0, participant_speed_model="paper")
    assert np.hypot(*track.T).max() <= 1.0 + 1e-9 and person.behaviour.speed < 1.0


def test_styles_by_seed_and_bad_names():
    assert [resolve_style("by_seed", s) for s in range(4)] == list(STYLES)
    assert resolve_style("sweeper", 3) == "sweeper"
    with pytest.raises(ValueError, match="participant style 'lazy'"):
        resolve_style("lazy", 0)
    with pytest.raises(ValueError, match="speed model 'fast'"):
        draw_speed("fast", 1.0, np.random.default_rng(0))


def test_the_sweeper_clears_the_lowest_lane_first(world):
    _, search, _ = world
    choosable = np.ones(search.n_cells, dtype=bool)
    target = sweep_target(search, choosable, 5.0)
    y0 = search.grid.bounds[1]
    assert search.centers[target, 1] - y0 < 10.0
    assert search.centers[target, 0] == search.centers[search.centers[:, 1] - y0 < 10.0, 0].min()
    assert sweep_target(search, np.zeros(search.n_cells, dtype=bool), 5.0) == -1
