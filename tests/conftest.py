"""Shared fixtures: a real in-process Zenoh router on a free loopback port, and configs for it; the
command line that runs `srs` from this checkout."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from common.transport.bus import BusConfig, open_router
from common.transport.net import free_tcp_port as free_port

REPO = Path(__file__).resolve().parents[1]
# `srs` from this checkout (run with cwd=REPO): the venv's console script imports the checkout the venv
# was installed from, which in a shared venv or a second worktree is not the code under test.
SRS = (sys.executable, "-m", "app.cli")


@pytest.fixture
def router_endpoint():
    """A running Zenoh router on loopback; yields its endpoint, e.g. 'tcp/127.0.0.1:40123'."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_router([endpoint])
    yield endpoint
    session.close()


@pytest.fixture
def bus_config(router_endpoint) -> BusConfig:
    """A BusConfig for a peer connected to the test router and listening on loopback only."""
    return BusConfig(connect=[router_endpoint], listen=["tcp/127.0.0.1:0"], query_timeout=2.0)


def bus_overrides(endpoint: str) -> list[str]:
    """--set arguments that point a subprocess's bus at the test router."""
    return ["--set", f'bus.connect=["{endpoint}"]']


def stop_processes(procs, grace: float = 5.0) -> None:
    """SIGTERM every process, then wait for each up to ``grace`` seconds and SIGKILL the ones still running."""
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
