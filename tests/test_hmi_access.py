"""Who may use the HMI page: its token, the websocket's origin, the frame size and the number of tabs.

The real aiohttp server, in-process as the adapter of the HMI core's loop on the test router
(`tests.test_hmi.serving`), asked with real HTTP requests and websockets by an aiohttp client; and
`srs hmi` as a process under a launch id, killed with SIGKILL and started again: same address.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import signal
import stat
import subprocess

import aiohttp
import pytest
from aiohttp import ClientSession, CookieJar, WSMsgType

from common.contract.config import ConfigError, load_config
from common.contract.messages import EStop
from services.hmi.access import Access, allowed, kept_token, same_origin, token_path
from tests.conftest import REPO, SRS, bus_overrides, free_port
from tests.test_hmi import plaza, serving  # noqa: F401  (plaza: the fixture)
from tests.test_hmi_browser import _wait_serving

TOKEN = "test-token-0123456789abcdef"
OPERATOR = "test-operator-0123456789abcdef"


def run(coroutine):
    return asyncio.run(asyncio.wait_for(coroutine, 20.0))


def test_the_token_is_the_configured_one_or_a_random_one_and_origins_name_the_page():
    assert Access(TOKEN, 8080).token == TOKEN and Access(TOKEN, 8080).url("http://h:1/") == f"http://h:1/?token={TOKEN}"
    made = {Access("", 8080).token for _ in range(3)}
    assert len(made) == 3 and all(len(t) >= 32 for t in made)
    access = Access(TOKEN, 8080)
    assert access.allows(None, TOKEN) and access.allows(TOKEN, None)
    assert not access.allows(None, None) and not access.allows("x" * 27, "") and not access.allows("é" * 5, None)
    assert same_origin(None, "127.0.0.1:8080") and same_origin("http://127.0.0.1:8080", "127.0.0.1:8080")
    for other in ("http://127.0.0.1:9999", "http://evil.example", "null", "file://", "https://127.0.0.1:8080.evil"):
        assert not same_origin(other, "127.0.0.1:8080"), other
    for bad in ("short", "has space in it, sixteen+", "ü" * 20):
        with pytest.raises(ConfigError, match="hmi.token"):
            load_config(None, [f"hmi.token={bad}"], sections=["hmi"])


def test_without_the_token_nothing_is_served_and_with_it_once_a_cookie_keeps_it(plaza, bus_config, caplog):  # noqa: F811
    async def visit(server):
        base = server.url
        async with ClientSession() as stranger:
            for path in ("", "ws", "api/view", "api/stats", "static/app.js", "?token=wrong-token-0123456789"):
                async with stranger.get(base + path) as response:
                    assert response.status == 401, path
                    assert "access token" in await response.text()
            async with stranger.get(base + "favicon.ico") as response:
                assert response.status == 204
        async with ClientSession(cookie_jar=CookieJar(unsafe=True)) as person:  # unsafe: cookies of an IP address
            async with person.get(server.page_url, allow_redirects=False) as response:
                assert response.status == 303 and response.headers["Location"] == "/"
                cookie = response.cookies[server.access.cookie]
                assert cookie.value == TOKEN and cookie["httponly"] and cookie["samesite"] == "Strict"
            async with person.get(server.page_url) as response:  # the redirect, then the page by its cookie
                assert response.status == 200 and str(response.url) == base and "<html" in (await response.text()).lower()
            async with person.ws_connect(base + "ws") as ws:
                assert json.loads((await ws.receive()).data)["type"] == "map"
            async with person.get(base + "api/stats") as response:
                return await response.json()

    caplog.set_level(logging.WARNING, "srs.hmi")
    with serving(plaza, bus_config, token=TOKEN) as (server, _):
        assert server.page_url == f"{server.url}?token={TOKEN}"
        stats = run(visit(server))
    assert stats["refused_token"] == 6
    lines = [r.getMessage() for r in caplog.records if "refused GET" in r.getMessage()]
    assert lines == ["refused GET / from 127.0.0.1: no token (the page's address is printed at start) (1 refused so far)"]


def test_a_websocket_from_another_origin_is_refused_and_the_pages_own_is_served(plaza, bus_config, caplog):  # noqa: F811
    async def visit(server):
        host = server.url.split("/")[2]
        async with ClientSession() as client:
            for origin in ("http://evil.example", f"http://127.0.0.1:{int(host.split(':')[1]) + 1}"):
                with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
                    await client.ws_connect(server.url + "ws", params={"token": TOKEN}, headers={"Origin": origin})
                assert refused.value.status == 403
            async with client.ws_connect(server.url + "ws", params={"token": TOKEN}, headers={"Origin": f"http://{host}"}) as ws:
                assert json.loads((await ws.receive()).data)["type"] == "map"
            async with client.get(server.url + "api/stats", params={"token": TOKEN}) as response:
                return await response.json()

    caplog.set_level(logging.WARNING, "srs.hmi")
    with serving(plaza, bus_config, token=TOKEN) as (server, _):
        stats = run(visit(server))
    assert stats["refused_origin"] == 2 and stats["refused_token"] == 0
    assert any("refused a websocket from 127.0.0.1 opened by a page of http://evil.example" in r.getMessage()
               for r in caplog.records)


def test_a_frame_over_the_limit_closes_its_socket_and_the_page_goes_on(plaza, bus_config, caplog):  # noqa: F811
    async def visit(server):
        async with ClientSession() as client:
            async with client.ws_connect(server.url + "ws", params={"token": TOKEN}) as ws:
                await ws.send_str(json.dumps({"type": "cancel", "id": "x" * 5000}))
                while (await ws.receive()).type not in (WSMsgType.CLOSE, WSMsgType.CLOSED):
                    pass
                assert ws.close_code == 1009
            async with client.ws_connect(server.url + "ws", params={"token": TOKEN}) as ws:
                await ws.send_str(json.dumps({"type": "cancel", "id": "x" * 100}))
                replies = []
                while not any(r.get("type") == "result" for r in replies):
                    replies.append(json.loads((await ws.receive()).data))
                assert next(r for r in replies if r.get("type") == "result")["request"] == "cancel"
            async with client.get(server.url + "api/stats", params={"token": TOKEN}) as response:
                return await response.json()

    caplog.set_level(logging.WARNING, "srs.hmi")
    with serving(plaza, bus_config, token=TOKEN, max_frame_bytes=4096) as (server, _):
        stats = run(visit(server))
    assert stats["refused_frames"] == 1
    assert any("sent a frame over [hmi] max_frame_bytes = 4096 B" in r.getMessage() for r in caplog.records)


def test_one_tab_over_the_limit_is_refused_until_one_closes(plaza, bus_config, caplog):  # noqa: F811
    async def visit(server):
        async with ClientSession() as client:
            connect = lambda: client.ws_connect(server.url + "ws", params={"token": TOKEN})  # noqa: E731
            first, second = await connect(), await connect()
            with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
                await connect()
            assert refused.value.status == 503
            await first.close()
            for _ in range(100):  # the server sees the close a moment later
                async with client.get(server.url + "api/stats", params={"token": TOKEN}) as response:
                    if (await response.json())["tabs"] == 1:
                        break
                await asyncio.sleep(0.05)
            third = await connect()
            assert json.loads((await third.receive()).data)["type"] == "map"
            await second.close()
            await third.close()
            async with client.get(server.url + "api/stats", params={"token": TOKEN}) as response:
                return await response.json()

    caplog.set_level(logging.WARNING, "srs.hmi")
    with serving(plaza, bus_config, token=TOKEN, max_clients=2) as (server, _):
        stats = run(visit(server))
    assert stats["refused_clients"] == 1
    assert any("2 tabs are open, [hmi] max_clients = 2" in r.getMessage() for r in caplog.records)


def test_the_roles_tokens_differ_and_only_the_operator_releases_the_estop_or_controls_the_simulator():
    access = Access(TOKEN, 8080, OPERATOR)
    assert access.role(TOKEN) == "person" and access.role(None, OPERATOR) == "operator" and access.role("x" * 30) is None
    assert access.url("http://h:1/", "operator") == f"http://h:1/?token={OPERATOR}"
    assert Access(TOKEN, 8080).tokens["operator"] not in ("", TOKEN)
    with pytest.raises(ValueError, match="must differ"):
        Access(TOKEN, 8080, TOKEN)
    assert allowed("person", "estop", {"latched": True}) and not allowed("person", "estop", {"latched": False})
    assert not allowed("person", "estop", {"latched": "no"})
    for op in ("reset", "pause", "resume"):
        assert not allowed("person", "control", {"op": op}) and allowed("operator", "control", {"op": op})
    assert allowed("person", "control", {"op": "status"}) and allowed("person", "cmd", {}) and allowed("operator", "estop", {})


def test_a_persons_socket_latches_but_cannot_release_the_estop_and_an_operators_can(plaza, bus_config, caplog):  # noqa: F811
    async def ask(ws, request: dict | None, answer: str) -> dict:
        if request is not None:
            await ws.send_str(json.dumps(request))
        while True:
            reply = json.loads((await ws.receive()).data)
            if reply["type"] == answer:
                return reply

    async def visit(server):
        async with ClientSession() as client:
            async with client.ws_connect(server.url + "ws", params={"token": TOKEN}) as person:
                config = await ask(person, None, "config")
                assert config["role"] == "person"
                latched = await ask(person, {"type": "estop", "latched": True}, "result")
                released = await ask(person, {"type": "estop", "latched": False}, "result")
                paused = await ask(person, {"type": "control", "op": "pause"}, "control")
                status = await ask(person, {"type": "control", "op": "status"}, "control")
            async with client.ws_connect(server.url + "ws", params={"token": OPERATOR}) as operator:
                by_operator = await ask(operator, {"type": "estop", "latched": False}, "result")
                operator_pause = await ask(operator, {"type": "control", "op": "pause"}, "control")
            async with client.get(server.url + "api/stats", params={"token": OPERATOR}) as response:
                stats = await response.json()
        return latched, released, paused, status, by_operator, operator_pause, stats

    caplog.set_level(logging.WARNING, "srs.hmi")
    with serving(plaza, bus_config, token=TOKEN, operator_token=OPERATOR) as (server, published):
        assert server.operator_url == f"{server.url}?token={OPERATOR}"
        latched, released, paused, status, by_operator, operator_pause, stats = run(visit(server))
        estops = [m.latched for k, m in published if isinstance(m, EStop)]
    assert latched["ok"] and not released["ok"] and "releasing the e-stop needs the operator's page" in released["error"]
    assert not paused["ok"] and "need the operator's page" in paused["message"]
    assert "did not answer" in status["message"] and "did not answer" in operator_pause["message"]  # asked: no simulator here
    assert by_operator["ok"] and estops == [True, False]
    assert stats["refused_role"] == 2
    assert any("refused a estop request from the person's page" in r.getMessage() for r in caplog.records)


def test_a_launch_keeps_its_random_token_in_a_file_only_its_user_reads(tmp_path, monkeypatch):
    monkeypatch.setenv("SRS_STATE_DIR", str(tmp_path / "state"))
    path = token_path("", "h1", "launch1")
    assert path == tmp_path / "state" / "hmi" / "h1-launch1.token"
    token = kept_token(path)
    assert kept_token(path) == token and stat.S_IMODE(path.stat().st_mode) == 0o600
    path.write_text("not a token\n")
    assert kept_token(path) not in (token, "not a token") and sorted(p.name for p in path.parent.iterdir()) == [path.name]
    assert token_path(str(tmp_path / "own"), "h2", "l") == tmp_path / "own" / "h2-l.token"
    assert token_path("", "h1", "launch1", "operator") == tmp_path / "state" / "hmi" / "h1-launch1.operator.token"


def test_an_hmi_killed_under_a_launcher_comes_back_at_the_same_address(tmp_path, router_endpoint):
    env = dict(os.environ, PYTHONUNBUFFERED="1", SRS_LAUNCH_ID="launch1", SRS_STATE_DIR=str(tmp_path / "state"))
    port = free_port()
    path = tmp_path / "state" / "hmi" / "h1-launch1.token"
    operator_path = tmp_path / "state" / "hmi" / "h1-launch1.operator.token"

    def start(n: int) -> subprocess.Popen:
        with open(tmp_path / f"hmi{n}.log", "w") as out:
            return subprocess.Popen([*SRS, "hmi", "--map", "plaza", "--port", str(port), *bus_overrides(router_endpoint)],
                                    cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT)

    async def reconnects(url: str, restart) -> None:
        async with ClientSession(cookie_jar=CookieJar(unsafe=True)) as tab:
            async with tab.get(url) as response:
                assert response.status == 200
            async with tab.ws_connect(url.split("?")[0] + "ws") as ws:
                await ws.receive()
            await asyncio.get_running_loop().run_in_executor(None, restart)
            async with tab.ws_connect(url.split("?")[0] + "ws") as ws:  # the cookie of before
                assert json.loads((await ws.receive()).data)["type"] == "map"

    procs = [start(0)]
    try:
        url = _wait_serving(procs[0], tmp_path / "hmi0.log", timeout=60.0)
        operator_url = _wait_serving(procs[0], tmp_path / "hmi0.log", role="operator")
        assert path.read_text().strip() in url and operator_path.read_text().strip() in operator_url

        def restart():
            procs[0].send_signal(signal.SIGKILL)
            procs[0].wait(10)
            procs.append(start(1))
            assert _wait_serving(procs[1], tmp_path / "hmi1.log", timeout=60.0) == url
            assert _wait_serving(procs[1], tmp_path / "hmi1.log", role="operator") == operator_url

        asyncio.run(asyncio.wait_for(reconnects(url, restart), 90.0))
        procs[1].send_signal(signal.SIGTERM)
        assert procs[1].wait(20) == 0, (tmp_path / "hmi1.log").read_text()
        assert not path.exists() and not operator_path.exists(), "a clean stop removes the launch's tokens"
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
            proc.wait(10)


def test_tls_needs_a_certificate_that_loads_and_loopback_is_told_apart(tmp_path):
    from services.hmi.server import _loopback, tls_context

    assert tls_context("", "") is None
    with pytest.raises(OSError):
        tls_context(str(tmp_path / "absent.pem"), "")
    (tmp_path / "bad.pem").write_text("not a certificate\n")
    with pytest.raises(OSError):  # ssl.SSLError is an OSError: the page says it cannot serve, and why
        tls_context(str(tmp_path / "bad.pem"), str(tmp_path / "bad.pem"))
    assert all(_loopback(h) for h in ("127.0.0.1", "127.1.2.3", "::1", "localhost"))
    assert not any(_loopback(h) for h in ("0.0.0.0", "192.168.1.2", "robot.lan", "::"))
