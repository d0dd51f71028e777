"""Compile the numba kernels once, when the environment is installed (``make venv`` runs this).

Numba keeps compiled kernels in a cache next to the sources (``__pycache__``). On a clean machine
the first start of the simulator, explorer and planner would compile theirs — seconds each, close
to a minute with every service compiling at once on a small machine — while the demo's episode is
already running without them. One short in-process episode on plaza (robot, partner, passers-by,
level 3) calls every kernel the services use, so the first ``make demo`` starts like any other::

    .venv/bin/python -m app.warm_up        # ~20 s on a clean machine, a few seconds afterwards
"""

from __future__ import annotations

import sys
import time

WARM_UP_EPISODE_S = 5.0  # sim seconds: long enough for the planner to plan and the robot to move


def main() -> int:
    from experiments.episode import run_episode
    from experiments.setups import EpisodeSpec

    started = time.perf_counter()
    row, _, extras = run_episode(EpisodeSpec("plaza", "collab_l3", "A", 0, WARM_UP_EPISODE_S), None, ["sim.walkers=2"])
    print(f"numba kernels compiled and cached in {time.perf_counter() - started:.0f} s "
          f"({row['duration']:.0f} s plaza episode, {extras['stats']['robot']['plans']} plans)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
