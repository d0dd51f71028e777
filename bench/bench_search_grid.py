"""Benchmark: building and loading the observability graph (DESIGN.md §6: BRL, 0.5 m, 5 m: <= 10 s / <= 0.5 s).

    .venv/bin/python -m bench.bench_search_grid [--repeat 3]

For BRL (from ../shared, skipped with a note when absent) and the built-in
campus: builds ``SearchGrid.obs(5.0)`` from scratch into a fresh cache
directory, then loads it from that disk cache, several times each. The numba
kernel is compiled (or loaded from numba's cache) in a warm-up first, so the
build numbers are the steady state a user sees after the first run. Prints one
JSON object per case.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from bench.common import report
from common.world import search_grid
from common.world.maps import load_map
from common.world.search_grid import SearchGrid

CELL = 0.5
RADIUS = 5.0
BUILD_BUDGET_S = 10.0
LOAD_BUDGET_S = 0.5
BRL_YAML = "maps/brl_upc_campus_nord/brl_upc_campus_nord.yaml"


def shared_root() -> Path | None:
    repo = Path(__file__).resolve().parents[1]
    root = Path(os.environ.get("SRS_SHARED", repo.parent / "shared"))
    return root if root.is_dir() else None


def time_build_and_load(name: str, spec, repeat: int) -> None:
    grid = load_map(spec)
    build, load = [], []
    with tempfile.TemporaryDirectory() as cache:
        os.environ["SRS_CACHE_DIR"] = cache
        for attempt in range(repeat):
            for stale in Path(cache).glob("obs_*.npz"):
                stale.unlink()
            search_grid.clear_memory_cache()
            t0 = time.perf_counter()
            matrix = SearchGrid(grid, cell=CELL).obs(RADIUS)
            build.append(time.perf_counter() - t0)
            search_grid.clear_memory_cache()
            t0 = time.perf_counter()
            SearchGrid(grid, cell=CELL).obs(RADIUS)
            load.append(time.perf_counter() - t0)
        search_grid.clear_memory_cache()
    sizes = {"cells": matrix.shape[0], "nnz": int(matrix.nnz), "map_px": list(grid.shape), "cell_m": CELL,
             "radius_m": RADIUS}
    report(f"obs_build_{name}", build, unit="s", budget=BUILD_BUDGET_S, sizes=sizes)
    report(f"obs_load_{name}", load, unit="s", budget=LOAD_BUDGET_S, sizes=sizes)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="builds and loads per case (default: 3)")
    args = parser.parse_args()
    # Warm-up: numba compiles the LOS kernel once (then reuses its on-disk cache).
    with tempfile.TemporaryDirectory() as cache:
        os.environ["SRS_CACHE_DIR"] = cache
        SearchGrid(load_map("plaza"), cell=CELL).obs(RADIUS)
    root = shared_root()
    if root is None or not (root / BRL_YAML).exists():
        print('{"name": "obs_build_brl", "skipped": "../shared is absent (set SRS_SHARED)"}')
    else:
        time_build_and_load("brl", root / BRL_YAML, args.repeat)
    time_build_and_load("campus", "campus", args.repeat)


if __name__ == "__main__":
    main()
