"""The planner as a process on the bus (`srs planner`): its core on `common.runtime.service.run_service`.

    srs planner --map campus             # map from a built-in world or a file
    srs planner                          # map from the srs/map queryable (sim or `srs map serve`)

The only file of the service that touches the bus. It injects the wall-clock timer that enables the
per-plan time budget (``planner.time_budget``); the core's own time is the run's clock (sim time
with ``bus.use_sim_time``, the default; ``--set bus.use_sim_time=false`` on a real robot). Path,
tree, sources and stats are latched keys: late joiners get them.
"""

from __future__ import annotations

import logging
import threading
import time

from common.runtime.service import ServiceSetup, run_service
from services.planner.core import PlannerCore

log = logging.getLogger("srs.planner")


def run(cfg: dict, map_spec: str | None = None, stop: threading.Event | None = None) -> int:
    def build(setup: ServiceSetup) -> PlannerCore:
        core = PlannerCore(setup.grid, setup.search, setup.keys, cfg["planner"], timer=time.perf_counter)
        core.warm_up()
        log.info("planner on %s: %d nodes per plan at %.1f Hz, cmd_vel at %.0f Hz", setup.grid.name,
                 cfg["planner"]["nodes"], cfg["planner"]["replan_hz"], cfg["planner"]["control_hz"])
        return core

    return run_service("planner", build, cfg, map_spec=map_spec, stop=stop)
