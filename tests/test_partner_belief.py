"""The belief of the person's search (services.explorer.partner_belief) on small hand-made maps."""

from __future__ import annotations

import numpy as np
import pytest

from common.world.maps import OccupancyGrid
from common.world.search_grid import SearchGrid
from services.explorer.params import EXPLORER
from services.explorer.partner_belief import PartnerBelief

RADIUS = 2.0  # m: a short sight makes the walk visible in the marks
RES = 0.1


def defaults(**changes) -> dict:
    return {**EXPLORER.defaults(), **changes}


def search_of(free: np.ndarray, name: str) -> SearchGrid:
    return SearchGrid(OccupancyGrid(free=free, resolution=RES, origin=(0.0, 0.0), name=name), cell=0.5)


def corridor(length: float = 40.0, width: float = 2.0) -> SearchGrid:
    return search_of(np.ones((round(width / RES), round(length / RES)), dtype=bool), f"corridor{length}")


def plus_junction() -> SearchGrid:
    """Four 2 m wide arms, 12 m each, around a junction at (13, 13)."""
    free = np.zeros((260, 260), dtype=bool)
    free[120:140, :] = True
    free[:, 120:140] = True
    return search_of(free, "plus")


def front(search: SearchGrid, q: np.ndarray, level: float = 0.5) -> float:
    """The furthest x along the corridor where the person probably searched."""
    return float(search.centers[q > level, 0].max())


def test_along_a_corridor_the_belief_advances_at_walking_speed():
    search = corridor()
    belief = PartnerBelief(search, defaults(), RADIUS)
    belief.seen((2.0, 1.0), (1.0, 0.0), 0.0)  # seen walking along the corridor at 1 m/s
    known = np.zeros(search.n_cells, dtype=bool)
    known[search.visible_from((2.0, 1.0), RADIUS)] = True
    fronts = []
    for t in (10.0, 20.0):
        while belief.last_advance < t - 1e-9:
            belief.advance(belief.last_advance + belief.period, known, None)
        fronts.append(front(search, belief.probability()))
    # Where the person is after t at ~1 m/s, plus what they see ahead; a walk along the corridor, not a sprint.
    assert fronts[0] == pytest.approx(2.0 + 10.0 + RADIUS, abs=2.5)
    assert fronts[1] == pytest.approx(2.0 + 20.0 + RADIUS, abs=3.0)
    assert 7.0 <= fronts[1] - fronts[0] <= 11.0
    assert belief.probability()[search.centers[:, 0] > 2.0 + 20.0 + RADIUS + 4.0].max() < 0.05
    # The confidence decays with time out of sight: a predicted sighting is worth exp(-a/tau) < 1.
    assert belief.probability().max() < 1.0


def test_a_dead_end_is_searched_then_left():
    search = corridor(30.0)
    belief = PartnerBelief(search, defaults(), RADIUS)
    belief.seen((12.0, 1.0), (-0.8, 0.0), 0.0)  # walking into the dead end at x = 0
    known = np.zeros(search.n_cells, dtype=bool)
    known[search.visible_from((12.0, 1.0), RADIUS)] = True
    x = search.centers[:, 0]
    t = 0.0
    while t < 60.0:
        t += belief.period
        belief.advance(t, known, None)
    q = belief.probability()
    assert q[x < 3.0].mean() > 0.6  # the dead end was searched
    where = search.centers[belief.cells, 0]
    assert np.median(where) > 14.0  # and left: the hypotheses went back for the unsearched side
    assert q[x > 28.0].mean() < q[x < 3.0].mean()


def test_seeing_the_person_overrides_the_prediction():
    search = corridor()
    belief = PartnerBelief(search, defaults(), RADIUS)
    belief.seen((20.0, 1.0), (1.0, 0.0), 0.0)
    known = np.zeros(search.n_cells, dtype=bool)
    t = 0.0
    while t < 10.0:
        t += belief.period
        belief.advance(t, known, None)
    x = search.centers[:, 0]
    ahead = (x > 26.0) & (x < 30.0)
    assert belief.probability()[ahead].mean() > 0.5  # the prediction: they went on
    belief.seen((14.0, 1.0), (-1.0, 0.0), 12.0)  # but they turned back
    assert np.all(belief.cells == search.cell_id(np.array([14.0, 1.0])))
    assert belief.counters["reacquired"] == 1
    assert belief.probability()[ahead].mean() < 0.2  # the hypotheses that walked on are gone
    assert belief.counters["bridged"] == 1  # none came back this far: the walk between the sightings instead
    assert belief.probability()[(x > 15.0) & (x < 19.0)].min() > 0.9


def test_not_seen_in_the_robots_view_moves_the_belief_away():
    search = corridor()
    belief = PartnerBelief(search, defaults(tom_noise=3.0, tom_w_heading=0.0), RADIUS)
    belief.seen((20.0, 1.0), (0.0, 0.0), 0.0)
    known = np.zeros(search.n_cells, dtype=bool)
    right = np.flatnonzero(search.centers[:, 0] > 20.0)
    t = 0.0
    while t < 10.0:
        t += belief.period
        belief.advance(t, known, right)  # the robot watches the right half and never sees them
    assert np.median(search.centers[belief.cells, 0]) < 20.0
    assert belief.counters["resamples"] >= 1


def test_an_im_going_to_pulls_the_prediction():
    search = plus_junction()
    x, y = search.centers[:, 0], search.centers[:, 1]
    north = (y > 20.0) & (np.abs(x - 13.0) < 1.0)
    others = [(y < 6.0) & (np.abs(x - 13.0) < 1.0), (x > 20.0) & (np.abs(y - 13.0) < 1.0),
              (x < 6.0) & (np.abs(y - 13.0) < 1.0)]
    results = {}
    for goal in (False, True):
        belief = PartnerBelief(search, defaults(), RADIUS)
        belief.seen((13.0, 13.0), (0.0, 0.0), 0.0)  # standing at the junction
        if goal:
            belief.set_goal(np.flatnonzero((y > 23.0) & (np.abs(x - 13.0) < 1.0)))
        known = np.zeros(search.n_cells, dtype=bool)
        t = 0.0
        while t < 15.0:
            t += belief.period
            belief.advance(t, known, None)
        results[goal] = belief.probability()
    with_goal = results[True]
    assert with_goal[north].mean() > 0.5
    assert all(with_goal[north].mean() > 2.0 * with_goal[arm].mean() for arm in others)
    assert with_goal[north].mean() > 1.5 * results[False][north].mean()
    assert with_goal.max() < 1.0  # a pull, not certainty


def test_a_sighting_off_the_grid_is_refused_and_changes_nothing():
    search = corridor()
    belief = PartnerBelief(search, defaults(), RADIUS)
    belief.seen((5.0, 1.0), (1.0, 0.0), 0.0)
    with pytest.raises(ValueError, match="not on an explorable cell"):
        belief.seen((500.0, 1.0), (1.0, 0.0), 1.0)
    assert np.all(belief.cells == search.cell_id(np.array([5.0, 1.0])))


def test_deterministic_with_a_seed():
    search = corridor()
    runs = []
    for _ in range(2):
        belief = PartnerBelief(search, defaults(), RADIUS)
        belief.seen((2.0, 1.0), (1.0, 0.0), 0.0)
        for step in range(1, 20):
            belief.advance(step * belief.period, np.zeros(search.n_cells, dtype=bool), None)
        runs.append(belief.probability().copy())
    np.testing.assert_array_equal(runs[0], runs[1])
