"""Hang supervision: what the launcher learns from the services' heartbeats, and what `srs status` shows.

Each service loop publishes a `Heartbeat` about once a second from its own thread
(`common.runtime.node`), so a loop that hangs stops it. `HeartbeatWatch` runs beside the launcher's
router: it hears the heartbeats of its own launch (the ``launch`` field: a process id alone may be
another host's), keeps by process id the last time the loop's turns grew
(measured on the launcher's own monotonic clock, so a skewed host clock does not matter), and
answers ``get`` on ``{ns}/health/**`` with the last heartbeat of each process it supervises —
also of one that is frozen and can no longer answer for itself::

    watch = HeartbeatWatch(bus, launch_id)      # a Bus on the launcher's router session
    watch.stalled_for(pid, time.monotonic())    # seconds without progress (None: never heard)
    watch.forget(pid)                           # the process is gone

`heartbeat_states` is the `srs status` side: the freshest heartbeat per service and instance
(heard live, or asked of the services and the launcher), and `state` names it.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from common.contract import codec
from common.contract.keys import MAX_ID
from common.contract.messages import Heartbeat


@dataclass
class _Seen:
    beat: Heartbeat
    payload: bytes
    key: str
    progress_at: float  # monotonic time when the turns last grew


class HeartbeatWatch:
    """The last heartbeat of every process, heard on a bus (see the module docstring)."""

    def __init__(self, bus, launch_id: str):
        self.bus = bus
        self.launch_id = launch_id[:MAX_ID]
        self._lock = threading.Lock()
        self._seen: dict[int, _Seen] = {}
        self._gone: dict[tuple[str, str], int] = {}  # (service, instance) -> the pid of a process stopped for stalling
        bus.subscribe(bus.keys.heartbeat, self._heard)
        bus.serve_each(bus.keys.heartbeat, self._replies)

    def _heard(self, key: str, payload: bytes) -> None:
        try:
            beat = codec.decode(payload, Heartbeat)
        except codec.DecodeError as exc:
            self.bus.bad.record(key, exc)
            return
        if beat.launch != self.launch_id:
            return  # another launch's service (another host's launcher supervises it)
        now = time.monotonic()
        with self._lock:
            old = self._seen.get(beat.pid)
            progress = old is None or beat.turns > old.beat.turns
            self._seen[beat.pid] = _Seen(beat, payload, key, now if progress else old.progress_at)
            # A restarted service's first heartbeat replaces what was kept of the one it replaces.
            gone = self._gone.pop((beat.service, beat.instance), None)
            if gone is not None and gone != beat.pid:
                self._seen.pop(gone, None)

    def _replies(self) -> list[tuple[str, bytes]]:
        with self._lock:
            return [(s.key, s.payload) for s in self._seen.values()]

    def stalled_for(self, pid: int, now: float) -> float | None:
        """Seconds since the loop of process pid last made progress; None before its first heartbeat."""
        with self._lock:
            seen = self._seen.get(pid)
        return None if seen is None else now - seen.progress_at

    def last(self, pid: int) -> Heartbeat | None:
        with self._lock:
            seen = self._seen.get(pid)
        return None if seen is None else seen.beat

    def forget(self, pid: int, *, until_replaced: bool = False) -> None:
        """Drop what is known of pid; until_replaced keeps its last heartbeat (for `srs status`) until the
        restarted service's first one arrives."""
        with self._lock:
            seen = self._seen.get(pid)
            if seen is None:
                return
            if until_replaced:
                self._gone[(seen.beat.service, seen.beat.instance)] = pid
            else:
                del self._seen[pid]


def state(age: float | None, stall_timeout: float) -> str:
    """'running', 'stalled' (no heartbeat, so no loop progress, for stall_timeout) or 'no heartbeat' (never heard)."""
    if age is None:
        return "no heartbeat"
    return "stalled" if stall_timeout > 0 and age > stall_timeout else "running"


def heartbeat_states(beats: list[Heartbeat], now: float) -> dict[tuple[str, str], tuple[Heartbeat, float]]:
    """(service, instance) -> (its freshest heartbeat, its age in wall seconds at now)."""
    out: dict[tuple[str, str], tuple[Heartbeat, float]] = {}
    for beat in beats:
        ident = (beat.service, beat.instance)
        if ident not in out or beat.stamp > out[ident][0].stamp:
            out[ident] = (beat, max(0.0, now - beat.stamp))
    return out
