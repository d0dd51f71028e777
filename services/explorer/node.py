"""The explorer as a process on the bus: builds the core from config and runs it (DESIGN.md §3).

    srs explorer --map campus                 # map from a built-in world or a file
    srs explorer                              # map from the srs/map queryable (sim or `srs map serve`)

The only file of the service that touches Zenoh. The map and reward keys are latched: the node
runner serves their latest values to late joiners. The state file is ``[explorer] state_dir`` /
``<robot id>-<grid hash>.npz``, one per world (see `services.explorer.state`).
"""

from __future__ import annotations

import logging
import threading

from common.contract.clock import make_clock
from common.runtime.node import run_core
from common.transport.bus import Bus, BusConfig, keys_from_section
from common.world.map_source import fetch_map, search_grid_for
from common.world.maps import load_map
from services.explorer.core import ExplorerCore
from services.explorer.state import StateStore, default_state_path

log = logging.getLogger("srs.explorer")


def run(cfg: dict, map_spec: str | None = None, stop: threading.Event | None = None) -> int:
    keys = keys_from_section(cfg["bus"])
    bus = Bus(BusConfig.from_section(cfg["bus"]), "explorer", keys.rid, keys)
    try:
        grid = load_map(map_spec) if map_spec else fetch_map(bus, keys, log=log)
        search = search_grid_for(grid, cfg["search"])
        store = (StateStore(default_state_path(keys.rid, search.hash, cfg["explorer"]["state_dir"]))
                 if cfg["explorer"]["persist"] else None)
        core = ExplorerCore(search, keys, cfg["explorer"], cfg["search"], store=store)
    except BaseException:
        bus.close()
        raise
    log.info("explorer on %s: %d cells of %.1f m (%s), state %s", grid.name, search.n_cells, search.cell,
             search.hash[:12], store.path if store else "not kept")
    runner = run_core(core, bus, make_clock(cfg["bus"]["use_sim_time"]), keys, stop, cfg=cfg)
    log.info("explorer stopped: %s", runner.core.stats())
    return 0
