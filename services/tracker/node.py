"""The tracker as a process on the bus (`srs tracker`): its core on `common.runtime.service.run_service`.

The map (``--map``, else the bus's map queryable) serves static removal; with ``--no-map`` or
``tracker.static_removal = false`` there is none and the static background is learnt from the scans.
Scans, poses and episode states in, PeopleTracks out on ``keys.tracker_people`` at scan rate::

    run(cfg, map_spec="plaza")         # what `srs tracker --map plaza` does
"""

from __future__ import annotations

import logging
import threading

from common.runtime.service import ServiceSetup, run_service
from services.tracker.core import TrackerCore

log = logging.getLogger("srs.tracker")


def run(cfg: dict, map_spec: str | None = None, use_map: bool = True, map_timeout: float = 30.0,
        stop: threading.Event | None = None) -> int:
    def build(setup: ServiceSetup) -> TrackerCore:
        grid = setup.grid
        if grid is None:
            log.info("no map: static background is learnt from the scans")
        else:
            log.info("map %s (%d x %d px at %.2f m) for static removal", grid.name, grid.shape[1], grid.shape[0],
                     grid.resolution)
        return TrackerCore(cfg["tracker"], setup.keys, grid)

    wants_map = use_map and cfg["tracker"]["static_removal"]
    return run_service("tracker", build, cfg, map_spec=map_spec if wants_map else None, needs_map=wants_map,
                       map_timeout=map_timeout, stop=stop)
