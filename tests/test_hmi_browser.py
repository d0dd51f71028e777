"""The HMI page in a real browser, against the real simulator over a real Zenoh router.

Processes: a router in this process, ``srs sim --map plaza`` and two ``srs hmi`` pages (level 3
and level 1) as subprocesses; Debian's chromium driven by Playwright (no browser download). The
test listens on the bus for what the page publishes. Each page is opened at the address its
``srs hmi`` printed, with the token; without it, and from a page of another origin, nothing is
served. Without chromium the tests skip and say why (`.ci/run` installs it).
"""

from __future__ import annotations

import http.server
import json
import math
import os
import subprocess
import threading
import time
import urllib.request
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
import pytest

from common.contract.keys import Keys
from common.contract.messages import (EStop, ExplorationMap, HumanCommand, Instruction, PartnerChoice,
                                      Path as PlannedPath, PeopleTracks, PersonTrack, Truth)
from common.runtime.node import wait_for
from common.transport.bus import Bus, BusConfig, open_router
from tests.conftest import REPO, SRS, bus_overrides, free_port, stop_processes

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]
KEYS = Keys()
# Free places on plaza for each instruction (the west, north, east strips and the south strip).
PLACES = {"go_to": (1.5, 11.0), "pass_through": (13.0, 22.5), "avoid": (21.0, 11.0), "going_to": (28.5, 11.0),
          "been_here": (13.0, 1.5)}
INSIDE_A_BLOCK = (7.0, 6.0)

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} is absent: browser tests skipped "
                                "(apt-get install chromium; .ci/run does it)")


class Listener:
    """What appears on the bus, per key, with arrival times."""

    def __init__(self, endpoint: str):
        self.bus = Bus(BusConfig(connect=[endpoint], listen=["tcp/127.0.0.1:0"]), "test", "browser", KEYS)
        self.lock = threading.Lock()
        self.got: dict[str, list[tuple[float, object]]] = {}
        for key, cls in ((KEYS.hmi_instruction, Instruction), (KEYS.human_cmd_vel, HumanCommand), (KEYS.sim_truth, Truth),
                         (KEYS.tracker_partner, PartnerChoice), (KEYS.planner_estop, EStop)):
            self.bus.subscribe_decoded(key, cls, self._add)

    def _add(self, key: str, msg) -> None:
        with self.lock:
            self.got.setdefault(key, []).append((time.monotonic(), msg))

    def messages(self, key: str, since: float = 0.0) -> list:
        with self.lock:
            return [m for t, m in self.got.get(key, []) if t >= since]

    def partner(self) -> np.ndarray:
        truth = self.messages(KEYS.sim_truth)[-1]
        p = next(p for p in truth.people if p.is_partner)
        return np.array([p.x, p.y])


