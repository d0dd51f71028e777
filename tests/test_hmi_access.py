"""Who may use the HMI page: its token, the websocket's origin, the frame size and the number of tabs.

The real aiohttp server, in-process as the adapter of the HMI core's loop on the test router
(`tests.test_hmi.serving`), asked with real HTTP requests and websockets by an aiohttp client.
"""

from __future__ import annotations

import asyncio
import json
import logging

import aiohttp
import pytest
from aiohttp import ClientSession, CookieJar, WSMsgType

from common.contract.config import ConfigError, load_config
from services.hmi.access import Access, same_origin
from tests.test_hmi import plaza, serving  # noqa: F401  (plaza: the fixture)

TOKEN = "test-token-0123456789abcdef"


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
