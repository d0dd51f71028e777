"""`srs map serve MAP`: answer the map queryable when no simulator runs (a real robot, a replay).

Any map `common.world.maps.load_map` reads — a built-in world, a ROS map_server .yaml (the map the robot's
localiser uses) or a vector .toml — is served on `keys.map` by `MapServerCore` (a service on
`common.runtime.service.run_service`), so every service's `fetch_map` gets it::

    srs map serve ~/maps/lab.yaml --set bus.connect='["tcp/192.168.1.10:7447"]'

The ``srs map`` group belongs to `app.map_cli`; it adds this subcommand with
``add_map_serve_parser(commands)``.
"""

from __future__ import annotations

import argparse
import logging

from common.runtime.core import Core, Queryable

log = logging.getLogger("srs.map")


class MapServerCore(Core):
    """Answers the map queryable with one map."""

    name = "map"

    def __init__(self, grid, keys):
        from common.world.map_source import map_to_message

        self._message = map_to_message(grid, stamp=0.0)
        self.requests = 0
        self.queryables = [Queryable(keys.map, None, self._answer)]

    def _answer(self, _request, now: float):
        self.requests += 1
        return self._message

    def stats(self) -> dict:
        return {"map_requests": self.requests}


def add_map_serve_parser(map_subparsers) -> argparse.ArgumentParser:
    """Add ``serve`` to the ``srs map`` subcommands."""
    from app.options import add_config_options

    p = map_subparsers.add_parser(
        "serve", help="serve a map on the map queryable (no simulator needed)",
        description="Load a map (built-in world, ROS map_server .yaml, vector .toml) and answer the map "
                    "queryable with it until stopped, so services on any host can fetch it.")
    p.add_argument("map", metavar="NAME|FILE", help="built-in world or a .yaml / .toml map file")
    add_config_options(p)
    p.set_defaults(func=serve_map_main)
    return p


def serve_map_main(args: argparse.Namespace) -> int:
    from app.options import effective_config, setup_logging
    from common.runtime.service import ServiceSetup, run_service

    setup_logging(args.log_level, "map")
    cfg = effective_config(args)

    def build(setup: ServiceSetup) -> MapServerCore:
        grid = setup.grid
        log.info("serving %s (%d x %d px at %.3f m, %.0f m² free) on %s", grid.name, grid.shape[1], grid.shape[0],
                 grid.resolution, grid.free_area_m2, setup.keys.map)
        return MapServerCore(grid, setup.keys)

    return run_service("map", build, cfg, map_spec=args.map)
