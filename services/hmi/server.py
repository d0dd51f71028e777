"""The HMI web server: the page, its assets and one websocket per tab, an adapter around `HmiCore`'s loop.

The core runs in the service's one loop (`common.runtime.node.ServiceLoop`, started by
`services.hmi.node`); the server is an `Adapter` of that loop with an asyncio thread of its own for
aiohttp. It never touches the core or the bus from that thread: every request that reads or changes
core state — a command, an instruction, the e-stop, a study step, each view frame — is handed to the
loop with ``loop.call(fn)`` and awaited, so the core is only ever touched by the loop's thread;
what the core returns goes out through the loop's ``publish``. Control requests to the simulator
(``loop.query`` on its control queryable) run in an executor.

    server = HmiServer(core, grid, search, cfg["hmi"])
    setup.attach(server)            # run_service starts it with the loop: server.url is http://host:port/,
                                    # server.page_url the person's address with its token, server.operator_url
                                    # the operator's (both printed and logged);
                                    # it stops after the core's goodbye (a page that drove: a zero command)

Access (`services.hmi.access`): every request but the icon carries one of the page's tokens, in the
address or in the cookie the page's first load sets (``/?token=...`` answers with the cookie and a
redirect to ``/``); without it: 401. The token tells the socket's role: the person's may not release
a latched e-stop nor start, pause or resume the simulator (refused with the reason, ``refused_role``).
With ``tls_cert`` and ``tls_key`` the page is served over HTTPS (and its socket over WSS) only: a
plain HTTP request on that port gets no answer; served beyond loopback without them, a warning says
that the tokens cross the network in clear. A websocket whose Origin is another site's (403), one more
than ``max_clients`` (503) and a frame over ``max_frame_bytes`` (its socket closed, 1009) are
refused; each refusal is counted (``refused_token``, ``_origin``, ``_clients``, ``_frames``, ``_role`` in
/api/stats) and logged, once and then at most every 10 s per kind.

Websocket protocol (JSON objects with a "type"):

| page -> server | fields |
|---|---|
| cmd | vx, vy (map frame, m/s; clamped to max_speed) |
| place | kind, shape {kind: circle, x, y, r} or {kind: polygon, points}, ttl_s (optional) |
| cancel | id |
| answer | id (the proposal's), answer (accept, reject, redraw), shape (redraw: the person's part, a polygon) |
| estop | latched (bool; false, a release, from the operator's page only) |
| partner | track_id: "that's me", one of the tracks the view lists (refused with the reason otherwise) |
| control | op (reset, pause, resume: the operator's page only; status), setup, origin, seed, mode, timeout |
| study | action (begin: participant, age, knowledge; start; answer: efficiency, changed_plans; state) |

The server sends "map" and "config" (rates, limits, setups, the socket's ``role``, and ``kinds``: the
instruction kinds the page builds its tools and legend from, `services.hmi.view.kind_catalogue`) once per
connection, "view" frames (`services.hmi.view.to_frame`, plus ``robot_link``: lost, silent_s, heard) at
view_hz, "result" after each place/cancel/estop/partner (ok, error), "control" after each control
request and "study" (the session's state, `services.hmi.study`) after each study request. A tab
that closes, or stops sending commands for teleop_timeout while moving, gets a zero command
published in its name (the simulator's 0.5 s watchdog backs this up).
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import json
import logging
import math
import ssl
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
from aiohttp import WSCloseCode, WSMsgType, web

from common.contract.messages import SETUPS, ControlReply, ControlRequest, Shape
from common.runtime.node import Adapter, ServiceLoop, ServiceStopped, StartError
from services.hmi.access import Access, Refusals, allowed, same_origin
from services.hmi.core import HmiCore
from services.hmi.view import kind_catalogue, map_frame, to_frame

log = logging.getLogger("srs.hmi")

STATIC = Path(__file__).resolve().parent / "static"
CONTROL_OPS = ("reset", "pause", "resume", "status")
MODES = ("task", "coverage")
STOP_TIMEOUT_S = 10.0  # closing the tabs and the site, at most
NO_TOKEN = ("This page needs its access token: open the address `srs hmi` printed at start "
            "(http://<host>:<port>/?token=...), or the one its log shows.\n")
OPERATORS_ONLY = {"estop": "releasing the e-stop needs the operator's page (the address `srs hmi` printed as "
                           "'HMI operator page on'): the person may only latch it",
                  "control": "starting, pausing and resuming the simulator need the operator's page (the address "
                             "`srs hmi` printed as 'HMI operator page on')"}


class _Tab:
    """One connected page: its socket and when it last asked to move."""

    def __init__(self, ws: web.WebSocketResponse, role: str):
        self.ws = ws
        self.role = role  # 'person' or 'operator': the token it connected with
        self.moving = False
        self.last_cmd = -math.inf  # time.monotonic() of the last command


class HmiServer(Adapter):
    def __init__(self, core: HmiCore, grid, search, hmi: dict, study=None):
        self.core, self.grid, self.search, self.hmi = core, grid, search, hmi
        self.study = study
        self.tabs: set[_Tab] = set()
        self._map_frame = json.dumps(map_frame(grid, search))
        self._loop: ServiceLoop | None = None
        self._aio: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._runner: web.AppRunner | None = None
        self._pump_task: asyncio.Task | None = None
        self.url = ""
        self.page_url = ""  # url with the person's token: what the person opens
        self.operator_url = ""  # url with the operator's token
        self.access: Access | None = None  # made when the port is known (the cookie is named after it)
        self.refusals = Refusals(log, ("token", "origin", "clients", "frames", "role"))
        self.last_frame: dict | None = None
        self.counters = {"frames": 0, "bad_requests": 0, "zeroed": 0, "link_losses": 0}
        self._heard = (0, time.monotonic(), False)  # robot messages so far, when that count last grew, lost

    # --- lifecycle (the Adapter side, in the service loop's thread) -------------------------------------

    def app(self) -> web.Application:
        app = web.Application(middlewares=[self._gate])
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._websocket)
        app.router.add_get("/api/view", self._api_view)
        app.router.add_get("/api/stats", self._api_stats)
        app.router.add_get("/favicon.ico", self._no_icon)
        app.router.add_static("/static/", STATIC, show_index=False)
        return app

    def start(self, loop: ServiceLoop) -> None:
        self._loop = loop
        self._aio = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._aio.run_forever, name="hmi-web", daemon=True)
        self._thread.start()
        try:
            self.url = asyncio.run_coroutine_threadsafe(self._serve(), self._aio).result()
        except (OSError, ValueError) as exc:  # ValueError: the two roles' tokens are the same
            self._end_thread()
            raise StartError(f"cannot serve the page on {self.hmi['host']}:{self.hmi['port']}: {exc}") from exc
        log.info("HMI at %s (level %d); the operator's page at %s", self.page_url, self.core.level, self.operator_url)
        print(f"HMI serving on {self.page_url}", flush=True)
        print(f"HMI operator page on {self.operator_url}", flush=True)
        if not self.hmi["tls_cert"] and not _loopback(self.hmi["host"]):
            log.warning("the page is served on %s in plain HTTP: its tokens cross the network in clear; "
                        "set [hmi] tls_cert and tls_key (srs secure init writes page-<host>.pem/.key)", self.hmi["host"])

    def stop(self) -> None:
        """After the loop's goodbye (HmiCore.on_stop stops an avatar a page drove): close the tabs and the site."""
        if self._aio is None:
            return
        try:
            asyncio.run_coroutine_threadsafe(self._close(), self._aio).result(STOP_TIMEOUT_S)
        finally:
            self._end_thread()

    def _end_thread(self) -> None:
        self._aio.call_soon_threadsafe(self._aio.stop)
        self._thread.join(STOP_TIMEOUT_S)
        if not self._thread.is_alive():
            self._aio.close()

    async def _serve(self) -> str:
        if self.hmi["token"] and self.hmi["token"] == self.hmi["operator_token"]:
            raise ValueError("[hmi] token and operator_token are the same: the person could release the e-stop")
        self._runner = web.AppRunner(self.app(), access_log=None)
        await self._runner.setup()
        try:
            tls = tls_context(self.hmi["tls_cert"], self.hmi["tls_key"])
            site = web.TCPSite(self._runner, self.hmi["host"], self.hmi["port"], ssl_context=tls)
            await site.start()
        except OSError:
            await self._runner.cleanup()
            raise
        port = site._server.sockets[0].getsockname()[1]
        self.access = Access(self.hmi["token"], port, self.hmi["operator_token"])
        base = f"{'https' if tls else 'http'}://{self.hmi['host']}:{port}/"
        self.page_url, self.operator_url = self.access.url(base), self.access.url(base, "operator")
        self._pump_task = asyncio.create_task(self._pump())
        return base

    async def _close(self) -> None:
        if self._pump_task is not None:
            self._pump_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._pump_task
        for tab in list(self.tabs):
            if tab.ws.prepared:
                await tab.ws.close()
        if self._runner is not None:
            await self._runner.cleanup()

    # --- the core, through the loop -------------------------------------------------------------------

    async def _in_loop(self, fn: Callable[[float], Any]) -> Any:
        """fn(now) run in the service loop's thread (it may touch the core and publish); its result."""
        return await asyncio.wrap_future(self._loop.call(fn))

    async def _act(self, outputs_of: Callable[[float], Any]) -> None:
        """Publish what outputs_of(now) returns, in the loop."""
        await self._in_loop(lambda now: self._loop.publish(outputs_of(now)))

    def _control(self, request: ControlRequest) -> ControlReply | None:
        """The simulator's control queryable (blocking: run in an executor)."""
        replies = self._loop.query(self.core.keys.sim_control, ControlReply, request)
        return replies[0] if replies else None

    # --- the pages: core -> pages ----------------------------------------------------------------------

    async def _pump(self) -> None:
        period = 1.0 / self.core.tick_hz
        while True:
            try:
                zero = self._watchdog()
                frame = await self._in_loop(lambda now: self._frame(now, zero))
                self.last_frame = frame
                text = json.dumps(frame)
                for tab in list(self.tabs):
                    if tab.ws.prepared and not tab.ws.closed:
                        await tab.ws.send_str(text)
                self.counters["frames"] += 1
            except asyncio.CancelledError:
                raise
            except ServiceStopped:
                return
            except Exception:  # one bad frame must not stop the page
                log.exception("view update failed")
            await asyncio.sleep(period)

    def _frame(self, now: float, zero: int) -> dict:
        for _ in range(zero):
            self._loop.publish(self.core.stop(now))
        return dict(to_frame(self.core.view(now)), robot_link=self._robot_link())

    def _robot_link(self) -> dict:
        """Whether the robot's side was heard from within link_timeout, on this host's monotonic clock: with the
        link cut the run's clock stops too (it comes from the robot's side), so the core's time cannot tell."""
        count, since, was_lost = self._heard
        t = time.monotonic()
        if self.core.heard_from_robot != count:
            count, since = self.core.heard_from_robot, t
        lost = t - since > self.hmi["link_timeout"]
        if lost and not was_lost and count > 0:  # a loss; before the robot was ever heard the page says so, quietly
            self.counters["link_losses"] += 1
            log.warning("robot link lost: nothing heard from the robot's side for %.1f s", t - since)
        elif was_lost and not lost:
            log.info("robot link back" if self.counters["link_losses"] else "the robot's side is heard")
        self._heard = (count, since, lost)
        return {"lost": lost, "silent_s": round(t - since, 1), "heard": count > 0}

    def _watchdog(self) -> int:
        """How many tabs stopped sending commands while moving (each gets a zero command)."""
        stale = time.monotonic() - self.hmi["teleop_timeout"]
        zero = 0
        for tab in self.tabs:
            if tab.moving and tab.last_cmd < stale:
                tab.moving = False
                self.counters["zeroed"] += 1
                zero += 1
        return zero

    # --- HTTP -------------------------------------------------------------------------------------

    @web.middleware
    async def _gate(self, request: web.Request, handler: Callable) -> web.StreamResponse:
        """The page's token, in the address or the cookie; the page's own address with it sets the cookie."""
        if request.path == "/favicon.ico":
            return await handler(request)
        given, kept = request.query.get("token"), request.cookies.get(self.access.cookie)
        if not self.access.allows(given, kept):
            self.refusals.refuse("token", f"refused {request.method} {request.path} from {request.remote}: "
                                 f"{'a wrong token' if given or kept else 'no token'} (the page's address is printed at start)")
            return web.Response(status=401, text=NO_TOKEN)
        if given is not None and request.path == "/":
            # Kept in a cookie, and out of the address bar, the history and any screen share.
            response = web.Response(status=303, headers={"Location": "/"})
            role = self.access.role(given) or self.access.role(kept)  # the address's token wins over the cookie's
            response.set_cookie(self.access.cookie, self.access.tokens[role], path="/", httponly=True, samesite="Strict")
            return response
        return await handler(request)

    async def _index(self, request: web.Request) -> web.Response:
        return web.FileResponse(STATIC / "index.html")

    async def _no_icon(self, request: web.Request) -> web.Response:
        return web.Response(status=204)

    async def _api_view(self, request: web.Request) -> web.Response:
        return web.json_response(self.last_frame or {})

    async def _api_stats(self, request: web.Request) -> web.Response:
        stats = await self._in_loop(lambda now: self.core.stats())
        return web.json_response(dict(stats, **self.counters, **self.refusals.counts, tabs=len(self.tabs)))

    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        origin = request.headers.get("Origin")
        if not same_origin(origin, request.host):
            self.refusals.refuse("origin", f"refused a websocket from {request.remote} opened by a page of {origin}, "
                                 f"not of this page ({request.host})")
            return web.Response(status=403, text="A page of another site may not use this page's websocket.\n")
        if len(self.tabs) >= self.hmi["max_clients"]:
            self.refusals.refuse("clients", f"refused a websocket from {request.remote}: {len(self.tabs)} tabs are open, "
                                 f"[hmi] max_clients = {self.hmi['max_clients']}")
            return web.Response(status=503, text=f"{len(self.tabs)} tabs are open already: close one.\n")
        ws = web.WebSocketResponse(heartbeat=5.0, max_msg_size=self.hmi["max_frame_bytes"])
        tab = _Tab(ws, self.access.role(request.query.get("token"), request.cookies.get(self.access.cookie)))
        self.tabs.add(tab)  # before the first await: the count is what the next request sees
        try:
            await ws.prepare(request)
            await ws.send_str(self._map_frame)
            await ws.send_str(json.dumps({"type": "config", "teleop_hz": self.hmi["teleop_hz"],
                                          "max_speed": self.hmi["max_speed"], "min_radius": self.hmi["min_radius"],
                                          "max_radius": self.hmi["max_radius"], "setups": list(SETUPS),
                                          "kinds": kind_catalogue(self.hmi["default_ttl"]), "max_ttl": self.hmi["max_ttl"],
                                          "study": self.study is not None, "role": tab.role}))
            if self.last_frame is not None:
                await ws.send_str(json.dumps(self.last_frame))
            async for message in ws:
                if message.type == WSMsgType.ERROR:
                    if getattr(message.data, "code", None) == WSCloseCode.MESSAGE_TOO_BIG:
                        self.refusals.refuse("frames", f"closed the websocket of {request.remote}: it sent a frame over "
                                             f"[hmi] max_frame_bytes = {self.hmi['max_frame_bytes']} B")
                    break
                if message.type != WSMsgType.TEXT:
                    continue
                reply = await self._handle(tab, message.data)
                if reply is not None:
                    await ws.send_str(json.dumps(reply))
        finally:
            self.tabs.discard(tab)
            # The tab is gone: if it ever drove, the avatar stops now (a spectator's tab leaves it alone).
            # While the service stops, its goodbye has done that already.
            if tab.last_cmd > -math.inf:
                try:
                    await self._act(self.core.stop)
                except ServiceStopped:
                    pass
        return ws

    async def _handle(self, tab: _Tab, text: str) -> dict | None:
        try:
            request = json.loads(text)
            kind = request["type"]
        except (ValueError, KeyError, TypeError):
            self.counters["bad_requests"] += 1
            return {"type": "result", "ok": False, "error": "the page sent something that is not a request"}
        if not allowed(tab.role, kind, request):
            self.refusals.refuse("role", f"refused a {kind} request from the person's page: only the operator's "
                                 "page may release the e-stop or control the simulator")
            if kind == "control":
                return {"type": "control", "ok": False, "message": OPERATORS_ONLY[kind]}
            return {"type": "result", "request": kind, "ok": False, "error": OPERATORS_ONLY[kind]}
        try:
            if kind == "cmd":
                vx, vy = float(request["vx"]), float(request["vy"])
                tab.moving = bool(vx or vy)
                tab.last_cmd = time.monotonic()
                await self._act(lambda now: self.core.command(vx, vy, now))
                return None
            if kind == "place":
                shape = parse_shape(request["shape"])
                what, ttl = str(request["kind"]), request.get("ttl_s")
                ttl_s = None if ttl is None else float(ttl)
                robot = str(request.get("robot", ""))  # a team's robot it addresses; '' = every robot
                result = await self._in_loop(lambda now: self._place(what, shape, ttl_s, now, robot))
                return {"type": "result", "request": "place", "ok": result.ok, "error": result.error,
                        "id": result.instruction.id if result.ok else ""}
            if kind == "cancel":
                iid = str(request["id"])
                result = await self._in_loop(lambda now: self._published(self.core.cancel(iid, now)))
                return {"type": "result", "request": "cancel", "ok": result.ok, "error": result.error}
            if kind == "answer":
                pid, answer = str(request["id"]), str(request["answer"])
                shape = parse_shape(request["shape"]) if request.get("shape") is not None else None
                result = await self._in_loop(lambda now: self._published(self.core.answer(pid, answer, shape, now)))
                return {"type": "result", "request": "answer", "ok": result.ok, "error": result.error}
            if kind == "estop":
                latched = request["latched"]
                if not isinstance(latched, bool):
                    raise ValueError("latched must be true or false")
                await self._act(lambda now: self.core.estop(latched, now))
                return {"type": "result", "request": "estop", "ok": True, "error": "", "latched": latched}
            if kind == "partner":  # "that's me": the person names their own track
                track_id = request["track_id"]
                await self._act(lambda now: self.core.that_is_me(track_id, now))
                return {"type": "result", "request": "partner", "ok": True, "error": "", "track_id": track_id}
            if kind == "control":
                return await self.run_control(control_request(request))
            if kind == "study":
                if self.study is None:
                    return {"type": "result", "request": "study", "ok": False, "error": "study mode is off (srs hmi --study)"}
                state, control = await self._in_loop(lambda now: self.study.handle(request, now))
                if control is not None:
                    reply = await asyncio.get_running_loop().run_in_executor(None, self._control, control)
                    state = await self._in_loop(lambda now: self._study_started(reply))
                return state
        except (KeyError, TypeError, ValueError) as exc:
            self.counters["bad_requests"] += 1
            return {"type": "result", "request": kind, "ok": False, "error": f"bad {kind} request: {exc}"}
        self.counters["bad_requests"] += 1
        return {"type": "result", "ok": False, "error": f"unknown request {kind!r}"}

    # In the loop's thread:

    def _published(self, result):
        self._loop.publish(result.outputs)
        return result

    def _place(self, kind: str, shape: Shape, ttl_s: float | None, now: float, robot: str = ""):
        result = self._published(self.core.place(kind, shape, now, ttl_s, robot))
        if result.ok and self.study is not None:
            self.study.on_instruction(result.instruction, now)
        return result

    def _study_started(self, reply: ControlReply | None) -> dict:
        self.study.on_control_reply(reply)
        return self.study.state()

    async def run_control(self, request: ControlRequest) -> dict:
        reply = await asyncio.get_running_loop().run_in_executor(None, self._control, request)
        if reply is None:
            return {"type": "control", "ok": False, "message": "the simulator did not answer: is `srs sim` running?"}
        return {"type": "control", "ok": reply.ok, "message": reply.message,
                "phase": reply.state.phase if reply.state else ""}


def tls_context(cert: str, key: str) -> ssl.SSLContext | None:
    """The server's TLS context from a PEM certificate and key, or None (plain HTTP) when no certificate is set;
    OSError (ssl.SSLError, FileNotFoundError) when they cannot be loaded."""
    if not cert:
        return None
    context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    context.minimum_version = ssl.TLSVersion.TLSv1_2
    context.load_cert_chain(cert, key or None)
    return context


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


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
