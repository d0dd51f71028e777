"""Benchmark: the belief of the person's search and the reward recomputed with it (issue 14: <= 20 ms median, 40 ms p90).

    .venv/bin/python -m bench.bench_partner_belief

On the campus world, an explorer core with ``explorer.theory_of_mind = true``: the partner is seen
walking for 5 s, then stays out of sight while the robot walks on (one cell per prediction
period, so every sample observes something new). Two JSON objects:

* ``partner_belief_publication_campus``: one pose message per prediction period (1/tom_hz), each
  one publishing: the robot's marks, the predictor walked forward (particles, negative evidence,
  now and then the frontier field), q_h, the quantised belief and the reward's incremental update
  (``SearchReward.set_weights`` + ``fields``) — the budgeted path;
* ``partner_belief_predict_campus``: the predictor alone (``PartnerBelief.advance`` + ``probability``).
"""

from __future__ import annotations

import time

import numpy as np

from bench.common import report
from common.contract.keys import Keys
from common.contract.messages import PeopleTracks, PersonTrack, Pose2D
from common.world.maps import load_map
from common.world.search_grid import SearchGrid
from services.explorer.core import ExplorerCore
from services.explorer.partner_belief import PartnerBelief
from services.params import load_config

BUDGET_MS, BUDGET_P90_MS = 20.0, 40.0
SAMPLES = 200
WARMUP = 5
SEEN_S = 5.0


def tracks(stamp: float, xy, seen: bool) -> PeopleTracks:
    track = PersonTrack(track_id=1, x=float(xy[0]), y=float(xy[1]), vx=0.8, vy=0.0, confidence=0.9,
                        state="confirmed", last_detection=stamp, partner=True)
    return PeopleTracks(stamp=stamp, tracks=[track] if seen else [], partner_id=1 if seen else -1, partner_seen=seen)


def walk(belief: PartnerBelief, start: int, steps: int, rng) -> list[int]:
    """A self-avoiding random walk over the walkable cells (where it can): the robot's positions, one per sample."""
    cells, visited = [start], {start}
    for _ in range(steps):
        options = belief.neighbours[cells[-1]]
        options = options[options >= 0]
        fresh = np.array([c for c in options if c not in visited])
        pool = fresh if fresh.size else options
        cells.append(int(rng.choice(pool)) if pool.size else cells[-1])
        visited.add(cells[-1])
    return cells


def main() -> None:
    cfg = load_config(None, ["explorer.theory_of_mind=true", "explorer.persist=false"])
    search = SearchGrid(load_map("campus"), cell=cfg["search"]["cell"])
    keys = Keys()
    core = ExplorerCore(search, keys, cfg["explorer"], cfg["search"])
    period = 1.0 / cfg["explorer"]["tom_hz"]
    rng = np.random.default_rng(3)
    route = walk(core.partner, int(rng.integers(search.n_cells)), SAMPLES + WARMUP + 20, rng)
    partner_xy = search.centers[core.partner.neighbours[route[0]][core.partner.neighbours[route[0]] >= 0][0]]
    now = 0.0
    while now < SEEN_S:  # the partner walks beside the robot, seen
        core.on_message(keys.tracker_people, tracks(now, partner_xy, True), now)
        now += 0.1
    samples = []
    for cell in route[: SAMPLES + WARMUP]:
        now += period
        core.on_message(keys.tracker_people, tracks(now, partner_xy, False), now)
        x, y = search.centers[cell]
        started = time.perf_counter()
        published = core.on_message(keys.robot_pose, Pose2D(stamp=now, x=float(x), y=float(y), theta=0.0), now)
        if published:
            samples.append(time.perf_counter() - started)
    obs = search.obs(cfg["search"]["robot_detection_radius"])
    sizes = {"cells": search.n_cells, "graph_entries": int(obs.nnz), "particles": core.partner.k,
             "tom_hz": cfg["explorer"]["tom_hz"]}
    report("partner_belief_publication_campus", samples[WARMUP:], unit="ms", budget=BUDGET_MS, sizes=sizes,
           p90_budget_ms=BUDGET_P90_MS,
           within_p90_budget=bool(np.percentile(np.asarray(samples[WARMUP:]) * 1e3, 90) <= BUDGET_P90_MS),
           full_recomputations=core.reward.full_updates, incremental_updates=core.reward.incremental_updates,
           predicted_cells=int(np.count_nonzero(core.partner.probability() > 0)))

    belief = PartnerBelief(search, cfg["explorer"], cfg["search"]["human_detection_radius"])
    belief.seen(partner_xy, (0.8, 0.0), 0.0)
    known = (core.explored != 0)
    predict, t = [], 0.0
    for _ in range(SAMPLES + WARMUP):
        t += period
        started = time.perf_counter()
        belief.advance(t, known, None)
        belief.probability()
        predict.append(time.perf_counter() - started)
    report("partner_belief_predict_campus", predict[WARMUP:], unit="ms", budget=BUDGET_MS, sizes=sizes)


if __name__ == "__main__":
    main()
