"""Two hosts, the link between them cut for 30 s: the robot searches on, the page says so, both agree after.

The robot host (simulator, tracker, explorer, planner, and its router) runs in a network namespace
of its own, joined to the operator host (this namespace: the HMI and its router) by a veth pair with
addresses of the benchmarking range 198.18.0.0/15 (RFC 2544); the cut is the operator's end of the
pair set down, as a pulled cable. Where namespaces cannot be made (not root), both hosts run here
and their routers are joined through a TCP relay this test runs and cuts (its connections closed,
new ones refused). Either way each host is `srs launch FILE --host NAME`, as on two machines.

Checked: the robot's explored area grows during the cut (a probe on the robot's host,
`tests.link_probe`); real Chromium on the operator's page shows "robot link lost" within
`hmi.link_timeout` + 1 s of the cut; after the link comes back, the page hears the robot again and
within 2 s shows the robot where the robot's side has it and the robot's belief as far as it was at
reconnection.
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import threading
import time
import urllib.request
from pathlib import Path

import pytest

from common.transport.net import free_tcp_port
from tests.conftest import REPO, SRS
from tests.test_hmi_browser import CHROMIUM, CHROMIUM_ARGS
from tests.test_launch import _Lines

CUT_S = 30.0
LINK_TIMEOUT_S = 2.0
AGREE_S = 2.0
POSE_TOLERANCE_M = 0.3  # the page draws the robot within this of where the robot's side has it (10 Hz frames)

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} is absent: browser tests skipped "
                                "(apt-get install chromium; .ci/run does it)")


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


class Netns:
    """The robot's host: a network namespace and a veth pair to this one (a /30 of 198.18.0.0/15)."""

    def __init__(self):
        tag = f"{os.getpid() % 10000}{random.randrange(1000):03d}"
        self.ns, self.here, self.there = f"srs-robot-{tag}", f"srsop{tag}", f"srsrb{tag}"
        block = random.randrange(2 ** 15) * 4  # a random /30: tests running side by side do not collide
        base = (198 << 24) | (18 << 16) | block
        self.operator_ip, self.robot_ip = (".".join(str((a >> s) & 255) for s in (24, 16, 8, 0)) for a in (base + 1, base + 2))
        _ip("netns", "add", self.ns)
        try:
            _ip("link", "add", self.here, "type", "veth", "peer", "name", self.there)
            _ip("link", "set", self.there, "netns", self.ns)
            _ip("addr", "add", f"{self.operator_ip}/30", "dev", self.here)
            _ip("-n", self.ns, "addr", "add", f"{self.robot_ip}/30", "dev", self.there)
            for args in (["link", "set", self.here, "up"], ["-n", self.ns, "link", "set", self.there, "up"],
                         ["-n", self.ns, "link", "set", "lo", "up"]):
                _ip(*args)
        except BaseException:
            self.close()
            raise
        self.prefix = ["ip", "netns", "exec", self.ns]  # what runs on the robot's host
        self.robot_port, self.operator_port = free_tcp_port(), free_tcp_port()

    def hosts(self) -> tuple[dict, dict]:
        robot = {"listen": [f"tcp/{self.robot_ip}:{self.robot_port}"], "connect": [f"tcp/{self.operator_ip}:{self.operator_port}"]}
        return robot, {"listen": [f"tcp/{self.operator_ip}:{self.operator_port}"], "connect": []}

    def cut(self, down: bool) -> None:
        _ip("link", "set", self.here, "down" if down else "up")

    def close(self) -> None:
        subprocess.run(["ip", "link", "del", self.here], capture_output=True, timeout=10)  # removes both ends
        subprocess.run(["ip", "netns", "del", self.ns], capture_output=True, timeout=10)

    @staticmethod
    def permitted() -> bool:
        name = f"srs-probe-{os.getpid()}"
        try:
            if subprocess.run(["ip", "netns", "add", name], capture_output=True, timeout=10).returncode != 0:
                return False
        except OSError:  # no `ip` (iproute2) on this machine
            return False
        subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=10)
        return True


