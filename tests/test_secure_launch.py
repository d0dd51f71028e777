"""`SRS_SECURE_DIR=DIR srs launch deploy/secure.toml`: the whole system, secured, as real processes.

One launch for the module (on a free port instead of 7447): every service a client of the TLS
router with its own identity. Then, from outside: `srs status` with the observer's config sees every
service and the robot moves; an anonymous client, a peer without credentials, the observer and the
operator can neither read what they should not nor put what they should not; the planner can. The
page is served over HTTPS with the folder's page certificate: a Python client trusting ca.pem and real
Chromium (trusting that certificate only) load it and its websocket over WSS; plain HTTP gets no page.
"""

from __future__ import annotations

import asyncio
import base64
import hashlib
import http.client
import json
import os
import signal
import ssl
import subprocess
import sys
import time
from contextlib import ExitStack, closing

import aiohttp
import pytest
from cryptography import x509
from cryptography.hazmat.primitives import serialization

from common.contract import codec
from common.contract.keys import KEY_TABLE, Keys
from common.contract.messages import ControlReply, ControlRequest, Pose2D
from common.transport.net import free_tcp_port
from tests.secure_helpers import REPO, Witness, secure_folder, session, shipped_with_ports, try_put
from tests.test_launch import _Lines

KEYS = Keys()
SERVICES = {"sim", "tracker", "explorer", "planner", "hmi"}


@pytest.fixture
def stack():
    """Sessions a test opens are closed when it ends: an open session's threads keep pytest from exiting."""
    with ExitStack() as sessions:
        yield sessions


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("secure")
    monkeypatch = pytest.MonkeyPatch()
    port = free_tcp_port()
    launch = shipped_with_ports(tmp, "secure.toml", {7447: port})
    folder = secure_folder(tmp, launch, monkeypatch)
    endpoint = f"tls/127.0.0.1:{port}"
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "launch", str(launch), "--viewer", "none",
                             "--set", f"hmi.port={free_tcp_port()}", "--set", "sim.world=plaza",
                             "--set", "explorer.persist=false"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = _Lines(proc)
    observer = None
    try:
        deadline = time.monotonic() + 120
        out.wait_for(lambda lines: any("router listening" in line for line in lines), timeout=60)
        observer = session(folder / "observer.json5", endpoint)
        assert observer is not None, "\n".join(out.lines[-40:])
        alive: set[str] = set()
        while time.monotonic() < deadline and alive != SERVICES:
            replies = observer.liveliness().get(KEYS.alive_all, timeout=1.0)
            alive = {str(r.ok.key_expr).split("/")[2] for r in replies if r.ok is not None}
            time.sleep(0.5)
        assert alive == SERVICES, "\n".join(out.lines[-40:])
        yield {"folder": folder, "endpoint": endpoint, "observer": observer, "out": out}
    finally:
        if observer is not None:
            observer.close()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stdout.close()
        monkeypatch.undo()
    assert proc.returncode == 0 and not any("Traceback" in line for line in out.lines), "\n".join(out.lines[-60:])


