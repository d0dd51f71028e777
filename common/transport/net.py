"""Small network helpers shared by the launcher, the visualiser and the tests."""

from __future__ import annotations

import socket


def free_tcp_port() -> int:
    """A TCP port free on loopback right now (for routers and servers started on demand)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
