"""Cost of in-process experiment episodes, per setup and per core (what a protocol's wall time is made of).

    .venv/bin/python -m bench.bench_experiments                       # campus, origin A, 120 s per setup
    .venv/bin/python -m bench.bench_experiments --world plaza --sim-seconds 60 --setups robot_only,frontier

One JSON object per setup: median_s = CPU seconds per sim second of one episode (stepping only,
build excluded; CPU time, so other load on the machine does not count), budget_s = 1/20;
``per_core_s_per_sim_s`` splits it into each core's handlers (`LocalRunner`'s timer), the
runner's routing, and ``other`` (the episode loop, truth sampling); ``setup_cpu_s`` is what one
episode costs besides stepping (building the cores, reset, the summary). A short warm-up episode
runs first so that imports and compiled-kernel loads are not charged to the first setup.
"""

from __future__ import annotations

import argparse
import time

from bench.common import report
from experiments.episode import simulate_episode
from experiments.setups import EpisodeSpec

RTF_GOAL = 20.0
WARM_UP_SECONDS = 2.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="campus")
    parser.add_argument("--origin", default="A")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sim-seconds", type=float, default=120.0)
    parser.add_argument("--setups", default="robot_only,person_only,collab_l1,collab_l3")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="config override for every episode (e.g. sim.walkers=4)")
    args = parser.parse_args()
    simulate_episode(EpisodeSpec(args.world, "collab_l3", args.origin, args.seed, WARM_UP_SECONDS), None, args.overrides)
    for setup in args.setups.split(","):
        started = time.process_time()
        row, _, extras, _ = simulate_episode(EpisodeSpec(args.world, setup, args.origin, args.seed, args.sim_seconds),
                                             None, args.overrides, timer=time.process_time)
        total = time.process_time() - started
        sim_s, costs = row["duration"], extras["costs"]
        per_core = {name: round(cost / sim_s, 5) for name, cost in costs.items()}
        per_core["other"] = round((row["cpu_s"] - sum(costs.values())) / sim_s, 5)
        report(f"experiment_episode_{setup}", [row["cpu_s"] / sim_s], unit="s", budget=1.0 / RTF_GOAL,
               sizes={"world": args.world, "origin": args.origin, "seed": args.seed, "sim_s": round(sim_s, 1),
                      "overrides": args.overrides},
               per_core_s_per_sim_s=per_core, setup_cpu_s=round(total - row["cpu_s"], 3),
               real_time_factor_cpu=round(row["real_time_factor_cpu"], 2),
               real_time_factor_wall=round(row["real_time_factor"], 2), progress=round(row["p_end"], 4))


if __name__ == "__main__":
    main()
