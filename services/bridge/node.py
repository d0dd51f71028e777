"""`srs bridge ros2`: the bridge process, the only bridge file that touches the bus.

One Zenoh session carries both sides: on a robot running ROS 2 with ``RMW_IMPLEMENTATION=rmw_zenoh_cpp``
the ROS nodes and our services connect to the same router (``rmw_zenohd`` or ``srs router``), so the
bridge subscribes to rmw_zenoh keys, publishes on them with rmw_zenoh's attachment, and declares
liveliness tokens so ROS tools list its endpoints::

    srs bridge ros2 --set bus.connect='["tcp/127.0.0.1:7447"]' --set bus.use_sim_time=false

Zenoh callbacks only enqueue; the loop feeds `BridgeCore`, ticks the cmd_vel gate at ``cmd_rate_hz``
and checks the router link. On SIGINT/SIGTERM, and on any error, zero Twists go out before the
session closes.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from typing import Any

import zenoh
import zenoh.ext

from common.contract import codec
from common.runtime.node import install_stop_signals
from common.transport.bus import Bus, BusConfig, keys_from_section
from services.bridge.core import BridgeCore, RosEndpoint
from services.bridge.ros2 import Attachment, gid_for

log = logging.getLogger("srs.bridge")

QUEUE_LIMIT = 2000  # samples waiting for the loop before the oldest are dropped (and counted)
STATS_EVERY_S = 30.0
BAD_LOG_INTERVAL_S = 1.0  # a stream of bad samples is logged once a second, with the count


class _Queue:
    def __init__(self) -> None:
        self.items: deque[tuple[str, str, bytes]] = deque()
        self.lock = threading.Lock()
        self.wake = threading.Event()
        self.dropped = 0

    def put(self, side: str, key: str, payload: bytes) -> None:
        with self.lock:
            if len(self.items) >= QUEUE_LIMIT:
                self.items.popleft()
                self.dropped += 1
            self.items.append((side, key, payload))
        self.wake.set()

    def take(self) -> list[tuple[str, str, bytes]]:
        with self.lock:
            items = list(self.items)
            self.items.clear()
            self.wake.clear()
        return items


class _RosPublisher:
    """A Zenoh publisher on an rmw_zenoh key, with its GID and sequence numbers."""

    def __init__(self, session: zenoh.Session, key: str, token: str):
        self.publisher = session.declare_publisher(key)
        self.gid = gid_for(token)
        self.sequence = 0

    def put(self, payload: bytes) -> None:
        self.sequence += 1
        self.publisher.put(payload, attachment=Attachment(self.sequence, time.time_ns(), self.gid).encode())


class BridgeNode:
    def __init__(self, core: BridgeCore, bus: Bus, stop: threading.Event | None = None):
        self.core, self.bus = core, bus
        self.session = bus.session
        self.stop = stop or threading.Event()
        self.queue = _Queue()
        self._types = {s.key: s.msg_type for s in core.subscriptions}
        self._publishers: dict[RosEndpoint, _RosPublisher] = {}
        self._declared: list[Any] = []
        self._check_link = bool(bus.config.connect) and bus.config.mode != "router"

    def _setup(self) -> None:
        core, session = self.core, self.session
        core.stamp_offset = time.time() - time.monotonic()
        tokens = core.liveliness_tokens(str(session.zid()))
        for token in tokens:
            self._declared.append(session.liveliness().declare_token(token))
        token_of = dict(zip(core.endpoints, tokens[1:]))
        for endpoint in core.endpoints:
            if endpoint.direction == "out":
                key = endpoint.key(core.ros, core.domain_id)
                self._publishers[endpoint] = _RosPublisher(session, key, token_of[endpoint])
                log.info("ROS out: %s -> %s", endpoint.topic, key)
        for endpoint, pattern in core.ros_subscriptions:
            if endpoint.transient_local:
                # rmw_zenoh's TRANSIENT_LOCAL publishers keep a cache; an advanced subscriber with
                # history fetches it now and from publishers that appear later.
                subscriber = zenoh.ext.declare_advanced_subscriber(
                    session, pattern, self._on_ros_sample, history=zenoh.ext.HistoryConfig(detect_late_publishers=True))
            else:
                subscriber = session.declare_subscriber(pattern, self._on_ros_sample)
            self._declared.append(subscriber)
            log.info("ROS in: %s <- %s%s", endpoint.topic, pattern, " (with history)" if endpoint.transient_local else "")
        for sub in core.subscriptions:
            self.bus.subscribe(sub.key, lambda key, payload: self.queue.put("ours", key, payload))
        for sub in core.subscriptions:
            if sub.fetch_latest:
                for msg in self.bus.get(sub.key, sub.msg_type, timeout=1.0):
                    self._send(core.on_message(sub.key, msg, time.monotonic()))

    def _on_ros_sample(self, sample: zenoh.Sample) -> None:
        self.queue.put("ros", str(sample.key_expr), sample.payload.to_bytes())

    def _send(self, outputs: list[tuple[RosEndpoint, bytes]]) -> None:
        for endpoint, payload in outputs:
            self._publishers[endpoint].put(payload)

    def _publish(self, outputs: list[tuple[str, Any]]) -> None:
        for key, msg in outputs:
            self.bus.publish(key, msg)

    def _warn_silent_inputs(self) -> None:
        for endpoint, pattern in self.core.ros_subscriptions:
            if not self.core.counts.get(f"{endpoint.role}_in") and not self.core.counts.get(f"{endpoint.role}_bad"):
                log.warning("nothing on %s (%s) after %.0f s: is its node running with RMW_IMPLEMENTATION=rmw_zenoh_cpp, "
                            "ROS_DOMAIN_ID=%d and connected to this router? (`ros2 topic info -v %s` on the robot)",
                            endpoint.topic, pattern, self.core.cfg["silent_input_hint"], self.core.domain_id, endpoint.topic)

    def _router_up(self) -> bool:
        return any(True for _ in self.session.info.routers_zid())

    def run(self) -> None:
        self._setup()
        core = self.core
        period = 1.0 / core.tick_hz
        link_period = 1.0 / core.cfg["router_check_hz"]
        next_tick = next_link = next_stats = time.monotonic()
        check_silent_at: float | None = next_tick + core.cfg["silent_input_hint"]
        reported_bad, bad_logged_at = 0, -math.inf
        try:
            while not self.stop.is_set():
                core.stamp_offset = time.time() - time.monotonic()
                for side, key, payload in self.queue.take():
                    now = time.monotonic()
                    if side == "ros":
                        self._publish(core.on_ros(key, payload, now))
                        continue
                    try:
                        msg = codec.decode(payload, self._types[key])
                    except codec.DecodeError as exc:
                        self.bus.bad.record(key, exc)
                        continue
                    self._send(core.on_message(key, msg, now))
                now = time.monotonic()
                if self._check_link and now >= next_link:
                    next_link = now + link_period
                    up, was_up = self._router_up(), core.stats()["link_up"]
                    if up != was_up:
                        log.warning("lost the Zenoh router: stopping the base" if was_up else
                                    "the Zenoh router is back: fresh commands are forwarded again")
                    self._send(core.set_link(up, now))
                if now >= next_tick:
                    next_tick = next_tick + period if now - next_tick < period else now + period
                    self._send(core.tick(now))
                bad = sum(v for k, v in core.counts.items() if k.endswith("_bad"))
                if bad > reported_bad and now - bad_logged_at >= BAD_LOG_INTERVAL_S:
                    log.warning("bad ROS samples (%d so far): %s", bad, core.last_error)
                    reported_bad, bad_logged_at = bad, now
                if check_silent_at is not None and now >= check_silent_at:
                    check_silent_at = None
                    self._warn_silent_inputs()
                if now >= next_stats:
                    next_stats = now + STATS_EVERY_S
                    log.info("stats: %s (queue drops %d)", core.stats(), self.queue.dropped)
                self.queue.wake.wait(max(0.0, min(next_tick, next_link if self._check_link else math.inf) - time.monotonic()))
        finally:
            self._send(core.shutdown(time.monotonic()))
            log.info("sent zero Twists on %s; closing", core.cmd_out.topic)
            for entity in self._declared:
                try:
                    entity.undeclare()
                except zenoh.ZError:
                    pass
            self.bus.close()


def main(args) -> int:
    from app.cli import effective_config, setup_logging

    setup_logging(args.log_level, "bridge")
    cfg = effective_config(args)
    keys = keys_from_section(cfg["bus"])
    core = BridgeCore(cfg["bridge"], keys)
    bus = Bus(BusConfig.from_section(cfg["bus"]), "bridge", keys.rid, keys)
    stop = threading.Event()
    install_stop_signals(stop)
    log.info("bridging ROS 2 (%s, domain %d) <-> %s", core.ros.distro, core.domain_id, keys.namespace)
    BridgeNode(core, bus, stop).run()
    return 0
