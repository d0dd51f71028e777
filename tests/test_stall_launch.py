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
START = 6.0


def _status(endpoint: str) -> dict[str, dict]:
    done = subprocess.run([*SRS, "status", "--json", "--timeout", "0.5", "--stall-timeout", str(STALL),
                           "--set", f'bus.connect=["{endpoint}"]'], capture_output=True, text=True, timeout=30, cwd=REPO)
    assert done.returncode == 0, done.stderr
    return {row["service"]: row for row in json.loads(done.stdout)}


def _wait_running(endpoint: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while _status(endpoint).get("explorer", {}).get("state") != "running":
        assert time.monotonic() < deadline, "the restarted explorer does not run"


def _stop_cleanly(proc: subprocess.Popen) -> None:
    """Ctrl-C to the launcher: it stops everything and exits 0."""
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=10)
    assert proc.returncode == 0


def _reap(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    proc.stdout.close()


def _launch(tmp_path: Path, launch_table: str, services: str):
    """`srs launch` of a one-host file with ``launch_table`` lines under [launch] and ``services`` (TOML):
    (its process, its output lines, the router's endpoint)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    launch = tmp_path / "supervised.toml"
    launch.write_text(f"""
[launch]
name = "supervised"
{launch_table}
[hosts.here]
listen = ["{endpoint}"]
{services}
""")
    proc = subprocess.Popen([*SRS, "launch", str(launch), "--viewer", "none"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    return proc, _Lines(proc), endpoint


def test_a_frozen_service_is_reported_stalled_and_restarted(tmp_path: Path):
    proc, out, endpoint = _launch(tmp_path, f"stall_timeout = {STALL}", """
[[services]]
name = "explorer"
command = ["explorer", "--map", "plaza"]
[[services]]
name = "tracker"
command = ["tracker", "--map", "plaza"]""")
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
        _wait_running(endpoint, 20)
        assert not any("started tracker" in l and "restart" in l for l in out.lines), "the tracker was left alone"
        _stop_cleanly(proc)
    finally:
        _reap(proc)


def test_a_service_frozen_before_its_first_heartbeat_is_restarted_after_start_timeout(tmp_path: Path):
    """SIGSTOP the explorer while Python is still starting it (before its loop's first turn, so no heartbeat ever
    came): stall_timeout cannot see it; start_timeout does."""
    proc, out, endpoint = _launch(tmp_path, f"stall_timeout = {STALL}\nstart_timeout = {START}", """
[[services]]
name = "explorer"
command = ["explorer", "--map", "plaza"]
[[services]]
name = "stopwatch"
exec = ["sleep", "600"]""")
    first = re.compile(r"started explorer \(pid (\d+)\)$")
    try:
        deadline = time.monotonic() + 20
        while not any(first.search(l) for l in out.lines):
            assert time.monotonic() < deadline, "\n".join(out.lines[-30:])
            time.sleep(0.01)
        pid = int(first.search(next(l for l in out.lines if first.search(l))).group(1))
        os.kill(pid, signal.SIGSTOP)  # within a few ms of the start: Python has not even imported numpy
        frozen_at = time.monotonic()
        restart = re.compile(r"started explorer \(pid (\d+)\), restart #1")
        while not any(restart.search(l) for l in out.lines):
            assert time.monotonic() - frozen_at < START + 10, "\n".join(out.lines[-30:])
            time.sleep(0.05)
        restarted_after = time.monotonic() - frozen_at
        why = [l for l in out.lines if "explorer (pid" in l and "stalled" in l]
        assert why and "no heartbeat" in why[0] and "start_timeout" in why[0], "\n".join(out.lines[-30:])
        assert START <= restarted_after <= START + 4.0, f"restarted {restarted_after:.1f} s after the freeze"
        # A program that is not an srs service loop never sends a heartbeat and is left alone.
        assert not any("stopwatch" in l and "stalled" in l for l in out.lines)
        _wait_running(endpoint, 30)
        _stop_cleanly(proc)
    finally:
        _reap(proc)


def test_which_launched_commands_must_send_heartbeats():
    from deploy.launch import ServiceSpec, runs_a_loop, srs_argv

    assert runs_a_loop(["explorer", "--map", "plaza"]) and runs_a_loop(["planner"]) and runs_a_loop(["map", "serve", "x.yaml"])
    assert runs_a_loop(["bridge", "ros2"]) and not runs_a_loop(["sim", "scan", "plaza"])
    assert not runs_a_loop(["explorer", "fields", "plaza"]) and not runs_a_loop(["map", "generate", "indoor"])
    assert ServiceSpec("x", "h", srs_argv("tracker"), True).heartbeats
    assert not ServiceSpec("x", "h", ["tracker"], False).heartbeats  # a program of that name is not ours
