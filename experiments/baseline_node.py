"""A robot-only baseline (nearest frontier, greedy next-best-view) as a process on the bus, in place of the planner.

    srs baseline --kind frontier             # map from the srs/map queryable (the simulator)
    srs baseline --kind nbv --map plaza

What `srs experiment --live` starts for the baseline setups, so that they run through the real
services as the SRS setups do. It subscribes to what the planner would (pose, scan, the
explorer's map, the episode state) and publishes cmd_vel and its path; the only file of the
baselines that touches the bus.
"""

from __future__ import annotations

import logging
import threading

from common.runtime.service import ServiceSetup, run_service
from experiments.baselines import BASELINES

log = logging.getLogger("srs.baseline")


def run(cfg: dict, kind: str, map_spec: str | None = None, stop: threading.Event | None = None) -> int:
    def build(setup: ServiceSetup):
        core = BASELINES[kind](setup.grid, setup.search, setup.keys, cfg["planner"], cfg["search"])
        log.info("baseline %s on %s: cmd_vel at %.0f Hz", kind, setup.grid.name, core.tick_hz)
        return core

    return run_service("baseline", build, cfg, map_spec=map_spec, stop=stop)
