"""The HMI's bus side: the web server (`srs hmi`) and the virtual participant (`srs participant`).

This is the only module of the service that touches Zenoh. `run_hmi` opens the bus, gets the map
(``[hmi] world`` / ``--map``, else the map queryable), feeds every subscribed topic into the
server's inbox, and hands the server a publish function and the simulator's control queryable;
`run_participant` runs `ParticipantCore` with the standard node loop (`common.runtime.node`)
and stops the avatar when it leaves.

    run_hmi(cfg, map_spec=None)            # serves http://127.0.0.1:8080/ until SIGINT/SIGTERM
    run_participant(cfg, level=3, seed=7)
"""

from __future__ import annotations

import asyncio
import logging
import signal
import time

from common.bus import Bus, BusConfig, keys_from_section
from common.clock import SimClock, make_clock
from common.map_source import fetch_map, search_grid_for
from common.maps import load_map
from common.messages import Clock, ControlReply, ControlRequest
from common.runtime.node import run_core
from services.hmi.core import HmiCore
from services.hmi.participant import ParticipantCore
from services.hmi.server import HmiServer

log = logging.getLogger("srs.hmi")


def _map(bus: Bus, keys, spec: str | None):
    return load_map(spec) if spec else fetch_map(bus, keys, log=log)


def _publisher(bus: Bus, keys):
    """publish(outputs) that also serves the latest value of latched keys (instruction set, e-stop)."""
    served: set[str] = set()

    def publish(outputs) -> None:
        for key, msg in outputs:
            if key not in served:
                info = keys.info(key)
                if info is not None and info.latched:
                    bus.serve_latest(key)
                served.add(key)
            bus.publish(key, msg)

    return publish


def run_hmi(cfg: dict, map_spec: str | None = None, study_folder: str | None = None) -> int:
    keys = keys_from_section(cfg["bus"])
    hmi = cfg["hmi"]
    bus = Bus(BusConfig.from_section(cfg["bus"]), "hmi", keys.hid, keys)
    try:
        grid = _map(bus, keys, map_spec or hmi["world"] or None)
        search = search_grid_for(grid, cfg["search"])
        # A restarted HMI must not reuse the ids of the instructions it gave before.
        core = HmiCore(grid, search, keys, hmi, detection_radius=cfg["search"]["human_detection_radius"],
                       id_prefix=f"{keys.hid}-{int(time.time()) % 10**8}")
        clock = make_clock(cfg["bus"]["use_sim_time"])
        study = None
        if study_folder is not None:
            from services.hmi.study import Study

            study = Study(study_folder, grid, search)
        publish = _publisher(bus, keys)

        def control(request: ControlRequest) -> ControlReply | None:
            replies = bus.get(keys.sim_control, ControlReply, request)
            return replies[0] if replies else None

        server = HmiServer(core, grid, search, clock, publish, control, hmi, study=study)
        if isinstance(clock, SimClock):
            bus.subscribe_decoded(keys.sim_clock, Clock, lambda k, m: clock.update(m))
        for sub in core.subscriptions:
            bus.subscribe_decoded(sub.key, sub.msg_type, lambda k, m: server.inbox.put((k, m)))
            if sub.fetch_latest:  # late joiner: the latched values, before the first frame
                for msg in bus.get(sub.key, sub.msg_type, timeout=0.5):
                    server.inbox.put((sub.key, msg))
        asyncio.run(_serve(server))
    finally:
        bus.close()
    return 0


async def _serve(server: HmiServer) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    url = await server.start()
    log.info("HMI at %s (level %d)", url, server.core.level)
    print(f"HMI serving on {url}", flush=True)
    try:
        await stop.wait()
    finally:
        await server.stop()


def run_participant(cfg: dict, level: int, seed: int, map_spec: str | None = None) -> int:
    keys = keys_from_section(cfg["bus"])
    bus = Bus(BusConfig.from_section(cfg["bus"]), "participant", keys.hid, keys)
    grid = _map(bus, keys, map_spec or cfg["hmi"]["world"] or None)
    search = search_grid_for(grid, cfg["search"])
    core = ParticipantCore(grid, search, keys, cfg["hmi"], level=level, seed=seed,
                           detection_radius=cfg["search"]["human_detection_radius"],
                           id_prefix=f"{keys.hid}-p{seed}-{int(time.time()) % 10**8}")
    log.info("virtual participant at level %d, seed %d, on %s", level, seed, grid.name)
    run_core(core, bus, make_clock(cfg["bus"]["use_sim_time"]), keys, cfg=cfg)
    log.info("participant stopped: %s", core.stats())
    return 0
