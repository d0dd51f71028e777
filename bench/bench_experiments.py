"""Real-time factor of in-process experiment episodes, per setup (the goal: ≥ 20× sim time).

    .venv/bin/python -m bench.bench_experiments                       # campus, origin A, 120 s per setup
    .venv/bin/python -m bench.bench_experiments --world plaza --sim-seconds 60 --setups robot_only,frontier

One JSON object per setup: median_s = CPU seconds per sim second of one episode (build excluded;
CPU time, so other load on the machine does not count), budget_s = 1/20, plus the real-time factors
(wall and CPU) and the explored fraction reached.
"""

from __future__ import annotations

import argparse

from bench.common import report
from experiments.episode import run_episode
from experiments.setups import EpisodeSpec

RTF_GOAL = 20.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="campus")
    parser.add_argument("--origin", default="A")
    parser.add_argument("--sim-seconds", type=float, default=120.0)
    parser.add_argument("--setups", default="robot_only,person_only,collab_l1,collab_l2,collab_l3,frontier,nbv")
    args = parser.parse_args()
    for setup in args.setups.split(","):
        row, _, _ = run_episode(EpisodeSpec(args.world, setup, args.origin, 0, args.sim_seconds))
        report(f"experiment_episode_{setup}", [row["cpu_s"] / row["duration"]], unit="s", budget=1.0 / RTF_GOAL,
               sizes={"world": args.world, "origin": args.origin, "sim_s": round(row["duration"], 1)},
               real_time_factor_cpu=round(row["real_time_factor_cpu"], 2),
               real_time_factor_wall=round(row["real_time_factor"], 2), progress=round(row["p_end"], 4))


if __name__ == "__main__":
    main()
