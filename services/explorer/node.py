"""The explorer as a process on the bus (`srs explorer`): its core on `common.runtime.service.run_service`.

    srs explorer --map campus                 # map from a built-in world or a file
    srs explorer                              # map from the srs/map queryable (sim or `srs map serve`)

The only file of the service that touches the bus. It injects the wall-clock timer that measures
the reward update (``last_update_ms`` in the stats). The map and reward keys are latched: the loop
serves their latest values to late joiners. The state file is ``[explorer] state_dir`` /
``<robot id>-<grid hash>.npz``, one per world (see `services.explorer.state`).
"""

from __future__ import annotations

import logging
import threading
import time

from common.runtime.service import ServiceSetup, run_service
from services.explorer.core import ExplorerCore
from services.explorer.state import StateStore, default_state_path

log = logging.getLogger("srs.explorer")


def run(cfg: dict, map_spec: str | None = None, stop: threading.Event | None = None) -> int:
    def build(setup: ServiceSetup) -> ExplorerCore:
        explorer, search = cfg["explorer"], setup.search
        store = StateStore(default_state_path(setup.keys.rid, search.hash, explorer["state_dir"])) if explorer["persist"] else None
        core = ExplorerCore(search, setup.keys, explorer, cfg["search"], store=store, timer=time.perf_counter)
        log.info("explorer on %s: %d cells of %.1f m (%s), state %s", setup.grid.name, search.n_cells, search.cell,
                 search.hash[:12], store.path if store else "not kept")
        return core

    return run_service("explorer", build, cfg, map_spec=map_spec, stop=stop)