class Relay:
    """Both hosts on this machine's loopback, the operator's router joining the robot's through this relay."""

    def __init__(self):
        self.prefix: list[str] = []
        self.robot_port, self.operator_port = free_tcp_port(), free_tcp_port()
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.down = threading.Event()
        self.lock = threading.Lock()
        self.open: list[socket.socket] = []
        self.closing = False
        threading.Thread(target=self._accept, daemon=True).start()

    def hosts(self) -> tuple[dict, dict]:
        robot = {"listen": [f"tcp/127.0.0.1:{self.robot_port}"], "connect": []}
        return robot, {"listen": [f"tcp/127.0.0.1:{self.operator_port}"], "connect": [f"tcp/127.0.0.1:{self.port}"]}

    def _accept(self) -> None:
        while not self.closing:
            try:
                near, _ = self.server.accept()
            except OSError:
                return
            if self.down.is_set():
                near.close()
                continue
            try:
                far = socket.create_connection(("127.0.0.1", self.robot_port), timeout=2)
            except OSError:
                near.close()
                continue
            with self.lock:
                self.open += [near, far]
            for a, b in ((near, far), (far, near)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass
        for s in (src, dst):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def cut(self, down: bool) -> None:
        if down:
            self.down.set()
            with self.lock:
                for s in self.open:
                    try:
                        s.shutdown(socket.SHUT_RDWR)
                    except OSError:
                        pass
                    s.close()
                self.open.clear()
        else:
            self.down.clear()

    def close(self) -> None:
        self.closing = True
        self.server.close()
        self.cut(True)


def _launch_file(tmp: Path, link, hmi_port: int) -> Path:
    robot, operator = link.hosts()
    # Routers retry a lost link every 0.5 s at most (Zenoh's default backs off to 4 s).
    router = tmp / "router.json5"
    router.write_text(json.dumps({"connect": {"retry": {"period_init_ms": 250, "period_max_ms": 500,
                                                        "period_increase_factor": 2}}}))
    toml = ["[launch]", 'name = "link-cut"', ""]
    for name, host in (("robot", robot), ("operator", operator)):
        toml += [f"[hosts.{name}]", f"listen = {json.dumps(host['listen'])}", f"connect = {json.dumps(host['connect'])}",
                 f'zenoh_config = "{router}"', ""]
    # Clients of their host's router only: no direct peer link may carry the robot's messages past the cut.
    client = ["--set", "bus.mode=client"]
    services = {"sim": ["sim", "--map", "plaza", "--setup", "collab_l3", "--mode", "coverage", "--timeout", "3600"],
                "tracker": ["tracker", "--map", "plaza"], "explorer": ["explorer", "--map", "plaza", "--set", "explorer.persist=false"],
                "planner": ["planner", "--map", "plaza"]}
    for name, command in services.items():
        toml += ["[[services]]", f'name = "{name}"', 'host = "robot"', f"command = {json.dumps(command + client)}", ""]
    hmi = ["hmi", "--map", "plaza", "--set", f"hmi.port={hmi_port}", "--set", f"hmi.link_timeout={LINK_TIMEOUT_S}", *client]
    toml += ["[[services]]", 'name = "hmi"', 'host = "operator"', f"command = {json.dumps(hmi)}"]
    path = tmp / "link-cut.toml"
    path.write_text("\n".join(toml) + "\n")
    return path


def _launch(prefix: list[str], path: Path, host: str, env: dict) -> tuple[subprocess.Popen, _Lines]:
    proc = subprocess.Popen([*prefix, *SRS, "launch", str(path), "--host", host, "--viewer", "none"], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return proc, _Lines(proc)


class Probe:
    """The robot side's records (tests.link_probe, on the robot's host)."""

    def __init__(self, prefix: list[str], endpoint: str, path: Path, env: dict):
        self.path = path
        self.proc = subprocess.Popen([*prefix, SRS[0], "-m", "tests.link_probe", endpoint, str(path)], cwd=REPO, env=env)

    def records(self, key: str) -> list[dict]:
        if not self.path.exists():
            return []
        lines = self.path.read_text().splitlines()
        return [r for r in (json.loads(line) for line in lines if line.endswith("}")) if r["key"] == key]

    def at(self, key: str, t: float) -> dict | None:
        """The last record of key that arrived by wall time t."""
        return next((r for r in reversed(self.records(key)) if r["t"] <= t), None)


PAGE_STATE = """() => { const f = window.srs.frame || {}; return {robot: f.robot || null, robot_progress: f.robot_progress,
    lost: !document.getElementById('link').hidden, text: document.getElementById('link').textContent}; }"""


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    if proc.stdout is not None:
        proc.stdout.close()


def test_a_cut_link_leaves_the_robot_searching_the_page_says_so_and_both_agree_after(tmp_path):
    link = Netns() if Netns.permitted() and os.environ.get("SRS_LINK_CUT") != "relay" else Relay()
    env = dict(os.environ, PYTHONUNBUFFERED="1", SRS_STATE_DIR=str(tmp_path / "state"))
    path = _launch_file(tmp_path, link, free_tcp_port())
    procs: list[subprocess.Popen] = []
    outputs: dict[str, _Lines] = {}
    try:
        for host, prefix in (("robot", link.prefix), ("operator", [])):
            proc, outputs[host] = _launch(prefix, path, host, env)
            procs.append(proc)
        outputs["robot"].wait_for(lambda ls: any("router listening" in line for line in ls), timeout=30)
        probe = Probe(link.prefix, link.hosts()[0]["listen"][0], tmp_path / "probe.jsonl", env)
        procs.append(probe.proc)
        lines = outputs["operator"].wait_for(lambda ls: any("HMI serving on" in line for line in ls), timeout=60)
        url = next(line.split("HMI serving on", 1)[1].strip() for line in lines if "HMI serving on" in line)
        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
            page = browser.new_page()
            page.goto(url)
            state = lambda: page.evaluate(PAGE_STATE)  # noqa: E731

            def until(predicate, timeout: float, what: str):
                deadline = time.monotonic() + timeout
                while time.monotonic() < deadline:
                    value = predicate()
                    if value:
                        return value
                    time.sleep(0.1)
                raise AssertionError(f"{what} within {timeout} s; the page {state()}, the probe's last pose "
                                     f"{probe.at('pose', time.time())}; robot host:\n" + "\n".join(outputs["robot"].lines[-30:])
                                     + "\noperator host:\n" + "\n".join(outputs["operator"].lines[-30:]))

            until(lambda: state()["robot"] and state()["robot_progress"] and probe.records("belief"), 60,
                  "the page shows the robot and its belief")
            assert not state()["lost"]
            time.sleep(2.0)  # searching for a moment

            link.cut(True)
            cut_at = time.time()
            until(lambda: state()["lost"], LINK_TIMEOUT_S + 1.0, "the page shows the loss")
            assert "robot link lost" in state()["text"]
            lost_shown = time.time() - cut_at
            time.sleep(max(0.0, cut_at + CUT_S - time.time()))
            assert state()["lost"], "the page saw no robot during the whole cut"
            link.cut(False)
            back_at = time.time()

            until(lambda: not state()["lost"], 20.0, "the page hears the robot again")
            heard_at = time.time()

            def agrees():
                seen, now = state(), time.time()
                pose, belief, believed = probe.at("pose", now), probe.at("belief", now), probe.at("belief", heard_at)
                near = seen["robot"] and pose and abs(seen["robot"]["x"] - pose["x"]) + abs(seen["robot"]["y"] - pose["y"]) \
                    <= POSE_TOLERANCE_M
                return near and belief and seen["robot_progress"] >= believed["progress"] - 1e-9 and now

            agreed_at = until(agrees, 10.0, "the page agrees with the robot")
            browser.close()
        with urllib.request.urlopen(url.replace("/?token=", "/api/stats?token="), timeout=5) as response:
            assert json.load(response)["link_losses"] == 1, "one loss, counted by the page's server"

        grew = probe.at("belief", cut_at + CUT_S)["progress"] - probe.at("belief", cut_at)["progress"]
        print(json.dumps({"link": type(link).__name__, "loss_shown_after_s": round(lost_shown, 2),
                          "explored_during_cut": round(grew, 4), "heard_again_after_link_back_s": round(heard_at - back_at, 2),
                          "agreed_after_reconnection_s": round(agreed_at - heard_at, 2)}))
        assert grew > 0.01, "the robot stopped searching while the link was cut"
        assert agreed_at - heard_at <= AGREE_S
    finally:
        for proc in procs:
            _stop(proc)
        link.close()
    for host, proc in zip(("robot", "operator"), procs):
        assert proc.returncode == 0, "\n".join(outputs[host].lines[-40:])
