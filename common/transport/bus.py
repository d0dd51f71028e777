"""The Zenoh bus: one session per process, typed publish/subscribe, latest values, liveliness.

This is the only module that imports zenoh (tests/test_architecture.py checks it); services reach
the bus through `common.runtime.service.run_service`, tools (record, replay, status) through `Bus`.

    bus = Bus(BusConfig.from_section(cfg["bus"]), service="planner", instance="r1")
    bus.publish(keys.robot_cmd_vel, Twist(stamp=t, v=0.2, w=0.0))
    bus.subscribe(keys.robot_scan, on_raw)       # on_raw(key, payload_bytes) runs in Zenoh's thread:
                                                 # only enqueue there (see common.runtime.node)
    maps = bus.get(keys.map, MapData)            # queryable -> list of replies
    bus.serve_latest(keys.explorer_map)          # late joiners can `get` the last value we published
    bus.close()

Another middleware on the same session (the ROS 2 bridge speaks rmw_zenoh's keys) gets what it needs
without zenoh of its own: ``subscribe(pattern, cb, history=True)`` (an advanced subscriber that
fetches the caches of transient-local publishers, also of those that appear later),
``foreign_publisher(key, attachment)`` (bytes as they are, an attachment made for each sample),
``declare_token(key)`` (extra liveliness tokens), ``zid`` and ``router_connected()``.

Topology (DESIGN.md §4): a router per host, services connect to it as peers; multicast scouting
off; loopback by default. TLS, user/password and access control come from a Zenoh json5 file given
as ``bus.zenoh_config`` (`srs secure init` writes one per identity, in client mode): what the file
sets beats the ``bus.*`` defaults, a ``bus.*`` parameter set to another value beats the file, and
relative paths in it are taken from the file's folder.

A payload that fails to decode is counted per key and logged at most once per second per key
(`BadMessages`); callbacks never raise into Zenoh.
"""

from __future__ import annotations

import json
import logging
import math
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import zenoh
import zenoh.ext

from common.contract import codec
from common.contract.config import ConfigError, Param, declare
from common.contract.keys import Keys

log = logging.getLogger("srs.bus")

ENCODING = "application/x-msgpack"
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"

BUS = declare("bus", [
    Param("mode", "peer", "", ("peer", "client", "router"), "Zenoh session mode of each service"),
    Param("connect", [DEFAULT_ROUTER], "", None, "endpoints to connect to (the host's router)"),
    Param("listen", ["tcp/127.0.0.1:0"], "", None, "endpoints to listen on (loopback: nothing exposed by default)"),
    Param("multicast_scouting", False, "", None, "discover peers by UDP multicast (off: explicit routers only)"),
    Param("zenoh_config", "", "", None, "Zenoh json5 file applied first (TLS, user/password, access control)"),
    Param("namespace", "srs", "", None, "key namespace, to run several systems on one network"),
    Param("robot_id", "r1", "", None, "robot id used in keys"),
    Param("human_id", "h1", "", None, "human id used in keys"),
    Param("use_sim_time", True, "", None, "stamp with the simulator's clock instead of wall time"),
    Param("query_timeout", 2.0, "s", (0.05, 60.0), "how long a query waits for replies"),
])


@dataclass
class BusConfig:
    mode: str = "peer"
    connect: list[str] = field(default_factory=lambda: [DEFAULT_ROUTER])
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    multicast_scouting: bool = False
    zenoh_config: str = ""
    query_timeout: float = 2.0

    @classmethod
    def from_section(cls, section: dict[str, Any]) -> "BusConfig":
        return cls(
            mode=section["mode"],
            connect=list(section["connect"]),
            listen=list(section["listen"]),
            multicast_scouting=section["multicast_scouting"],
            zenoh_config=section["zenoh_config"],
            query_timeout=section["query_timeout"],
        )

    def zenoh(self) -> zenoh.Config:
        conf = load_zenoh_config(self.zenoh_config) if self.zenoh_config else zenoh.Config()
        # Defaults < the json5 file < parameters set to something else: a secure profile keeps its
        # client mode and its router unless a command line (the launcher's bus.connect) says otherwise.
        defaults, blank = BusConfig(), zenoh.Config()
        for setting, value, default in (("mode", self.mode, defaults.mode),
                                        ("connect/endpoints", self.connect, defaults.connect),
                                        ("listen/endpoints", self.listen, defaults.listen),
                                        ("scouting/multicast/enabled", self.multicast_scouting, defaults.multicast_scouting)):
            if value != default or conf.get_json(setting) == blank.get_json(setting):
                conf.insert_json5(setting, json.dumps(value))
        return conf


