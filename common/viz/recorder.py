"""One Rerun recording per episode, from the bus: what a study keeps next to its JSON lines and CSV.

`EpisodeRecorder` is fed bus messages (decoded, or raw payloads it decodes by the key registry)
and logs them through `common.viz.logger.VizLogger` into ``<out_dir>/episode-<episode id>.rrd``, one
file and one recording id per episode, each with the default blueprint
(`common.viz.blueprint.send_blueprint`), so a finished file opens in the viewer with the usual
layout and ``rerun rrd verify`` accepts it::

    recorder = EpisodeRecorder(keys, "study/p07-20261212T101500Z", cfg)   # cfg: [viz] and [search] sections
    recorder.set_map(grid)                       # per-cell layers and the map image in every recording
    recorder.feed_payload(key, payload)          # raw bytes from Bus.subscribe (decoded by the key's type)
    recorder.feed(keys.episode_state, state)     # or decoded messages
    recorder.stats()                             # {"recordings": 2, "recorded": ..., "errors": 0, ...}
    recorder.close()                             # finalises the open recording

Episode boundaries come from `EpisodeState`: a new ``episode_id`` closes the open recording
(which finalises its file) and opens the next one; messages before the first episode are counted
and dropped. A finished episode's recording stays open for ``FINISH_LINGER_S`` of message time
after the finish (a Truth or a path published in the same tick may arrive just after the
episode's state), then it is closed; what arrives afterwards, until the next episode, is counted
as ``outside_recordings`` (as is what arrives during an episode that is not recorded). ``out_dir``
may be a callable returning the folder (or None: do not record this episode), asked once when the
recorder first sees an episode — the study's session folder exists only once a participant has
begun, so an episode already running then is not recorded into it.

Files are never overwritten: the name is claimed with an exclusive create, and an existing
``episode-<id>.rrd`` (a restarted simulator reuses its ids) gets ``-1``, ``-2``, ... appended.
Types without a Rerun handler (Clock, Twist, Odometry, ...) are skipped before decoding. Nothing
raises into the caller: bad payloads, unknown keys and failed files are counted in `stats()` and
reported once per kind in the process log. Opening a recording waits (bounded) for the logger's
background start, so a new episode's first messages are kept rather than superseded; only the
first opening in a process pays rerun's import (~1-2 s; `common.viz.logger.preload()` pays it earlier).
The HMI node runs one in study mode (`srs hmi --study FOLDER`, docs/hmi.md), in a thread of its own.
"""

from __future__ import annotations

import logging
import re
from collections import Counter
from pathlib import Path
from typing import Any, Callable

from common.contract import codec
from common.contract.messages import EpisodeState  # importing common.contract.messages also fills codec.MESSAGE_TYPES
from common.viz.handlers import HANDLERS
from common.viz.logger import VizLogger, new_recording_id

log = logging.getLogger("srs.viz.recorder")

# Messages of the finishing tick may arrive after the finished EpisodeState, and the planner's and
# explorer's answers to the last scans come later still; 1 s of message time covers them (the truth
# comes at 10 Hz, the episode state at 1 Hz) without recording the idle time after the episode.
FINISH_LINGER_S = 1.0
# A new logger is started in the background; waiting this long for it keeps an episode's first
# messages (the import of rerun, paid once per process, takes 1-3 s on a loaded machine).
START_WAIT_S = 15.0
CLOSE_TIMEOUT_S = 10.0  # finalising writes the pending values and the footer to a local file: well under a second
_UNSAFE_FILE_CHARS = re.compile(r"[^A-Za-z0-9_.-]")
# Every counter `stats()` reports, zero until it happens.
COUNTERS = ("recordings", "recorded", "before_episode", "outside_recordings", "unknown_key", "not_drawn", "bad_payloads",
            "episodes_not_recorded", "errors", "viz_errors")


def recording_name(episode_id: str) -> str:
    """The file name of an episode's recording (characters a file name cannot safely hold become '_')."""
    return f"episode-{_UNSAFE_FILE_CHARS.sub('_', episode_id)}.rrd"


def claim_new_file(folder: Path, name: str) -> Path:
    """Create ``folder/name`` exclusively (``stem-1.rrd``, ``stem-2.rrd``, ... when taken) and return it."""
    folder.mkdir(parents=True, exist_ok=True)
    stem, suffix = name.rsplit(".", 1)
    candidate, n = folder / name, 0
    while True:
        try:
            with open(candidate, "x"):
                return candidate
        except FileExistsError:
            n += 1
            candidate = folder / f"{stem}-{n}.{suffix}"


