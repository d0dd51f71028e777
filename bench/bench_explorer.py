"""Benchmark: the explorer's update after a new observation (DESIGN.md §6: <= 20 ms on a BRL-size map).

    .venv/bin/python -m bench.bench_explorer

Per map (the campus world, and ../shared/maps/brl_upc_campus_nord when present), two cases, one JSON
object each:

* ``explorer_reward_update_<map>``: the search reward after the robot's visible cells are marked
  (``SearchReward.set_to_search`` + ``fields``), the 20 ms budget;
* ``explorer_reward_full_<map>``: the same fields from scratch (`search_fields`), for comparison;
* ``explorer_pose_message_<map>``: the whole core path for one pose message that saw something new:
  visible cells, marks, reward, the state file write and the two messages built.

The robot jumps to a random explorable cell each time, so every sample observes a fresh disc.
"""

from __future__ import annotations

import json
import os
import time
import tempfile
from pathlib import Path

import numpy as np

from bench.common import machine, report
from common.contract.keys import Keys
from common.contract.messages import Pose2D
from common.world.maps import load_map
from common.world.search_grid import SearchGrid
from services.explorer.core import ExplorerCore
from services.explorer.reward import SearchReward, search_fields, uniform_belief
from services.explorer.state import StateStore
from services.params import load_config

BUDGET_MS = 20.0
SAMPLES = 100
SHARED = Path(os.environ.get("SRS_SHARED", Path(__file__).resolve().parents[1].parent / "shared"))
SHARED_BRL = SHARED / "maps" / "brl_upc_campus_nord" / "brl_upc_campus_nord.yaml"


def bench_map(name: str, spec) -> None:
    cfg = load_config()
    search = SearchGrid(load_map(spec), cell=cfg["search"]["cell"])
    radius = cfg["search"]["robot_detection_radius"]
    obs = search.obs(radius)
    sizes = {"cells": search.n_cells, "graph_entries": int(obs.nnz), "cell_m": search.cell, "radius_m": radius}
    rng = np.random.default_rng(1)
    spots = search.centers[rng.choice(search.n_cells, size=SAMPLES + 5, replace=False)]

    reward = SearchReward(obs, cfg["explorer"]["w_o"], cfg["explorer"]["w_i"])
    to_search = np.ones(search.n_cells, dtype=bool)
    reward.set_to_search(to_search)
    samples = []
    for spot in spots:
        to_search = to_search.copy()
        to_search[search.visible_from(spot, radius)] = False
        started = time.perf_counter()
        reward.set_to_search(to_search)
        reward.fields()
        samples.append(time.perf_counter() - started)
    report(f"explorer_reward_update_{name}", samples[5:], unit="ms", budget=BUDGET_MS, sizes=sizes,
           full_recomputations=reward.full_updates - 1)

    belief = uniform_belief(to_search)
    report(f"explorer_reward_full_{name}", [_timed(lambda: search_fields(obs, belief)) for _ in range(10)], unit="ms",
           sizes=sizes, note="eqs. 1a-1d from scratch with scipy products, for comparison (offline tools use it)")

    keys = Keys()
    with tempfile.TemporaryDirectory() as state_dir:
        core = ExplorerCore(search, keys, cfg["explorer"], cfg["search"], store=StateStore(Path(state_dir) / "r1.npz"))
        # One pose per publication period, so every message publishes (and writes) what it changed.
        period = 1.01 / cfg["explorer"]["max_publish_hz"]
        samples = []
        for i, spot in enumerate(spots):
            pose = Pose2D(stamp=i * period, x=float(spot[0]), y=float(spot[1]), theta=0.0)
            started = time.perf_counter()
            published = core.on_message(keys.robot_pose, pose, i * period)
            if published:  # a pose that saw nothing new publishes nothing and is not a sample
                samples.append(time.perf_counter() - started)
        report(f"explorer_pose_message_{name}", samples[5:], unit="ms", budget=BUDGET_MS, sizes=sizes,
               final_progress=round(core.progress, 3), state_writes=core.stats()["state_writes"])


def _timed(fn) -> float:
    started = time.perf_counter()
    fn()
    return time.perf_counter() - started


def main() -> None:
    bench_map("campus", "campus")
    if SHARED_BRL.exists():
        bench_map("brl_upc_campus_nord", SHARED_BRL)
    else:
        print(json.dumps({"name": "explorer_reward_update_brl_upc_campus_nord", "skipped": f"{SHARED_BRL} is absent",
                          "machine": machine()}))


if __name__ == "__main__":
    main()
