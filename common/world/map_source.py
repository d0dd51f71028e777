"""Getting the map to a service: from a file or built-in world, or from the bus's map queryable.

The simulator (or `srs map serve` on a real robot) answers the ``srs/map`` queryable with a
`MapData` message, so services on other machines need no map files::

    grid = map_from_message(bus.get(keys.map, MapData)[0])
    msg = map_to_message(grid, stamp=0.0)
    grid = fetch_map(bus, keys, timeout=30.0)    # waits for the map server to come up
    search = search_grid_for(grid, cfg["search"]) # the one SearchGrid every service shares
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from common.contract.messages import MapData
from common.world.maps import MapError, OccupancyGrid


def map_to_message(grid: OccupancyGrid, stamp: float = 0.0) -> MapData:
    return MapData(stamp=stamp, name=grid.name, resolution=float(grid.resolution), origin_x=float(grid.origin[0]),
                   origin_y=float(grid.origin[1]), free=grid.free.astype(np.uint8),
                   origins={k: [float(v) for v in pose] for k, pose in grid.origins.items()})


def map_from_message(msg: MapData) -> OccupancyGrid:
    if msg.free.ndim != 2 or msg.free.size == 0:
        raise MapError(f"map message {msg.name!r}: empty grid")
    if not msg.resolution > 0:
        raise MapError(f"map message {msg.name!r}: resolution {msg.resolution} must be > 0")
    for name, pose in msg.origins.items():
        if len(pose) != 3:
            raise MapError(f"map message {msg.name!r}: origin {name} must be [x, y, theta]")
    return OccupancyGrid(free=msg.free.astype(bool), resolution=msg.resolution, origin=(msg.origin_x, msg.origin_y),
                         name=msg.name, origins={k: tuple(v) for k, v in msg.origins.items()})


def fetch_map(bus: Any, keys: Any, timeout: float = 30.0, log=None) -> OccupancyGrid:
    """Ask the map queryable until it answers (the map server may start after us)."""
    deadline = time.monotonic() + timeout
    warned = False
    while True:
        replies = bus.get(keys.map, MapData, timeout=1.0)
        if replies:
            return map_from_message(replies[0])
        if time.monotonic() > deadline:
            raise MapError(f"no map on {keys.map} after {timeout:.0f} s: is the simulator or `srs map serve` running?")
        if log is not None and not warned:
            log.info("waiting for the map on %s ...", keys.map)
            warned = True
        time.sleep(0.2)


def search_grid_for(grid: OccupancyGrid, search_params: dict[str, Any]):
    """The shared SearchGrid for a map (cell size from the [search] section; cached per process)."""
    from common.world.search_grid import SearchGrid

    key = (grid.content_hash, search_params["cell"])
    cached = _SEARCH_GRIDS.get(key)
    if cached is None:
        cached = _SEARCH_GRIDS[key] = SearchGrid(grid, cell=search_params["cell"])
    return cached


_SEARCH_GRIDS: dict[tuple, Any] = {}
