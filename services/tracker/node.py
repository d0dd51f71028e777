"""The tracker node: the only part of the tracker that touches the bus.

Builds a `TrackerCore` from the configuration (the map from ``--map`` or the bus's map
queryable, or none with ``--no-map``) and runs it with `common.runtime.node.run_core`: scans,
poses and episode states in, PeopleTracks out on ``keys.tracker_people`` at scan rate::

    run_node(cfg, map_spec="plaza")         # what `srs tracker --map plaza` does
"""

from __future__ import annotations

import logging

from common.contract.clock import make_clock
from common.runtime.node import run_core
from common.transport.bus import Bus, BusConfig, keys_from_section
from common.world.map_source import fetch_map
from common.world.maps import MapError, load_map
from services.tracker.core import TrackerCore

log = logging.getLogger("srs.tracker")


def run_node(cfg: dict, map_spec: str | None = None, use_map: bool = True, map_timeout: float = 30.0) -> int:
    keys = keys_from_section(cfg["bus"])
    bus = Bus(BusConfig.from_section(cfg["bus"]), "tracker", keys.rid, keys)
    grid = None
    try:
        if use_map and cfg["tracker"]["static_removal"]:
            grid = load_map(map_spec) if map_spec else fetch_map(bus, keys, timeout=map_timeout, log=log)
    except MapError as exc:
        log.error("%s", exc)
        bus.close()
        return 1
    if grid is None:
        log.info("no map: static background is learnt from the scans")
    else:
        log.info("map %s (%d x %d px at %.2f m) for static removal", grid.name, grid.shape[1], grid.shape[0], grid.resolution)
    core = TrackerCore(cfg["tracker"], keys, grid)
    runner = run_core(core, bus, make_clock(cfg["bus"]["use_sim_time"]), keys, cfg=cfg)
    log.info("stopped: %s", core.stats() | {"published_messages": runner.published})
    return 0
