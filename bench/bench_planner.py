"""Benchmark S-RRT* with the full source set on the campus world (DESIGN.md §6).

    .venv/bin/python -m bench.bench_planner            # 2,000 and 5,000 nodes
    .venv/bin/python -m bench.bench_planner --repeat 5

The source set: the search reward R on the campus search grid (a smooth field, as the explorer's
would be early in a search), obstacle proximity, 10 tracked people, 1 go-to, 2 pass-through and
3 avoid places. A case times one whole plan: baking the generation sources, growing, selecting.
When the optional ``ompl`` package is importable, OMPL's RRTstar runs on the same map, start and
goal with a Python validity checker on the same clearance raster, for time and path length at
equal node counts (and S-RRT* with only the length cost and the goal, for the like-for-like path).
"""

from __future__ import annotations

import argparse

import numpy as np

from bench.common import report, timeit
from bench.ompl_peer import ompl_available, rrtstar
from common.contract.messages import Instruction, PeopleTracks, PersonTrack, Shape
from common.world.map_source import search_grid_for
from common.world.maps import load_map
from services.params import load_config
from services.planner import social
from services.planner.sources import SourceBook
from services.planner.srrt import SRRTStar, plan_and_select

BUDGET_MS = {2000: 50.0, 5000: 150.0}
START = "A"
GOAL = (120.0, 100.0)


def full_source_set(grid, p, search_params, rng) -> SourceBook:
    book = SourceBook()
    book.put(social.obstacle_source(grid, p))
    sg = search_grid_for(grid, search_params)
    # A smooth reward over the cells, in [0, log 2] like the explorer's R.
    bumps = sg.centers[rng.choice(sg.n_cells, 12, replace=False)]
    d2 = ((sg.centers[:, None, :] - bumps[None]) ** 2).sum(-1)
    score = np.exp(-d2 / (2 * 15.0**2)).sum(1)
    reward = np.log(score / score.max() + 1.0)
    book.put(social.reward_source(sg.to_image(reward, fill=0.0), sg.origin, sg.cell, p))
    free = np.argwhere(grid.clearance > 1.0)
    people = grid.pixel_center(*free[rng.choice(len(free), 10, replace=False)].T)
    tracks = PeopleTracks(stamp=0.0, tracks=[PersonTrack(track_id=i, x=float(x), y=float(y), vx=0.0, vy=0.0)
                                              for i, (x, y) in enumerate(people)])
    book.update_tracks(tracks, lambda tid: social.person_source(tid, p))
    place = lambda k, x, y, r, kind: Instruction(f"{kind}{k}", "h1", kind, "add", Shape("circle", x=x, y=y, r=r))  # noqa: E731
    book.put(social.instruction_source(place(0, *GOAL, 1.0, "go_to"), p))
    for k, (x, y) in enumerate([(70.0, 60.0), (100.0, 30.0)]):
        book.put(social.instruction_source(place(k, x, y, 2.0, "pass_through"), p))
    for k, (x, y) in enumerate([(60.0, 80.0), (90.0, 90.0), (30.0, 100.0)]):
        book.put(social.instruction_source(place(k, x, y, 3.0, "avoid"), p))
    return book


def bench_srrt(grid, p, book, nodes: int, repeat: int) -> tuple[dict, float]:
    planner = SRRTStar(grid, p)
    start = grid.origins[START][:2]
    roots = [start, GOAL]
    seeds = iter(range(10**6))
    lengths = []

    def once():
        result = plan_and_select(planner, book, roots, start, 0.0, nodes=nodes, seed=next(seeds))
        if result.selection is not None:
            lengths.append(result.selection.length_m)

    samples = timeit(once, repeat=repeat, warmup=2)
    out = report(f"srrt_full_sources_{nodes}", samples, unit="ms", budget=BUDGET_MS.get(nodes),
                 sizes={"nodes": nodes, "map": grid.name, "map_px": list(grid.shape), "sources": len(book)},
                 path_length_m=round(float(np.median(lengths)), 2) if lengths else None)
    return out, float(np.median(lengths)) if lengths else float("nan")


def bench_ompl(grid, p, nodes: int, repeat: int) -> None:
    if not ompl_available():
        print('{"name": "ompl_rrtstar", "skipped": "ompl not importable (optional: pip install ompl)"}')
        return
    r_safe = p["robot_radius"] + p["clearance_margin"]
    runs = [rrtstar(grid, r_safe, grid.origins[START][:2], GOAL, nodes, p["steer_step"]) for _ in range(repeat)]
    lengths = [run.length_m for run in runs if run.length_m is not None]
    report(f"ompl_rrtstar_{nodes}", [run.time_s for run in runs], unit="ms",
           sizes={"nodes": nodes, "map": grid.name, "vertices": int(np.median([run.vertices for run in runs]))},
           path_length_m=round(float(np.median(lengths)), 2) if lengths else None, peer=True,
           note="OMPL RRTstar, length objective, Python validity checker on the same clearance raster, polled every 10 ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=15)
    parser.add_argument("--nodes", type=int, nargs="*", default=[2000, 5000])
    args = parser.parse_args()
    cfg = load_config(None, [])
    p = cfg["planner"]
    grid = load_map("campus")
    rng = np.random.default_rng(0)
    book = full_source_set(grid, p, cfg["search"], rng)
    length_only = SourceBook()
    length_only.put(social.instruction_source(Instruction("g", "h1", "go_to", "add", Shape("circle", x=GOAL[0], y=GOAL[1], r=0.0)), p))
    for nodes in args.nodes:
        bench_srrt(grid, p, book, nodes, args.repeat)
        planner = SRRTStar(grid, p)
        start = grid.origins[START][:2]
        plan_and_select(planner, length_only, [start, GOAL], start, 0.0, nodes=20, seed=0)
        seeds = iter(range(10**6))
        lengths = []
        samples = timeit(lambda: lengths.append(plan_and_select(planner, length_only, [start, GOAL], start, 0.0, nodes=nodes,
                                                                seed=next(seeds)).selection.length_m),
                         repeat=max(3, args.repeat // 3), warmup=0)
        report(f"srrt_length_only_{nodes}", samples, unit="ms", sizes={"nodes": nodes, "map": grid.name},
               path_length_m=round(float(np.median(lengths)), 2))
        bench_ompl(grid, p, nodes, max(3, args.repeat // 3))


if __name__ == "__main__":
    main()