# Settings of a Zenoh config that name files: taken from the config file's folder when relative, so a
# folder of keys and configs (`srs secure init`) works wherever it is copied.
_PATH_SETTINGS = tuple(f"transport/link/tls/{name}" for name in (
    "root_ca_certificate", "listen_certificate", "listen_private_key", "connect_certificate", "connect_private_key",
)) + ("transport/auth/usrpwd/dictionary_file",)


def load_zenoh_config(path: str | Path) -> zenoh.Config:
    """A Zenoh json5 config file, its relative file paths resolved against its own folder."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"zenoh config {path}: not found")
    try:
        conf = zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        raise ConfigError(f"zenoh config {path}: {exc}") from None
    for setting in _PATH_SETTINGS:
        value = json.loads(conf.get_json(setting))
        if isinstance(value, str) and value and not Path(value).is_absolute():
            conf.insert_json5(setting, json.dumps(str(path.resolve().parent / value)))
    return conf


def keys_from_section(section: dict[str, Any]) -> Keys:
    return Keys(section["namespace"], section["robot_id"], section["human_id"])


class BadMessages:
    """Counts refused payloads per key and per cause, and logs each cause once, then at most once per
    ``repeat_s`` with its count; whatever the causes, at most ``burst`` lines per ``min_interval``.

    The cause is the error's type and the field it names, without values or indices
    (``DecodeError Instruction.id``), so a flood of different bad values is one cause, logged once.
    """

    def __init__(self, logger: logging.Logger = log, min_interval: float = 1.0, repeat_s: float = 30.0, burst: int = 5):
        self.counts: dict[str, int] = {}
        self.causes: dict[tuple[str, str], int] = {}
        self.suppressed_logs = 0
        self._last_log: dict[tuple[str, str], float] = {}
        self._logger = logger
        self._min_interval, self._repeat_s, self._burst = min_interval, repeat_s, burst
        self._window_start, self._window_lines = -math.inf, 0
        self._lock = threading.Lock()

    def record(self, key: str, error: Exception) -> None:
        cause = (key, _cause(error))
        with self._lock:
            self.counts[key] = self.counts.get(key, 0) + 1
            self.causes[cause] = self.causes.get(cause, 0) + 1
            now = time.monotonic()
            if now - self._last_log.get(cause, -math.inf) < self._repeat_s:
                return
            if now - self._window_start >= self._min_interval:
                self._window_start, self._window_lines = now, 0
            if self._window_lines >= self._burst:
                self.suppressed_logs += 1
                return
            self._window_lines += 1
            self._last_log[cause] = now
            self._logger.warning("bad message on %s (%d so far, %d of this kind): %s", key, self.counts[key],
                                 self.causes[cause], error)

    @property
    def total(self) -> int:
        return sum(self.counts.values())


_INDEX = re.compile(r"\[[^\]]*\]")


def _cause(error: Exception) -> str:
    """'DecodeError Instruction.id': the error's type and the field its text starts with (indices dropped)."""
    text = str(error)[:200]
    field_path = _INDEX.sub("[]", text.split(":", 1)[0]) if ":" in text else ""
    return f"{type(error).__name__} {field_path}".strip()


