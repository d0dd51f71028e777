"""Step several cores in one process, in a fixed order, on sim time (tests, batch experiments).

    runner = LocalRunner([sim, tracker, explorer, planner])
    runner.run(until=60.0, dt=0.025)     # deterministic: same cores + seeds -> same run
    runner.latest[keys.sim_truth]        # last message published on a key

Messages a core publishes are queued for every subscriber whose key matches and delivered at that
subscriber's next turn: later in the same step for cores after the publisher, the next step for
cores before it. ``encode=True`` sends every message through the wire codec, as the bus would.

``timer`` (e.g. ``time.process_time``; the runner reads no clock of its own) measures where the
time goes: ``runner.costs`` sums, per core name, the seconds spent in its ``on_message`` and
``tick``, and under ``"routing"`` the seconds spent delivering what they return.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, Callable

from common.contract import codec
from common.contract.keys import key_matches
from common.runtime.core import Core, Output


class LocalRunner:
    def __init__(self, cores: list[Core], *, encode: bool = False, timer: Callable[[], float] | None = None):
        self.cores = list(cores)
        self.encode = encode
        self.timer = timer
        self.costs: dict[str, float] = {**{c.name: 0.0 for c in self.cores}, "routing": 0.0}
        self.now = 0.0
        self.latest: dict[str, Any] = {}
        self.taps: list[Callable[[str, Any, float], None]] = []
        self._inbox: dict[int, deque] = {id(c): deque() for c in self.cores}
        self._next_tick: dict[int, float] = {id(c): -math.inf for c in self.cores}
        # Key -> its subscribers, found once per key: cores declare their subscriptions when built, as a node does.
        self._routes: dict[str, list[tuple[deque, bool]]] = {}

    def remove(self, core: Core) -> None:
        """Stop stepping a core (it is killed: what it had not handled is lost, it publishes nothing more)."""
        self.cores = [c for c in self.cores if c is not core]
        self._inbox.pop(id(core), None)
        self._next_tick.pop(id(core), None)
        self._routes.clear()  # found again from the cores left

    def publish(self, key: str, msg: Any) -> None:
        """Publish as if from outside (a test, an experiment driver)."""
        self._route([(key, msg)])

    def query(self, key: str, request: Any = None) -> Any:
        """Ask the first core whose queryable matches the key."""
        for core in self.cores:
            for q in core.queryables:
                if key_matches(q.key, key):
                    return q.handler(request, self.now)
        raise KeyError(f"no core answers queries on {key}")

    def step(self, now: float) -> None:
        """Deliver pending messages to each core in order, tick it if due, then let it finish any sliced work."""
        self.now = now
        for core in self.cores:
            inbox = self._inbox[id(core)]
            while inbox:
                key, msg = inbox.popleft()
                self._call(core, core.on_message, key, msg, now)
            if core.tick_hz > 0 and now >= self._next_tick[id(core)] - 1e-9:
                period = 1.0 / core.tick_hz
                nxt = self._next_tick[id(core)] + period
                # Keep a fixed phase; if the runner's dt is coarser than the period, catch up.
                self._next_tick[id(core)] = nxt if nxt > now else now + period
                self._call(core, core.tick, now)
            while core.busy():  # lockstep: work started in this step ends in it
                self._call(core, core.work, now)

    def run(self, until: float, dt: float, stop: Callable[[], bool] | None = None) -> float:
        """Step from the current time to ``until`` in steps of dt; returns the final time."""
        steps = int(round((until - self.now) / dt))
        start = self.now
        for i in range(1, steps + 1):
            self.step(start + i * dt)
            if stop is not None and stop():
                break
        return self.now

    def _call(self, core: Core, method: Callable[..., Output], *args: Any) -> None:
        """Call a core's handler and route what it returns (timed per core when a timer is set)."""
        timer = self.timer
        if timer is None:
            self._route(method(*args))
            return
        started = timer()
        outputs = method(*args)
        handled = timer()
        self._route(outputs)
        self.costs[core.name] += handled - started
        self.costs["routing"] += timer() - handled

    def _route(self, outputs: Output) -> None:
        for key, msg in outputs:
            if self.encode:
                msg = codec.decode(codec.encode(msg), type(msg))
            self.latest[key] = msg
            for tap in self.taps:
                tap(key, msg, self.now)
            routes = self._routes.get(key)
            if routes is None:
                routes = self._routes[key] = self._subscribers(key)
            for inbox, latest_only in routes:
                if latest_only:
                    # Replace a queued older sample of the same key: latest-only semantics.
                    for i, (k, _) in enumerate(inbox):
                        if k == key:
                            del inbox[i]
                            break
                inbox.append((key, msg))

    def _subscribers(self, key: str) -> list[tuple[deque, bool]]:
        """Where a key goes: (inbox, latest_only) of each core with a matching subscription (its first), in order."""
        routes = []
        for core in self.cores:
            for sub in core.subscriptions:
                if key_matches(sub.key, key):
                    routes.append((self._inbox[id(core)], sub.latest_only))
                    break
        return routes
