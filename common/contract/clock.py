"""The run's clock: wall time, or sim time published by the simulator (like ROS use_sim_time).

Every stamp a node puts on a message comes from its clock; cores never read the wall clock
themselves, they are handed ``now``::

    clock = WallClock()            # seconds since the epoch
    clock = MonotonicClock()       # seconds that never step back (a safety gate guarding real wheels)
    clock = SimClock()             # follows Clock messages from srs/sim/clock
    clock.update(msg)              # the node feeds it each Clock message: False if refused
    clock.now()                    # latest sim time, extrapolated at the published speed

Sim time between two Clock messages is extrapolated with the published speed factor so a node
ticking at 20 Hz under a 40 Hz clock does not stall; it never runs backwards between two accepted
messages.

A single message must not take a follower's time anywhere: `StampGuard` accepts a stamp that
moves forward by at most `MAX_JUMP` seconds, and refuses (and counts) one that jumps back or
further forward. A discontinuity is believed only when `CONFIRMATIONS` consecutive refused stamps
agree with each other (each within `MAX_JUMP` after the one before): a restarted simulator (time
back), a simulator stepped far while paused or a link back after an outage (time forward). A stream
a busy follower kept only the latest of may move further at once: the follower's own clock, when
given, vouches for a stamp that is not ahead of it. So a
Clock stamped 1e12 is one refused message, and a new run is followed within three of its messages.
The same guard keeps the tracker's scan stamps (`services.tracker.core`).
"""

from __future__ import annotations

import math
import time

from common.contract.messages import Clock

MAX_JUMP = 5.0  # s: the most a stamp may move forward at once (a turn of the simulator moves 0.25 s at most)
CONFIRMATIONS = 3  # consecutive agreeing stamps that make a jump believed


class StampGuard:
    """Accepts a stream of stamps that moves forward in bounded steps (see the module docstring)."""

    def __init__(self, max_jump: float = MAX_JUMP, confirmations: int = CONFIRMATIONS):
        self.max_jump, self.confirmations = max_jump, confirmations
        self.last: float | None = None
        self.refused = 0
        self.jumps = 0  # discontinuities believed after confirmation
        self._candidates: list[float] = []

    def check(self, stamp: float, now: float | None = None) -> str:
        """'ok' (in sequence), 'jump' (a confirmed discontinuity: start over from here) or 'refused'.

        ``now``, the follower's own (guarded) clock, vouches for a stamp further ahead than ``max_jump``
        that is not ahead of it: the follower was busy (a first scan's kernels loading) while the stream
        went on, and only the latest message of it was kept.
        """
        if not math.isfinite(stamp):
            self.refused += 1
            return "refused"
        caught_up = now is not None and self.last is not None and self.last <= stamp <= now + self.max_jump
        if self.last is None or self.last <= stamp <= self.last + self.max_jump or caught_up:
            self.last = stamp
            self._candidates.clear()
            return "ok"
        if self._candidates and not self._candidates[-1] <= stamp <= self._candidates[-1] + self.max_jump:
            self._candidates.clear()  # does not agree with the run before it: a new candidate run
        self._candidates.append(stamp)
        if len(self._candidates) < self.confirmations:
            self.refused += 1
            return "refused"
        self.last = stamp
        self._candidates.clear()
        self.jumps += 1
        return "jump"

    def reset(self) -> None:
        """Forget the sequence (a new episode): the next stamp is accepted as it is."""
        self.last = None
        self._candidates.clear()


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
    """Sim time from the simulator's Clock messages, each checked by a `StampGuard`."""

    is_sim = True

    def __init__(self) -> None:
        self.guard = StampGuard()
        self._stamp = -math.inf
        self._speed = 0.0
        self._wall_at_stamp = 0.0
        self._last_returned = -math.inf

    def update(self, msg: Clock) -> bool:
        """Take a Clock message; False if it was refused (a jump not yet confirmed)."""
        verdict = self.guard.check(msg.stamp)
        if verdict == "refused":
            return False
        if verdict == "jump":
            # A new run (back) or a confirmed leap (forward): follow it, even backwards.
            self._last_returned = -math.inf
        self._stamp = msg.stamp
        self._speed = 0.0 if msg.paused or not math.isfinite(msg.speed) else msg.speed
        self._wall_at_stamp = time.monotonic()
        return True

    @property
    def refused(self) -> int:
        return self.guard.refused

    @property
    def jumps(self) -> int:
        return self.guard.jumps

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
