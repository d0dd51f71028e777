"""The HMI's processes on the bus: the web page (`srs hmi`) and the virtual participant (`srs participant`).

The only module of the service that touches the bus; both processes are cores on
`common.runtime.service.run_service`. The map is ``[hmi] world`` / ``--map``, else the map queryable. `run` attaches the web
server (`services.hmi.server.HmiServer`, an adapter around the core's loop); `run_participant` runs
`ParticipantCore`, which stops the avatar when it leaves. In study mode the node also records every
episode into the session's folder (`EpisodeRecording`: a subscription to the whole namespace whose
callback only enqueues, drained by a thread that does nothing but feed a
`common.viz.recorder.EpisodeRecorder`, so that recording never slows the core's loop). Under a
launcher (``SRS_LAUNCH_ID``) the random page tokens (the person's and the operator's) are kept for the
launch (`services.hmi.access`, `TokenFile` removes them at a clean stop), so an HMI restarted after a
crash has the same addresses::

    run(cfg, map_spec=None)                # serves http://127.0.0.1:8080/?token=... until SIGINT/SIGTERM
    run_participant(cfg, level=3, seed=7)
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from pathlib import Path

from common.contract.messages import EpisodeState
from common.runtime.node import Adapter, ServiceLoop
from common.runtime.service import ServiceSetup, run_service
from common.transport.bus import keys_from_section
from services.hmi.access import kept_token, token_path
from services.hmi.core import HmiCore
from services.hmi.participant import ParticipantCore
from services.hmi.server import HmiServer

log = logging.getLogger("srs.hmi")


class EpisodeRecording(Adapter):
    """Study mode's recordings: every sample of the namespace, queued by the Zenoh callback and fed to an
    `EpisodeRecorder` by a thread of its own, so that Rerun logging never runs in Zenoh's thread or the core's loop."""

    # A minute or more of the simulator's output (scans, poses, truth, belief; < 100 MB): a recorder stalled longer
    # than that (a full disk) drops samples, counted, instead of growing without bound.
    MAX_QUEUED = 20_000
    POLL_S = 0.2  # how often the thread looks at the stop flag while nothing arrives

    def __init__(self, keys, study, grid, cfg: dict):
        from common.viz.logger import preload
        from common.viz.recorder import EpisodeRecorder

        # rerun's import (1-3 s) now, before the page serves: the thread then keeps up from the first sample,
        # so the session folder it asks for at an episode's start is the one of that moment.
        preload()
        self.keys = keys
        self.recorder = EpisodeRecorder(keys, study.recording_folder, cfg)
        self.recorder.set_map(grid)
        self.inbox: queue.Queue = queue.Queue(maxsize=self.MAX_QUEUED)
        self.dropped = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hmi-episode-recorder", daemon=True)

    def start(self, loop: ServiceLoop) -> None:
        keys = self.keys
        self._thread.start()
        # Every key of the namespace: the recorder decodes by the key registry and skips what it does not draw.
        loop.bus.subscribe(keys.everything, self._enqueue)
        # The episode already running (published only a few times a second): an episode that began before
        # the participant's session is known as such and not recorded into it.
        for state in loop.bus.get(keys.episode_state, EpisodeState, timeout=0.5):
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

    def stop(self, timeout_s: float = 30.0) -> None:
        """Record what is queued, then finalise the open recording (bounded by timeout_s)."""
        self._stop.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.warning("episode recorder did not finish in %.0f s: the last recording may lack its footer", timeout_s)
        log.info("episode recordings: %s, %d samples dropped", self.recorder.stats(), self.dropped)


class TokenFile(Adapter):
    """A launch's kept page token: removed at a clean stop (no HMI of this launch will need it again)."""

    def __init__(self, path: Path):
        self.path = path

    def stop(self) -> None:
        self.path.unlink(missing_ok=True)


def _launch_token(hmi: dict, setup: ServiceSetup, role: str) -> str:
    """The role's configured token; under a launcher, else, the launch's kept one; '' : a random one for this process."""
    param = "token" if role == "person" else f"{role}_token"
    launch_id = os.environ.get("SRS_LAUNCH_ID", "")
    if hmi[param] or not launch_id:
        return hmi[param]
    path = token_path(hmi["state_dir"], setup.keys.hid, launch_id, role)
    try:
        token = kept_token(path)
    except OSError as exc:
        log.warning("cannot keep the %s page's token in %s (%s): a restarted HMI will have another address", role, path, exc)
        return ""
    setup.attach(TokenFile(path))
    return token


def run(cfg: dict, map_spec: str | None = None, study_folder: str | None = None,
        stop: threading.Event | None = None) -> int:
    hmi = cfg["hmi"]

    def build(setup: ServiceSetup) -> HmiCore:
        study = None
        if study_folder is not None:
            from services.hmi.study import Study

            study = Study(study_folder, setup.grid, setup.search)
            setup.attach(EpisodeRecording(setup.keys, study, setup.grid, cfg))
        # A restarted HMI must not reuse the ids of the instructions it gave before.
        core = HmiCore(setup.grid, setup.search, setup.keys, hmi, detection_radius=cfg["search"]["human_detection_radius"],
                       id_prefix=f"{setup.keys.hid}-{int(time.time()) % 10**8}", study=study)
        page = dict(hmi, token=_launch_token(hmi, setup, "person"), operator_token=_launch_token(hmi, setup, "operator"))
        setup.attach(HmiServer(core, setup.grid, setup.search, page, study=study))
        return core

    return run_service("hmi", build, cfg, map_spec=map_spec or hmi["world"] or None,
                       instance=keys_from_section(cfg["bus"]).hid, stop=stop)


def run_participant(cfg: dict, level: int, seed: int, map_spec: str | None = None,
                    stop: threading.Event | None = None) -> int:
    def build(setup: ServiceSetup) -> ParticipantCore:
        log.info("virtual participant at level %d, seed %d, on %s", level, seed, setup.grid.name)
        return ParticipantCore(setup.grid, setup.search, setup.keys, cfg["hmi"], level=level, seed=seed,
                               detection_radius=cfg["search"]["human_detection_radius"],
                               robot_radius=cfg["search"]["robot_detection_radius"],
                               id_prefix=f"{setup.keys.hid}-p{seed}-{int(time.time()) % 10**8}")

    return run_service("participant", build, cfg, map_spec=map_spec or cfg["hmi"]["world"] or None,
                       instance=keys_from_section(cfg["bus"]).hid, stop=stop)
