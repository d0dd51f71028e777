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

from common.contract.clock import make_clock
from common.runtime.node import run_core
from common.transport.bus import Bus, BusConfig, keys_from_section
from common.world.map_source import fetch_map, search_grid_for
from common.world.maps import load_map
from experiments.baselines import BASELINES

log = logging.getLogger("srs.baseline")


def run(cfg: dict, kind: str, map_spec: str | None = None, stop: threading.Event | None = None) -> int:
    keys = keys_from_section(cfg["bus"])
    bus = Bus(BusConfig.from_section(cfg["bus"]), "baseline", keys.rid, keys)
    try:
        grid = load_map(map_spec) if map_spec else fetch_map(bus, keys, log=log)
        core = BASELINES[kind](grid, search_grid_for(grid, cfg["search"]), keys, cfg["planner"], cfg["search"])
    except BaseException:
        bus.close()
        raise
    log.info("baseline %s on %s: cmd_vel at %.0f Hz", kind, grid.name, core.tick_hz)
    runner = run_core(core, bus, make_clock(cfg["bus"]["use_sim_time"]), keys, stop, cfg=cfg)
    log.info("baseline stopped: %s", runner.core.stats())
    return 0
