"""`srs launch`: starts services as processes, restarts a killed one, stops clean with no orphans."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from deploy.launch import LaunchError, read_launch_file
from tests.conftest import free_port

REPO = Path(__file__).resolve().parents[1]

# A service that announces itself (with its pid and the router it was told to use) and a child of
# its own, so the test can check that grandchildren are stopped too.
SERVICE = (
    "import os, subprocess, sys, time; "
    "child = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(600)']); "
    "print('up', os.getpid(), child.pid, os.environ.get('SRS_BUS_CONNECT'), flush=True); "
    "time.sleep(600)"
)


def _launch_file(tmp_path: Path, port: int) -> Path:
    path = tmp_path / "toy.toml"
    path.write_text(f"""
[launch]
name = "toy"
[hosts.here]
listen = ["tcp/127.0.0.1:{port}"]
[[services]]
name = "alpha"
exec = ["{sys.executable}", "-c", "{SERVICE}"]
[[services]]
name = "beta"
exec = ["{sys.executable}", "-c", "{SERVICE}"]
""")
    return path


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie still answers kill(0); count it as gone.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


class _Lines:
    """Collects a process's output lines in a thread, so the test can wait for patterns."""

    def __init__(self, proc: subprocess.Popen):
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._pump, args=(proc,), daemon=True)
        self._thread.start()

    def _pump(self, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, predicate, timeout: float) -> list[str]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate(list(self.lines)):
                return list(self.lines)
            time.sleep(0.05)
        raise AssertionError("timed out; output so far:\n" + "\n".join(self.lines))


def test_launch_restarts_a_killed_service_and_stops_clean(tmp_path):
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "launch", str(_launch_file(tmp_path, port))],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
    out = _Lines(proc)
    try:
        ups = lambda ls: [l for l in ls if l.split("] ", 1)[-1].startswith("up ")]
        lines = out.wait_for(lambda ls: len(ups(ls)) >= 2, timeout=30)
        first = {l.split("]")[0].strip("["): l.split("] ", 1)[1].split() for l in ups(lines)}
        assert set(first) == {"alpha", "beta"}, "each service runs as its own process with a prefixed log"
        assert first["alpha"][3] == f"tcp/127.0.0.1:{port}", "services are pointed at their host's router"
        alpha_pid = int(first["alpha"][1])
        os.kill(alpha_pid, signal.SIGKILL)
        lines = out.wait_for(lambda ls: len(ups(ls)) >= 3, timeout=15)
        restarted = [l for l in ups(lines) if l.startswith("[alpha]")][-1].split("] ", 1)[1].split()
        assert int(restarted[1]) != alpha_pid
        assert not _alive(int(first["alpha"][2])), "what the killed service left running is cleaned up"
        pids = [int(v[i]) for v in [first["beta"], restarted] for i in (1, 2)]
        assert all(_alive(p) for p in pids)

        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=10)
        assert time.monotonic() - t0 < 3.0, "Ctrl-C stops everything within 3 s"
        assert proc.returncode == 0
        time.sleep(0.2)
        assert not [p for p in pids if _alive(p)], "no process is left behind, grandchildren included"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()


def test_launch_file_errors_name_the_entry(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[hosts.a]\nlisten = ["tcp/127.0.0.1:1"]\n[[services]]\nname = "x"\nhost = "b"\ncommand = ["sim"]\n')
    with pytest.raises(LaunchError, match=r"services\[0\] \(x\): host 'b' is not one of a"):
        read_launch_file(bad)
    bad.write_text('[hosts.a]\nlisten = ["tcp/127.0.0.1:1"]\n[[services]]\nname = "x"\n')
    with pytest.raises(LaunchError, match=r"exactly one of command"):
        read_launch_file(bad)
    with pytest.raises(LaunchError, match="not found"):
        read_launch_file(tmp_path / "missing.toml")
    bad.write_text('[launch]\nstall_timeout = -1\n[hosts.a]\nlisten = ["tcp/127.0.0.1:1"]\n')
    with pytest.raises(LaunchError, match=r"launch.stall_timeout: -1 is not allowed; expected a number in \[0.0, 3600.0\]"):
        read_launch_file(bad)
    bad.write_text('[launch]\nstall_timeout = 2.5\n[hosts.a]\nlisten = ["tcp/127.0.0.1:1"]\n')
    assert read_launch_file(bad).stall_timeout == 2.5


def test_shipped_launch_files_parse_and_split_by_host(monkeypatch, tmp_path):
    from tests.secure_helpers import secure_folder

    local = read_launch_file(REPO / "deploy" / "local.toml")
    assert {s.name for s in local.services} >= {"sim", "tracker", "explorer", "planner", "hmi"}
    monkeypatch.setenv("SRS_ROBOT_HOST", "10.1.2.3")
    folder = secure_folder(tmp_path, REPO / "deploy" / "two-hosts.toml", monkeypatch)  # its routers' configs
    two = read_launch_file(REPO / "deploy" / "two-hosts.toml")
    assert {s.name for s in two.services_on("robot")} == {"sim", "tracker", "explorer", "planner"}
    assert {s.name for s in two.services_on("operator")} == {"hmi"}
    assert two.hosts["operator"].connect == ["tls/10.1.2.3:7447"]
    assert two.hosts["robot"].zenoh_config == str(folder / "router-robot.json5")
