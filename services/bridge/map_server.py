"""`srs map serve MAP`: answer the map queryable when no simulator runs (a real robot, a replay).

Any map `common.world.maps.load_map` reads — a built-in world, a ROS map_server .yaml (the map the robot's
localiser uses) or a vector .toml — is encoded once and served on `keys.map`, so every service's
`fetch_map` gets it::

    srs map serve ~/maps/lab.yaml --set bus.connect='["tcp/192.168.1.10:7447"]'

The ``srs map`` group belongs to `app.map_cli`; it adds this subcommand with
``add_map_serve_parser(commands)``.
"""

from __future__ import annotations

import argparse
import logging
import threading

log = logging.getLogger("srs.map_serve")


def add_map_serve_parser(map_subparsers) -> argparse.ArgumentParser:
    """Add ``serve`` to the ``srs map`` subcommands."""
    from app.cli import add_config_options

    p = map_subparsers.add_parser(
        "serve", help="serve a map on the map queryable (no simulator needed)",
        description="Load a map (built-in world, ROS map_server .yaml, vector .toml) and answer the map "
                    "queryable with it until stopped, so services on any host can fetch it.")
    p.add_argument("map", metavar="NAME|FILE", help="built-in world or a .yaml / .toml map file")
    add_config_options(p)
    p.set_defaults(func=serve_map_main)
    return p


def serve_map_main(args: argparse.Namespace) -> int:
    from app.cli import effective_config, setup_logging
    from common.contract import codec
    from common.runtime.node import install_stop_signals
    from common.transport.bus import Bus, BusConfig, keys_from_section
    from common.world.map_source import map_to_message
    from common.world.maps import MapError, load_map

    setup_logging(args.log_level, "map")
    cfg = effective_config(args)
    try:
        grid = load_map(args.map)
    except MapError as exc:
        log.error("cannot load map %s: %s", args.map, exc)
        return 2
    payload = codec.encode(map_to_message(grid, stamp=0.0))
    keys = keys_from_section(cfg["bus"])
    bus = Bus(BusConfig.from_section(cfg["bus"]), "map", keys.rid, keys)
    served = [0]

    def answer(_request: bytes | None) -> bytes:
        served[0] += 1
        return payload

    bus.serve(keys.map, answer)
    log.info("serving %s (%d x %d px at %.3f m, %.0f m² free) on %s", grid.name, grid.shape[1], grid.shape[0],
             grid.resolution, grid.free_area_m2, keys.map)
    stop = threading.Event()
    install_stop_signals(stop)
    stop.wait()
    log.info("stopping after %d map requests", served[0])
    bus.close()
    return 0
