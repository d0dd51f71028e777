"""Live Rerun visualisation shared by every service: one recording, one frame convention, one entity tree.

Every process that publishes on the bus can log what it publishes into ONE Rerun recording hosted
by ONE headless gRPC server (the launcher starts it, see `viewer_setup`); each process uses its
own ``rr.RecordingStream`` with the run's application id and recording id, so the viewer merges
them. The node runner calls ``VizLogger.log(key, msg, stamp)`` for every message it publishes::

    preload()                                        # optional, before opening the bus: pay the imports now
    viz = VizLogger.from_env(keys, "planner", cfg)   # None unless SRS_RERUN_URL and SRS_RECORDING_ID are set
    if viz is not None:
        viz.set_map(grid)                            # the map image, and the SearchGrid for per-cell layers
        viz.log(keys.planner_tree, tree_msg, tree_msg.stamp)
        viz.stats()                                  # {"calls", "log_cpu_s", "cpu_fraction", ...}
        viz.close()

The launcher side::

    recording_id = new_recording_id()
    server, url, finalize = viewer_setup("save", "run.rrd", port=9876, recording_id=recording_id)
    ... start the services with SRS_RERUN_URL=url, SRS_RECORDING_ID=recording_id ...
    ... stop the services (their loggers flush on exit) ...
    path = finalize()                                # "run.rrd" with the default layout, verified by `rerun rrd verify`

**The frame.** The map frame is REP-103 (x right/forward, y up, metres). Rerun's 2D views draw
with y down, like an image. Everything is logged in metres through one function,
`map_to_view`: ``(x, y) -> (x, -y)``; nothing else in the project converts. Images (the occupancy
grid, per-cell layers) are stored top row first (row 0 = highest y, so ``np.flipud`` of our
row-0-is-lowest-y arrays) and placed with a ``Transform3D`` from `image_transform`: translation
= the view position of the image's top-left corner, ``(x0, -(y0 + rows * pixel))``, scale = the
pixel size in metres. So a point at map ``(x, y)`` is drawn at ``(x, -y)`` whether it is a point,
a line or a pixel of an image, and layers from different services line up.

**Per-cell layers** (explored, claimed, reward) are class-id images, one byte a search cell, with
an ``AnnotationContext`` per entity giving each id its colour and alpha (`LAYER_CLASSES`; id 0 is
transparent), so toggling layers in the viewer shows belief and truth separately over the map.

**The entity tree** (all spatial entities under ``world``, which the default blueprint shows in
one Spatial2DView; everything is on the ``sim_time`` timeline, seconds from the message stamp):

    world/map                 occupancy grid (class-id image, static)            set_map / MapData
    world/robot/pose          heading arrow                                  Pose2D on robot_pose
    world/robot/footprint     footprint circle                               Pose2D on robot_pose
    world/robot/laser         scan end points in the map frame               LaserScan (+ latest pose, mount pose)
    world/tracks              tracked people, ids as labels, partner highlighted   PeopleTracks
    world/tracks/velocity     velocity arrows                                PeopleTracks
    world/truth/people        true people (separate layer; partner labelled) Truth
    world/truth/robot         true robot pose                                Truth
    world/truth/object        the hidden object (task mode)                  Truth
    world/truth/explored      truly explored cells (heavy)                   Truth
    world/belief/explored     robot's belief: robot / partner / instruction (heavy)   ExplorationMap
    world/belief/claimed      cells claimed by the person (heavy)            ExplorationMap
    world/reward              reward R heat map (heavy)                      RewardField
    world/planner/tree        S-RRT* tree edges (heavy)                      PlannerTree
    world/planner/path        selected path                                  Path
    world/planner/sources     source shapes coloured by sign and nature      SourceSet
    world/instructions        active instructions in their kinds' colours    InstructionSet
    plots/progress/{truth,belief,robot,human}                                Truth, ExplorationMap
    plots/planner/{plan_time_ms,nodes}                                       PlannerStats
    events                    text log: episode start/end, found, instructions, e-stops   EpisodeState, Instruction, ...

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
import shutil
import signal
import socket
import subprocess
import threading
import time
import zlib
from collections import Counter
from pathlib import Path
from typing import Any, Callable

import numpy as np

from common.contract import instructions
from common.contract.config import Param, declare, defaults
from common.transport.net import free_tcp_port

log = logging.getLogger("srs.viz")

VIZ = declare("viz", [
    Param("enabled", True, "", None, "log to Rerun when the launcher provides a server (SRS_RERUN_URL, SRS_RECORDING_ID)"),
    Param("heavy_max_hz", 2.0, "Hz", (0.05, 30.0), "max logging rate of heavy entities: tree, reward and explored images (wall clock)"),
    # 20 Hz looks smooth in the viewer and halves the cost of the 40 Hz sensor stream (bench/bench_viz.py).
    Param("light_max_hz", 20.0, "Hz", (0.1, 1000.0), "max logging rate of poses, scans, tracks, paths, shapes (wall clock)"),
    Param("scalar_max_hz", 10.0, "Hz", (0.1, 1000.0), "max logging rate of each time-series plot (wall clock)"),
    Param("scan_decimation", 2, "", (1, 100), "log every n-th laser beam"),
    Param("tree_max_edges", 5000, "", (1, 1_000_000), "at most this many S-RRT* edges are drawn (evenly subsampled beyond)"),
    Param("footprint_radius", 0.3, "m", (0.05, 5.0), "radius of the drawn robot footprint"),
    Param("server_memory_limit", "1GiB", "", None, "memory the gRPC server keeps for late-joining viewers (oldest data dropped beyond)"),
])

APP_ID = "srs-search"
# The documented entity tree (module docstring), for tests and docs.
ENTITY_PATHS = (
    "world/map", "world/robot/pose", "world/robot/footprint", "world/robot/laser", "world/tracks", "world/tracks/velocity",
    "world/truth/people", "world/truth/robot", "world/truth/object", "world/truth/explored", "world/belief/explored",
    "world/belief/claimed", "world/reward", "world/planner/tree", "world/planner/path", "world/planner/sources",
    "world/instructions", "plots/progress/truth", "plots/progress/belief", "plots/progress/robot", "plots/progress/human",
    "plots/planner/plan_time_ms", "plots/planner/nodes", "events",
)
TIMELINE = "sim_time"
ENV_URL = "SRS_RERUN_URL"
ENV_RECORDING_ID = "SRS_RECORDING_ID"

# The y axis flips between the map frame (y up) and Rerun's 2D view (y down); see the docstring.
_VIEW_FROM_MAP = np.array([1.0, -1.0])


def map_to_view(xy) -> np.ndarray:
    """Map-frame points [..., 2] (metres, y up) to Rerun 2D view coordinates (metres, y down)."""
    return (np.asarray(xy, dtype=np.float64) * _VIEW_FROM_MAP).astype(np.float32)


def image_transform(corner_xy: tuple[float, float], rows: int, pixel: float) -> tuple[list[float], list[float]]:
    """(translation, scale) of the Transform3D placing a top-row-first image whose lower-left corner is at
    map ``corner_xy``, with ``rows`` rows of ``pixel`` metres, so that its pixels cover their map area."""
    x0, y0 = corner_xy
    return [float(x0), float(-(y0 + rows * pixel)), 0.0], [float(pixel), float(pixel), 1.0]


class VizError(RuntimeError):
    """The Rerun server or viewer could not be started, or a recording could not be finalised."""


# --- colours (RGBA) -----------------------------------------------------------------------------

# Sources by (sign, nature): attractive green shades, repulsive red shades.
SOURCE_COLORS: dict[tuple[str, str], tuple[int, int, int, int]] = {
    ("attractive", "final"): (0, 200, 0, 255),
    ("attractive", "consumable"): (90, 220, 140, 255),
    ("attractive", "cumulative"): (170, 230, 60, 255),
    ("repulsive", "cumulative"): (230, 40, 40, 255),
    ("repulsive", "consumable"): (200, 60, 120, 255),
    ("repulsive", "final"): (150, 20, 20, 255),
}
# Source models defined over the whole map: their shape is the map's outline, which says nothing
# (the search reward is drawn as world/reward, obstacle proximity is the map itself).
MAP_WIDE_MODELS = ("grid_field", "obstacle_proximity")
ROBOT_COLOR = (40, 110, 255, 255)
LASER_COLOR = (255, 60, 60, 255)
TRACK_COLOR = (0, 190, 220, 255)
PARTNER_COLOR = (255, 140, 0, 255)
TRUTH_PERSON_COLOR = (170, 0, 200, 255)
TRUTH_PARTNER_COLOR = (255, 0, 170, 255)
OBJECT_COLOR = (255, 215, 0, 255)
PATH_COLOR = (255, 200, 0, 255)
TREE_COLOR = (120, 120, 160, 110)
# Per-cell layers are class-id images (1 byte a cell) with an AnnotationContext giving each id a
# colour with alpha; id 0 is transparent. Belief ids are ExplorationMap.explored's bits (bit 0
# robot, bit 1 inferred from the partner, bit 2 instruction), coloured by the highest bit set.
_BELIEF_BITS = (("robot", (60, 120, 255, 130)), ("partner", (255, 150, 40, 130)), ("instruction", (140, 140, 140, 130)))
# Truth ids are Truth.explored's bits: bit 0 seen by the robot, bit 1 by the person.
_TRUTH_BITS = (("robot", (0, 190, 90, 120)), ("person", (190, 0, 190, 120)))
TRANSPARENT = (0, 0, 0, 0)
# A perceptually ordered heat ramp (dark purple -> red -> yellow) for the reward.
_HEAT_ANCHORS = np.array([[40, 10, 90], [140, 30, 110], [220, 60, 60], [250, 150, 30], [250, 240, 120]], dtype=np.float64)
HEAT_LEVELS = 64  # reward classes 1..64; finer steps are invisible on a heat map
HEAT_ALPHA = 110  # the map's walls and the belief layers stay readable through it


def _bit_classes(bits) -> list[tuple[int, str, tuple]]:
    classes = [(0, "unexplored", TRANSPARENT)]
    for code in range(1, 2 ** len(bits)):
        names = [name for bit, (name, _) in enumerate(bits) if code >> bit & 1]
        top = max(bit for bit in range(len(bits)) if code >> bit & 1)
        classes.append((code, "+".join(names), bits[top][1]))
    return classes


def heat_palette(levels: int = HEAT_LEVELS) -> np.ndarray:
    """RGBA uint8 [levels, 4] from low to high."""
    position = np.linspace(0.0, len(_HEAT_ANCHORS) - 1, levels)
    low = np.minimum(np.floor(position).astype(int), len(_HEAT_ANCHORS) - 2)
    frac = (position - low)[:, None]
    rgb = _HEAT_ANCHORS[low] * (1 - frac) + _HEAT_ANCHORS[low + 1] * frac
    return np.concatenate([rgb, np.full((levels, 1), HEAT_ALPHA)], axis=1).astype(np.uint8)


def heat_classes(values: np.ndarray, vmax: float, levels: int = HEAT_LEVELS) -> np.ndarray:
    """Class ids uint8: 0 for NaN or values <= 0 (transparent), else 1..levels for (0, vmax]."""
    values = np.nan_to_num(np.asarray(values, dtype=np.float64), nan=0.0)
    ids = np.ceil(np.clip(values / vmax, 0.0, 1.0) * levels).astype(np.uint8)
    return np.where(values > 0, np.maximum(ids, 1), 0).astype(np.uint8)


# entity -> its classes (id, label, rgba), logged once as the entity's AnnotationContext.
LAYER_CLASSES: dict[str, list[tuple[int, str, tuple]]] = {
    "world/map": [(0, "blocked", (70, 70, 70, 255)), (1, "free", (235, 235, 235, 255))],
    "world/belief/explored": _bit_classes(_BELIEF_BITS),
    "world/truth/explored": _bit_classes(_TRUTH_BITS),
    "world/belief/claimed": [(0, "free", TRANSPARENT), (1, "claimed by the person", (140, 90, 40, 150))],
    "world/reward": [(0, "no reward", TRANSPARENT)] + [(i + 1, f"R {i + 1}/{HEAT_LEVELS} of log 2", tuple(int(c) for c in rgba))
                                                      for i, rgba in enumerate(heat_palette())],
}
# Draw order, back to front (Rerun draws higher values on top).
DRAW_ORDER = {"map": -30.0, "reward": -25.0, "truth_explored": -22.0, "belief_explored": -21.0, "claimed": -20.0,
              "tree": 5.0, "shapes": 10.0, "path": 15.0, "laser": 20.0, "people": 25.0, "robot": 30.0}
# Line widths and point radii in metres.
LINE_RADIUS, TREE_RADIUS, POINT_RADIUS, PERSON_RADIUS = 0.06, 0.025, 0.05, 0.3
HEADING_ARROW_M = 0.6
CIRCLE_SEGMENTS = 48  # a circle outline of 48 segments looks round at any zoom a user needs


def rgba32(colors) -> np.ndarray:
    """Colours (r, g, b, a) as Rerun's packed 0xRRGGBBAA uint32 (its cheapest colour input)."""
    c = np.asarray(colors, dtype=np.uint32).reshape(-1, 4)
    return (c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | c[:, 3]


_CIRCLE_ANGLES = np.linspace(0.0, 2 * math.pi, CIRCLE_SEGMENTS + 1)
_CIRCLE = np.stack([np.cos(_CIRCLE_ANGLES), np.sin(_CIRCLE_ANGLES)], axis=-1)  # closed unit circle


def shape_outline(shape) -> np.ndarray:
    """A closed polyline [k, 2] (map frame) around a `Shape` (circle or polygon)."""
    if shape.kind == "circle":
        return _CIRCLE * shape.r + [shape.x, shape.y]
    points = np.asarray(shape.points, dtype=np.float64).reshape(-1, 2)
    return np.concatenate([points, points[:1]], axis=0) if len(points) else points


# --- handlers, registered by message class name ---------------------------------------------------

Handler = Callable[["VizLogger", str, Any, float], None]
HANDLERS: dict[str, Handler] = {}


def handles(message_name: str) -> Callable[[Handler], Handler]:
    """Register a handler ``fn(viz, key, msg, stamp)`` for a message class (by its name)."""
    def register(fn: Handler) -> Handler:
        HANDLERS[message_name] = fn
        return fn
    return register


class VizLogger:
    """Logs bus messages into a shared Rerun recording (see the module docstring)."""

    def __init__(self, keys, app_id: str = APP_ID, recording_id: str | None = None, url: str | None = None,
                 save_path: str | Path | None = None, grid=None, params: dict | None = None,
                 search: dict | None = None, service: str = ""):
        if (url is None) == (save_path is None):
            raise VizError("VizLogger needs exactly one sink: url= (a running Rerun gRPC server) or save_path=")
        self.keys = keys
        self.service = service
        self.params = {**defaults("viz"), **(params or {})}
        if search is None:
            import common.contract.params  # noqa: F401  (declares [search])

            search = defaults("search")
        self.search_params = search
        self.rr: Any = None  # the rerun module and the stream, once the background start has finished
        self.recording: Any = None
        self.grid = None
        self.search_grid = None
        self._latest_pose = None  # the robot's latest Pose2D, for placing scans in the map frame
        self._last_logged: dict[str, float] = {}  # entity -> monotonic time of its last log
        self._last_digest: dict[str, int] = {}
        self._pending: dict[str, tuple[float, Callable[[], None], int | None]] = {}
        self._waiting_for_map: dict[str, tuple[str, Any, float]] = {}  # handler name -> (key, msg, stamp)
        self._annotated: set[str] = set()
        self._styled: set[str] = set()
        self._episode: tuple = ()
        self._planner_status = ""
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
        if not url or not recording_id or not {**defaults("viz"), **(params or {})}["enabled"]:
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
            self.emit(entity, stamp, self.params["scalar_max_hz"], lambda: self._log(entity, self.rr.Scalars(value)))

    def style(self, entity: str, make_style: Callable[[], Any]) -> None:
        """Log an entity's constant components (colours, radii, draw order) once, statically."""
        if entity not in self._styled:
            self.recording.log(entity, make_style(), static=True)
            self._styled.add(entity)
            self.counters["rerun_calls"] += 1

    def _log(self, entity: str, archetype) -> None:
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
                return  # the start failed (reported) or did not finish in time: nothing to flush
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


def _digest(*arrays: np.ndarray) -> int:
    crc = 0
    for array in arrays:
        crc = zlib.crc32(np.ascontiguousarray(array).view(np.uint8), crc)
    return crc


# --- the robot -----------------------------------------------------------------------------------
# Styles (colours, radii, draw order) are logged once, statically; frames carry only geometry,
# which is 3-8x cheaper per call than full archetypes (bench/bench_viz.py).

@handles("Pose2D")
def _log_pose(viz: VizLogger, key: str, msg, stamp: float) -> None:
    if key != viz.keys.robot_pose:
        viz.counters["ignored"] += 1
        return
    viz._latest_pose = msg
    rr, rate = viz.rr, viz.params["light_max_hz"]
    viz.style("world/robot/pose", lambda: rr.Arrows2D.from_fields(colors=rgba32([ROBOT_COLOR]), radii=LINE_RADIUS,
                                                                  draw_order=DRAW_ORDER["robot"]))
    viz.style("world/robot/footprint", lambda: rr.LineStrips2D.from_fields(colors=rgba32([ROBOT_COLOR]), radii=LINE_RADIUS,
                                                                           draw_order=DRAW_ORDER["robot"]))
    # Geometry is computed inside the closures: only when the entity is actually logged.
    viz.emit("world/robot/pose", stamp, rate, lambda: viz._log("world/robot/pose", rr.Arrows2D.from_fields(
        origins=map_to_view([[msg.x, msg.y]]),
        vectors=map_to_view(HEADING_ARROW_M * np.array([[math.cos(msg.theta), math.sin(msg.theta)]])))))
    viz.emit("world/robot/footprint", stamp, rate, lambda: viz._log("world/robot/footprint", rr.LineStrips2D.from_fields(
        strips=[map_to_view(_CIRCLE * viz.params["footprint_radius"] + [msg.x, msg.y])])))


@handles("LaserScan")
def _log_scan(viz: VizLogger, key: str, msg, stamp: float) -> None:
    pose = viz._latest_pose
    if pose is None:
        viz.counters["scan_without_pose"] += 1
        return
    rr = viz.rr
    viz.style("world/robot/laser", lambda: rr.Points2D.from_fields(colors=rgba32([LASER_COLOR]), radii=POINT_RADIUS,
                                                                   draw_order=DRAW_ORDER["laser"]))

    def draw() -> None:
        step = viz.params["scan_decimation"]
        ranges = np.asarray(msg.ranges[::step], dtype=np.float64)
        angles = msg.angles()[::step]
        hit = np.isfinite(ranges) & (ranges >= msg.range_min) & (ranges <= msg.range_max)
        ranges, angles = ranges[hit], angles[hit]
        # laser frame -> base frame (mount pose) -> map frame (the robot pose when the scan arrived)
        lx = msg.mount_x + ranges * np.cos(angles + msg.mount_theta)
        ly = msg.mount_y + ranges * np.sin(angles + msg.mount_theta)
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        points = map_to_view(np.stack([pose.x + c * lx - s * ly, pose.y + s * lx + c * ly], axis=-1))
        viz._log("world/robot/laser", rr.Points2D.from_fields(positions=points))
    viz.emit("world/robot/laser", stamp, viz.params["light_max_hz"], draw)


# --- people ----------------------------------------------------------------------------------------

@handles("PeopleTracks")
def _log_tracks(viz: VizLogger, key: str, msg, stamp: float) -> None:
    if msg.frame_id != "map":
        viz.counters["tracks_not_in_map_frame"] += 1
        return
    rr = viz.rr
    viz.style("world/tracks", lambda: rr.Points2D.from_fields(draw_order=DRAW_ORDER["people"]))
    viz.style("world/tracks/velocity", lambda: rr.Arrows2D.from_fields(radii=LINE_RADIUS, draw_order=DRAW_ORDER["people"]))

    def draw() -> None:
        tracks = msg.tracks
        xy = map_to_view(np.array([[t.x, t.y] for t in tracks], dtype=np.float64).reshape(-1, 2))
        velocity = map_to_view(np.array([[t.vx, t.vy] for t in tracks], dtype=np.float64).reshape(-1, 2))
        partner = np.array([t.partner or t.track_id == msg.partner_id for t in tracks], dtype=bool)
        colors = np.where(partner, rgba32([PARTNER_COLOR])[0], rgba32([TRACK_COLOR])[0]).astype(np.uint32)
        labels = [f"{'partner ' if p else ''}#{t.track_id}{'' if t.state == 'confirmed' else ' ' + t.state}"
                  for t, p in zip(tracks, partner)]
        radii = np.where(partner, PERSON_RADIUS * 1.3, PERSON_RADIUS).astype(np.float32)
        viz._log("world/tracks", rr.Points2D.from_fields(positions=xy, colors=colors, radii=radii, labels=labels))
        viz._log("world/tracks/velocity", rr.Arrows2D.from_fields(origins=xy, vectors=velocity, colors=colors))
    viz.emit("world/tracks", stamp, viz.params["light_max_hz"], draw)


# --- the simulator's truth and the episode -------------------------------------------------------------

@handles("Truth")
def _log_truth(viz: VizLogger, key: str, msg, stamp: float) -> None:
    rr, rate = viz.rr, viz.params["light_max_hz"]
    viz.style("world/truth/people", lambda: rr.Points2D.from_fields(radii=PERSON_RADIUS * 0.6, draw_order=DRAW_ORDER["people"]))

    def draw_people() -> None:
        people = msg.people
        viz._log("world/truth/people", rr.Points2D.from_fields(
            positions=map_to_view(np.array([[p.x, p.y] for p in people], dtype=np.float64).reshape(-1, 2)),
            colors=rgba32([TRUTH_PARTNER_COLOR if p.is_partner else TRUTH_PERSON_COLOR for p in people]),
            labels=[f"true {p.pid}" for p in people]))
    viz.emit("world/truth/people", stamp, rate, draw_people)
    if msg.robot is not None:
        robot = msg.robot
        viz.style("world/truth/robot", lambda: rr.Arrows2D.from_fields(colors=rgba32([TRUTH_PERSON_COLOR]),
                                                                       radii=LINE_RADIUS / 2, draw_order=DRAW_ORDER["robot"]))
        viz.emit("world/truth/robot", stamp, rate, lambda: viz._log("world/truth/robot", rr.Arrows2D.from_fields(
            origins=map_to_view([[robot.x, robot.y]]),
            vectors=map_to_view(HEADING_ARROW_M * np.array([[math.cos(robot.theta), math.sin(robot.theta)]])))))
    if msg.object_xy.size == 2:
        obj = map_to_view(msg.object_xy.reshape(1, 2))
        viz.emit("world/truth/object", stamp, rate, lambda: viz._log("world/truth/object", rr.Points2D(
            obj, colors=rgba32([OBJECT_COLOR]), radii=0.4, labels=["object"], draw_order=DRAW_ORDER["robot"])),
            digest=_digest(obj))
    for name, value in (("truth", msg.progress), ("robot", msg.robot_fraction), ("human", msg.human_fraction)):
        viz.scalar(f"plots/progress/{name}", stamp, value)
    explored = np.asarray(msg.explored)
    if viz.needs_grid("Truth", key, msg, stamp, msg.grid_hash, explored):
        return
    ids = (explored & 3).astype(np.uint8)
    viz.emit("world/truth/explored", stamp, viz.params["heavy_max_hz"],
             lambda: viz.cell_image("world/truth/explored", ids, DRAW_ORDER["truth_explored"]), digest=_digest(explored))


@handles("EpisodeState")
def _log_episode(viz: VizLogger, key: str, msg, stamp: float) -> None:
    state = (msg.episode_id, msg.phase, msg.found)
    if state == viz._episode:
        return
    previous, viz._episode = viz._episode, state
    if not previous or previous[:2] != state[:2]:
        viz.event(stamp, f"episode {msg.episode_id} {msg.phase}: {msg.setup}, {msg.mode} mode, world {msg.world}, "
                         f"origin {msg.origin}, seed {msg.seed}")
    if msg.found and (not previous or not previous[2]):
        viz.event(stamp, f"object found by {msg.found_by or '?'} at t = {msg.found_time:.1f} s "
                         f"(progress {100 * msg.progress:.1f} %)", level="WARN")


# --- exploration -----------------------------------------------------------------------------------

@handles("ExplorationMap")
def _log_exploration(viz: VizLogger, key: str, msg, stamp: float) -> None:
    viz.scalar("plots/progress/belief", stamp, msg.progress)
    explored, claimed = np.asarray(msg.explored), np.asarray(msg.claimed)
    if viz.needs_grid("ExplorationMap", key, msg, stamp, msg.grid_hash, explored):
        return
    ids = (explored & 7).astype(np.uint8)
    heavy = viz.params["heavy_max_hz"]
    viz.emit("world/belief/explored", stamp, heavy,
             lambda: viz.cell_image("world/belief/explored", ids, DRAW_ORDER["belief_explored"]), digest=_digest(explored))
    if claimed.size == explored.size:
        claimed_ids = (claimed != 0).astype(np.uint8)
        viz.emit("world/belief/claimed", stamp, heavy,
                 lambda: viz.cell_image("world/belief/claimed", claimed_ids, DRAW_ORDER["claimed"]), digest=_digest(claimed))


@handles("RewardField")
def _log_reward(viz: VizLogger, key: str, msg, stamp: float) -> None:
    reward = np.asarray(msg.reward)
    if viz.needs_grid("RewardField", key, msg, stamp, msg.grid_hash, reward):
        return
    ids = heat_classes(reward, math.log(2.0))  # R is in [0, log 2] (DESIGN.md §2.4)
    viz.emit("world/reward", stamp, viz.params["heavy_max_hz"],
             lambda: viz.cell_image("world/reward", ids, DRAW_ORDER["reward"]), digest=_digest(ids))


# --- planning --------------------------------------------------------------------------------------

@handles("PlannerTree")
def _log_tree(viz: VizLogger, key: str, msg, stamp: float) -> None:
    nodes = np.asarray(msg.nodes, dtype=np.float64).reshape(-1, 2)
    parents = np.asarray(msg.parents)
    if parents.shape != (len(nodes),):
        raise VizError(f"{key}: {len(nodes)} nodes but {parents.size} parent indices")
    rr = viz.rr
    viz.style("world/planner/tree", lambda: rr.LineStrips2D.from_fields(colors=rgba32([TREE_COLOR]), radii=TREE_RADIUS,
                                                                        draw_order=DRAW_ORDER["tree"]))

    def draw() -> None:
        child = np.flatnonzero((parents >= 0) & (parents < len(nodes)))
        limit = viz.params["tree_max_edges"]
        if child.size > limit:
            child = child[np.linspace(0, child.size - 1, limit).astype(np.int64)]
        segments = map_to_view(np.stack([nodes[child], nodes[parents[child]]], axis=1))  # [edges, 2 points, xy]
        viz._log("world/planner/tree", rr.LineStrips2D.from_fields(strips=segments))
    viz.emit("world/planner/tree", stamp, viz.params["heavy_max_hz"], draw, digest=_digest(msg.nodes, parents))


@handles("Path")
def _log_path(viz: VizLogger, key: str, msg, stamp: float) -> None:
    points = map_to_view(np.asarray(msg.points, dtype=np.float64).reshape(-1, 2))
    label = f"{msg.goal_kind or 'path'} {msg.length_m:.1f} m" + ("" if msg.valid else " (invalid)")
    rr = viz.rr
    viz.style("world/planner/path", lambda: rr.LineStrips2D.from_fields(colors=rgba32([PATH_COLOR]), radii=LINE_RADIUS * 1.5,
                                                                        draw_order=DRAW_ORDER["path"]))
    viz.emit("world/planner/path", stamp, viz.params["light_max_hz"],
             lambda: viz._log("world/planner/path", rr.LineStrips2D.from_fields(strips=[points], labels=[label])),
             digest=_digest(points, np.frombuffer(label.encode(), np.uint8)))


def _shapes_digest(items) -> int:
    return zlib.crc32(repr(items).encode())


@handles("SourceSet")
def _log_sources(viz: VizLogger, key: str, msg, stamp: float) -> None:
    drawn = [s for s in msg.sources if s.model not in MAP_WIDE_MODELS and (s.shape.kind == "polygon" or s.shape.r > 0)]
    outlines = [shape_outline(s.shape) for s in drawn]
    strips = [map_to_view(o) for o in outlines]
    colors = rgba32([SOURCE_COLORS.get((s.sign, s.nature), (200, 200, 200, 255)) for s in drawn])
    labels = [f"{s.sid} ({s.model}, {s.nature})" for s in drawn]
    rr = viz.rr
    viz.style("world/planner/sources", lambda: rr.LineStrips2D.from_fields(radii=LINE_RADIUS, draw_order=DRAW_ORDER["shapes"]))
    viz.emit("world/planner/sources", stamp, viz.params["light_max_hz"], lambda: viz._log(
        "world/planner/sources", rr.LineStrips2D.from_fields(strips=strips, colors=colors, labels=labels)),
        digest=_shapes_digest([(label, o.round(3).tolist()) for label, o in zip(labels, outlines)]))


@handles("PlannerStats")
def _log_planner_stats(viz: VizLogger, key: str, msg, stamp: float) -> None:
    viz.scalar("plots/planner/plan_time_ms", stamp, 1e3 * msg.plan_time_s)
    viz.scalar("plots/planner/nodes", stamp, float(msg.nodes))
    if msg.status != viz._planner_status:
        viz._planner_status = msg.status
        viz.event(stamp, f"planner: {msg.status or 'no status'}", level="INFO" if msg.status == "ok" else "WARN")


# --- instructions and safety ----------------------------------------------------------------------

@handles("InstructionSet")
def _log_instructions(viz: VizLogger, key: str, msg, stamp: float) -> None:
    active = msg.instructions
    outlines = [shape_outline(i.shape) for i in active]
    strips = [map_to_view(o) for o in outlines]
    kinds = [instructions.kind(i.kind) for i in active]  # each kind's colour and label (common.contract.instructions)
    colors = rgba32([(*k.colour, 255) for k in kinds])
    labels = [f"{k.label} ({i.id})" for k, i in zip(kinds, active)]
    rr = viz.rr
    viz.style("world/instructions", lambda: rr.LineStrips2D.from_fields(radii=LINE_RADIUS * 1.5, draw_order=DRAW_ORDER["shapes"]))
    viz.emit("world/instructions", stamp, viz.params["light_max_hz"], lambda: viz._log(
        "world/instructions", rr.LineStrips2D.from_fields(strips=strips, colors=colors, labels=labels)),
        digest=_shapes_digest([(label, o.round(3).tolist()) for label, o in zip(labels, outlines)]))


@handles("Instruction")
def _log_instruction(viz: VizLogger, key: str, msg, stamp: float) -> None:
    x, y = msg.shape.centroid()
    viz.event(stamp, f"instruction {msg.op} {msg.kind} {msg.id} at ({x:.1f}, {y:.1f}) from {msg.hid}")


@handles("InstructionStatus")
def _log_instruction_status(viz: VizLogger, key: str, msg, stamp: float) -> None:
    reason = f": {msg.reason}" if msg.reason else ""
    viz.event(stamp, f"{msg.consumer} {msg.state} instruction {msg.instruction_id}{reason}",
              level="WARN" if msg.state == "refused" else "INFO")


@handles("EStop")
def _log_estop(viz: VizLogger, key: str, msg, stamp: float) -> None:
    what = "E-STOP latched" if msg.latched else "e-stop released"
    viz.event(stamp, f"{what} by {msg.source or '?'}{': ' + msg.reason if msg.reason else ''}",
              level="ERROR" if msg.latched else "INFO")


@handles("MapData")
def _log_map_data(viz: VizLogger, key: str, msg, stamp: float) -> None:
    from common.world.map_source import map_from_message

    if viz.grid is None:
        viz.set_map(map_from_message(msg))


# --- the server and the viewer modes (for the launcher) ---------------------------------------------

def preload() -> None:
    """Import rerun and pay pyarrow's first-conversion imports now (~1-3 s, holding the GIL).

    Call it before a service opens the bus when SRS_RERUN_URL is set: a VizLogger made afterwards
    then starts in milliseconds, instead of importing in its background thread while the service
    is already answering queries (imports hold the GIL, so the service's loop would stall)."""
    import rerun as rr

    rr.AnnotationContext([(0, "warm-up", TRANSPARENT)])


def rerun_binary() -> str:
    """The real Rerun executable (not the .venv/bin/rerun Python wrapper, which would leave it orphaned)."""
    try:
        import rerun_cli

        candidate = Path(rerun_cli.__file__).parent / "rerun"
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return str(candidate)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if found is None:
        raise VizError("no rerun executable: install rerun-sdk (pip install rerun-sdk==0.41.0)")
    return found


def grpc_url(port: int, host: str = "127.0.0.1") -> str:
    return f"rerun+http://{host}:{port}/proxy"


def server_unreachable(url: str, timeout: float = 2.0) -> str:
    """'' if a TCP connection to the host:port of a rerun+http(s):// URL succeeds, else why not."""
    from urllib.parse import urlparse

    parsed = urlparse(url.replace("rerun+", "", 1))
    if not parsed.hostname or not parsed.port:
        return f"{url!r} is not a rerun+http://HOST:PORT/proxy URL"
    try:
        with socket.create_connection((parsed.hostname, parsed.port), timeout=timeout):
            return ""
    except OSError as exc:
        return f"no Rerun server at {parsed.hostname}:{parsed.port} ({exc.strerror or exc})"


def _wait_for_port(proc: subprocess.Popen, port: int, timeout: float, what: str, log_path: Path | None) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            tail = log_path.read_text(errors="replace")[-2000:] if log_path and log_path.exists() else ""
            raise VizError(f"{what} exited with code {proc.returncode} before listening on port {port}\n{tail}")
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    stop_server(proc)
    raise VizError(f"{what} did not listen on port {port} within {timeout:.0f} s")


def _start(args: list[str], log_path: Path | None, env: dict[str, str] | None = None) -> subprocess.Popen:
    # Its own session (process group), so stop_server can signal it and anything it starts.
    out = open(log_path, "ab") if log_path else subprocess.DEVNULL
    try:
        return subprocess.Popen([rerun_binary(), *args], stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True, env={**os.environ, **(env or {})})
    finally:
        if log_path:
            out.close()


def start_server(port: int, *, memory_limit: str | None = None, web_viewer_port: int | None = None,
                 log_path: str | Path | None = None, timeout: float = 15.0) -> subprocess.Popen:
    """A headless Rerun gRPC server on 127.0.0.1:port (with the web viewer on web_viewer_port if given),
    running once it accepts connections. Stop it with `stop_server`."""
    memory_limit = memory_limit or defaults("viz")["server_memory_limit"]
    args = ["--bind", "127.0.0.1", "--port", str(port), "--server-memory-limit", memory_limit, "--hide-welcome-screen"]
    args = (["--serve-web", "--web-viewer-port", str(web_viewer_port)] if web_viewer_port else ["--serve-grpc"]) + args
    log_path = Path(log_path) if log_path else None
    proc = _start(args, log_path)
    _wait_for_port(proc, port, timeout, "rerun server", log_path)
    return proc


def stop_server(proc: subprocess.Popen | None, timeout: float = 3.0) -> None:
    """Stop a process started here and its whole process group: SIGTERM, then SIGKILL after ``timeout``."""
    if proc is None:
        return
    for sig in (signal.SIGTERM, signal.SIGKILL):
        if not _group_alive(proc):
            return
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and _group_alive(proc):
            time.sleep(0.05)


def _group_alive(proc: subprocess.Popen) -> bool:
    proc.poll()  # reap the leader if it has exited, or it would count as alive
    try:
        os.killpg(proc.pid, 0)
    except ProcessLookupError:
        return False
    return True


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def default_viewer_mode() -> str:
    """'spawn' when a display exists, else 'save' (what `make demo` does)."""
    return "spawn" if has_display() else "save"


class _Saver:
    """Pulls everything the server holds into a stream file, then finalises it into a verified .rrd.

    A file streamed by ``rerun --save`` has no footer (``rerun rrd verify`` refuses it) until
    ``rerun rrd optimize`` rewrites it, which also compacts the chunks.
    """

    def __init__(self, url: str, path: Path, log_path: Path | None):
        self.path = path
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.stream = path.with_name(path.name + ".stream.rrd")
        self.stream.unlink(missing_ok=True)
        self.log_path = log_path
        # The puller also listens for SDKs (a rerun viewer always does): keep it on loopback, on a free port.
        self.proc = _start(["--save", str(self.stream), "--bind", "127.0.0.1", "--port", str(free_tcp_port()), url], log_path)

    def finalize(self, settle_s: float = 1.0, timeout_s: float = 30.0) -> Path:
        # Everything logged has reached the server by now (the loggers flushed on close); wait until
        # the stream file stops growing, which is when the puller has written all of it.
        deadline = time.monotonic() + timeout_s
        last, stable_since = -1, time.monotonic()
        while time.monotonic() < deadline:
            size = self.stream.stat().st_size if self.stream.exists() else 0
            if size != last:
                last, stable_since = size, time.monotonic()
            elif size > 0 and time.monotonic() - stable_since >= settle_s:
                break
            time.sleep(0.1)
        stop_server(self.proc)
        if not self.stream.exists() or self.stream.stat().st_size == 0:
            raise VizError(f"no data reached {self.stream}: did any service log to the server?")
        optimize_rrd(self.stream, self.path)
        verify_rrd(self.path)
        self.stream.unlink()
        return self.path


def optimize_rrd(source: str | Path, target: str | Path) -> None:
    """`rerun rrd optimize source -o target` (writes the footer a streamed file lacks)."""
    result = subprocess.run([rerun_binary(), "rrd", "optimize", str(source), "-o", str(target)],
                            capture_output=True, text=True, timeout=300)
    if result.returncode != 0:
        raise VizError(f"rerun rrd optimize {source} failed: {result.stderr[-2000:]}")


def verify_rrd(path: str | Path) -> None:
    """Raise VizError unless `rerun rrd verify` accepts the file."""
    result = subprocess.run([rerun_binary(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=300)
    if result.returncode != 0:
        raise VizError(f"rerun rrd verify {path} failed: {(result.stdout + result.stderr)[-2000:]}")


def _spawn_viewer(url: str, log_path: Path | None) -> subprocess.Popen:
    if not has_display():
        raise VizError("--viewer spawn needs a display (DISPLAY or WAYLAND_DISPLAY); use --viewer save FILE or web")
    # The native viewer connects to the run's server; closing it never affects the run.
    return _start(["--connect", url, "--port", str(free_tcp_port()), "--bind", "127.0.0.1"], log_path)


VIEWER_MODES = ("spawn", "connect", "web", "save", "none")


def viewer_setup(mode: str, arg: str | None = None, port: int = 9876, *, save_path: str | Path | None = None,
                 log_dir: str | Path | None = None, web_viewer_port: int = 9090, recording_id: str | None = None
                 ) -> tuple[subprocess.Popen | None, str | None, Callable[[], Path | None]]:
    """Host the run's Rerun server for a viewer mode; returns (server process, URL for SRS_RERUN_URL, finalize).

    * ``spawn``: headless server + a native viewer connected to it (needs a display);
    * ``connect URL``: no local server, the services log to URL (a viewer or server elsewhere);
    * ``web``: server with the web viewer on http://127.0.0.1:<web_viewer_port>;
    * ``save FILE``: headless server, everything saved to FILE;
    * ``none``: no visualisation (URL None: do not set SRS_RERUN_URL).

    ``save_path`` additionally saves the recording in spawn or web mode. With ``recording_id``, the
    default blueprint is sent into that recording once the server runs (`publish_blueprint`).
    ``finalize()``, called
    after the services have stopped, stops the server (a spawned viewer stays open with its
    data), finalises the saved file so that ``rerun rrd verify`` accepts it, and returns its path
    (or None when nothing is saved).
    """
    if mode not in VIEWER_MODES:
        raise VizError(f"viewer mode {mode!r}: expected one of {', '.join(VIEWER_MODES)}")
    log_dir = Path(log_dir) if log_dir else None
    if log_dir:
        log_dir.mkdir(parents=True, exist_ok=True)
    logs = (lambda name: log_dir / name) if log_dir else (lambda name: None)
    if mode == "none":
        return None, None, lambda: None
    if mode == "connect":
        if not arg:
            raise VizError("--viewer connect needs a URL, e.g. rerun+http://192.168.1.10:9876/proxy")
        url = grpc_url(int(arg)) if arg.isdigit() else arg
        if recording_id:
            publish_blueprint(url, recording_id)
        return None, url, lambda: None
    if mode == "save":
        if not arg:
            raise VizError("--viewer save needs a FILE.rrd")
        save_path = arg
    server = start_server(port, web_viewer_port=web_viewer_port if mode == "web" else None, log_path=logs("rerun_server.log"))
    url = grpc_url(port)
    try:
        viewer = _spawn_viewer(url, logs("rerun_viewer.log")) if mode == "spawn" else None
        saver = _Saver(url, Path(save_path), logs("rerun_saver.log")) if save_path else None
        if recording_id:
            publish_blueprint(url, recording_id)
    except Exception:
        stop_server(server)
        raise
    if mode == "web":
        log.info("Rerun web viewer: %s", web_viewer_url(web_viewer_port, url))
    if viewer is not None:
        log.info("Rerun viewer started (pid %d); closing it does not affect the run", viewer.pid)

    def finalize() -> Path | None:
        try:
            return saver.finalize() if saver else None
        finally:
            stop_server(server)
    return server, url, finalize


def web_viewer_url(web_viewer_port: int, url: str) -> str:
    """The page to open for --viewer web (the web viewer, pointed at the run's gRPC server)."""
    from urllib.parse import quote

    return f"http://127.0.0.1:{web_viewer_port}/?url={quote(url, safe='')}"


def publish_blueprint(url: str, recording_id: str, app_id: str = APP_ID) -> None:
    """Send the default blueprint (common.viz.blueprint) into the run's recording once."""
    import rerun as rr

    from common.viz.blueprint import send_blueprint

    recording = rr.RecordingStream(app_id, recording_id=recording_id)
    recording.connect_grpc(url)
    send_blueprint(recording)
    recording.flush(timeout_sec=5.0)
    recording.disconnect()


def new_recording_id() -> str:
    import uuid

    return str(uuid.uuid4())


__all__ = ["VIZ", "APP_ID", "TIMELINE", "VizLogger", "VizError", "map_to_view", "image_transform", "HANDLERS", "handles",
           "start_server", "stop_server", "viewer_setup", "publish_blueprint", "default_viewer_mode", "new_recording_id",
           "optimize_rrd", "verify_rrd", "grpc_url", "web_viewer_url", "VIEWER_MODES", "preload"]
