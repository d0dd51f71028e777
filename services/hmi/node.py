"""The HMI's bus side: the web server (`srs hmi`) and the virtual participant (`srs participant`).

This is the only module of the service that touches Zenoh. `run_hmi` opens the bus, gets the map
(``[hmi] world`` / ``--map``, else the map queryable), feeds every subscribed topic into the
server's inbox, and hands the server a publish function and the simulator's control queryable;
`run_participant` runs `ParticipantCore` with the standard node loop (`common.runtime.node`)
and stops the avatar when it leaves. In study mode the node also records every episode into the
session's folder (`EpisodeRecording`: a subscription to the whole namespace whose callback only
enqueues, drained by a thread that does nothing but feed a `common.viz.recorder.EpisodeRecorder`).

    run_hmi(cfg, map_spec=None)            # serves http://127.0.0.1:8080/ until SIGINT/SIGTERM
    run_participant(cfg, level=3, seed=7)
"""

from __future__ import annotations

import asyncio
import logging
import queue
import signal
import threading
import time

from common.contract.clock import SimClock, make_clock
from common.contract.messages import Clock, ControlReply, ControlRequest, EpisodeState
from common.runtime.node import run_core
from common.transport.bus import Bus, BusConfig, keys_from_section
from common.world.map_source import fetch_map, search_grid_for
from common.world.maps import load_map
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


class EpisodeRecording:
    """Study mode's recordings: every sample of the namespace, queued by the Zenoh callback and fed to an
    `EpisodeRecorder` by a thread of its own, so that Rerun logging never runs in Zenoh's thread or the page's loop."""

    # A minute or more of the simulator's output (scans, poses, truth, belief; < 100 MB): a recorder stalled longer
    # than that (a full disk) drops samples, counted, instead of growing without bound.
    MAX_QUEUED = 20_000
    POLL_S = 0.2  # how often the thread looks at the stop flag while nothing arrives

    def __init__(self, bus: Bus, keys, study, grid, cfg: dict):
        from common.viz.logger import preload
        from common.viz.recorder import EpisodeRecorder

        # rerun's import (1-3 s) now, before the page serves: the thread then keeps up from the first sample,
        # so the session folder it asks for at an episode's start is the one of that moment.
        preload()
        self.recorder = EpisodeRecorder(keys, study.recording_folder, cfg)
        self.recorder.set_map(grid)
        self.inbox: queue.Queue = queue.Queue(maxsize=self.MAX_QUEUED)
        self.dropped = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hmi-episode-recorder", daemon=True)
        self._thread.start()
        # Every key of the namespace: the recorder decodes by the key registry and skips what it does not draw.
        bus.subscribe(keys.everything, self._enqueue)
        # The episode already running (published only a few times a second): an episode that began before
        # the participant's session is known as such and not recorded into it.
        for state in bus.get(keys.episode_state, EpisodeState, timeout=0.5):
            self._enqueue(keys.episode_state, state)

    def _enqueue(self, key: str, payload) -> None:
        """A raw sample (bytes) or a decoded message."""
        try:
            self.inbox.put_nowait((key, payload))
        except queue.Full:
            self.dropped += 1

    def _feed(self, key: str, payload) -> None:
        if isinstance(payload, bytes):
            self.recorder.feed_payload(key, payload)
        else:
            self.recorder.feed(key, payload)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                key, payload = self.inbox.get(timeout=self.POLL_S)
            except queue.Empty:
                continue
            self._feed(key, payload)
        # Stopping: what was queued until now, not what keeps arriving; then the last file is finalised
        # (here, so the recorder is only ever touched by this thread).
        for _ in range(self.inbox.qsize()):
            self._feed(*self.inbox.get_nowait())
        self.recorder.close()

    def close(self, timeout_s: float = 30.0) -> None:
        """Record what is queued, then finalise the open recording (bounded by timeout_s)."""
        self._stop.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.warning("episode recorder did not finish in %.0f s: the last recording may lack its footer", timeout_s)
        log.info("episode recordings: %s, %d samples dropped", self.recorder.stats(), self.dropped)


def run_hmi(cfg: dict, map_spec: str | None = None, study_folder: str | None = None) -> int:
    keys = keys_from_section(cfg["bus"])
    hmi = cfg["hmi"]
    bus = Bus(BusConfig.from_section(cfg["bus"]), "hmi", keys.hid, keys)
    recording = None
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
            recording = EpisodeRecording(bus, keys, study, grid, cfg)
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
        if recording is not None:
            recording.close()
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
