"""The core interface every service implements (see `common.runtime`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

# What a core returns: messages to publish, as (key, message) pairs.
Output = list[tuple[str, Any]]


@dataclass(frozen=True)
class Subscription:
    """A key a core listens to.

    latest_only: an unprocessed sample is replaced by a newer one (state topics such as pose,
    scan, maps); False keeps every sample in order (events such as instructions).
    fetch_latest: on start, ask the publisher's latest-value queryable (late joiner).
    """

    key: str
    msg_type: type
    latest_only: bool = True
    fetch_latest: bool = False


@dataclass(frozen=True)
class Queryable:
    """A key a core answers queries on: handler(request or None, now) -> reply message."""

    key: str
    request_type: type | None
    handler: Callable[[Any, float], Any]


class Core:
    """Base class for service cores; subclasses set name, tick_hz and subscriptions."""

    name: str = "core"
    tick_hz: float = 0.0  # 0: the core only reacts to messages
    subscriptions: list[Subscription] = []
    queryables: list[Queryable] = []
    # Liveliness tokens (key expressions) the core wants to hear of: on_liveliness when one appears
    # or vanishes. A process killed with SIGKILL loses its token within milliseconds, long before
    # any timeout on its messages would notice. In process (LocalRunner) nobody comes or goes.
    liveliness: list[str] = []

    def on_message(self, key: str, msg: Any, now: float) -> Output:
        return []

    def tick(self, now: float) -> Output:
        return []

    def on_liveliness(self, key: str, alive: bool, now: float) -> Output:
        """The token ``key`` (one of ``liveliness``) appeared (alive) or vanished."""
        return []

    def on_clock_jump(self, now: float) -> Output:
        """The run's clock jumped, back (a new simulator run) or far forward (confirmed): whatever the core
        timed on the old clock (the next replan, republication, expiry) must start again from ``now``."""
        return []

    def busy(self) -> bool:
        """Whether `work` has more to do (a core that works in slices between messages)."""
        return False

    def work(self, now: float) -> Output:
        """One slice (a few ms) of longer work; runners call it between message deliveries while `busy`."""
        return []

    def on_stop(self, now: float) -> Output:
        """Last messages when the service stops (e.g. a zero velocity command)."""
        return []

    def stats(self) -> dict[str, Any]:
        """Counters worth logging (messages handled, errors, timings)."""
        return {}
