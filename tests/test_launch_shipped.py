"""The shipped deploy/local.toml really starts every service and stops clean (on private ports)."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time

from common.transport.net import free_tcp_port
from tests.test_launch import REPO, _alive, _Lines


def test_local_launch_file_runs_every_service_and_stops_clean(tmp_path):
    port, hmi_port = free_tcp_port(), free_tcp_port()
    text = (REPO / "deploy" / "local.toml").read_text().replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{port}")
    launch_file = tmp_path / "local.toml"
    launch_file.write_text(text)
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "launch", str(launch_file), "--set", f"hmi.port={hmi_port}",
                             "--set", "sim.world=plaza"], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = _Lines(proc)
    try:
        endpoint = f'bus.connect=["tcp/127.0.0.1:{port}"]'
        deadline = time.monotonic() + 90
        services: set[str] = set()
        while time.monotonic() < deadline and services != {"sim", "tracker", "explorer", "planner", "hmi"}:
            status = subprocess.run([sys.executable, "-m", "app.cli", "status", "--json", "--set", endpoint],
                                    capture_output=True, text=True, timeout=60)
            services = {entry["service"] for entry in json.loads(status.stdout or "[]")}
        assert services == {"sim", "tracker", "explorer", "planner", "hmi"}, "\n".join(out.lines[-40:])
        pids = [int(m.group(1)) for l in out.lines if (m := re.search(r"started \w+ \(pid (\d+)\)", l))]
        assert len(pids) == 5
        assert not any("Traceback" in l for l in out.lines), "\n".join(out.lines)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=15)
        assert time.monotonic() - t0 < 3.0 and proc.returncode == 0
        time.sleep(0.2)
        assert not [p for p in pids if _alive(p)], "no service process is left"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()


def test_launch_hosts_one_rerun_server_and_every_service_logs_into_one_recording(tmp_path):
    from tests.test_viz import entity_rows

    port, hmi_port = free_tcp_port(), free_tcp_port()
    text = (REPO / "deploy" / "local.toml").read_text().replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{port}")
    launch_file = tmp_path / "local.toml"
    launch_file.write_text(text)
    recording = tmp_path / "run.rrd"
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "launch", str(launch_file), "--viewer", "save",
                             "--viewer-arg", str(recording), "--duration", "25", "--set", f"hmi.port={hmi_port}",
                             "--set", "sim.world=plaza"], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    out = _Lines(proc)
    try:
        assert proc.wait(timeout=120) == 0, "\n".join(out.lines[-40:])
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
    assert any(f"recording: {recording}" in line for line in out.lines), "\n".join(out.lines[-20:])
    rows = entity_rows(recording, temporal_only=True)
    # One entity per publishing service: the simulator, tracker, explorer and planner all logged.
    for entity in ("world/robot/laser", "world/tracks", "world/belief/explored", "world/planner/tree"):
        assert rows.get(entity, 0) > 0, f"{entity} missing; present: {sorted(rows)}"
