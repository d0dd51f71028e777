"""The one loop that runs a core as a process over Zenoh (the product path; see `common.runtime`).

`common.runtime.service.run_service` builds it for every service; a node.py writes no loop of its own::

    loop = ServiceLoop(core, bus, keys, FollowClock(clock), adapters=[server])
    loop.run()          # until loop.stop is set; then the core's goodbye, then the adapters stop

Zenoh callbacks only put raw payloads in the inbox (latest-only slots for state topics, a bounded
FIFO for events) and wake the loop. Each turn, in the loop's one thread:

1. ``deliver``: every pending sample, decoded, to the core's ``on_message`` (or, raw, to the
   handler an adapter subscribed with ``subscribe``), then what other threads asked for: queries on
   the core's queryables, and ``call(fn)`` from an adapter (the HMI's web server asks for its
   frames and hands in the page's requests this way);
2. each adapter's ``turn`` (the bridge checks its router link, the simulator logs episode phases);
3. the pacing runs what time has made due — ``tick`` at the core's rate on the run's clock
   (`FollowClock`) or the simulator's physics steps (`SourcePacing`) — and says how long to sleep;
4. about once a second (``HEARTBEAT_S``, wall clock; the turn's sleep is cut short for it) a
   `Heartbeat` with the loop's turns, samples handled and core errors goes out on
   ``{ns}/health/<service>/<instance>``. It comes from the loop's own thread on purpose: a core that
   hangs, or a frozen process, stops it, and the launcher (`deploy.supervision`) restarts the service.

So core state is touched by one thread only. Everything a core returns goes through ``publish``:
to a route a node declared for another middleware (the bridge's ROS topics), or to the bus — keys
marked latched in `common.contract.keys` get a latest-value queryable the first time — and then to
the taps (the visualisation). A payload that fails to decode is counted per key (``bus.bad``) and
dropped; a core that raises is counted (``core_errors``), logged and keeps running. A core that
is `busy` gets one `work` slice per turn instead of the turn's sleep (the planner grows a plan in
slices of a few ms, so a scan or an e-stop waits at most one slice).
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from collections import deque
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, Callable

from common.contract import codec
from common.contract.keys import KEY_TABLE, MAX_ID, Keys, key_matches
from common.contract.messages import Heartbeat
from common.runtime.core import Core, Output
from common.runtime.pacing import Pacing
from common.transport.bus import Bus

HEARTBEAT_S = 1.0  # wall seconds between two heartbeats of the loop
FIFO_LIMIT = 1000  # events kept before the oldest are dropped (and counted)
TICK_FAILURE_LOG_S = 5.0  # at most one traceback this often: a tick that fails at 40 Hz would drown the log


class ServiceStopped(RuntimeError):
    """What a ``call`` gets when the loop has stopped before running it."""


class StartError(Exception):
    """A service that cannot start (an episode that cannot begin, a port in use): the text says why."""


class Adapter:
    """Node-side company of a core in its loop (the HMI's web server, the bridge's ROS side, the
    visualisation tap). Every method runs in the loop's thread; all are optional."""

    def start(self, loop: "ServiceLoop") -> None:
        """Once, after the core's subscriptions are declared and before the first turn."""

    def turn(self, now: float) -> None:
        """Every turn of the loop, after the pending samples were delivered."""

    def stop(self) -> None:
        """Once, after the core's goodbye was published and before the bus closes."""


@dataclass(frozen=True)
class _Input:
    msg_type: type | None  # None: the handler takes the raw payload
    handle: Callable[[str, Any, float], Output]
    latest_only: bool


