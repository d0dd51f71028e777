"""The planner as a process on the bus: builds the core from config and runs it (DESIGN.md §3).

    srs planner --map campus             # map from a built-in world or a file
    srs planner                          # map from the srs/map queryable (sim or `srs map serve`)

The only file of the service that touches Zenoh. It injects the wall-clock timer that enables the
per-plan time budget (``planner.time_budget``); the core's own time is the run's clock (sim time
with ``bus.use_sim_time``, the default; ``--set bus.use_sim_time=false`` on a real robot). Path, tree, sources and stats are latched keys: late joiners get them.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

from common.contract.clock import make_clock
from common.runtime.node import run_core
from common.transport.bus import Bus, BusConfig, keys_from_section
from common.world.map_source import fetch_map, search_grid_for
from common.world.maps import load_map
from services.planner.core import PlannerCore

log = logging.getLogger("srs.planner")


def run(cfg: dict, map_spec: str | None = None, stop: threading.Event | None = None) -> int:
    keys = keys_from_section(cfg["bus"])
    bus = Bus(BusConfig.from_section(cfg["bus"]), "planner", keys.rid, keys)
    try:
        grid = load_map(map_spec) if map_spec else fetch_map(bus, keys, log=log)
        search = search_grid_for(grid, cfg["search"])
        core = PlannerCore(grid, search, keys, cfg["planner"], timer=time.perf_counter)
        core.warm_up()
    except BaseException:
        bus.close()
        raise
    log.info("planner on %s: %d nodes per plan at %.1f Hz, cmd_vel at %.0f Hz", grid.name, cfg["planner"]["nodes"],
             cfg["planner"]["replan_hz"], cfg["planner"]["control_hz"])
    clock = make_clock(cfg["bus"]["use_sim_time"])
    runner = run_core(core, bus, clock, keys, stop, cfg=cfg)
    log.info("planner stopped: %s", runner.core.stats())
    return 0


def main(args: argparse.Namespace) -> int:
    from app.cli import effective_config, setup_logging

    cfg = effective_config(args)
    setup_logging(args.log_level, "planner")
    return run(cfg, args.map)