def _start(args: list[str], endpoint: str, log: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(log, "w") as out:  # the child keeps its own copy of the descriptor
        return subprocess.Popen([*SRS, *args, *bus_overrides(endpoint)], cwd=REPO, stdout=out, stderr=subprocess.STDOUT,
                                env=env)


def _wait_serving(proc: subprocess.Popen, log: Path, timeout: float = 20.0, role: str = "person") -> str:
    """The address of the role's page, once `srs hmi` printed it."""
    label = {"person": "HMI serving on", "operator": "HMI operator page on"}[role]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in log.read_text().splitlines():
            if label in line:
                return line.split(label, 1)[1].strip()
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    raise AssertionError(f"srs hmi did not start:\n{log.read_text()}")


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    logs = tmp_path_factory.mktemp("hmi_browser")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([endpoint])
    procs = []
    try:
        procs.append(_start(["sim", "--map", "plaza", "--setup", "collab_l3", "--mode", "coverage", "--timeout", "3600"],
                            endpoint, logs / "sim.log"))
        pages = {}
        for level in (3, 1):
            log = logs / f"hmi{level}.log"
            # The level-1 page is another person's (h2): two pages must not both own h1's instructions.
            hid = ["--set", "bus.human_id=h1" if level == 3 else "bus.human_id=h2"]
            procs.append(_start(["hmi", "--map", "plaza", "--level", str(level), "--port", "0", *hid], endpoint, log))
            pages[level] = log
        urls = {level: _wait_serving(procs[-2 + i], log) for i, (level, log) in enumerate(pages.items())}
        urls["operator"] = _wait_serving(procs[-2], pages[3], role="operator")  # the level-3 page's operator
        listener = Listener(endpoint)
        assert wait_for(lambda: listener.messages(KEYS.sim_truth), 20.0), (logs / "sim.log").read_text()
        # The robot's mind, as the planner and explorer would publish it: a path and a belief.
        search_n = listener.messages(KEYS.sim_truth)[-1].explored.size
        grid_hash = listener.messages(KEYS.sim_truth)[-1].grid_hash
        listener.bus.publish(KEYS.planner_path, PlannedPath(stamp=0.0, points=np.array([[13.0, 16.5], [13.0, 11.0]])))
        listener.bus.publish(KEYS.explorer_map, ExplorationMap(stamp=0.0, grid_hash=grid_hash, explored=np.ones(search_n, np.uint8),
                                                               claimed=np.zeros(search_n, np.uint8), progress=1.0))
        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
            yield {"urls": urls, "listener": listener, "browser": browser}
            browser.close()
        listener.bus.close()
    finally:
        stop_processes(procs)
        router.close()


def _open(system, level: int, frames: list | None = None, has_touch: bool = False, init_script: str = ""):
    page = system["browser"].new_page(has_touch=has_touch)
    if init_script:
        page.add_init_script(init_script)  # runs before the page's own script
    if frames is not None:
        page.on("websocket", lambda ws: ws.on("framereceived", lambda payload: frames.append(payload)))
    page.goto(system["urls"][level])
    page.wait_for_function("document.getElementById('map').dataset.loaded === '1' && window.srs.frames > 1", timeout=10000)
    return page


def _client_xy(page, x: float, y: float) -> tuple[float, float]:
    return tuple(page.evaluate(
        """([x, y]) => { const [px, py] = toCanvas(x, y); const c = document.getElementById('map');
                         const r = c.getBoundingClientRect();
                         return [r.left + px * r.width / c.width, r.top + py * r.height / c.height]; }""", [x, y]))


def _place(page, kind: str, x: float, y: float, r: float) -> None:
    page.click(f".tool[data-kind={kind}]")
    cx, cy = _client_xy(page, x, y)
    ex, _ = _client_xy(page, x + r, y)
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.mouse.move(ex, cy, steps=4)
    page.mouse.up()


def _hold(page, key: str, seconds: float) -> None:
    page.click("#map")
    page.keyboard.down(key)
    time.sleep(seconds)


def test_page_loads_with_the_map_the_avatar_and_the_robot(system):
    page = _open(system, 3)
    size = page.evaluate("[window.srs.mapImage.naturalWidth, window.srs.mapImage.naturalHeight, window.srs.cells.n]")
    truth = system["listener"].messages(KEYS.sim_truth)[-1]
    assert size == [300, 240, truth.explored.size]  # plaza: 30 x 24 m at 0.1 m, the same search cells as the simulator
    frame = page.evaluate("window.srs.frame")
    assert {"person", "robot", "explored", "path", "robot_explored"} <= set(frame) and frame["level"] == 3
    assert page.is_visible("#tools") and page.inner_text("#level") == "3"
    page.close()


def test_held_keys_move_the_avatar_and_releasing_them_stops_it(system):
    listener = system["listener"]
    page = _open(system, 3)
    start = listener.partner()
    _hold(page, "KeyD", 1.2)  # east, along the passage north of the fountain
    moved = listener.partner()
    page.keyboard.up("KeyD")
    commands = listener.messages(KEYS.human_cmd_vel, since=time.monotonic() - 1.0)
    assert moved[0] - start[0] > 0.6, (start, moved)
    assert len(commands) >= 10  # >= 10 Hz while a key is held
    assert max(c.vx for c in commands) == pytest.approx(1.0) and all(abs(c.vy) < 1e-9 for c in commands)
    time.sleep(0.6)  # deceleration: 1 m/s at 2 m/s² stops within 0.5 s
    stopped = listener.partner()
    time.sleep(0.5)
    assert np.hypot(*(listener.partner() - stopped)) < 0.02
    page.close()


def test_a_gamepad_stick_moves_the_avatar_at_ten_hertz_or_more_and_centring_it_stops(system):
    """A DualShock-like pad, scripted: navigator.getGamepads() returns a pad whose left stick the test sets."""
    listener = system["listener"]
    page = _open(system, 3, init_script="""
        window.testStick = [0, 0];
        navigator.getGamepads = () => [{ id: "scripted DualShock 3", index: 0, connected: true, mapping: "standard",
                                         axes: [window.testStick[0], window.testStick[1], 0, 0], buttons: [] }];
    """)
    page.click("#map")  # the page has the focus (commands only go out from a focused page)
    start = listener.partner()
    since = time.monotonic()
    page.evaluate("window.testStick = [0.9, 0.05]")  # right, inside the deadzone sideways
    time.sleep(1.2)
    page.evaluate("window.testStick = [0.05, 0.1]")  # back to the centre (inside the deadzone)
    held = time.monotonic() - since
    commands = [c for c in listener.messages(KEYS.human_cmd_vel, since) if c.vx or c.vy]
    assert len(commands) >= 10 * (held - 0.2), (len(commands), held)  # >= 10 Hz while the stick is pushed
    speed = math.hypot(commands[-1].vx, commands[-1].vy)
    assert commands[-1].vx > 0 and speed == pytest.approx(0.9 * math.hypot(1.0, 0.05 / 0.9), rel=0.02)
    time.sleep(0.8)
    moved = listener.partner()
    assert moved[0] - start[0] > 0.5, (start, moved)
    time.sleep(0.4)
    assert np.hypot(*(listener.partner() - moved)) < 0.02, "centring the stick stops the avatar"
    page.close()


def test_losing_focus_stops_the_avatar_while_a_key_is_still_held(system):
    listener = system["listener"]
    page = _open(system, 3)
    _hold(page, "KeyW", 0.5)  # north, up the passage
    blurred_at = time.monotonic()
    page.evaluate("window.dispatchEvent(new Event('blur'))")
    assert wait_for(lambda: any(c.vx == 0 and c.vy == 0 for c in listener.messages(KEYS.human_cmd_vel, blurred_at)), 1.0)
    time.sleep(0.3)
    assert all(c.vx == 0 and c.vy == 0 for c in listener.messages(KEYS.human_cmd_vel, time.monotonic() - 0.2))
    page.keyboard.up("KeyW")
    page.close()


def test_each_instruction_publishes_its_message_and_an_invalid_one_shows_an_error(system):
    listener = system["listener"]
    page = _open(system, 3)
    for kind, (x, y) in PLACES.items():
        since = time.monotonic()
        _place(page, kind, x, y, 2.0)
        assert wait_for(lambda: listener.messages(KEYS.hmi_instruction, since), 3.0), kind
        (event,) = listener.messages(KEYS.hmi_instruction, since)
        assert (event.kind, event.op, event.shape.kind) == (kind, "add", "circle")
        assert (event.shape.x, event.shape.y, event.shape.r) == pytest.approx((x, y, 2.0), abs=0.15)
    page.wait_for_function("document.querySelectorAll('#instructions li.active').length === 5")
    since = time.monotonic()
    _place(page, "go_to", *INSIDE_A_BLOCK, 1.0)
    page.wait_for_function("document.getElementById('error').textContent.includes('inside an obstacle')")
    time.sleep(0.3)
    assert listener.messages(KEYS.hmi_instruction, since) == []
    since = time.monotonic()
    page.click("#instructions li.active button.cancel")
    assert wait_for(lambda: listener.messages(KEYS.hmi_instruction, since), 3.0)
    assert listener.messages(KEYS.hmi_instruction, since)[0].op == "cancel"
    page.close()


def test_a_lifetime_set_on_the_page_reaches_the_bus_and_a_wrong_one_is_refused_visibly(system):
    listener = system["listener"]
    page = _open(system, 3)
    page.click(".tool[data-kind=avoid]")
    assert page.input_value("#lifetime") == "120"  # avoid's: the page's default
    page.click(".tool[data-kind=avoid]")  # off again
    page.click(".tool[data-kind=go_to]")
    assert page.input_value("#lifetime") == "0"  # an order lasts until done
    page.click(".tool[data-kind=go_to]")
    for typed, reason in (("-1", ">= 0"), ("1e12", "longer than")):
        since = time.monotonic()
        page.click(".tool[data-kind=avoid]")
        page.fill("#lifetime", typed)
        cx, cy = _client_xy(page, *PLACES["avoid"])
        page.mouse.click(cx, cy)
        page.wait_for_function(f"document.getElementById('error').textContent.includes({json.dumps(reason)})")
        time.sleep(0.3)
        assert listener.messages(KEYS.hmi_instruction, since) == [], typed
        page.click(".tool[data-kind=avoid]")
    since = time.monotonic()
    page.click(".tool[data-kind=avoid]")
    page.fill("#lifetime", "45")
    cx, cy = _client_xy(page, *PLACES["avoid"])
    page.mouse.click(cx, cy)
    assert wait_for(lambda: listener.messages(KEYS.hmi_instruction, since), 3.0)
    (event,) = listener.messages(KEYS.hmi_instruction, since)
    assert (event.kind, event.op, event.ttl_s) == ("avoid", "add", 45.0)
    page.wait_for_function("[...document.querySelectorAll('#instructions li.active')].some("
                           "li => / s left/.test(li.textContent))")
    page.click("#instructions li.active button.cancel")
    page.close()


AREA = [(0.8, 9.0), (2.2, 9.0), (2.2, 13.0), (0.8, 13.0)]  # in the west strip (in view: the south edge is not), in order


def _area_by(page, corners, tap: bool) -> None:
    """Click (or tap) each corner, then close: a double click, or a tap on the first corner."""
    for x, y in corners:
        cx, cy = _client_xy(page, x, y)
        page.touchscreen.tap(cx, cy) if tap else page.mouse.click(cx, cy)
        time.sleep(0.05)  # two taps in quick succession would be a double tap
    fx, fy = _client_xy(page, *corners[0])
    if tap:
        time.sleep(0.4)
        page.touchscreen.tap(fx, fy)
    else:
        lx, ly = _client_xy(page, *corners[-1])
        page.mouse.dblclick(lx, ly)


@pytest.mark.parametrize("tap", [False, True], ids=["clicks", "touch"])
def test_an_area_drawn_by_clicks_or_by_touch_is_placed_a_crossed_one_refused_and_one_cancelled(system, tap):
    listener = system["listener"]
    page = _open(system, 3, has_touch=True)
    page.click(".tool[data-kind=been_here]")
    page.check("#shape-polygon")
    since = time.monotonic()
    _area_by(page, AREA, tap)
    assert wait_for(lambda: listener.messages(KEYS.hmi_instruction, since), 3.0), (page.inner_text("#error"), page.evaluate("window.srs.corners"))
    (event,) = listener.messages(KEYS.hmi_instruction, since)
    assert (event.kind, event.op, event.shape.kind) == ("been_here", "add", "polygon")
    np.testing.assert_allclose(event.shape.points, AREA, atol=0.15)
    # Corners out of order: the outline crosses itself, the page says so and nothing is sent.
    since = time.monotonic()
    _area_by(page, [AREA[0], AREA[2], AREA[1], AREA[3]], tap)
    page.wait_for_function("document.getElementById('error').textContent.includes('crosses itself')")
    time.sleep(0.3)
    assert listener.messages(KEYS.hmi_instruction, since) == []
    # Two corners, then Cancel area: nothing drawn remains, nothing is sent.
    since = time.monotonic()
    for x, y in AREA[:2]:
        cx, cy = _client_xy(page, x, y)
        page.touchscreen.tap(cx, cy) if tap else page.mouse.click(cx, cy)
        time.sleep(0.4)
    assert page.evaluate("window.srs.corners.length") == 2
    page.click("#cancel-area")
    assert page.evaluate("window.srs.corners.length") == 0
    time.sleep(0.3)
    assert listener.messages(KEYS.hmi_instruction, since) == []
    page.click("#instructions li.active button.cancel")
    page.close()


def test_all_five_instructions_can_be_placed_from_the_keyboard_alone(system):
    listener = system["listener"]
    page = _open(system, 3)
    for kind, (x, y) in PLACES.items():
        since = time.monotonic()
        page.focus(f".tool[data-kind={kind}]")
        page.keyboard.press("Enter")  # a focused button is pressed with Enter
        page.focus("#place-x")
        for value in (x, y, 2.0):  # x, y, radius: each field's old value replaced, then Tab to the next
            page.keyboard.press("Control+A")
            page.keyboard.type(str(value))
            page.keyboard.press("Tab")
        page.focus("#place-r")
        page.keyboard.press("Enter")  # submits the form
        assert wait_for(lambda: listener.messages(KEYS.hmi_instruction, since), 3.0), (kind, page.inner_text("#error"))
        (event,) = listener.messages(KEYS.hmi_instruction, since)
        assert (event.kind, event.shape.x, event.shape.y, event.shape.r) == (kind, x, y, 2.0)
        page.focus(f".tool[data-kind={kind}]")
        page.keyboard.press("Enter")  # the tool off again
    page.wait_for_function("document.querySelectorAll('#instructions li.active').length >= 5")
    for _ in range(5):
        page.focus("#instructions li.active button.cancel")
        page.keyboard.press("Enter")
        time.sleep(0.3)
    page.close()


def test_level_1_hides_the_path_the_belief_and_the_tools_even_on_the_wire(system):
    frames: list = []
    page = _open(system, 1, frames)
    page.wait_for_function("window.srs.frames > 3")
    assert page.is_hidden("#tools") and page.inner_text("#level") == "1"
    views = [json.loads(f) for f in frames if isinstance(f, str) and '"type": "view"' in f]
    assert len(views) >= 3
    for view in views:
        assert {"person", "robot", "explored"} <= set(view)
        assert not {"path", "robot_explored", "robot_claimed", "instructions"} & set(view) and view["tools"] == []
    assert not any('"path"' in f for f in frames if isinstance(f, str))
    page.close()


def _pixel(page, x: float, y: float) -> list[int]:
    return page.evaluate("""([x, y]) => { const [px, py] = toCanvas(x, y);
        return Array.from(document.getElementById('map').getContext('2d').getImageData(Math.round(px), Math.round(py), 1, 1).data); }""",
                         [x, y])


def test_the_robots_belief_of_where_you_searched_is_shaded_on_the_page(system):
    from services.params import load_config
    from common.world.maps import load_map
    from common.world.map_source import search_grid_for

    listener = system["listener"]
    search = search_grid_for(load_map("plaza"), load_config(None, [])["search"])
    page = _open(system, 3)
    assert page.is_hidden("#legend-partner-searched")
    spot = (1.5, 8.0)  # the west strip, away from the robot, the person and the placed instructions
    before = _pixel(page, *spot)
    west = (search.centers[:, 0] < 4.0).astype(np.uint8) * 255
    plain = dict(stamp=0.0, grid_hash=search.hash, explored=np.ones(search.n_cells, np.uint8),
                 claimed=np.zeros(search.n_cells, np.uint8), progress=1.0)
    listener.bus.publish(KEYS.explorer_map, ExplorationMap(**plain, partner_searched=west))
    try:
        page.wait_for_function("window.srs.frame.robot_partner_searched !== undefined", timeout=10000)
        page.wait_for_function("window.srs.frames > 0")  # drawn after the frame arrived
        time.sleep(0.3)
        after = _pixel(page, *spot)
        assert after[0] - after[2] > before[0] - before[2] + 20, (before, after)  # more orange than before
        assert page.is_visible("#legend-partner-searched")
    finally:
        listener.bus.publish(KEYS.explorer_map, ExplorationMap(**plain))  # as the other tests expect it
        page.close()


def test_a_person_the_robot_lost_is_told_so_and_names_their_track_from_the_keyboard_or_the_map(system):
    listener = system["listener"]
    page = _open(system, 3)
    assert page.is_hidden("#partner")  # no tracker has spoken yet
    seen = PeopleTracks(stamp=0.0, partner_id=-1, tracks=[
        PersonTrack(track_id=4, x=1.5, y=8.0, vx=0.0, vy=0.0), PersonTrack(track_id=7, x=28.5, y=11.0, vx=0.0, vy=0.0)])
    listener.bus.publish(KEYS.tracker_people, seen)
    page.wait_for_selector("#partner.lost", timeout=15000)  # after hmi.partner_lost_after without a partner
    assert "has lost you" in page.inner_text("#partner-state")
    since = time.monotonic()
    page.select_option("#partner-track", "4")
    page.focus("#partner-me")
    page.keyboard.press("Enter")
    assert wait_for(lambda: listener.messages(KEYS.tracker_partner, since), 5.0), "no PartnerChoice on the bus"
    choice = listener.messages(KEYS.tracker_partner, since)[-1]
    assert choice.track_id == 4 and choice.source == "hmi/h1"
    page.wait_for_function("document.getElementById('partner-error').textContent.includes('#4')")
    # On the map: pick mode, then a click next to #7.
    since = time.monotonic()
    page.click("#partner-pick")
    page.mouse.click(*_client_xy(page, 28.2, 11.3))
    assert wait_for(lambda: listener.messages(KEYS.tracker_partner, since), 5.0)
    assert listener.messages(KEYS.tracker_partner, since)[-1].track_id == 7
    # A track the robot does not see is refused, visibly, and nothing goes to the tracker.
    since = time.monotonic()
    page.evaluate("thatIsMe(99)")
    page.wait_for_function("document.getElementById('partner-error').textContent.includes('does not see a track #99')")
    time.sleep(0.3)
    assert not listener.messages(KEYS.tracker_partner, since)
    page.close()


def test_closing_the_tab_stops_the_avatar(system):
    listener = system["listener"]
    page = _open(system, 3)
    _hold(page, "KeyA", 0.8)  # west, back the way it came
    closed_at = time.monotonic()
    page.close()
    assert wait_for(lambda: any(c.vx == 0 and c.vy == 0 for c in listener.messages(KEYS.human_cmd_vel, closed_at)), 1.0)
    time.sleep(0.6)
    stopped = listener.partner()
    time.sleep(0.5)
    assert np.hypot(*(listener.partner() - stopped)) < 0.02


def _stats(url: str) -> dict:
    with urllib.request.urlopen(url.replace("/?token=", "/api/stats?token="), timeout=5) as response:
        return json.load(response)


def test_without_the_token_the_page_is_refused(system):
    page = system["browser"].new_page()
    url = system["urls"][3]
    response = page.goto(url.split("?")[0])
    assert response.status == 401 and "access token" in page.inner_text("body")
    page.goto(url)  # the token once: the page, at its address without the token, kept by a cookie
    page.wait_for_function("document.getElementById('map').dataset.loaded === '1'", timeout=10000)
    assert page.url == url.split("?")[0]
    assert page.goto(page.url).status == 200
    page.close()


class _OtherSite:
    """Another site's page, from another port of the same host (so sharing the host's cookies), served
    for real: a page the browser did not load from this host is not let at the loopback at all."""

    def __init__(self):
        class Page(http.server.BaseHTTPRequestHandler):
            def do_GET(self):
                body = b"<html><body>another site</body></html>"
                self.send_response(200)
                self.send_header("Content-Type", "text/html")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args):
                pass

        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Page)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self):
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(5)


