"""How time moves in a service's loop: follow the run's clock, or make it (the simulator).

The loop (`common.runtime.node.ServiceLoop`) asks its pacing, every turn, for ``now`` (handed to the
core with each message, query and call) and then lets it run what is due (``turn``, which returns how
long the loop may sleep before the next turn; a sample or a call wakes it earlier)::

    FollowClock(SimClock())      # tick at the core's tick_hz on sim time (bus.use_sim_time), or on
    FollowClock(WallClock())     # wall time, or on MonotonicClock() (the bridge's safety gate)
    SourcePacing(sim_core)       # the core makes the time: physics steps at speed x wall time

`SourcePacing` drives a core that is the run's clock source through five members: ``t`` and ``dt``
(its time and step, s), ``speed`` (sim seconds per wall second, 0 = lockstep), ``holding`` (time
stands still: idle, paused, or finished in lockstep), ``advance(steps)`` / ``flush()`` (run steps
and return the messages due / only return them) and ``heartbeat()`` (what late joiners need while
time stands still). Sim time advances at ``speed`` x wall time, re-anchored when the speed changes,
after time stood still, or when the loop falls behind by more than `MAX_LAG` (a slow machine runs
slower, it never bursts); in lockstep one step per turn, as fast as the machine allows, so commands
and queries are handled between any two steps; while time stands still the heartbeat goes out once
a second.
"""

from __future__ import annotations

import math
import time
from typing import Any

from common.contract import codec
from common.contract.clock import CONFIRMATIONS, MAX_JUMP, SimClock
from common.contract.messages import Clock

# The loop a pacing drives is a `common.runtime.node.ServiceLoop`; it is not imported here, because
# that module imports this one (a pacing is a part of the loop).
ServiceLoop = Any

IDLE_POLL = 0.01  # s: a loop following a clock looks at it at least this often
MAX_LAG = 0.25  # s of wall time behind schedule before the schedule is re-anchored
HEARTBEAT_PERIOD = 1.0  # s of wall time between heartbeats while time stands still
HOLD_WAIT = 0.05  # s: loop period while time stands still
# Physics steps per turn at most: samples and calls are handled at least every ~10 steps (a few ms),
# however high the speed factor.
MAX_STEPS_PER_TURN = 10


class Pacing:
    """The loop's time policy (see the module docstring)."""

    def start(self, loop: ServiceLoop) -> None:
        """Once, before the first turn (subscribe to a clock, read the core's rate)."""

    def now(self) -> float:
        raise NotImplementedError

    def turn(self, loop: ServiceLoop, now: float) -> float:
        """Run what is due at ``now``; return the seconds the loop may sleep."""
        raise NotImplementedError

    def stats(self) -> dict[str, Any]:
        return {}


class FollowClock(Pacing):
    """Tick the core at its tick_hz on a clock; on sim time only once the simulator's Clock arrived.

    A Clock message that jumps is refused and counted as a bad message on the clock's key (the
    clock believes a jump that three messages confirm, `common.contract.clock`); once the clock has
    jumped, the next tick is due at once and the core hears of it (`Core.on_clock_jump`), so a new
    run's time back never leaves a follower waiting for the old run's time to come round again.
    """

    def __init__(self, clock):
        self.clock = clock
        self._period = math.inf
        self._next_tick = -math.inf
        self._jumps_seen = 0

    def start(self, loop: ServiceLoop) -> None:
        self._period = 1.0 / loop.core.tick_hz if loop.core.tick_hz > 0 else math.inf
        if isinstance(self.clock, SimClock):
            clock = self.clock

            def on_clock(key: str, payload: bytes) -> None:  # in Zenoh's thread: decode and wake, nothing more
                try:
                    msg = codec.decode(payload, Clock)
                except codec.DecodeError as exc:
                    loop.bus.bad.record(key, exc)
                    return
                last = clock.guard.last
                if not clock.update(msg):
                    loop.bus.bad.record(key, ValueError(
                        f"Clock.stamp: {msg.stamp:.6g} s is {msg.stamp - last:+.6g} s from the clock's {last:.6g} s "
                        f"(back, or more than {MAX_JUMP:g} s ahead): refused until {CONFIRMATIONS} messages agree"))
                loop.inbox.wake.set()

            loop.bus.subscribe(loop.keys.sim_clock, on_clock)

    def now(self) -> float:
        return self.clock.now()

    def turn(self, loop: ServiceLoop, now: float) -> float:
        period = self._period
        jumps = getattr(self.clock, "jumps", 0)
        if jumps != self._jumps_seen:
            self._jumps_seen = jumps
            self._next_tick = -math.inf
            loop.clock_jumped(now)
        if not self.clock.ready():
            return IDLE_POLL  # no Clock yet: nothing is due before one arrives (and wakes the loop)
        if now >= self._next_tick:
            # Keep a fixed phase; after a stall (or a clock that jumped) start again from now.
            self._next_tick = now + period if now - self._next_tick > period else self._next_tick + period
            loop.tick(now)
        if period == math.inf:
            return IDLE_POLL
        return min(IDLE_POLL, max(0.0, self._next_tick - self.clock.now()))

    def stats(self) -> dict[str, Any]:
        if not isinstance(self.clock, SimClock):
            return {}
        return {"clock_refused": self.clock.refused, "clock_jumps": self.clock.jumps}


class SourcePacing(Pacing):
    """The core is the run's clock source (the simulator): it makes time instead of following it."""

    def __init__(self, source):
        self.source = source
        self.lag_resets = 0
        self._anchor_wall = self._anchor_t = 0.0
        self._anchor_speed: float | None = None
        self._last_heartbeat = -math.inf

    def now(self) -> float:
        return self.source.t

    def turn(self, loop: ServiceLoop, now: float) -> float:
        source = self.source
        wall = time.monotonic()
        if source.holding:
            loop.publish(source.flush())
            if wall - self._last_heartbeat >= HEARTBEAT_PERIOD:
                loop.publish(source.heartbeat())
                self._last_heartbeat = wall
            self._anchor_speed = None  # re-anchor when time runs again
            return HOLD_WAIT
        if source.speed == 0:
            loop.publish(source.advance(1))  # lockstep: one step per turn
            self._anchor_speed = None
            return 0.0
        if self._anchor_speed != source.speed:
            self._anchor_wall, self._anchor_t, self._anchor_speed = wall, source.t, source.speed
        behind = self._anchor_t + (wall - self._anchor_wall) * source.speed - source.t
        due = int(math.floor(behind / source.dt + 1e-9))
        if behind > MAX_LAG * source.speed:
            self.lag_resets += 1
            self._anchor_wall, self._anchor_t = wall, source.t
            due = 1
        if due > 0:
            loop.publish(source.advance(min(due, MAX_STEPS_PER_TURN)))
        else:
            loop.publish(source.flush())  # e.g. what a control request queued
        next_wall = self._anchor_wall + (source.t + source.dt - self._anchor_t) / source.speed
        return max(0.0, next_wall - time.monotonic())

    def stats(self) -> dict[str, Any]:
        return {"lag_resets": self.lag_resets}
