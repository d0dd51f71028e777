"""`srs record OUT.mcap`: record every message on the bus into an MCAP file.

Each key gets its own MCAP channel (topic = the key, message encoding ``msgpack``, no schema: the
payload is our codec's self-describing msgpack, channel metadata names the message type); each
message keeps its exact payload bytes and its receive time (``log_time``, ns since the epoch), which
`srs replay` uses to reproduce the original timing::

    srs record run.mcap                       # everything under the namespace, until Ctrl-C
    srs record run.mcap --duration 60 --key 'srs/robot/**'

The services' heartbeats (``{ns}/health/**``) are left out unless ``--with-health``: they describe the
recorded run's processes, not its robot.

    with open_recording("run.mcap") as samples:      # reading one back
        for s in samples: s.key, s.payload, s.log_time_ns

Zenoh callbacks only enqueue; the writer drains the queue in the main thread.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

log = logging.getLogger("srs.record")

MESSAGE_ENCODING = "msgpack"
PROFILE = "srs"  # MCAP profile: our keys and codec, not ROS's
DRAIN_PERIOD_S = 0.05


@dataclass(frozen=True)
class RecordedSample:
    key: str
    payload: bytes
    log_time_ns: int


class McapRecorder:
    """Writes samples to an MCAP file, one channel per key."""

    def __init__(self, path: str | Path, message_type_of=lambda key: ""):
        from mcap.writer import Writer

        self.path = Path(path)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file)
        self._writer.start(profile=PROFILE, library="srs-search record")
        self._channels: dict[str, int] = {}
        self._message_type_of = message_type_of
        self.count = 0

    def add(self, key: str, payload: bytes, log_time_ns: int) -> None:
        channel = self._channels.get(key)
        if channel is None:
            channel = self._channels[key] = self._writer.register_channel(
                key, MESSAGE_ENCODING, schema_id=0, metadata={"message": self._message_type_of(key)})
        self._writer.add_message(channel, log_time=log_time_ns, data=payload, publish_time=log_time_ns,
                                 sequence=self.count)
        self.count += 1

    @property
    def keys(self) -> list[str]:
        return sorted(self._channels)

    def close(self) -> None:
        self._writer.finish()
        self._file.close()


@contextlib.contextmanager
def open_recording(path: str | Path) -> Iterator[Iterator[RecordedSample]]:
    """The samples of an MCAP recording in log-time order."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        yield (RecordedSample(channel.topic, bytes(message.data), message.log_time)
               for _schema, channel, message in reader.iter_messages(log_time_order=True))


def record_main(args) -> int:
    from app.options import effective_config, setup_logging
    from common.runtime.node import install_stop_signals
    from common.contract.keys import key_matches
    from common.transport.bus import Bus, BusConfig, keys_from_section

    setup_logging(args.log_level, "record")
    cfg = effective_config(args)
    keys = keys_from_section(cfg["bus"])
    pattern = args.key or keys.everything

    def message_type_of(key: str) -> str:
        info = keys.info(key)
        return info.message if info else ""

    queue: deque[tuple[str, bytes, int]] = deque()
    recorder = McapRecorder(args.out, message_type_of)
    bus = Bus(BusConfig.from_section(cfg["bus"]), "record", keys.rid, keys)
    keep = (lambda key: True) if args.with_health else (lambda key: not key_matches(keys.heartbeat, key))
    bus.subscribe(pattern, lambda key, payload: queue.append((key, payload, time.time_ns())) if keep(key) else None)
    stop = threading.Event()
    install_stop_signals(stop)
    deadline = time.monotonic() + args.duration if args.duration else None
    log.info("recording %s into %s", pattern, args.out)
    try:
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            stop.wait(DRAIN_PERIOD_S)
            while queue:
                recorder.add(*queue.popleft())
    finally:
        bus.close()
        while queue:
            recorder.add(*queue.popleft())
        recorder.close()
    log.info("recorded %d messages on %d keys into %s", recorder.count, len(recorder.keys), args.out)
    return 0
