"""The collaborative-search reward (DESIGN.md §2.4, the paper's eqs. 1a-1d; §2.5b) on the shared search grid.

With A the observability graph ``SearchGrid.obs(radius)`` (symmetric, diagonal set) and B the
belief that the object is at a cell:

    O = A·B                                  (1a) observability
    I = (|obs| / (A·O)) ⊙ O,  I = 0 where A·O = 0      (1b) isolation
    S = w_o·O/max O + w_i·I/max I            (1c) search score
    R = log(S/max S + 1)                     (1d) reward in [0, log 2]; R ≡ 0 when all is explored

The belief (§2.5b): with q_r(c) ∈ {0, 1} "the robot has observed c", q_h(c) ∈ [0, 1] the
probability that the person has searched c, and k(c) ∈ {0, 1} "c is claimed by the person",

    B(c) = u(c) / Σ u,   u(c) = (1 − q_r(c))·(1 − q_h(c))·(1 − k(c))

(the object is where nobody has looked, in proportion to how likely nobody has). With q_h binary,
u is the 0/1 "still to search" indicator and B is the paper's uniform prior over it. Since O and
A·O are both linear in u and the normalisation Σu cancels in I, only u's integer form matters:
u is quantised to ``u_q = round(LEVELS·u)`` ∈ {0, …, LEVELS} (a probability resolution of
1/LEVELS, far below the belief's own error), so

    O = (A·u_q)/Σu_q,   I = |obs|·(A·u_q)/(A·A·u_q)

and the binary case u_q ∈ {0, LEVELS} gives exactly the paper's numbers (LEVELS cancels).

Two ways to get them, which agree exactly:

* :func:`search_fields` evaluates the equations from a belief with sparse products (the
  definition; offline tools and tests use it);
* :class:`SearchReward` keeps the integer counts ``A·u_q`` and ``A·(A·u_q)`` up to date when a few
  cells change, touching only the rows around them. The counts are exact integers, so an
  incremental update never drifts from a full recomputation. This is what keeps an update after a
  new observation within the 20 ms budget on a BRL-size map (a full product over its ~10^7 graph
  entries costs about as much on its own).

Usage::

    reward = SearchReward(grid.obs(5.0), w_o=0.8, w_i=0.2)
    reward.set_to_search(unexplored & ~claimed)     # bool [n_cells]; cheap when few cells change
    reward.set_weights(quantise(u))                 # the same with a probabilistic u [n_cells] in [0, 1]
    fields = reward.fields()                        # SearchFields(O, I, S, R), float64 [n_cells]
    fields = search_fields(grid.obs(5.0), belief)   # the same from any belief vector
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy import sparse

# R's ceiling: log(S/max S + 1) with S/max S <= 1.
REWARD_MAX = math.log(2.0)

# Quantisation of u = P(nobody has searched the cell): integer counts keep the incremental form exact.
LEVELS = 1024

# Above this share of a full recomputation's work (two passes over the graph), recompute instead.
INCREMENTAL_SHARE_LIMIT = 0.25


@dataclass(frozen=True)
class SearchFields:
    """O, I, S, R per compact cell (float64 [n_cells])."""

    observability: np.ndarray
    isolation: np.ndarray
    score: np.ndarray
    reward: np.ndarray


def combine(observability: np.ndarray, isolation: np.ndarray, w_o: float, w_i: float) -> SearchFields:
    """Eqs. (1c)-(1d) from O and I; all zeros when nothing is observable (everything explored)."""
    max_o = float(observability.max(initial=0.0))
    max_i = float(isolation.max(initial=0.0))
    if max_o <= 0.0 or max_i <= 0.0:
        # I > 0 wherever O > 0 (A·O >= O there), so both maxima vanish together: nothing left to search.
        zeros = np.zeros_like(observability)
        return SearchFields(observability, isolation, zeros, zeros.copy())
    score = observability / max_o * w_o + isolation / max_i * w_i
    reward = np.log(score / score.max() + 1.0)
    return SearchFields(observability, isolation, score, reward)


def search_fields(obs: sparse.spmatrix, belief: np.ndarray, w_o: float = 0.8, w_i: float = 0.2) -> SearchFields:
    """Eqs. (1a)-(1d) with sparse products for any belief B [n_cells] (the definition)."""
    belief = np.asarray(belief, dtype=np.float64)
    if belief.shape != (obs.shape[0],):
        raise ValueError(f"belief has shape {belief.shape}, the graph has {obs.shape[0]} cells")
    graph = _pattern_csr(obs)
    observability = graph @ belief
    neighbourhood = graph @ observability
    obs_size = np.diff(graph.indptr).astype(np.float64)
    isolation = np.divide(obs_size * observability, neighbourhood,
                          out=np.zeros_like(observability), where=neighbourhood > 0)
    return combine(observability, isolation, w_o, w_i)


def uniform_belief(to_search: np.ndarray) -> np.ndarray:
    """B uniform over the cells still to search (all zeros when there are none)."""
    to_search = np.asarray(to_search, dtype=bool)
    count = int(np.count_nonzero(to_search))
    return to_search / count if count else np.zeros(to_search.shape)


def quantise(unsearched: np.ndarray) -> np.ndarray:
    """u_q = round(LEVELS·u) for u [n_cells] in [0, 1] (int64); a value outside [0, 1] or NaN is an error."""
    unsearched = np.asarray(unsearched, dtype=np.float64)
    if not np.all((unsearched >= 0.0) & (unsearched <= 1.0)):
        raise ValueError("u must lie in [0, 1] (no NaN)")
    return np.rint(unsearched * LEVELS).astype(np.int64)


def _pattern_csr(obs: sparse.spmatrix) -> sparse.csr_matrix:
    # The graph is boolean; a float copy of its pattern lets scipy multiply without casting each call.
    obs = obs.tocsr()
    return sparse.csr_matrix((np.ones(obs.nnz), obs.indices, obs.indptr), shape=obs.shape)


class SearchReward:
    """Exact incremental O, I, S, R for the belief B = u_q/Σu_q (the module docstring)."""

    def __init__(self, obs: sparse.csr_matrix, w_o: float = 0.8, w_i: float = 0.2):
        obs = obs.tocsr()
        if obs.shape[0] != obs.shape[1]:
            raise ValueError(f"the observability graph must be square, got {obs.shape}")
        self.indptr = np.ascontiguousarray(obs.indptr, dtype=np.int64)
        self.indices = np.ascontiguousarray(obs.indices, dtype=np.int32)
        self.n_cells = obs.shape[0]
        self.obs_size = np.diff(self.indptr)
        self.w_o, self.w_i = float(w_o), float(w_i)
        self.weights = np.zeros(self.n_cells, dtype=np.int64)  # u_q
        self.seen_count = np.zeros(self.n_cells, dtype=np.int64)  # A·u_q
        self.neighbourhood_count = np.zeros(self.n_cells, dtype=np.int64)  # A·(A·u_q)
        self.full_updates = 0
        self.incremental_updates = 0

    @property
    def to_search(self) -> np.ndarray:
        """The cells with some weight left (bool [n_cells])."""
        return self.weights > 0

    def set_to_search(self, to_search: np.ndarray) -> int:
        """Make u = ``to_search`` (bool [n_cells], the paper's binary belief); returns how many cells changed."""
        to_search = np.asarray(to_search, dtype=bool)
        if to_search.shape != (self.n_cells,):
            raise ValueError(f"to_search has shape {to_search.shape}, expected ({self.n_cells},)")
        return self.set_weights(to_search.astype(np.int64) * LEVELS)

    def set_weights(self, weights: np.ndarray) -> int:
        """Make u_q = ``weights`` (int [n_cells] in [0, LEVELS], see `quantise`); returns how many cells changed."""
        weights = np.asarray(weights)
        if weights.shape != (self.n_cells,):
            raise ValueError(f"weights have shape {weights.shape}, expected ({self.n_cells},)")
        if weights.dtype.kind not in "iu" or weights.min(initial=0) < 0 or weights.max(initial=0) > LEVELS:
            raise ValueError(f"weights must be integers in [0, {LEVELS}]")
        weights = weights.astype(np.int64)
        changed = np.flatnonzero(weights != self.weights)
        if changed.size == 0:
            return 0
        delta = weights[changed] - self.weights[changed]
        full_cost = 2 * self.indices.size
        first_pass = int(self.obs_size[changed].sum())
        if first_pass > INCREMENTAL_SHARE_LIMIT * full_cost:
            self._recompute(weights)
        else:
            d_seen = np.zeros(self.n_cells, dtype=np.int64)
            support = _scatter_rows(self.indptr, self.indices, changed, delta, d_seen)
            if first_pass + int(self.obs_size[support].sum()) > INCREMENTAL_SHARE_LIMIT * full_cost:
                self._recompute(weights)
            else:
                _scatter_rows(self.indptr, self.indices, support, d_seen[support], self.neighbourhood_count)
                self.seen_count += d_seen
                self.incremental_updates += 1
        self.weights = weights.copy()
        return int(changed.size)

    def _recompute(self, weights: np.ndarray) -> None:
        self.seen_count = _row_sums(self.indptr, self.indices, weights)
        self.neighbourhood_count = _row_sums(self.indptr, self.indices, self.seen_count)
        self.full_updates += 1

    def fields(self) -> SearchFields:
        remaining = int(self.weights.sum())
        if remaining == 0:
            zeros = np.zeros(self.n_cells)
            return combine(zeros, zeros.copy(), self.w_o, self.w_i)
        observability = self.seen_count / remaining
        neighbourhood = self.neighbourhood_count / remaining
        isolation = np.divide(self.obs_size * observability, neighbourhood,
                              out=np.zeros(self.n_cells), where=self.neighbourhood_count > 0)
        return combine(observability, isolation, self.w_o, self.w_i)


@njit(cache=True)
def _row_sums(indptr, indices, values):
    """A·values for a pattern matrix (all stored entries are 1)."""
    n = indptr.size - 1
    out = np.zeros(n, dtype=np.int64)
    for row in range(n):
        total = 0
        for k in range(indptr[row], indptr[row + 1]):
            total += values[indices[k]]
        out[row] = total
    return out


@njit(cache=True)
def _scatter_rows(indptr, indices, rows, weights, out):
    """out += Σ_j weights[j]·A[rows[j], :] (A symmetric, so this is A·(sparse vector)).

    Returns the sorted columns that received a non-zero total, the support of the change.
    """
    touched = np.zeros(out.size, dtype=np.bool_)
    count = 0
    for j in range(rows.size):
        w = weights[j]
        if w == 0:
            continue
        row = rows[j]
        for k in range(indptr[row], indptr[row + 1]):
            col = indices[k]
            out[col] += w
            if not touched[col]:
                touched[col] = True
                count += 1
    support = np.empty(count, dtype=np.int64)
    m = 0
    for col in range(out.size):
        if touched[col]:
            support[m] = col
            m += 1
    return support