class EpisodeRecorder:
    """Bus messages -> one Rerun file per episode (see the module docstring)."""

    def __init__(self, keys, out_dir: str | Path | Callable[[], Path | None], cfg: dict | None = None):
        self.keys = keys
        self._out_dir = out_dir if callable(out_dir) else (lambda folder=Path(out_dir): folder)
        cfg = cfg or {}
        self.viz_params, self.search_params = cfg.get("viz"), cfg.get("search")
        self.grid = None
        self.episode_id = ""  # the episode being recorded, or the last one seen
        self.viz: VizLogger | None = None
        self.path: Path | None = None
        self.paths: list[Path] = []  # every recording opened, in order
        self._finished_at: float | None = None  # stamp of the open episode's finished state
        self._types: dict[str, type | None] = {}  # key -> its message class (None: not a registry key)
        self.counters: Counter = Counter(dict.fromkeys(COUNTERS, 0))
        self._reported: set[tuple[str, str]] = set()

    def set_map(self, grid) -> None:
        """The occupancy grid, given to every recording (the map image, and the grid for per-cell layers)."""
        self.grid = grid
        if self.viz is not None:
            self.viz.set_map(grid)

    # --- input ------------------------------------------------------------------------------------

    def feed_payload(self, key: str, payload: bytes) -> None:
        """A raw bus sample: decoded by the message type the key registry gives its key; never raises."""
        try:
            cls = self._message_type(key)
            if cls is None:
                self.counters["unknown_key"] += 1
                return
            if cls.__name__ not in HANDLERS and cls is not EpisodeState:
                self.counters["not_drawn"] += 1  # no layer shows it: skip the decoding
                return
            msg = codec.decode(payload, cls)
        except codec.DecodeError as exc:
            self.counters["bad_payloads"] += 1
            self._report("decode", exc)
            return
        except Exception as exc:
            self._report("feed_payload", exc)
            return
        self.feed(key, msg)

    def feed(self, key: str, msg: Any) -> None:
        """A decoded bus message; never raises."""
        try:
            if isinstance(msg, EpisodeState):
                self._on_episode_state(msg)
            if self.viz is None:
                self.counters["outside_recordings" if self.episode_id else "before_episode"] += 1
                return
            stamp = getattr(msg, "stamp", None)
            if self._finished_at is not None and stamp is not None and stamp > self._finished_at + FINISH_LINGER_S:
                self._close_current()
                self.counters["outside_recordings"] += 1
                return
            self.viz.log(key, msg)
            self.counters["recorded"] += 1
        except Exception as exc:
            self._report("feed", exc)

    def _message_type(self, key: str) -> type | None:
        if key not in self._types:
            info = self.keys.info(key)
            self._types[key] = codec.MESSAGE_TYPES.get(info.message) if info is not None and info.kind == "pub" else None
        return self._types[key]

    # --- episodes ---------------------------------------------------------------------------------

    def _on_episode_state(self, state: EpisodeState) -> None:
        if state.episode_id and state.episode_id != self.episode_id:
            self._close_current()
            self.episode_id = state.episode_id
            self._open(state.episode_id)
        if self.viz is not None and state.phase == "finished" and self._finished_at is None:
            self._finished_at = state.stamp

    def _open(self, episode_id: str) -> None:
        try:
            folder = self._out_dir()
            if folder is None:
                self.counters["episodes_not_recorded"] += 1
                log.info("episode %s is not recorded (no folder for it)", episode_id)
                return
            path = claim_new_file(Path(folder), recording_name(episode_id))
            viz = VizLogger(self.keys, recording_id=new_recording_id(), save_path=path, params=self.viz_params,
                            search=self.search_params, service=f"episode recorder ({episode_id})")
            if not viz.wait_ready(START_WAIT_S):
                self._report("open", TimeoutError(f"the Rerun logger for {path} did not start in {START_WAIT_S:.0f} s"))
            else:
                from common.viz.blueprint import send_blueprint

                send_blueprint(viz.recording)
            if self.grid is not None:
                viz.set_map(self.grid)
        except Exception as exc:
            self.counters["episodes_not_recorded"] += 1
            self._report("open", exc)
            return
        self.viz, self.path, self._finished_at = viz, path, None
        self.paths.append(path)
        self.counters["recordings"] += 1
        log.info("recording episode %s into %s", episode_id, path)

    def _close_current(self) -> None:
        viz, self.viz, self._finished_at = self.viz, None, None
        if viz is None:
            return
        try:
            viz.close(CLOSE_TIMEOUT_S)
            self.counters["viz_errors"] += viz.stats().get("errors", 0)
            log.info("episode %s recorded in %s", self.episode_id, self.path)
        except Exception as exc:
            self._report("close", exc)

    def close(self) -> None:
        """Finalise the open recording (if any); never raises."""
        self._close_current()

    # --- reporting --------------------------------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        """`COUNTERS` (viz_errors: the logging errors of closed recordings), the episode and the open file."""
        return {"episode": self.episode_id, "path": str(self.path) if self.viz is not None else "", **self.counters}

    def _report(self, where: str, exc: Exception) -> None:
        self.counters["errors"] += 1
        kind = (where, type(exc).__name__)
        if kind not in self._reported:
            self._reported.add(kind)
            log.warning("episode recorder: %s failed (%s: %s); further errors of this kind are only counted",
                        where, type(exc).__name__, exc)


__all__ = ["EpisodeRecorder", "recording_name", "claim_new_file", "FINISH_LINGER_S"]
