"""The per-process Rerun logger: bus messages into the run's shared recording, batched and rate-limited.

Every process that publishes on the bus can log what it publishes into ONE Rerun recording hosted
by ONE headless gRPC server (the launcher starts it, `common.viz.server.viewer_setup`); each
process uses its own ``rr.RecordingStream`` with the run's application id and recording id, so
the viewer merges them. The node runner calls ``VizLogger.log(key, msg, stamp)`` for every
message it publishes::

    preload()                                        # optional, before opening the bus: pay the imports now
    viz = VizLogger.from_env(keys, "planner", cfg)   # None unless SRS_RERUN_URL and SRS_RECORDING_ID are set
    if viz is not None:
        viz.set_map(grid)                            # the map image, and the SearchGrid for per-cell layers
        viz.log(keys.planner_tree, tree_msg, tree_msg.stamp)
        viz.stats()                                  # {"calls", "log_cpu_s", "cpu_fraction", ...}
        viz.close()

What each message draws is its handler's business (`common.viz.handlers`, by message class
name), where it is drawn `common.viz.frame`'s, how it looks `common.viz.style`'s; the logger
owns the connection, the ``sim_time`` timeline and the cost.

**Cost.** Python logging costs ~40 µs a call, so every message becomes one call per entity with
all its points batched. Each entity has a wall-clock rate limit ([viz] heavy_max_hz for trees
and images, light_max_hz for poses and scans, scalar_max_hz for plots); a message arriving too
early is kept as the entity's pending value and logged once the interval has passed (or at
``flush``), so the last state always reaches the recording. Heavy entities whose content did not
change are not logged again. Logging never raises into the caller: errors are counted in
``stats()`` and reported once per kind in the process log. `bench/bench_viz.py` measures it.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
import uuid
from collections import Counter
from pathlib import Path
from typing import Any, Callable

import numpy as np

from common.contract.params import SEARCH
from common.viz import VizError
from common.viz.frame import APP_ID, TIMELINE, image_transform
from common.viz.handlers import HANDLERS
from common.viz.params import VIZ
from common.viz.server import server_unreachable
from common.viz.style import DRAW_ORDER, LAYER_CLASSES, TRANSPARENT

log = logging.getLogger("srs.viz")

# How the launcher tells a service where the run's recording is (`VizLogger.from_env`).
ENV_URL = "SRS_RERUN_URL"
ENV_RECORDING_ID = "SRS_RECORDING_ID"


def new_recording_id() -> str:
    """A fresh recording id: one per run (the launcher's) or per recording file (the episode recorder's)."""
    return str(uuid.uuid4())


def preload() -> None:
    """Import rerun and pay pyarrow's first-conversion imports now (~1-3 s, holding the GIL).

    Call it before a service opens the bus when SRS_RERUN_URL is set: a VizLogger made afterwards
    then starts in milliseconds, instead of importing in its background thread while the service
    is already answering queries (imports hold the GIL, so the service's loop would stall)."""
    import rerun as rr

    rr.AnnotationContext([(0, "warm-up", TRANSPARENT)])


class VizLogger:
    """Logs bus messages into a shared Rerun recording (see the module docstring)."""

    def __init__(self, keys, app_id: str = APP_ID, recording_id: str | None = None, url: str | None = None,
                 save_path: str | Path | None = None, grid=None, params: dict | None = None,
                 search: dict | None = None, service: str = ""):
        if (url is None) == (save_path is None):
            raise VizError("VizLogger needs exactly one sink: url= (a running Rerun gRPC server) or save_path=")
        self.keys = keys
        self.service = service
        self.params = {**VIZ.defaults(), **(params or {})}
        self.search_params = SEARCH.defaults() if search is None else search
        self.rr: Any = None  # the rerun module and the stream, once the background start has finished
        self.recording: Any = None
        self.grid = None
        self.search_grid = None
        self._last_logged: dict[str, float] = {}  # entity -> monotonic time of its last log
        self._last_digest: dict[str, int] = {}
        self._pending: dict[str, tuple[float, Callable[[], None], int | None]] = {}
        self._waiting_for_map: dict[str, tuple[str, Any, float]] = {}  # handler name -> (key, msg, stamp)
        self._annotated: set[str] = set()
        self._styled: set[str] = set()
        self.handler_state: dict[str, Any] = {}  # what handlers remember between messages (common.viz.handlers)
        self._started = time.perf_counter()
        self._log_time = 0.0  # wall seconds inside log()
        self._log_cpu = 0.0  # CPU seconds of the calling thread inside log() (not inflated by a loaded machine)
        self.counters: Counter = Counter()
        self._reported: set[tuple[str, str]] = set()
        self._closed = False
        # Messages logged before the start has finished: the latest per (key, type), in order.
        self._early: dict[tuple[str, str], tuple[str, Any, float | None]] = {}
        self._map_image_due = None  # a grid whose image waits for the start
        # The start (importing rerun, ~1 s; pyarrow importing pandas on its first list conversion,
        # ~1 s more) runs in the background: a service's loop must not stall on it, it answers queries.
        self._ready = threading.Event()
        self._background: list[threading.Thread] = []
        self._in_background(lambda: self._start(app_id, recording_id, url, save_path), "start")
        if grid is not None:
            self.set_map(grid)

    def _start(self, app_id: str, recording_id: str | None, url: str | None, save_path) -> None:
        import rerun as rr

        recording = rr.RecordingStream(app_id, recording_id=recording_id)
        if url is not None:
            recording.connect_grpc(url)
        else:
            recording.save(save_path)
        rr.AnnotationContext([(0, "warm-up", TRANSPARENT)])  # pays pyarrow's pandas import here
        self.rr, self.recording = rr, recording
        self._ready.set()

    def wait_ready(self, timeout: float = 30.0) -> bool:
        """Wait until the background start has finished (tests, tools); False if it has not (or failed)."""
        return self._ready.wait(timeout)

    @classmethod
    def from_env(cls, keys, service: str, cfg: dict | None = None, grid=None) -> "VizLogger | None":
        """A logger into the launcher's recording, or None when SRS_RERUN_URL / SRS_RECORDING_ID are unset,
        [viz] enabled is false, or the server does not answer (reported, never raised)."""
        url, recording_id = os.environ.get(ENV_URL), os.environ.get(ENV_RECORDING_ID)
        params = (cfg or {}).get("viz")
        if not url or not recording_id or not {**VIZ.defaults(), **(params or {})}["enabled"]:
            return None
        why = server_unreachable(url)
        if why:
            # The SDK would buffer everything in memory while it keeps trying to connect.
            log.warning("%s: Rerun logging disabled: %s", service, why)
            return None
        try:
            return cls(keys, recording_id=recording_id, url=url, grid=grid, params=params,
                       search=(cfg or {}).get("search"), service=service)
        except Exception as exc:  # visualisation is optional: a broken viewer must not stop a service
            log.warning("%s: Rerun logging disabled, cannot connect to %s: %s", service, url, exc)
            return None

    # ----- the map ---------------------------------------------------------------------------
    def set_map(self, grid, log_image: bool = True) -> None:
        """Know the map: the SearchGrid for per-cell layers, and (once) the occupancy image at world/map.
        Every process logging the same static image is harmless but redundant: one (the simulator, or
        the launcher) is enough, the others can pass log_image=False."""
        try:
            from common.world.map_source import search_grid_for

            search_grid = search_grid_for(grid, self.search_params)
            if self.search_grid is not None and search_grid.hash != self.search_grid.hash:
                self._annotated.clear()  # another map: the layers' static placement is logged again
            self.grid, self.search_grid = grid, search_grid
            if log_image:
                if self._ready.is_set():
                    self._in_background(lambda: self._log_map_image(grid), "map image")
                else:
                    self._map_image_due = grid
            waiting, self._waiting_for_map = self._waiting_for_map, {}
            for key, msg, stamp in waiting.values():
                self.log(key, msg, stamp)
        except Exception as exc:
            self._report("set_map", exc)

    def _in_background(self, fn: Callable[[], None], what: str) -> None:
        def run() -> None:
            try:
                fn()
            except Exception as exc:
                self._report(what, exc)
        thread = threading.Thread(target=run, name=f"viz-{what}", daemon=True)
        thread.start()
        self._background.append(thread)

    def _log_map_image(self, grid) -> None:
        rr = self.rr
        # A class-id image (1 byte a pixel: 1.7 MB for the campus at 0.1 m), logged once, statically.
        free = np.ascontiguousarray(np.flipud(grid.free).astype(np.uint8))
        translation, scale = image_transform(grid.origin, grid.shape[0], grid.resolution)
        self.recording.log("world/map", rr.AnnotationContext(LAYER_CLASSES["world/map"]), static=True)
        self.recording.log("world/map", rr.Transform3D(translation=translation, scale=scale), static=True)
        self.recording.log("world/map", rr.SegmentationImage(free, draw_order=DRAW_ORDER["map"], opacity=1.0), static=True)
        self.counters["rerun_calls"] += 3

    def cell_image(self, entity: str, class_ids: np.ndarray, draw_order: float) -> None:
        """Log per-cell class ids [n_cells] (see LAYER_CLASSES) as an image over the map (needs set_map)."""
        rr, sg = self.rr, self.search_grid
        ny, nx = sg.shape
        if entity not in self._annotated:
            corner = (sg.origin[0] - sg.cell / 2, sg.origin[1] - sg.cell / 2)
            translation, scale = image_transform(corner, ny, sg.cell)
            self.recording.log(entity, rr.AnnotationContext(LAYER_CLASSES[entity]), static=True)
            self.recording.log(entity, rr.Transform3D(translation=translation, scale=scale), static=True)
            self._annotated.add(entity)
            self.counters["rerun_calls"] += 2
        image = np.zeros(ny * nx, dtype=np.uint8)
        image[sg.flat] = class_ids
        image = np.ascontiguousarray(np.flipud(image.reshape(ny, nx)))
        # Opacity 1: the colours' own alpha does the layering (Rerun would halve a stacked image's opacity).
        self.recording.log(entity, rr.SegmentationImage(image, draw_order=draw_order, opacity=1.0))
        self.counters["rerun_calls"] += 1

    def needs_grid(self, handler: str, key: str, msg, stamp: float, grid_hash: str, *per_cell: np.ndarray) -> bool:
        """True (and the message kept for later) when a per-cell message cannot be drawn yet; raises VizError
        when it is for another grid or its arrays do not have one value per cell."""
        if self.search_grid is None:
            self._waiting_for_map[handler] = (key, msg, stamp)
            self.counters["waiting_for_map"] += 1
            return True
        if grid_hash != self.search_grid.hash:
            self.counters["wrong_grid"] += 1
            raise VizError(f"{key}: grid hash {grid_hash[:12]} is not this map's search grid "
                           f"{self.search_grid.hash[:12]} (different map or cell size)")
        for values in per_cell:
            if values.shape != (self.search_grid.n_cells,):
                raise VizError(f"{key}: {values.shape} values, the search grid has {self.search_grid.n_cells} cells")
        return False

    # ----- logging -----------------------------------------------------------------------------
    def log(self, key: str, msg, stamp: float | None = None) -> None:
        """Log one bus message; never raises (errors are counted and reported once per kind)."""
        if self._closed:
            return
        t0, cpu0 = time.perf_counter(), time.thread_time()
        name = type(msg).__name__
        try:
            self.counters["calls"] += 1
            if not self._ready.is_set():
                if (key, name) in self._early:
                    self.counters["early_superseded"] += 1
                self._early.pop((key, name), None)
                self._early[(key, name)] = (key, msg, stamp)  # re-inserted: stays in arrival order
                return
            if self._early or self._map_image_due is not None:
                self._catch_up()
            self._run_due_pending()
            handler = HANDLERS.get(name)
            if handler is None:
                self.counters["ignored"] += 1
            else:
                handler(self, key, msg, float(msg.stamp if stamp is None else stamp))
        except Exception as exc:
            self._report(name, exc)
        finally:
            self._log_time += time.perf_counter() - t0
            self._log_cpu += time.thread_time() - cpu0

    def _catch_up(self) -> None:
        """Once started: the map image and the messages that arrived during the start (caller's thread)."""
        grid, self._map_image_due = self._map_image_due, None
        if grid is not None:
            self._log_map_image(grid)
        early, self._early = self._early, {}
        for key, msg, stamp in early.values():
            try:
                handler = HANDLERS.get(type(msg).__name__)
                if handler is None:
                    self.counters["ignored"] += 1
                else:
                    handler(self, key, msg, float(msg.stamp if stamp is None else stamp))
            except Exception as exc:
                self._report(type(msg).__name__, exc)

    def emit(self, entity: str, stamp: float, rate_hz: float, fn: Callable[[], None], digest: int | None = None) -> None:
        """Log ``fn()`` for an entity at ``stamp``, at most ``rate_hz`` (wall clock); a digest equal to the
        last logged one means nothing changed. A too-early value waits as the entity's pending value."""
        if digest is not None:
            newest = self._pending[entity][2] if entity in self._pending else self._last_digest.get(entity)
            if newest == digest:
                self.counters["unchanged"] += 1
                return
        now = time.monotonic()
        if now - self._last_logged.get(entity, -math.inf) < 1.0 / rate_hz:
            if entity in self._pending:
                self.counters["superseded"] += 1
            self._pending[entity] = (stamp, fn, digest)
            return
        self._pending.pop(entity, None)
        self._write(entity, stamp, fn, digest, now)

    def _write(self, entity: str, stamp: float, fn: Callable[[], None], digest: int | None, now: float) -> None:
        self.recording.set_time(TIMELINE, duration=stamp)
        fn()
        self._last_logged[entity] = now
        if digest is not None:
            self._last_digest[entity] = digest

    def _run_due_pending(self, force: bool = False) -> None:
        if not self._pending:
            return
        now = time.monotonic()
        heavy_period = 1.0 / self.params["heavy_max_hz"]
        for entity, (stamp, fn, digest) in list(self._pending.items()):
            # Pending values wait at most one heavy period: the strictest rate any entity has.
            if force or now - self._last_logged.get(entity, -math.inf) >= heavy_period:
                del self._pending[entity]
                self._write(entity, stamp, fn, digest, now)

    def event(self, stamp: float, text: str, level: str = "INFO") -> None:
        """One line in the `events` text log (never rate-limited)."""
        self.recording.set_time(TIMELINE, duration=stamp)
        self.recording.log("events", self.rr.TextLog(text, level=level))
        self.counters["rerun_calls"] += 1
        self.counters["events"] += 1

    def scalar(self, entity: str, stamp: float, value: float) -> None:
        if math.isfinite(value):
            self.emit(entity, stamp, self.params["scalar_max_hz"], lambda: self.log_entity(entity, self.rr.Scalars(value)))

    def style(self, entity: str, make_style: Callable[[], Any]) -> None:
        """Log an entity's constant components (colours, radii, draw order) once, statically."""
        if entity not in self._styled:
            self.recording.log(entity, make_style(), static=True)
            self._styled.add(entity)
            self.counters["rerun_calls"] += 1

    def log_entity(self, entity: str, archetype) -> None:
        """Log one archetype at an entity, at the current time (handlers call it inside ``emit``)."""
        self.recording.log(entity, archetype)
        self.counters["rerun_calls"] += 1

    def _report(self, where: str, exc: Exception) -> None:
        self.counters["errors"] += 1
        kind = (where, type(exc).__name__)
        if kind not in self._reported:
            self._reported.add(kind)
            log.warning("%s: Rerun logging of %s failed (%s: %s); further errors of this kind are only counted",
                        self.service or "viz", where, type(exc).__name__, exc)

    # ----- lifecycle ---------------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """Time spent logging (wall and CPU of the calling thread, and their fractions of the wall time since
        the logger was made), and counters: calls, rerun_calls, errors, ignored, unchanged, superseded, ..."""
        elapsed = time.perf_counter() - self._started
        return {"log_time_s": self._log_time, "log_cpu_s": self._log_cpu, "elapsed_s": elapsed,
                "fraction": self._log_time / elapsed if elapsed > 0 else 0.0,
                "cpu_fraction": self._log_cpu / elapsed if elapsed > 0 else 0.0,
                "pending": len(self._pending), "ready": self._ready.is_set(), **self.counters}

    def flush(self, timeout_s: float = 5.0) -> None:
        """Log every pending value and wait (bounded) until the data has left the process."""
        try:
            deadline = time.monotonic() + timeout_s
            # A short-lived process may close while the start still runs: wait for it (bounded).
            for thread in self._background:
                thread.join(max(0.0, deadline - time.monotonic()))
            if not self._ready.is_set():
                # The start failed (reported) or did not finish in time: what waited for it is lost, and said so.
                lost = len(self._early) + len(self._pending)
                if lost and any(t.is_alive() for t in self._background):
                    self.counters["dropped_unstarted"] += lost
                    log.warning("%s: Rerun did not start within %.1f s: %d messages waiting for it are not logged",
                                self.service or "viz", timeout_s, lost)
                return
            self._catch_up()
            self._run_due_pending(force=True)
            self.recording.flush(timeout_sec=max(0.1, deadline - time.monotonic()))
        except Exception as exc:  # a dead server makes flush fail; that is not the caller's problem
            self._report("flush", exc)

    def close(self, timeout_s: float = 5.0) -> None:
        """Flush (bounded by timeout_s) and disconnect; reports the logging cost in the process log."""
        if self._closed:
            return
        t0 = time.perf_counter()
        self.flush(timeout_s)
        self._closed = True
        if self.recording is not None:
            try:
                self.recording.disconnect()
            except Exception as exc:
                self._report("close", exc)
        stats = self.stats()
        log.info("%s: Rerun logging closed in %.2f s: %d messages, %d Rerun calls, %.1f %% CPU of the wall time, %d errors",
                 self.service or "viz", time.perf_counter() - t0, stats.get("calls", 0), stats.get("rerun_calls", 0),
                 100 * stats["cpu_fraction"], stats.get("errors", 0))