class _Inbox:
    """Thread-safe inbox: latest-only slots and a FIFO of samples, calls to run, a wake-up event."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.wake = threading.Event()
        self.latest: dict[tuple[int, str], bytes] = {}  # (input index, key) -> payload
        self.fifo: deque[tuple[int, str, bytes]] = deque()
        self.calls: deque[tuple[Callable[[float], Any], Future]] = deque()
        self.dropped = 0
        self.closed = False

    def put(self, index: int, key: str, payload: bytes, latest_only: bool) -> None:
        with self.lock:
            if latest_only:
                self.latest[(index, key)] = payload
            else:
                if len(self.fifo) >= FIFO_LIMIT:
                    self.fifo.popleft()
                    self.dropped += 1
                self.fifo.append((index, key, payload))
        self.wake.set()

    def call(self, fn: Callable[[float], Any]) -> Future:
        future: Future = Future()
        with self.lock:
            if self.closed:
                future.set_exception(ServiceStopped("the service has stopped"))
                return future
            self.calls.append((fn, future))
        self.wake.set()
        return future

    def take(self) -> tuple[list[tuple[int, str, bytes]], list[tuple[Callable[[float], Any], Future]]]:
        with self.lock:
            items = list(self.fifo) + [(i, k, p) for (i, k), p in self.latest.items()]
            self.fifo.clear()
            self.latest.clear()
            calls = list(self.calls)
            self.calls.clear()
            self.wake.clear()
        return items, calls

    def close(self) -> None:
        """Refuse calls from now on, and fail those still waiting."""
        with self.lock:
            self.closed = True
            calls = list(self.calls)
            self.calls.clear()
        for _, future in calls:
            if future.set_running_or_notify_cancel():  # a caller that gave up has cancelled it
                future.set_exception(ServiceStopped("the service stopped before answering"))


class ServiceLoop:
    """Drives one core over a Bus until stop is set (see the module docstring)."""

    def __init__(self, core: Core, bus: Bus, keys: Keys, pacing: Pacing, *, stop: threading.Event | None = None,
                 adapters: list[Adapter] | tuple[Adapter, ...] = (), log: logging.Logger | None = None):
        self.core, self.bus, self.keys, self.pacing = core, bus, keys, pacing
        self.stop = stop or threading.Event()
        self.adapters = list(adapters)
        self.log = log or logging.getLogger(f"srs.{core.name}")
        self.inbox = _Inbox()
        # Outputs whose key a node routed elsewhere (the bridge's ROS endpoints): sender(message).
        self.routes: dict[Any, Callable[[Any], None]] = {}
        # Called with (key, message) for everything published on the bus, in the loop's thread.
        self.taps: list[Callable[[str, Any], None]] = []
        self.published = 0
        self.core_errors = 0
        self.turns = 0
        self.handled = 0
        self._next_beat = 0.0  # time.monotonic() of the next heartbeat
        self._inputs: list[_Input] = []
        self._latched = [k for k in KEY_TABLE if k.latched]
        self._served: set[str] = set()
        self._last_tick_failure_log = -1e9

    # --- what other threads and adapters use ----------------------------------------------------

    def call(self, fn: Callable[[float], Any]) -> Future:
        """Run fn(now) in the loop's thread at its next turn; the future gets its result (thread-safe).
        fn may publish (``self.publish``) and touch the core. After the loop stopped: ServiceStopped."""
        return self.inbox.call(fn)

    def query(self, key: str, cls: type, request: Any = None, timeout: float | None = None) -> list[Any]:
        """Ask another service's queryable (thread-safe; blocks: not for the loop's own thread)."""
        return self.bus.get(key, cls, request, timeout)

    def subscribe(self, key: str, msg_type: type | None, handle: Callable[[str, Any, float], Output], *,
                  latest_only: bool = True, history: bool = False) -> int:
        """Deliver samples on key to handle(key, message, now) in the loop; msg_type None hands over the
        raw payload (another middleware's bytes). Returns the input's index in the inbox."""
        index = len(self._inputs)
        self._inputs.append(_Input(msg_type, handle, latest_only))
        self.bus.subscribe(key, lambda k, p: self.inbox.put(index, k, p, latest_only), history=history)
        return index

    def publish(self, outputs: Output) -> None:
        """Send what a core returned (in the loop's thread only)."""
        for key, msg in outputs:
            route = self.routes.get(key)
            if route is not None:
                route(msg)
                self.published += 1
                continue
            if key not in self._served and self._is_latched(key):
                self.bus.serve_latest(key)
                self._served.add(key)
            self.bus.publish(key, msg)
            self.published += 1
            for tap in self.taps:
                tap(key, msg)

    def tick(self, now: float) -> None:
        """The core's tick, published; a tick that raises is counted and logged (for the pacing)."""
        self._run_core(self.core.tick, now, "tick")

    def clock_jumped(self, now: float) -> None:
        """The run's clock jumped (for the pacing): the core resets what it timed on the old clock."""
        self.log.info("the clock jumped to %.3f s: timers start again from there", now)
        self._run_core(self.core.on_clock_jump, now, "clock jump")

    def _run_core(self, step: Callable[[float], Output], now: float, what: str) -> None:
        try:
            self.publish(step(now))
        except Exception:
            self.core_errors += 1
            if time.monotonic() - self._last_tick_failure_log >= TICK_FAILURE_LOG_S:
                self._last_tick_failure_log = time.monotonic()
                self.log.exception("core %s failed (%d core errors so far)", what, self.core_errors)

    # --- the loop ---------------------------------------------------------------------------------

    def run(self) -> None:
        started: list[Adapter] = []
        try:
            fetch = [(self.subscribe(s.key, s.msg_type, self.core.on_message, latest_only=s.latest_only), s)
                     for s in self.core.subscriptions]
            for expr in self.core.liveliness:
                self._watch(expr)
            self.pacing.start(self)
            for q in self.core.queryables:
                self.bus.serve(q.key, lambda payload, q=q: self._query_via_loop(q, payload))
            # Late joiner: the latched values we need, before the first turn.
            for index, sub in fetch:
                if sub.fetch_latest:
                    for key, payload in self.bus.get_raw(sub.key):
                        self.inbox.put(index, key, payload, sub.latest_only)
            for adapter in self.adapters:
                adapter.start(self)
                started.append(adapter)
            # Alive means ready: subscribed, the latched values asked for, the adapters (a web page) up.
            self.bus.announce()
            while not self.stop.is_set():
                now = self.pacing.now()
                self.deliver(now)
                for adapter in self.adapters:
                    adapter.turn(now)
                wait = self.pacing.turn(self, now)
                self.turns += 1
                to_beat = self._beat()
                if self.core.busy():
                    # Sliced work (a plan growing): one slice, then the messages that arrived meanwhile.
                    self._run_core(self.core.work, self.pacing.now(), "work")
                else:
                    self.inbox.wake.wait(min(wait, to_beat))
            self.log.info("stopping")
        finally:
            self.say_goodbye(self.pacing.now())
            self.inbox.close()
            for adapter in reversed(started):
                try:
                    adapter.stop()
                except Exception:
                    self.log.exception("%s failed while stopping", type(adapter).__name__)

    def deliver(self, now: float) -> None:
        """Decode and hand every pending sample over, then run the pending calls (queries included):
        a call sees the effect of every sample that arrived before it."""
        items, calls = self.inbox.take()
        for index, key, payload in items:
            source = self._inputs[index]
            msg: Any = payload
            if source.msg_type is not None:
                try:
                    msg = codec.decode(payload, source.msg_type)
                except codec.DecodeError as exc:
                    self.bus.bad.record(key, exc)
                    continue
            self.handled += 1
            try:
                self.publish(source.handle(key, msg, now))
            except Exception as exc:  # a core bug on one message must not take the service down
                self.core_errors += 1
                self.log.exception("core failed on a message from %s", key)
                self.bus.bad.record(key, exc)
        for fn, future in calls:
            if not future.set_running_or_notify_cancel():
                continue  # the caller gave up waiting (a closed page)
            try:
                future.set_result(fn(now))
            except Exception as exc:  # the caller gets it; the loop goes on
                future.set_exception(exc)

    def say_goodbye(self, now: float) -> None:
        """Publish the core's last messages (a zero command, ...) before the bus closes."""
        try:
            self.publish(self.core.on_stop(now))
        except Exception:
            self.log.exception("core failed while stopping")

    def summary(self) -> dict[str, Any]:
        """The core's counters with the loop's, for the stop log."""
        return {**self.core.stats(), "published": self.published, "bad_messages": self.bus.bad.total,
                "core_errors": self.core_errors, "turns": self.turns, "handled": self.handled, "inbox_dropped": self.inbox.dropped, **self.pacing.stats()}

    # --- internals --------------------------------------------------------------------------------

    def heartbeat(self) -> Heartbeat:
        """The loop's progress as it stands (what `_beat` publishes)."""
        return Heartbeat(stamp=time.time(), service=self.bus.service, instance=self.bus.instance, pid=os.getpid(),
                         launch=os.environ.get("SRS_LAUNCH_ID", "")[:MAX_ID], turns=self.turns, handled=self.handled,
                         core_errors=self.core_errors)

    def _beat(self) -> float:
        """Publish the heartbeat when it is due (latched: `srs status` asks for it); seconds to the next one."""
        left = self._next_beat - time.monotonic()
        if left > 0:
            return left
        key = self.keys.heartbeat_for(self.bus.service, self.bus.instance)
        if key not in self._served:
            self.bus.serve_latest(key)
            self._served.add(key)
        self.bus.publish(key, self.heartbeat())
        self._next_beat = time.monotonic() + HEARTBEAT_S
        return HEARTBEAT_S

    def _watch(self, expr: str) -> None:
        """Hand the core each appearance and disappearance of a token on expr, in order, as an event."""
        index = len(self._inputs)
        self._inputs.append(_Input(None, lambda key, up, now: self.core.on_liveliness(key, up == b"up", now), False))
        self.bus.watch_alive(lambda key, alive: self.inbox.put(index, key, b"up" if alive else b"down", False), key=expr)

    def _is_latched(self, key: str) -> bool:
        return any(key_matches(self.keys._fill(info.pattern), key) for info in self._latched)

    def _query_via_loop(self, q: Any, payload: bytes | None) -> bytes | None:
        future = self.call(lambda now: self._answer(q, payload, now))
        try:
            return future.result(timeout=self.bus.config.query_timeout)
        except TimeoutError:
            self.log.warning("query on %s timed out in the core loop", q.key)
            return None
        except ServiceStopped:
            return None

    def _answer(self, q: Any, payload: bytes | None, now: float) -> bytes | None:
        try:
            request = codec.decode(payload, q.request_type) if q.request_type is not None and payload else None
        except codec.DecodeError as exc:
            self.bus.bad.record(q.key, exc)
            return None
        try:
            reply = q.handler(request, now)
        except Exception:  # a query must not take the node down; the bus counts it on the key
            self.log.exception("query on %s failed", q.key)
            raise
        return codec.encode(reply) if reply is not None else None


def install_stop_signals(stop: threading.Event) -> None:
    """SIGINT/SIGTERM set the stop event (the launcher sends SIGTERM, then SIGKILL after 2 s)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())


def wait_for(predicate, timeout: float, interval: float = 0.01) -> bool:
    """Poll predicate until true or timeout (for tests and start-up handshakes)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()
