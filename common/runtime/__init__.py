"""The one shape of a service core, and the local runner that steps cores in one process.

A core is pure: it holds an algorithm's state, takes and returns message objects, never imports
Zenoh, never reads the wall clock and never starts threads (DESIGN.md §3)::

    class Echo(Core):
        name = "echo"
        tick_hz = 10.0
        def __init__(self, keys):
            self.subscriptions = [Subscription(keys.robot_pose, Pose2D)]
        def on_message(self, key, msg, now):
            return [("out/key", msg)]
        def tick(self, now):
            return []

The same core runs (a) as its own process over Zenoh — `common.runtime.service.run_service` owns
the bus, the map, the clock, signals, the visualisation tap and the goodbye, around the one loop of
`common.runtime.node` — and (b) with other cores in one process, stepped deterministically on sim
time, with `LocalRunner`. Cores import this package, which loads no Zenoh (`.node` and `.service` do).
"""

from common.runtime.core import Core, Output, Queryable, Subscription
from common.runtime.local import LocalRunner

__all__ = ["Core", "Output", "Queryable", "Subscription", "LocalRunner"]
