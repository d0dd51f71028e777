"""`srs bridge ros2`: the bridge as a process on the bus, the only bridge file that touches it.

One Zenoh session carries both sides: on a robot running ROS 2 with ``RMW_IMPLEMENTATION=rmw_zenoh_cpp``
the ROS nodes and our services connect to the same router (``rmw_zenohd`` or ``srs router``), so the
bridge subscribes to rmw_zenoh keys, publishes on them with rmw_zenoh's attachment, and declares
liveliness tokens so ROS tools list its endpoints::

    srs bridge ros2 --set bus.connect='["tcp/127.0.0.1:7447"]' --set bus.use_sim_time=false

`BridgeCore` runs on `common.runtime.service.run_service` on a monotonic clock (its cmd_vel gate
guards real wheels), ticking the gate at ``cmd_rate_hz``; `RosSide` is its adapter in the loop: the
ROS subscriptions (raw CDR to ``core.on_ros``), the ROS publishers the core's outputs are routed to,
the graph tokens, and the router-link check. On SIGINT/SIGTERM, and on any error, the core's goodbye
(zero Twists) goes out before the session closes.
"""

from __future__ import annotations

import logging
import math
import threading
import time

from common.contract.clock import MonotonicClock
from common.runtime.node import Adapter, ServiceLoop
from common.runtime.service import ServiceSetup, run_service
from services.bridge.core import BridgeCore
from services.bridge.ros2 import Attachment, gid_for

log = logging.getLogger("srs.bridge")

STATS_EVERY_S = 30.0
BAD_LOG_INTERVAL_S = 1.0  # a stream of bad samples is logged once a second, with the count


def run(cfg: dict, stop: threading.Event | None = None) -> int:
    def build(setup: ServiceSetup) -> BridgeCore:
        core = BridgeCore(cfg["bridge"], setup.keys)
        setup.attach(RosSide(core))
        log.info("bridging ROS 2 (%s, domain %d) <-> %s", core.ros.distro, core.domain_id, setup.keys.namespace)
        return core

    return run_service("bridge", build, cfg, needs_map=False, clock=MonotonicClock(), stop=stop)


class _Attachments:
    """rmw_zenoh's attachment for each sample of one publisher: sequence number, wall time (ns), GID."""

    def __init__(self, token: str):
        self.gid = gid_for(token)
        self.sequence = 0

    def __call__(self) -> bytes:
        self.sequence += 1
        return Attachment(self.sequence, time.time_ns(), self.gid).encode()


class RosSide(Adapter):
    """The ROS 2 half of the bridge in its loop (see the module docstring)."""

    def __init__(self, core: BridgeCore):
        self.core = core
        self._loop: ServiceLoop | None = None
        self._check_link = False
        self._next_link = self._next_stats = -math.inf
        self._check_silent_at: float | None = None
        self._reported_bad, self._bad_logged_at = 0, -math.inf

    def start(self, loop: ServiceLoop) -> None:
        core, bus = self.core, loop.bus
        self._loop = loop
        core.stamp_offset = time.time() - time.monotonic()
        tokens = core.liveliness_tokens(bus.zid)
        for token in tokens:
            bus.declare_token(token)
        token_of = dict(zip(core.endpoints, tokens[1:]))
        for endpoint in core.endpoints:
            if endpoint.direction == "out":
                key = endpoint.key(core.ros, core.domain_id)
                loop.routes[endpoint] = bus.foreign_publisher(key, _Attachments(token_of[endpoint]))
                log.info("ROS out: %s -> %s", endpoint.topic, key)
        for endpoint, pattern in core.ros_subscriptions:
            # rmw_zenoh's TRANSIENT_LOCAL publishers keep a cache: a subscriber with history fetches it now
            # and from publishers that appear later. Every ROS sample counts (odometry is interpolated): FIFO.
            loop.subscribe(pattern, None, core.on_ros, latest_only=False, history=endpoint.transient_local)
            log.info("ROS in: %s <- %s%s", endpoint.topic, pattern, " (with history)" if endpoint.transient_local else "")
        self._check_link = bool(bus.config.connect) and bus.config.mode != "router"
        self._check_silent_at = time.monotonic() + core.cfg["silent_input_hint"]

    def turn(self, now: float) -> None:
        core, loop = self.core, self._loop
        core.stamp_offset = time.time() - time.monotonic()
        if self._check_link and now >= self._next_link:
            self._next_link = now + 1.0 / core.cfg["router_check_hz"]
            up, was_up = loop.bus.router_connected(), core.stats()["link_up"]
            if up != was_up:
                log.warning("lost the Zenoh router: stopping the base" if was_up else
                            "the Zenoh router is back: fresh commands are forwarded again")
            loop.publish(core.set_link(up, now))
        bad = sum(v for k, v in core.counts.items() if k.endswith(("_bad", "_refused")))
        if bad > self._reported_bad and now - self._bad_logged_at >= BAD_LOG_INTERVAL_S:
            log.warning("bad ROS samples, or messages ROS cannot hold (%d so far): %s", bad, core.last_error)
            self._reported_bad, self._bad_logged_at = bad, now
        if self._check_silent_at is not None and now >= self._check_silent_at:
            self._check_silent_at = None
            self._warn_silent_inputs()
        if now >= self._next_stats:
            self._next_stats = now + STATS_EVERY_S
            log.info("stats: %s (inbox drops %d)", core.stats(), loop.inbox.dropped)

    def stop(self) -> None:
        log.info("sent zero Twists on %s; closing", self.core.cmd_out.topic)

    def _warn_silent_inputs(self) -> None:
        core = self.core
        for endpoint, pattern in core.ros_subscriptions:
            if not core.counts.get(f"{endpoint.role}_in") and not core.counts.get(f"{endpoint.role}_bad"):
                log.warning("nothing on %s (%s) after %.0f s: is its node running with RMW_IMPLEMENTATION=rmw_zenoh_cpp, "
                            "ROS_DOMAIN_ID=%d and connected to this router? (`ros2 topic info -v %s` on the robot)",
                            endpoint.topic, pattern, core.cfg["silent_input_hint"], core.domain_id, endpoint.topic)
