"""`run_service`: the whole life of a service process, so that each service's node.py is a few lines.

    def run(cfg: dict, map_spec: str | None = None, stop: threading.Event | None = None) -> int:
        def build(setup: ServiceSetup) -> PlannerCore:
            return PlannerCore(setup.grid, setup.search, setup.keys, cfg["planner"], timer=time.perf_counter)

        return run_service("planner", build, cfg, map_spec=map_spec, stop=stop)

In this order it owns:

1. the map: ``map_spec`` (a built-in world or a map file) is loaded; without one, a service that
   ``needs_map`` asks the bus's map queryable (the simulator or ``srs map serve``), waiting up to
   ``map_timeout`` for it. A map that cannot be had ends the service with the reason on stderr:
   exit code 2 for a map that does not load, 1 when nobody served one;
2. the core: ``build(setup)`` gets the config, keys, map and clock (`ServiceSetup`) and may attach
   adapters (`common.runtime.node.Adapter`: a web server, another middleware) and choose the pacing
   (`common.runtime.pacing`; default: tick on the run's clock). A core that cannot start raises
   `StartError` (exit code 2, its message on stderr);
3. the bus session (opened after the core is built when the map is local, so a refusal never
   appears on the bus) and its liveliness token ``<namespace>/@alive/<name>/<instance>``, declared
   only once the loop is ready (subscribed, latched values asked for, adapters started): alive
   means ready to work, so a launcher that waits for every token starts an episode no one misses;
4. the clock: sim time with ``bus.use_sim_time`` (the default), else wall time, or the ``clock`` given;
5. SIGINT/SIGTERM (they stop the loop), the visualisation tap when the launcher hosts a Rerun
   server (``SRS_RERUN_URL``: everything the service publishes is logged), and the one loop;
6. the goodbye: the core's ``on_stop`` messages go out, the adapters stop, ``stopped: {counters}``
   is logged and the bus closes.

This module imports the bus (zenoh): cores import `common.runtime`, which does not import it.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from typing import Any, Callable

from common.contract.clock import make_clock
from common.runtime.core import Core
from common.runtime.node import Adapter, ServiceLoop, StartError, install_stop_signals
from common.runtime.pacing import FollowClock, Pacing
from common.transport.bus import Bus, BusConfig, keys_from_section
from common.world.map_source import fetch_map, map_from_message, search_grid_for
from common.world.maps import MapError, OccupancyGrid, load_map

__all__ = ["ServiceSetup", "StartError", "run_service"]

VIZ_MAP_RETRY_S = 2.0  # how often a service without a map of its own asks the bus for one to draw on


class ServiceSetup:
    """What a core factory gets, and where it says what else the service needs."""

    def __init__(self, name: str, cfg: dict, grid: OccupancyGrid | None, clock):
        self.name, self.cfg, self.grid, self.clock = name, cfg, grid, clock
        self.keys = keys_from_section(cfg["bus"])
        self.adapters: list[Adapter] = []
        self.pacing: Pacing | None = None

    @property
    def search(self):
        """The shared SearchGrid of the map (cell size from [search]; built once per process)."""
        return search_grid_for(self.grid, self.cfg["search"])

    def attach(self, adapter: Adapter) -> None:
        """Run adapter beside the core in its loop (started in this order, stopped in reverse)."""
        self.adapters.append(adapter)

    def pace(self, pacing: Pacing) -> None:
        """Use this pacing instead of ticking on the run's clock."""
        self.pacing = pacing


def run_service(name: str, build: Callable[[ServiceSetup], Core], cfg: dict, *, map_spec: str | None = None,
                needs_map: bool = True, map_timeout: float = 30.0, instance: str | None = None, clock=None,
                stop: threading.Event | None = None) -> int:
    """Run one service until SIGINT/SIGTERM or ``stop`` is set; returns the exit code (module docstring)."""
    log = logging.getLogger(f"srs.{name}")
    keys = keys_from_section(cfg["bus"])
    bus: Bus | None = None

    def open_bus() -> Bus:
        return Bus(BusConfig.from_section(cfg["bus"]), name, instance or keys.rid, keys, announce=False)

    try:
        if map_spec is None and needs_map:
            bus = open_bus()
            try:
                grid = fetch_map(bus, keys, timeout=map_timeout, log=log)
            except MapError as exc:
                return _cannot_start(name, exc, 1)
        else:
            try:
                grid = load_map(map_spec) if map_spec else None
            except MapError as exc:
                return _cannot_start(name, exc, 2)
        setup = ServiceSetup(name, cfg, grid, clock or make_clock(cfg["bus"]["use_sim_time"]))
        try:
            core = build(setup)
        except StartError as exc:
            return _cannot_start(name, exc, 2)
        if bus is None:
            bus = open_bus()
        stop = stop or threading.Event()
        if threading.current_thread() is threading.main_thread():
            install_stop_signals(stop)
        viz = VizTap.from_env(keys, name, cfg, grid)
        loop = ServiceLoop(core, bus, keys, setup.pacing or FollowClock(setup.clock), stop=stop,
                           adapters=([viz] if viz is not None else []) + setup.adapters, log=log)
        try:
            loop.run()
        except StartError as exc:  # an adapter that could not start (the HMI's port in use)
            return _cannot_start(name, exc, 2)
        log.info("stopped: %s", loop.summary())
        return 0
    finally:
        if bus is not None:
            bus.close()


def _cannot_start(name: str, exc: Exception, code: int) -> int:
    # On stderr itself, not through logging: the log's handler may write elsewhere (an in-process `srs` call).
    print(f"srs {name}: error: {exc}", file=sys.stderr)
    return code


class VizTap(Adapter):
    """Logs everything the service publishes into the launcher's Rerun recording (SRS_RERUN_URL)."""

    def __init__(self, viz, grid: OccupancyGrid | None):
        self.viz, self.grid = viz, grid
        self._loop: ServiceLoop | None = None
        self._next_map_try = 0.0

    @classmethod
    def from_env(cls, keys, name: str, cfg: dict, grid: OccupancyGrid | None) -> "VizTap | None":
        if not os.environ.get("SRS_RERUN_URL"):
            return None
        from common.viz.logger import VizLogger

        viz = VizLogger.from_env(keys, name, cfg)
        return cls(viz, grid) if viz is not None else None

    def start(self, loop: ServiceLoop) -> None:
        self._loop = loop
        loop.taps.append(lambda key, msg: self.viz.log(key, msg, getattr(msg, "stamp", None)))
        if self.grid is not None:
            # One process logs the occupancy image: the one that serves the map.
            self.viz.set_map(self.grid, log_image=any(q.key == loop.keys.map for q in loop.core.queryables))

    def turn(self, now: float) -> None:
        """Per-cell layers need the search grid: a service without a map asks the bus until one answers."""
        if self.viz.grid is not None or time.monotonic() < self._next_map_try:
            return
        self._next_map_try = time.monotonic() + VIZ_MAP_RETRY_S
        from common.contract.messages import MapData

        replies: list[Any] = self._loop.bus.get(self._loop.keys.map, MapData, timeout=0.3)
        if replies:
            self.viz.set_map(map_from_message(replies[0]), log_image=False)

    def stop(self) -> None:
        self.viz.close()
