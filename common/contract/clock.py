"""The run's clock: wall time, or sim time published by the simulator (like ROS use_sim_time).

Every stamp a node puts on a message comes from its clock; cores never read the wall clock
themselves, they are handed ``now``::

    clock = WallClock()            # seconds since the epoch
    clock = MonotonicClock()       # seconds that never step back (a safety gate guarding real wheels)
    clock = SimClock()             # follows Clock messages from srs/sim/clock
    clock.update(msg)              # the node feeds it each Clock message
    clock.now()                    # latest sim time, extrapolated at the published speed

Sim time between two Clock messages is extrapolated with the published speed factor so a node
ticking at 20 Hz under a 40 Hz clock does not stall; it never runs backwards.
"""

from __future__ import annotations

import math
import time

from common.contract.messages import Clock


class WallClock:
    """Wall time in seconds (time.time)."""

    is_sim = False

    def now(self) -> float:
        return time.time()

    def ready(self) -> bool:
        return True


class MonotonicClock:
    """time.monotonic: for timing that NTP must not step back (the ROS bridge's cmd_vel gate)."""

    is_sim = False

    def now(self) -> float:
        return time.monotonic()

    def ready(self) -> bool:
        return True


class SimClock:
    """Sim time from the simulator's Clock messages."""

    is_sim = True

    def __init__(self) -> None:
        self._stamp = -math.inf
        self._speed = 0.0
        self._wall_at_stamp = 0.0
        self._last_returned = -math.inf

    def update(self, msg: Clock) -> None:
        if msg.stamp < self._stamp:
            # The simulator was reset to an earlier time (a new episode): follow it.
            self._last_returned = -math.inf
        self._stamp = msg.stamp
        self._speed = 0.0 if msg.paused or not math.isfinite(msg.speed) else msg.speed
        self._wall_at_stamp = time.monotonic()

    def ready(self) -> bool:
        """True once a Clock message has arrived."""
        return math.isfinite(self._stamp)

    def now(self) -> float:
        if not self.ready():
            return 0.0
        # Extrapolate at most 0.2 s of sim time past the last message: if the simulator stops
        # publishing, time stops too instead of running away.
        ahead = min((time.monotonic() - self._wall_at_stamp) * self._speed, 0.2)
        t = max(self._stamp + ahead, self._last_returned)
        self._last_returned = t
        return t


def make_clock(use_sim_time: bool) -> WallClock | SimClock:
    return SimClock() if use_sim_time else WallClock()