def test_a_page_of_another_origin_cannot_open_the_websocket_even_with_the_cookie(system):
    url = system["urls"][3]
    context = system["browser"].new_context()
    other = _OtherSite()
    try:
        page = context.new_page()
        page.goto(url)  # the person's page: its cookie is in this browser now
        page.wait_for_function("window.srs.frames > 1", timeout=10000)
        before = _stats(url)["refused_origin"]
        intruder = context.new_page()
        intruder.goto(other.url)
        outcome = intruder.evaluate("""(target) => new Promise((done) => {
            const ws = new WebSocket(target);
            ws.onopen = () => done("open");
            ws.onclose = () => done("refused");
        })""", f"ws://{urlsplit(url).netloc}/ws")
        assert outcome == "refused"
        assert _stats(url)["refused_origin"] == before + 1, {k: v for k, v in _stats(url).items() if "refused_" in k}
    finally:
        context.close()
        other.close()


def test_the_persons_page_latches_the_estop_and_only_the_operators_releases_it(system):
    listener, url = system["listener"], system["urls"][3]
    person = _open(system, 3)
    assert person.inner_text("#role") == "person"
    since = time.monotonic()
    before = _stats(url)["refused_role"]
    person.click("#estop")
    assert wait_for(lambda: [m.latched for m in listener.messages(KEYS.planner_estop, since)] == [True], 5.0)
    person.wait_for_function("document.getElementById('estop').textContent === 'E-STOP LATCHED'", timeout=5000)
    person.click("#release")
    person.wait_for_function("document.getElementById('safety-message').textContent.includes("
                             "\"releasing the e-stop needs the operator's page\")", timeout=5000)
    person.click("#pause")
    person.wait_for_function("document.getElementById('control-message').textContent.includes("
                             "'need the operator')", timeout=5000)
    time.sleep(0.5)  # a release that went out would be on the bus by now
    assert [m.latched for m in listener.messages(KEYS.planner_estop, since)] == [True]
    assert _stats(url)["refused_role"] == before + 2
    person.close()

    operator = system["browser"].new_page()
    operator.goto(system["urls"]["operator"])
    operator.wait_for_function("window.srs.frames > 1", timeout=10000)
    assert operator.inner_text("#role") == "operator"
    operator.click("#release")
    assert wait_for(lambda: [m.latched for m in listener.messages(KEYS.planner_estop, since)] == [True, False], 5.0)
    assert operator.inner_text("#safety-message") == ""
    operator.close()
