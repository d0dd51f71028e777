"""The shortened demo, as CI runs it: every service its own process, the object found, the recording
holding the documented entities; and a viewer that dies does not stop the system."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path


from common.transport.net import free_tcp_port
from tests.test_viz import entity_rows

REPO = Path(__file__).resolve().parents[1]
# Plaza at 4x: with this seed the object is found by an agent within about a minute of sim time.
DEMO_ARGS = ["--world", "plaza", "--speed", "4", "--seed", "2", "--timeout", "240", "--startup-timeout", "90"]
ENTITIES = [
    "world/robot/pose", "world/robot/footprint", "world/robot/laser", "world/tracks", "world/truth/people",
    "world/truth/explored", "world/belief/explored", "world/reward", "world/planner/tree", "world/planner/path",
    "world/planner/sources", "plots/progress/truth", "plots/progress/belief", "plots/planner/plan_time_ms", "events",
]


# Any line a user would read as something to act on: a logged warning or error, a Python warning, a traceback.
# The shortened demo has none that are the user's business, so none is allowed.
ALARMING_LINE = re.compile(r" (WARNING|ERROR|CRITICAL) |Warning: |Traceback")


def _demo(tmp_path: Path, *extra: str) -> subprocess.Popen:
    # As on a clean machine: no explorer state from earlier runs (nor written into the user's home).
    env = dict(os.environ, SRS_STATE_DIR=str(tmp_path / "state"))
    return subprocess.Popen([sys.executable, "-m", "app.cli", "demo", *DEMO_ARGS, "--out", str(tmp_path), *extra],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)


def _finish(proc: subprocess.Popen, pump: threading.Thread) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    pump.join(timeout=5)
    proc.stdout.close()


def _collect(proc: subprocess.Popen) -> tuple[list[str], threading.Thread]:
    lines: list[str] = []

    def pump() -> None:
        for line in proc.stdout:
            lines.append(line.rstrip("\n"))

    thread = threading.Thread(target=pump, daemon=True)
    thread.start()
    return lines, thread


def test_demo_finds_the_object_with_every_service_in_its_own_process(tmp_path):
    proc = _demo(tmp_path, "--viewer", "save", "--viewer-arg", str(tmp_path / "demo.rrd"))
    lines, pump = _collect(proc)
    try:
        assert proc.wait(timeout=170) == 0, "\n".join(lines[-60:])
    finally:
        _finish(proc, pump)
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["found"] and result["found_by"] in ("robot", "human")
    assert 0 < result["found_time_s"] < 240 and 0 < result["progress"] <= 1
    assert result["expected_time_s"] > 0
    pids = result["processes"]
    assert set(pids) == {"sim", "tracker", "explorer", "planner", "participant"}
    assert len(set(pids.values())) == 5 and os.getpid() not in pids.values(), "each service is its own process"
    assert any(l.startswith("Object found by the") for l in lines)
    alarming = [l for l in lines if ALARMING_LINE.search(l)]
    assert not alarming, "the demo printed warnings:\n" + "\n".join(alarming)
    # One reset: the simulator's first episode of this run is the demo's (a retried reset started more).
    assert any(re.search(r"episode \w+-ep1-collab_l3-A-s2: world plaza", l) for l in lines), "\n".join(lines[:30])

    recording = Path(result["recording"])
    verify = subprocess.run([str(Path(sys.executable).parent / "rerun"), "rrd", "verify", str(recording)],
                            capture_output=True, text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr
    temporal = entity_rows(recording, temporal_only=True)
    missing = [e for e in ENTITIES if temporal.get(e, 0) == 0]
    assert not missing, f"entities without data: {missing}; present: {sorted(temporal)}"
    assert entity_rows(recording).get("world/map", 0) > 0, "the map image is logged (statically)"


def test_killing_the_viewer_does_not_stop_the_system(tmp_path):
    rerun_port = free_tcp_port()
    proc = _demo(tmp_path, "--viewer", "save", "--viewer-arg", str(tmp_path / "demo.rrd"), "--rerun-port", str(rerun_port))
    lines, pump = _collect(proc)
    try:
        deadline = time.monotonic() + 120
        while not any("episode" in l and "world plaza" in l for l in lines):
            assert time.monotonic() < deadline and proc.poll() is None, "\n".join(lines[-40:])
            time.sleep(0.2)
        server = subprocess.run(["pgrep", "-f", f"serve-grpc.*{rerun_port}"], capture_output=True, text=True)
        pids = [int(p) for p in server.stdout.split()]
        assert pids, "the demo hosts a Rerun server"
        for pid in pids:
            os.kill(pid, signal.SIGKILL)
        assert proc.wait(timeout=170) == 0, "\n".join(lines[-60:])
    finally:
        _finish(proc, pump)
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["found"], "the search went on without the viewer"