class Bus:
    """One Zenoh session with the project's conventions."""

    def __init__(self, config: BusConfig, service: str, instance: str, keys: Keys | None = None, *, announce: bool = True,
                 session: zenoh.Session | None = None):
        """``announce=False`` opens the session without the liveliness token: `announce` declares it later
        (a service announces itself once it is ready, not while it still builds its core). ``session``: use
        this open session (the launcher's router, `open_router`) instead of opening one; close leaves it open."""
        self.config = config
        self.service, self.instance = service, instance
        self.keys = keys or Keys()
        self._own_session = session is None
        self.session = zenoh.open(config.zenoh()) if session is None else session
        self.bad = BadMessages(logging.getLogger(f"srs.{service}"))
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._latest: dict[str, bytes] = {}
        self._declared: list[Any] = []
        self._lock = threading.Lock()
        self._alive_key = self.keys.alive(service, instance)
        self._token = None
        self._tokens: list[Any] = []
        if announce:
            self.announce()

    def announce(self) -> None:
        """Declare this session's liveliness token ``{ns}/@alive/<service>/<instance>`` (once)."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(self._alive_key)

    @property
    def zid(self) -> str:
        """This session's Zenoh id (hex), e.g. for another middleware's graph tokens."""
        return str(self.session.zid())

    def router_connected(self) -> bool:
        """True while the session has a link to at least one router."""
        return any(True for _ in self.session.info.routers_zid())

    # --- publishing ---------------------------------------------------------------------------

    def publish(self, key: str, msg: Any) -> None:
        self.publish_bytes(key, codec.encode(msg))

    def publish_bytes(self, key: str, payload: bytes) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            pub = self._publishers[key] = self.session.declare_publisher(key, encoding=zenoh.Encoding(ENCODING))
        with self._lock:
            if key in self._latest:
                self._latest[key] = payload
        pub.put(payload)

    def serve_latest(self, key: str) -> None:
        """Answer `get` on key with the last payload published on it (late joiners)."""
        with self._lock:
            if key in self._latest:
                return
            self._latest[key] = b""

        def answer(query: zenoh.Query) -> None:
            with self._lock:
                payload = self._latest.get(key, b"")
            if payload:
                query.reply(key, payload, encoding=zenoh.Encoding(ENCODING))

        self._declared.append(self.session.declare_queryable(key, answer))

    def foreign_publisher(self, key: str, attachment: Callable[[], bytes] | None = None) -> Callable[[bytes], None]:
        """put(payload) on another middleware's key: the bytes as they are (no encoding of ours), with
        ``attachment()`` made for each sample (rmw_zenoh's sequence number, time and GID)."""
        publisher = self.session.declare_publisher(key)
        self._declared.append(publisher)

        def put(payload: bytes) -> None:
            publisher.put(payload, attachment=attachment() if attachment is not None else None)

        return put

    # --- receiving ----------------------------------------------------------------------------

    def subscribe(self, key: str, on_payload: Callable[[str, bytes], None], history: bool = False) -> None:
        """Call on_payload(key, bytes) for every sample; it runs in Zenoh's thread: keep it tiny.

        history: an advanced subscriber that also gets the cached samples of publishers with a cache
        (ROS 2's transient-local durability), now and from publishers that appear later.
        """

        def callback(sample: zenoh.Sample) -> None:
            try:
                on_payload(str(sample.key_expr), sample.payload.to_bytes())
            except Exception as exc:  # never raise into Zenoh
                self.bad.record(str(sample.key_expr), exc)

        if history:
            subscriber = zenoh.ext.declare_advanced_subscriber(
                self.session, key, callback, history=zenoh.ext.HistoryConfig(detect_late_publishers=True))
        else:
            subscriber = self.session.declare_subscriber(key, callback)
        self._declared.append(subscriber)

    def subscribe_decoded(self, key: str, cls: type, on_msg: Callable[[str, Any], None]) -> None:
        """Decode in the callback and call on_msg(key, msg); bad payloads are counted and dropped."""

        def on_payload(k: str, payload: bytes) -> None:
            try:
                msg = codec.decode(payload, cls)
            except codec.DecodeError as exc:
                self.bad.record(k, exc)
                return
            on_msg(k, msg)

        self.subscribe(key, on_payload)

    def get(self, key: str, cls: type, request: Any = None, timeout: float | None = None) -> list[Any]:
        """Query key; return the decoded replies (bad ones are counted and skipped)."""
        out = []
        for reply_key, payload in self.get_raw(key, codec.encode(request) if request is not None else None, timeout):
            try:
                out.append(codec.decode(payload, cls))
            except codec.DecodeError as exc:
                self.bad.record(reply_key, exc)
        return out

    def get_raw(self, key: str, request: bytes | None = None, timeout: float | None = None) -> list[tuple[str, bytes]]:
        """Query key; return the (key, payload) of every good reply, undecoded (a node decodes in its loop)."""
        replies = self.session.get(key, payload=request, timeout=timeout or self.config.query_timeout)
        return [(str(r.ok.key_expr), r.ok.payload.to_bytes()) for r in replies if r.ok is not None]

    def serve(self, key: str, handler: Callable[[bytes | None], bytes | None]) -> None:
        """Answer queries on key with handler(request payload or None) -> reply payload (None: no reply)."""

        def answer(query: zenoh.Query) -> None:
            try:
                request = query.payload.to_bytes() if query.payload is not None else None
                reply = handler(request)
            except Exception as exc:  # never raise into Zenoh
                self.bad.record(key, exc)
                return
            if reply is not None:
                query.reply(key, reply, encoding=zenoh.Encoding(ENCODING))

        self._declared.append(self.session.declare_queryable(key, answer))

    def serve_each(self, key: str, replies: Callable[[], list[tuple[str, bytes]]]) -> None:
        """Answer queries on key (a pattern) with one reply per (concrete key, payload) that replies() lists."""

        def answer(query: zenoh.Query) -> None:
            try:
                found = replies()
            except Exception as exc:  # never raise into Zenoh
                self.bad.record(key, exc)
                return
            for reply_key, payload in found:
                query.reply(reply_key, payload, encoding=zenoh.Encoding(ENCODING))

        self._declared.append(self.session.declare_queryable(key, answer))

    # --- liveliness ---------------------------------------------------------------------------

    def declare_token(self, key: str) -> None:
        """Declare one more liveliness token (e.g. another middleware's graph entry); gone at close."""
        self._tokens.append(self.session.liveliness().declare_token(key))

    def alive(self, timeout: float = 1.0) -> list[str]:
        """Keys of the liveliness tokens currently declared (who is alive).

        A liveliness `get` alone can miss tokens that reached the router moments ago; a
        subscriber with history hears them too, so the answer is the union of both.
        """
        heard: dict[str, bool] = {}
        lock = threading.Lock()

        def on_sample(sample: zenoh.Sample) -> None:
            with lock:
                heard[str(sample.key_expr)] = sample.kind == zenoh.SampleKind.PUT

        watcher = self.session.liveliness().declare_subscriber(self.keys.alive_all, on_sample, history=True)
        try:
            replies = self.session.liveliness().get(self.keys.alive_all, timeout=timeout)
            found = {str(r.ok.key_expr) for r in replies if r.ok is not None}
        finally:
            watcher.undeclare()
        with lock:
            found |= {k for k, up in heard.items() if up}
            found -= {k for k, up in heard.items() if not up}
        return sorted(found)

    def watch_alive(self, callback: Callable[[str, bool], None], key: str | None = None) -> None:
        """callback(token key, alive) on every token appearing (True) or vanishing (False) on key
        (default: every token of the namespace); the tokens already there are heard at once."""

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._declared.append(self.session.liveliness().declare_subscriber(key or self.keys.alive_all, on_sample, history=True))

    def close(self) -> None:
        for entity in self._declared:
            try:
                entity.undeclare()
            except zenoh.ZError:
                pass  # already gone with the session
        for token in [*self._tokens, *([self._token] if self._token is not None else [])]:
            token.undeclare()
        if self._own_session:
            self.session.close()


def open_router(listen: list[str], zenoh_config: str = "", connect: list[str] | None = None) -> zenoh.Session:
    """Host a Zenoh router in this process (no zenohd binary needed)."""
    conf = load_zenoh_config(zenoh_config) if zenoh_config else zenoh.Config()
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect or []))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)
