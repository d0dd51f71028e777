"""A service whose loop hangs is seen and restarted: SIGSTOP of a real service under `srs launch`.

Two real services (explorer, tracker: idle on a built-in map, so cheap) under a launcher with
``stall_timeout = 4``. The explorer's process is frozen with SIGSTOP: its liveliness token stays up
(the router only drops it when the session's lease runs out), but its loop publishes no heartbeat.
`srs status` reports it stalled, with the age of its last heartbeat, before the launcher kills and
restarts it, which happens within the timeout and a few seconds; the tracker runs on untouched.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from tests.conftest import REPO, SRS, free_port
from tests.test_launch import _Lines

pytestmark = pytest.mark.slow
STALL = 4.0


def _status(endpoint: str) -> dict[str, dict]:
    done = subprocess.run([*SRS, "status", "--json", "--timeout", "0.5", "--stall-timeout", str(STALL),
                           "--set", f'bus.connect=["{endpoint}"]'], capture_output=True, text=True, timeout=30, cwd=REPO)
    assert done.returncode == 0, done.stderr
    return {row["service"]: row for row in json.loads(done.stdout)}


def test_a_frozen_service_is_reported_stalled_and_restarted(tmp_path: Path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    launch = tmp_path / "stall.toml"
    launch.write_text(f"""
[launch]
name = "stall"
stall_timeout = {STALL}
[hosts.here]
listen = ["{endpoint}"]
[[services]]
name = "explorer"
command = ["explorer", "--map", "plaza"]
[[services]]
name = "tracker"
command = ["tracker", "--map", "plaza"]
""")
    proc = subprocess.Popen([*SRS, "launch", str(launch), "--viewer", "none"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    out = _Lines(proc)
    started = re.compile(r"started (\w+) \(pid (\d+)\)")
    try:
        deadline = time.monotonic() + 40
        while True:
            rows = _status(endpoint)
            if all(rows.get(s, {}).get("state") == "running" for s in ("explorer", "tracker")):
                break
            assert time.monotonic() < deadline, f"services not running: {rows}\n" + "\n".join(out.lines[-30:])
        pids = {m.group(1): int(m.group(2)) for m in map(started.search, out.lines) if m}
        os.kill(pids["explorer"], signal.SIGSTOP)
        frozen_at = time.monotonic()

        seen_stalled = None
        restart = re.compile(r"started explorer \(pid (\d+)\), restart #1")
        while not any(restart.search(l) for l in out.lines):
            rows = _status(endpoint)
            if not any(restart.search(l) for l in out.lines) and rows.get("explorer", {}).get("state") == "stalled":
                seen_stalled = rows["explorer"]
            assert time.monotonic() - frozen_at < STALL + 10, "\n".join(out.lines[-30:])
        restarted_after = time.monotonic() - frozen_at
        lines = list(out.lines)
        assert seen_stalled is not None, "srs status never reported the frozen explorer stalled"
        assert seen_stalled["heartbeat_age"] > STALL
        why = [l for l in lines if "explorer (pid" in l and "stalled" in l]
        assert why and "no progress" in why[0], "the launcher says why it restarts the explorer"
        assert STALL <= restarted_after <= STALL + 4.0, f"restarted {restarted_after:.1f} s after the freeze"

        new_pid = int(restart.search(next(l for l in lines if restart.search(l))).group(1))
        assert new_pid != pids["explorer"]
        deadline = time.monotonic() + 20
        while _status(endpoint).get("explorer", {}).get("state") != "running":
            assert time.monotonic() < deadline, "the restarted explorer does not run"
        assert not any("started tracker" in l and "restart" in l for l in out.lines), "the tracker was left alone"
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=10)
        assert proc.returncode == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
