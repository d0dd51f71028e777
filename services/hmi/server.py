"""The HMI web server: the page, its assets and one websocket per tab, around `HmiCore`.

It never touches the bus itself: `services.hmi.node` hands it an inbox of decoded messages, a
``publish(outputs)`` function and a ``control(request) -> ControlReply | None`` function (the
simulator's control queryable). Everything that changes core state runs in the server's asyncio
loop, so the core is only ever touched by one thread.

    server = HmiServer(core, grid, search, clock, publish, control, cfg["hmi"])
    await server.start()            # http://host:port/ ; server.url
    server.inbox.put((key, msg))    # from the bus callbacks (any thread)
    await server.stop()             # sends a zero command first if a page drove: nobody is left driving

Websocket protocol (JSON objects with a "type"):

| page -> server | fields |
|---|---|
| cmd | vx, vy (map frame, m/s; clamped to max_speed) |
| place | kind, shape {kind: circle, x, y, r} or {kind: polygon, points}, ttl_s (optional) |
| cancel | id |
| estop | latched (bool) |
| control | op (reset, pause, resume, status), setup, origin, seed, mode, timeout |
| study | action (begin: participant, age, knowledge; start; answer: efficiency, changed_plans; state) |

The server sends "map" and "config" (rates, limits, setups, and ``kinds``: the instruction kinds
the page builds its tools and legend from, `services.hmi.view.kind_catalogue`) once per connection, "view" frames (`services.hmi.view.to_frame`) at
view_hz, "result" after each place/cancel/estop (ok, error), "control" after each control
request and "study" (the session's state, `services.hmi.study`) after each study request. A tab
that closes, or stops sending commands for teleop_timeout while moving, gets a zero command
published in its name (the simulator's 0.5 s watchdog backs this up).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import queue
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
from aiohttp import WSMsgType, web

from common.contract.messages import SETUPS, ControlReply, ControlRequest, Shape
from common.runtime import Output
from services.hmi.core import HmiCore
from services.hmi.view import kind_catalogue, map_frame, to_frame

log = logging.getLogger("srs.hmi")

STATIC = Path(__file__).resolve().parent / "static"
CONTROL_OPS = ("reset", "pause", "resume", "status")
MODES = ("task", "coverage")


class _Tab:
    """One connected page: its socket and when it last asked to move."""

    def __init__(self, ws: web.WebSocketResponse):
        self.ws = ws
        self.moving = False
        self.last_cmd = -math.inf  # time.monotonic() of the last command


class HmiServer:
    def __init__(self, core: HmiCore, grid, search, clock, publish: Callable[[Output], None],
                 control: Callable[[ControlRequest], ControlReply | None], hmi: dict, study=None):
        self.core, self.grid, self.search, self.clock = core, grid, search, clock
        self.publish, self.control, self.hmi = publish, control, hmi
        self.study = study
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.tabs: set[_Tab] = set()
        self._map_frame = json.dumps(map_frame(grid, search))
        self._runner: web.AppRunner | None = None
        self._pump_task: asyncio.Task | None = None
        self.url = ""
        self.last_frame: dict | None = None
        self.drove = False  # some tab sent a command: this server speaks for the avatar
        self.counters = {"frames": 0, "bad_requests": 0, "zeroed": 0}

    # --- lifecycle --------------------------------------------------------------------------------

    def app(self) -> web.Application:
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._websocket)
        app.router.add_get("/api/view", self._api_view)
        app.router.add_get("/api/stats", self._api_stats)
        app.router.add_get("/favicon.ico", self._no_icon)
        app.router.add_static("/static/", STATIC, show_index=False)
        return app

    async def start(self) -> str:
        self._runner = web.AppRunner(self.app(), access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.hmi["host"], self.hmi["port"])
        await site.start()
        port = site._server.sockets[0].getsockname()[1]
        self.url = f"http://{self.hmi['host']}:{port}/"
        self._pump_task = asyncio.create_task(self._pump())
        return self.url

    async def stop(self) -> None:
        if self.drove:  # a page that drove leaves the avatar stopped
            self.publish(self.core.stop(self.clock.now()))
        if self._pump_task is not None:
            self._pump_task.cancel()
        for tab in list(self.tabs):
            await tab.ws.close()
        if self._runner is not None:
            await self._runner.cleanup()

    # --- the loop: bus -> core -> pages ---------------------------------------------------------------

    def drain(self) -> None:
        now = self.clock.now()
        while True:
            try:
                key, msg = self.inbox.get_nowait()
            except queue.Empty:
                break
            self.publish(self.core.on_message(key, msg, now))
            if self.study is not None:
                self.study.on_message(key, msg, now)

    async def _pump(self) -> None:
        period = 1.0 / self.core.tick_hz
        while True:
            try:
                self.drain()
                now = self.clock.now()
                self.publish(self.core.tick(now))
                self._watchdog(now)
                frame = to_frame(self.core.view(now))
                self.last_frame = frame
                text = json.dumps(frame)
                for tab in list(self.tabs):
                    if not tab.ws.closed:
                        await tab.ws.send_str(text)
                self.counters["frames"] += 1
            except asyncio.CancelledError:
                raise
            except Exception:  # one bad frame must not stop the page
                log.exception("view update failed")
            await asyncio.sleep(period)

    def _watchdog(self, now: float) -> None:
        stale = time.monotonic() - self.hmi["teleop_timeout"]
        for tab in self.tabs:
            if tab.moving and tab.last_cmd < stale:
                tab.moving = False
                self.counters["zeroed"] += 1
                self.publish(self.core.stop(now))

    # --- HTTP -------------------------------------------------------------------------------------

    async def _index(self, request: web.Request) -> web.Response:
        return web.FileResponse(STATIC / "index.html")

    async def _no_icon(self, request: web.Request) -> web.Response:
        return web.Response(status=204)

    async def _api_view(self, request: web.Request) -> web.Response:
        return web.json_response(self.last_frame or {})

    async def _api_stats(self, request: web.Request) -> web.Response:
        return web.json_response(dict(self.core.stats(), **self.counters, tabs=len(self.tabs)))

    async def _websocket(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=5.0)
        await ws.prepare(request)
        tab = _Tab(ws)
        self.tabs.add(tab)
        await ws.send_str(self._map_frame)
        await ws.send_str(json.dumps({"type": "config", "teleop_hz": self.hmi["teleop_hz"],
                                      "max_speed": self.hmi["max_speed"], "min_radius": self.hmi["min_radius"],
                                      "max_radius": self.hmi["max_radius"], "setups": list(SETUPS),
                                      "kinds": kind_catalogue(), "study": self.study is not None}))
        if self.last_frame is not None:
            await ws.send_str(json.dumps(self.last_frame))
        try:
            async for message in ws:
                if message.type != WSMsgType.TEXT:
                    continue
                reply = await self._handle(tab, message.data)
                if reply is not None:
                    await ws.send_str(json.dumps(reply))
        finally:
            self.tabs.discard(tab)
            # The tab is gone: if it ever drove, the avatar stops now (a spectator's tab leaves it alone).
            if tab.last_cmd > -math.inf:
                self.publish(self.core.stop(self.clock.now()))
        return ws

    async def _handle(self, tab: _Tab, text: str) -> dict | None:
        now = self.clock.now()
        try:
            request = json.loads(text)
            kind = request["type"]
        except (ValueError, KeyError, TypeError):
            self.counters["bad_requests"] += 1
            return {"type": "result", "ok": False, "error": "the page sent something that is not a request"}
        try:
            if kind == "cmd":
                vx, vy = float(request["vx"]), float(request["vy"])
                tab.moving = bool(vx or vy)
                tab.last_cmd = time.monotonic()
                self.drove = True
                self.publish(self.core.command(vx, vy, now))
                return None
            if kind == "place":
                shape = parse_shape(request["shape"])
                ttl = request.get("ttl_s")
                result = self.core.place(str(request["kind"]), shape, now, None if ttl is None else float(ttl))
                self.publish(result.outputs)
                if result.ok and self.study is not None:
                    self.study.on_instruction(result.instruction, now)
                return {"type": "result", "request": "place", "ok": result.ok, "error": result.error,
                        "id": result.instruction.id if result.ok else ""}
            if kind == "cancel":
                result = self.core.cancel(str(request["id"]), now)
                self.publish(result.outputs)
                return {"type": "result", "request": "cancel", "ok": result.ok, "error": result.error}
            if kind == "estop":
                latched = request["latched"]
                if not isinstance(latched, bool):
                    raise ValueError("latched must be true or false")
                self.publish(self.core.estop(latched, now))
                return {"type": "result", "request": "estop", "ok": True, "error": "", "latched": latched}
            if kind == "control":
                return await self.run_control(control_request(request))
            if kind == "study":
                if self.study is None:
                    return {"type": "result", "request": "study", "ok": False, "error": "study mode is off (srs hmi --study)"}
                state, control = self.study.handle(request, now)
                if control is not None:
                    reply = await asyncio.get_running_loop().run_in_executor(None, self.control, control)
                    self.study.on_control_reply(reply)
                    state = self.study.state()
                return state
        except (KeyError, TypeError, ValueError) as exc:
            self.counters["bad_requests"] += 1
            return {"type": "result", "request": kind, "ok": False, "error": f"bad {kind} request: {exc}"}
        self.counters["bad_requests"] += 1
        return {"type": "result", "ok": False, "error": f"unknown request {kind!r}"}

    async def run_control(self, request: ControlRequest) -> dict:
        reply = await asyncio.get_running_loop().run_in_executor(None, self.control, request)
        if reply is None:
            return {"type": "control", "ok": False, "message": "the simulator did not answer: is `srs sim` running?"}
        return {"type": "control", "ok": reply.ok, "message": reply.message,
                "phase": reply.state.phase if reply.state else ""}


def parse_shape(data: Any) -> Shape:
    """A Shape from the page's JSON; a wrong structure is a ValueError with the reason."""
    if not isinstance(data, dict):
        raise ValueError("shape must be an object")
    if data.get("kind") == "circle":
        return Shape("circle", x=float(data["x"]), y=float(data["y"]), r=float(data["r"]))
    if data.get("kind") == "polygon":
        points = np.asarray(data["points"], dtype=float)
        if points.ndim != 2 or points.shape[1] != 2:
            raise ValueError("polygon points must be [[x, y], ...]")
        return Shape("polygon", points=points)
    raise ValueError(f"unknown shape kind {data.get('kind')!r}")


def control_request(data: dict) -> ControlRequest:
    op = data["op"]
    if op not in CONTROL_OPS:
        raise ValueError(f"op {op!r} is not one of {', '.join(CONTROL_OPS)}")
    setup = data.get("setup", "collab_l3")
    if setup not in SETUPS:
        raise ValueError(f"setup {setup!r} is not one of {', '.join(SETUPS)}")
    mode = data.get("mode", "task")
    if mode not in MODES:
        raise ValueError(f"mode {mode!r} is not one of {', '.join(MODES)}")
    seed = int(data.get("seed", 0))
    if not 0 <= seed < 2**31:
        raise ValueError(f"seed {seed} must be in [0, 2^31)")
    return ControlRequest(op=op, origin=str(data.get("origin", "A")), seed=seed, setup=setup, mode=mode,
                          timeout=float(data.get("timeout", 600.0)))