def test_srs_status_with_the_observer_profile_sees_every_service(system):
    done = subprocess.run([sys.executable, "-m", "app.cli", "status", "--json",
                           "--set", f"bus.zenoh_config={system['folder'] / 'observer.json5'}",
                           "--set", f'bus.connect=["{system["endpoint"]}"]'],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    rows = json.loads(done.stdout)
    assert {entry["service"] for entry in rows} == SERVICES
    assert {entry["service"]: entry["state"] for entry in rows} == dict.fromkeys(SERVICES, "running"), \
        "every service's heartbeat passes the access control"


def test_the_robot_moves_and_the_observer_reads_it(system):
    observer = system["observer"]
    poses = Witness(observer, KEYS.robot_pose)
    assert poses.wait_for(lambda w: _travelled(w) > 0.3, timeout=60), f"the robot did not move: {_travelled(poses):.2f} m"
    # A late joiner gets the latched values: the map (queryable) and the explorer's belief.
    assert [r.ok is not None for r in observer.get(KEYS.map, timeout=5.0)][:1] == [True]
    assert any(r.ok is not None for r in observer.get(KEYS.explorer_map, timeout=5.0))


def _travelled(witness: Witness) -> float:
    poses = [codec.decode(p, Pose2D) for p in witness.payloads()]
    return max((abs(p.x - poses[0].x) + abs(p.y - poses[0].y) for p in poses), default=0.0)


@pytest.mark.parametrize("who", ["anonymous client", "peer without credentials", "plain tcp"])
def test_nobody_without_credentials_reads_or_drives(system, who, tmp_path, stack):
    folder, endpoint = system["folder"], system["endpoint"]
    hmi = stack.enter_context(closing(session(folder / "hmi.json5", endpoint)))
    witness = Witness(hmi, KEYS.robot_cmd_vel)
    ca_only = tmp_path / "ca-only.json5"  # it trusts our CA, so only its own missing identity stops it
    ca_only.write_text(json.dumps({"transport": {"link": {"tls": {"root_ca_certificate": str(folder / "ca.pem")}}}}))
    profile, mode = {"anonymous client": (ca_only, "client"), "peer without credentials": (ca_only, "peer"),
                     "plain tcp": (None, "peer")}[who]
    intruder = session(profile, endpoint if who != "plain tcp" else endpoint.replace("tls/", "tcp/"), mode)
    if intruder is None:
        assert mode == "client" or who == "plain tcp"  # a client fails to open; a peer opens and keeps trying
        return
    try:
        reads = Witness(intruder, "srs/**")
        try_put(intruder, KEYS.robot_cmd_vel, b"intruder drives", times=10)
        assert not [p for p in reads.payloads() if p != b"intruder drives"], "it read the robot's data"
        assert witness.payloads(), "the planner's commands reach the witness"
        assert b"intruder drives" not in witness.payloads()
    finally:
        intruder.close()


def test_the_observer_reads_everything_and_puts_nothing(system, stack):
    folder, endpoint, observer = system["folder"], system["endpoint"], system["observer"]
    witness = Witness(stack.enter_context(closing(session(folder / "hmi.json5", endpoint))), "srs/**")  # reads every key
    pub_keys = [getattr(KEYS, info.attr) for info in KEY_TABLE if info.kind == "pub" and "*" not in info.pattern]
    for key in pub_keys:
        try_put(observer, key, b"observer was here", times=3, period=0.05)
    assert witness.payloads(KEYS.robot_cmd_vel) and witness.payloads(KEYS.sim_clock), "genuine traffic arrives"
    assert b"observer was here" not in witness.payloads()
    # Nor may it drive the simulator: its control query goes unanswered; the HMI's is answered.
    assert not [r for r in observer.get(KEYS.sim_control, payload=codec.encode(ControlRequest(op="pause")), timeout=1.0)
                if r.ok is not None]
    hmi = session(folder / "hmi.json5", endpoint)
    try:
        replies = [r for r in hmi.get(KEYS.sim_control, payload=codec.encode(ControlRequest(op="status")), timeout=5.0)
                   if r.ok is not None]
        assert replies and codec.decode(replies[0].ok.payload.to_bytes(), ControlReply).ok
    finally:
        hmi.close()


def test_an_operator_cannot_drive_the_robot_and_the_planner_can(system, stack):
    folder, endpoint = system["folder"], system["endpoint"]
    witness = Witness(stack.enter_context(closing(session(folder / "hmi.json5", endpoint))), "srs/**")
    operator = session(folder / "operator.json5", endpoint)
    planner = session(folder / "planner.json5", endpoint)
    observer_as_peer = session(folder / "observer.json5", endpoint, mode="peer")  # the router sees a peer's puts too
    try:
        try_put(operator, KEYS.robot_cmd_vel, b"operator drives")
        try_put(operator, KEYS.human_cmd_vel, b"operator walks")
        try_put(observer_as_peer, KEYS.robot_cmd_vel, b"peer drives")
        try_put(operator, KEYS.tracker_partner, b"operator names the partner")
        try_put(planner, KEYS.robot_cmd_vel, b"planner drives")
        seen = set(witness.payloads())
        assert {b"operator names the partner", b"planner drives"} <= seen
        assert not {b"operator drives", b"operator walks", b"peer drives"} & seen
    finally:
        for s in (operator, planner, observer_as_peer):
            s.close()


def test_a_frozen_service_is_restarted_under_access_control(system):
    """The launcher hears the heartbeats on its TLS router's own session: a SIGSTOPped tracker is restarted (last:
    the tracker has a new process from here on)."""
    out = system["out"]
    started = [line for line in out.lines if "started tracker (pid" in line]
    pid = int(started[-1].split("(pid ")[1].split(")")[0])
    os.kill(pid, signal.SIGSTOP)
    try:
        out.wait_for(lambda lines: any(f"tracker (pid {pid}) stalled" in line for line in lines), timeout=25)
        out.wait_for(lambda lines: any("started tracker (pid" in line and "restart #1" in line for line in lines), timeout=10)
    finally:
        try:
            os.kill(pid, signal.SIGCONT)
        except ProcessLookupError:
            pass



def _page_urls(out) -> dict[str, str]:
    """The person's and the operator's addresses, as the launcher printed them."""
    labels = {"person": "HMI serving on ", "operator": "HMI operator page on "}
    lines = out.wait_for(lambda ls: any(labels["operator"] in line for line in ls), timeout=30)
    return {role: next(line.split(label, 1)[1].strip() for line in lines if label in line) for role, label in labels.items()}


def _spki_hash(cert_path) -> str:
    """What Chromium's --ignore-certificate-errors-spki-list takes: base64(sha256(the certificate's public key info))."""
    cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
    der = cert.public_key().public_bytes(serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo)
    return base64.b64encode(hashlib.sha256(der).digest()).decode()


def test_the_page_is_served_over_https_and_wss_only_with_the_folders_certificate(system):
    folder, urls = system["folder"], _page_urls(system["out"])
    assert urls["person"].startswith("https://127.0.0.1:") and urls["operator"].startswith("https://127.0.0.1:")
    base, token = urls["person"].split("?token=")
    trusting = ssl.create_default_context(cafile=str(folder / "ca.pem"))

    async def visit():
        async with aiohttp.ClientSession(cookie_jar=aiohttp.CookieJar(unsafe=True)) as client:
            async with client.get(urls["person"], ssl=trusting) as response:
                assert response.status == 200 and "<html" in (await response.text()).lower()
            async with client.ws_connect(base.replace("https://", "wss://") + "ws", ssl=trusting) as ws:  # by the cookie
                assert json.loads((await ws.receive()).data)["type"] == "map"
        async with aiohttp.ClientSession() as client:  # the system's trust store does not know the private CA
            with pytest.raises(aiohttp.ClientConnectorCertificateError):
                await client.get(urls["person"])

    asyncio.run(asyncio.wait_for(visit(), 30.0))
    host, port = base.split("/")[2].split(":")
    plain = http.client.HTTPConnection(host, int(port), timeout=5)
    with pytest.raises((http.client.HTTPException, OSError)):  # the TLS port answers no plain HTTP request
        plain.request("GET", f"/?token={token}")
        plain.getresponse()
    plain.close()

    chromium = "/usr/bin/chromium"
    if not os.path.exists(chromium):
        pytest.skip(f"{chromium} is absent: the browser half is skipped (apt-get install chromium; .ci/run does it)")
    from playwright.sync_api import sync_playwright

    from tests.test_hmi_browser import CHROMIUM_ARGS

    with sync_playwright() as p:
        # Trust exactly the page's certificate, as a browser that imported ca.pem would; nothing else is waived.
        browser = p.chromium.launch(executable_path=chromium, headless=True, args=[
            *CHROMIUM_ARGS, f"--ignore-certificate-errors-spki-list={_spki_hash(folder / 'page-local.pem')}"])
        try:
            page = browser.new_page()
            sockets: list[str] = []
            page.on("websocket", lambda ws: sockets.append(ws.url))
            assert page.goto(urls["operator"]).status == 200
            page.wait_for_function("document.getElementById('map').dataset.loaded === '1' && window.srs.frames > 1",
                                   timeout=15000)
            assert page.evaluate("location.protocol") == "https:" and page.inner_text("#role") == "operator"
            assert sockets and all(u.startswith("wss://") for u in sockets), sockets
        finally:
            browser.close()
