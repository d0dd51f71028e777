"""The search reward (DESIGN.md §2.4, eqs. 1a-1d): the sparse and incremental forms against plain loops and hand values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.world.maps import OccupancyGrid, load_map
from common.world.search_grid import SearchGrid
from services.explorer.reward import REWARD_MAX, SearchReward, quantise, search_fields, uniform_belief
from tests.shared_data import shared_path

W_O, W_I = 0.8, 0.2


def loop_fields(obs, belief, w_o=W_O, w_i=W_I):
    """Eqs. (1a)-(1d) cell by cell, straight from the text, as the reference."""
    n = obs.shape[0]
    rows = [obs.indices[obs.indptr[p]:obs.indptr[p + 1]].tolist() for p in range(n)]
    b = [float(v) for v in belief]
    observability = []
    for row in rows:
        total = 0.0
        for q in row:
            total += b[q]
        observability.append(total)
    isolation = []
    for p, row in enumerate(rows):
        around = 0.0
        for q in row:
            around += observability[q]
        isolation.append(len(row) / around * observability[p] if around > 0 else 0.0)
    max_o, max_i = max(observability), max(isolation)
    if max_o == 0:
        return observability, isolation, [0.0] * n, [0.0] * n
    score = [observability[p] / max_o * w_o + isolation[p] / max_i * w_i for p in range(n)]
    max_s = max(score)
    reward = [math.log(s / max_s + 1) for s in score]
    return observability, isolation, score, reward


def partial_exploration(search: SearchGrid, radius: float, seed: int) -> np.ndarray:
    """Explored cells as agents would leave them: a few observed discs plus scattered single cells."""
    rng = np.random.default_rng(seed)
    explored = np.zeros(search.n_cells, dtype=bool)
    for cell in rng.choice(search.n_cells, size=4, replace=False):
        explored[search.visible_from(search.centers[cell], radius)] = True
    explored[rng.choice(search.n_cells, size=max(1, search.n_cells // 20), replace=False)] = True
    return explored


MAPS = [
    pytest.param("plaza", 0.5, 5.0, id="plaza"),
    pytest.param("campus", 1.0, 5.0, id="campus-1m"),  # 1 m cells keep the Python loops to a second
    pytest.param("shared:maps/tb3_world/map.yaml", 0.25, 2.0, id="tb3_world"),
]


@pytest.mark.parametrize("spec, cell, radius", MAPS)
def test_sparse_and_incremental_match_plain_loops(spec, cell, radius):
    grid = load_map(shared_path(spec.split(":", 1)[1]) if spec.startswith("shared:") else spec)
    search = SearchGrid(grid, cell=cell)
    obs = search.obs(radius)
    explored = partial_exploration(search, radius, seed=7)
    assert 0.05 < explored.mean() < 0.95
    reference = loop_fields(obs, uniform_belief(~explored))

    sparse_fields = search_fields(obs, uniform_belief(~explored), W_O, W_I)
    # The incremental form reaches the same belief through many small changes, some of them undone
    # (a claim placed and released).
    incremental = SearchReward(obs, W_O, W_I)
    incremental.set_to_search(np.ones(search.n_cells, dtype=bool))
    for chunk in np.array_split(np.flatnonzero(explored), 40):
        step = incremental.to_search.copy()
        step[chunk] = False
        incremental.set_to_search(step)
        claim = np.flatnonzero(step)[:5]
        step[claim] = False
        incremental.set_to_search(step)
        step[claim] = True
        incremental.set_to_search(step)
    np.testing.assert_array_equal(incremental.to_search, ~explored)
    assert incremental.incremental_updates > 10
    for fields in (sparse_fields, incremental.fields()):
        for got, expected in zip((fields.observability, fields.isolation, fields.score, fields.reward), reference):
            np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)


def test_incremental_update_undoes_exactly():
    search = SearchGrid(load_map("plaza"), cell=0.5)
    reward = SearchReward(search.obs(5.0))
    everything = np.ones(search.n_cells, dtype=bool)
    reward.set_to_search(everything)
    counts = reward.seen_count.copy(), reward.neighbourhood_count.copy()
    step = everything.copy()
    step[search.visible_from(search.centers[300], 5.0)] = False
    reward.set_to_search(step)
    assert not np.array_equal(reward.seen_count, counts[0])
    reward.set_to_search(everything)  # a claim released: the cells come back
    np.testing.assert_array_equal(reward.seen_count, counts[0])
    np.testing.assert_array_equal(reward.neighbourhood_count, counts[1])
    # A change too big for the incremental path (half the map) takes the full products, with the same result.
    half = everything.copy()
    half[: search.n_cells // 2] = False
    full_before = reward.full_updates
    reward.set_to_search(half)
    assert reward.full_updates == full_before + 1
    fresh = search_fields(search.obs(5.0), uniform_belief(half))
    np.testing.assert_allclose(reward.fields().reward, fresh.reward, rtol=0, atol=1e-12)


def tiny_corridor() -> SearchGrid:
    """Three 1 m cells in a row, centres (0.5, 0.5), (1.5, 0.5), (2.5, 0.5): with r = 1 m neighbours see each other."""
    grid = OccupancyGrid(free=np.ones((2, 6), dtype=bool), resolution=0.5, origin=(0.0, 0.0), name="tiny")
    return SearchGrid(grid, cell=1.0)


def test_hand_computed_values_on_a_tiny_map():
    search = tiny_corridor()
    assert search.n_cells == 3
    obs = search.obs(1.0)
    assert obs.toarray().astype(int).tolist() == [[1, 1, 0], [1, 1, 1], [0, 1, 1]]
    fields = search_fields(obs, uniform_belief(np.array([False, True, True])))  # cell 0 explored, B = 1/2
    # O = (0 + 1/2, 0 + 1/2 + 1/2, 1/2 + 1/2); A·O = (1.5, 2.5, 2); I = |obs|·O / A·O.
    np.testing.assert_allclose(fields.observability, [0.5, 1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(fields.isolation, [2 * 0.5 / 1.5, 3 * 1.0 / 2.5, 2 * 1.0 / 2.0], atol=1e-12)
    score = [0.5 * 0.8 + (2 / 3) / 1.2 * 0.2, 1.0, 0.8 + 1 / 1.2 * 0.2]
    np.testing.assert_allclose(fields.score, score, atol=1e-12)
    np.testing.assert_allclose(fields.reward, [math.log(s + 1) for s in score], atol=1e-12)


def test_isolated_pocket_has_isolation_at_least_one():
    search = SearchGrid(load_map("plaza"), cell=0.5)
    radius = 5.0
    explored = np.ones(search.n_cells, dtype=bool)
    pocket = 40
    far = np.linalg.norm(search.centers - search.centers[pocket], axis=1) > 2 * radius + 1.0
    other = int(np.flatnonzero(far)[len(np.flatnonzero(far)) // 2])
    explored[[pocket, other]] = False
    # A small open patch elsewhere, so the pocket is not the only thing left to search.
    explored[np.linalg.norm(search.centers - search.centers[other], axis=1) <= 2.0] = False
    fields = search_fields(search.obs(radius), uniform_belief(~explored))
    # Nothing else to search within 2r: every q in obs(p) sees only p, so I(p) = |obs(p)|·B / (|obs(p)|·B) = 1.
    assert fields.isolation[pocket] >= 1.0 - 1e-12
    assert fields.isolation[pocket] == pytest.approx(1.0, abs=1e-12)
    assert fields.observability[pocket] == pytest.approx(fields.observability[fields.observability > 0].min())


def test_reward_range_and_all_explored():
    search = SearchGrid(load_map("plaza"), cell=0.5)
    obs = search.obs(5.0)
    for explored in (np.zeros(search.n_cells, dtype=bool), partial_exploration(search, 5.0, seed=3)):
        fields = search_fields(obs, uniform_belief(~explored))
        assert fields.reward.min() >= 0.0
        assert fields.reward.max() <= REWARD_MAX + 1e-12
        assert fields.reward.max() == pytest.approx(math.log(2.0), abs=1e-12)
    done = search_fields(obs, uniform_belief(np.zeros(search.n_cells, dtype=bool)))
    for field in (done.observability, done.isolation, done.score, done.reward):
        assert not field.any()
    reward = SearchReward(obs)
    reward.set_to_search(np.ones(search.n_cells, dtype=bool))
    reward.set_to_search(np.zeros(search.n_cells, dtype=bool))
    assert not reward.fields().reward.any()


def test_belief_must_fit_the_graph():
    search = tiny_corridor()
    with pytest.raises(ValueError, match="belief has shape"):
        search_fields(search.obs(1.0), np.ones(5))
    with pytest.raises(ValueError, match="to_search has shape"):
        SearchReward(search.obs(1.0)).set_to_search(np.ones(2, dtype=bool))


def test_probabilistic_belief_incremental_matches_plain_loops():
    """Eqs. (1a)-(1d) with B ∝ (1 − q_r)(1 − q_h): the integer incremental form against the loops on u_q/Σu_q."""
    search = SearchGrid(load_map("plaza"), cell=0.5)
    obs = search.obs(5.0)
    rng = np.random.default_rng(11)
    explored = partial_exploration(search, 5.0, seed=5)
    reward = SearchReward(obs, W_O, W_I)
    reward.set_to_search(~explored)
    person = np.zeros(search.n_cells)
    for _ in range(30):  # the person's probability grows in patches, now and then corrected down
        cells = search.visible_from(search.centers[rng.integers(search.n_cells)], 3.0)
        person[cells] = np.clip(person[cells] + rng.uniform(-0.3, 0.6), 0.0, 1.0)
        weights = quantise((1.0 - explored) * (1.0 - person))
        reward.set_weights(weights)
    assert reward.incremental_updates > 10
    reference = loop_fields(obs, weights / weights.sum())
    fields = reward.fields()
    for got, expected in zip((fields.observability, fields.isolation, fields.score, fields.reward), reference):
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)
    fresh = SearchReward(obs, W_O, W_I)
    fresh.set_weights(weights)
    np.testing.assert_array_equal(fresh.seen_count, reward.seen_count)
    np.testing.assert_array_equal(fresh.neighbourhood_count, reward.neighbourhood_count)


def test_binary_weights_are_the_papers_belief():
    search = tiny_corridor()
    reward = SearchReward(search.obs(1.0))
    reward.set_weights(quantise(np.array([0.0, 1.0, 1.0])))
    expected = search_fields(search.obs(1.0), uniform_belief(np.array([False, True, True])))
    np.testing.assert_allclose(reward.fields().reward, expected.reward, rtol=0, atol=1e-12)
    # A half-searched cell weighs half: O(0) = B(1) = 0.5/1.5.
    reward.set_weights(quantise(np.array([0.0, 0.5, 1.0])))
    assert reward.fields().observability[0] == pytest.approx(0.5 / 1.5, abs=1e-12)


def test_weights_must_be_quantised_probabilities():
    reward = SearchReward(tiny_corridor().obs(1.0))
    with pytest.raises(ValueError, match="integers in"):
        reward.set_weights(np.array([0, 1, 5000]))
    with pytest.raises(ValueError, match="integers in"):
        reward.set_weights(np.array([0.0, 0.5, 1.0]))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        quantise(np.array([0.0, np.nan, 1.0]))
