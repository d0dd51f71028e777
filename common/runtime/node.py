"""Run one core as a process over Zenoh (the product path; see `common.runtime`).

    core = PlannerCore(...)
    run_core(core, bus, clock, keys, stop_event)

Zenoh callbacks only put raw payloads in the core's inbox (latest-only slots for state topics,
a bounded FIFO for events) and wake the loop; the loop decodes, calls ``on_message`` and
``tick`` at the core's rate on the run's clock, and publishes what the core returns. A core that
is `busy` gets a `work` slice between deliveries (the planner grows a plan in slices of a few ms,
so a scan or an e-stop waits at most one slice). Queries are
handed to the loop too, so core state is only ever touched by one thread. Keys marked latched in
`common.contract.keys` get a latest-value queryable the first time the core publishes on them.
"""

from __future__ import annotations

import logging
import math
import os
import signal
import threading
import time
from collections import deque
from concurrent.futures import Future
from typing import Any

from common.contract import codec
from common.contract.clock import SimClock, WallClock
from common.contract.keys import KEY_TABLE, Keys, key_matches
from common.contract.messages import Clock
from common.runtime.core import Core, Output
from common.transport.bus import Bus

FIFO_LIMIT = 1000  # events kept per key before the oldest are dropped (and counted)


class _Inbox:
    """Thread-safe inbox: latest-only slots per key and FIFO queues, with a wake-up event."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.wake = threading.Event()
        self.latest: dict[str, tuple[int, bytes]] = {}  # key -> (subscription index, payload)
        self.fifo: deque[tuple[int, str, bytes]] = deque()
        self.queries: deque[tuple[Any, bytes | None, Future]] = deque()
        self.dropped = 0

    def put(self, index: int, key: str, payload: bytes, latest_only: bool) -> None:
        with self.lock:
            if latest_only:
                self.latest[key] = (index, payload)
            else:
                if len(self.fifo) >= FIFO_LIMIT:
                    self.fifo.popleft()
                    self.dropped += 1
                self.fifo.append((index, key, payload))
        self.wake.set()

    def take(self) -> tuple[list[tuple[int, str, bytes]], list]:
        with self.lock:
            items = list(self.fifo) + [(i, k, p) for k, (i, p) in self.latest.items()]
            self.fifo.clear()
            self.latest.clear()
            queries = list(self.queries)
            self.queries.clear()
            self.wake.clear()
        return items, queries


class NodeRunner:
    """Drives one core over a Bus until stop is set."""

    def __init__(self, core: Core, bus: Bus, clock: WallClock | SimClock, keys: Keys,
                 stop: threading.Event | None = None, log: logging.Logger | None = None, cfg: dict | None = None):
        self.core, self.bus, self.clock, self.keys = core, bus, clock, keys
        self.cfg = cfg  # the service's effective config (the visualiser needs its [search] and [viz])
        self.stop = stop or threading.Event()
        self.log = log or logging.getLogger(f"srs.{core.name}")
        self.inbox = _Inbox()
        self._latched = [k for k in KEY_TABLE if k.latched]
        self._served: set[str] = set()
        self.published = 0
        self.core_errors = 0
        self.viz = None  # VizLogger when the launcher hosts a Rerun server (SRS_RERUN_URL)
        self._next_map_try = 0.0
        self._last_tick_failure_log = -1e9

    def _log_tick_failure(self) -> None:
        # At most one traceback every 5 s: a tick that fails at 40 Hz would drown the log.
        if time.monotonic() - self._last_tick_failure_log >= 5.0:
            self._last_tick_failure_log = time.monotonic()
            self.log.exception("core tick failed (%d core errors so far)", self.core_errors)

    def _is_latched(self, key: str) -> bool:
        return any(key_matches(self.keys._fill(info.pattern), key) for info in self._latched)

    def publish(self, outputs: Output) -> None:
        for key, msg in outputs:
            if key not in self._served and self._is_latched(key):
                self.bus.serve_latest(key)
                self._served.add(key)
            self.bus.publish(key, msg)
            self.published += 1
            if self.viz is not None:
                self.viz.log(key, msg, getattr(msg, "stamp", None))

    def _setup(self) -> None:
        subs = self.core.subscriptions
        for index, sub in enumerate(subs):
            self.bus.subscribe(sub.key, lambda k, p, i=index, lo=sub.latest_only: self.inbox.put(i, k, p, lo))
        if isinstance(self.clock, SimClock):
            def on_clock(key: str, payload: bytes) -> None:
                try:
                    self.clock.update(codec.decode(payload, Clock))
                except codec.DecodeError as exc:
                    self.bus.bad.record(key, exc)
                self.inbox.wake.set()
            self.bus.subscribe(self.keys.sim_clock, on_clock)
        for q in self.core.queryables:
            self.bus.serve(q.key, lambda payload, q=q: self._query_via_loop(q, payload))
        # Late joiner: fetch the latched values we need before the first tick.
        for index, sub in enumerate(subs):
            if sub.fetch_latest:
                for reply in self.bus.session.get(sub.key, timeout=self.bus.config.query_timeout):
                    if reply.ok is not None:
                        self.inbox.put(index, str(reply.ok.key_expr), reply.ok.payload.to_bytes(), sub.latest_only)

    def _query_via_loop(self, q: Any, payload: bytes | None) -> bytes | None:
        future: Future = Future()
        with self.inbox.lock:
            self.inbox.queries.append((q, payload, future))
        self.inbox.wake.set()
        try:
            return future.result(timeout=self.bus.config.query_timeout)
        except TimeoutError:
            self.log.warning("query on %s timed out in the core loop", q.key)
            return None

    def _answer(self, q: Any, payload: bytes | None, future: Future, now: float) -> None:
        try:
            request = None
            if q.request_type is not None and payload:
                request = codec.decode(payload, q.request_type)
            reply = q.handler(request, now)
            future.set_result(codec.encode(reply) if reply is not None else None)
        except codec.DecodeError as exc:
            self.bus.bad.record(q.key, exc)
            future.set_result(None)
        except Exception as exc:  # a query must not take the node down
            self.log.exception("query on %s failed", q.key)
            future.set_exception(exc)

    def _start_viz(self) -> None:
        if os.environ.get("SRS_RERUN_URL"):
            from common.viz.logger import VizLogger

            self.viz = VizLogger.from_env(self.keys, self.core.name, self.cfg)

    def _viz_map(self, now: float) -> None:
        """Give the visualiser the map once it is known: per-cell layers need the search grid."""
        if self.viz is None or self.viz.grid is not None or time.monotonic() < self._next_map_try:
            return
        self._next_map_try = time.monotonic() + 2.0
        from common.contract.messages import MapData
        from common.world.map_source import map_from_message

        own = [q for q in self.core.queryables if q.key == self.keys.map]
        if own:  # the map server itself: asking the bus would wait on our own loop
            msg = own[0].handler(None, now)
            self.viz.set_map(map_from_message(msg), log_image=True)
            return
        replies = self.bus.get(self.keys.map, MapData, timeout=0.3)
        if replies:
            self.viz.set_map(map_from_message(replies[0]), log_image=False)

    def close_viz(self) -> None:
        if self.viz is not None:
            self.viz.close()
            self.viz = None

    def run(self) -> None:
        self._start_viz()
        self._setup()
        period = 1.0 / self.core.tick_hz if self.core.tick_hz > 0 else math.inf
        next_tick = -math.inf
        while not self.stop.is_set():
            now = self.clock.now()
            self.deliver(now)
            if self.clock.ready() and now >= next_tick:
                next_tick = now + period if now - next_tick > period else next_tick + period
                try:
                    self.publish(self.core.tick(now))
                except Exception:
                    self.core_errors += 1
                    self._log_tick_failure()
            if self.core.busy():
                # Sliced work (a plan growing): one slice, then the messages that arrived meanwhile.
                try:
                    self.publish(self.core.work(self.clock.now()))
                except Exception:
                    self.core_errors += 1
                    self._log_tick_failure()
                continue
            self._viz_map(now)
            wait = 0.01 if period == math.inf else min(0.01, max(0.0, next_tick - self.clock.now()))
            self.inbox.wake.wait(wait)
        self.say_goodbye(self.clock.now())

    def deliver(self, now: float) -> None:
        """Answer pending queries, then decode and hand every pending sample to the core."""
        items, queries = self.inbox.take()
        for q, payload, future in queries:
            self._answer(q, payload, future, now)
        for index, key, payload in items:
            try:
                msg = codec.decode(payload, self.core.subscriptions[index].msg_type)
            except codec.DecodeError as exc:
                self.bus.bad.record(key, exc)
                continue
            try:
                self.publish(self.core.on_message(key, msg, now))
            except Exception as exc:  # a core bug on one message must not take the service down
                self.core_errors += 1
                self.log.exception("core failed on a message from %s", key)
                self.bus.bad.record(key, exc)

    def say_goodbye(self, now: float) -> None:
        """Publish the core's last messages (a zero command, ...) before the bus closes."""
        try:
            self.publish(self.core.on_stop(now))
        except Exception:
            self.log.exception("core failed while stopping")


def install_stop_signals(stop: threading.Event) -> None:
    """SIGINT/SIGTERM set the stop event (the launcher sends SIGTERM, then SIGKILL after 2 s)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())


def run_core(core: Core, bus: Bus, clock: WallClock | SimClock, keys: Keys, stop: threading.Event | None = None,
             cfg: dict | None = None) -> NodeRunner:
    """Run a core until stop is set (or a signal arrives); closes the bus at the end."""
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        install_stop_signals(stop)
    runner = NodeRunner(core, bus, clock, keys, stop, cfg=cfg)
    try:
        runner.run()
    finally:
        runner.close_viz()
        bus.close()
    return runner


def wait_for(predicate, timeout: float, interval: float = 0.01) -> bool:
    """Poll predicate until true or timeout (for tests and start-up handshakes)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()
