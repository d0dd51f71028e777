"""Helpers for the secure-deployment tests: a folder from `srs secure init`, sessions that try things.

    folder = secure_folder(tmp_path, launch_file, monkeypatch)   # DIR of `srs secure init`, for that launch file
    s = session(folder / "observer.json5", endpoint)               # a real Zenoh session with that identity
    seen = Witness(session(folder / "hmi.json5", endpoint), "srs/**")   # records every payload it receives
    try_put(s, key, marker)                                          # puts a marker a few times
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import zenoh

from common.contract.keys import Keys
from common.transport.bus import load_zenoh_config
from deploy.launch import read_launch_file
from deploy.secure import init

REPO = Path(__file__).resolve().parents[1]
OPEN_TIMEOUT_MS = 1000  # a refused session fails this fast


def secure_folder(tmp_path: Path, launch_file: Path, monkeypatch, addresses: dict | None = None) -> Path:
    """`srs secure init` for a launch file, in tmp_path/secure; SRS_SECURE_DIR is set to it."""
    folder = tmp_path / "secure"
    monkeypatch.setenv("SRS_SECURE_DIR", str(folder))
    init(folder, read_launch_file(launch_file, check_files=False), addresses or {}, Keys())
    return folder


def shipped_with_ports(tmp_path: Path, name: str, ports: dict[int, int]) -> Path:
    """A copy of a shipped launch file whose router ports are replaced (never the default 7447 in tests)."""
    text = (REPO / "deploy" / name).read_text()
    for old, new in ports.items():
        text = text.replace(f":{old}\"", f":{new}\"")
    path = tmp_path / name
    path.write_text(text)
    return path


def config(profile: Path | None, endpoint: str, mode: str = "client") -> zenoh.Config:
    """A session config: the identity's profile (None: no credentials at all), pointed at endpoint."""
    conf = load_zenoh_config(profile) if profile is not None else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("connect/timeout_ms", str(OPEN_TIMEOUT_MS))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def session(profile: Path | None, endpoint: str, mode: str = "client") -> zenoh.Session | None:
    """Open a session, or None when the router refuses it."""
    try:
        return zenoh.open(config(profile, endpoint, mode))
    except zenoh.ZError:
        return None


class Witness:
    """A subscriber that records every (key, payload) it receives."""

    def __init__(self, s: zenoh.Session, key: str):
        self.session = s  # a session nobody holds is closed when collected
        self.samples: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        self._sub = s.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes()))

    def payloads(self, key: str | None = None) -> list[bytes]:
        with self._lock:
            return [p for k, p in self.samples if key is None or k == key]

    def wait_for(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate(self):
                return True
            time.sleep(0.05)
        return predicate(self)


def try_put(s: zenoh.Session, key: str, payload: bytes, times: int = 10, period: float = 0.1) -> None:
    """Put payload on key a few times (the first puts may leave before the router told us who listens)."""
    pub = s.declare_publisher(key)
    for _ in range(times):
        pub.put(payload)
        time.sleep(period)
    pub.undeclare()
