"""The HMI's pure parts: View by level, the instruction manager, teleop limits, and the server's websocket.

The websocket test runs the real aiohttp server in-process as the adapter of the HMI core's service
loop on a real bus (the test router): the topics come from a peer's latest values, the frames are
what a page would get, and the loop's tap records everything the HMI publishes.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import io
import json
import math
import threading

import numpy as np
import pytest
from aiohttp import ClientSession
from PIL import Image

import common.contract.params  # noqa: F401  (declares [search])
import services.hmi.params  # noqa: F401  (declares [hmi])
from common.contract import codec
from common.contract.clock import WallClock
from common.contract.config import load_config
from common.contract.keys import Keys
from common.runtime.node import ServiceLoop, wait_for
from common.runtime.pacing import FollowClock
from common.transport.bus import Bus
from common.world.map_source import search_grid_for
from common.world.maps import load_map
from common.contract.messages import (
    EpisodeState,
    ExplorationMap,
    HumanCommand,
    Instruction,
    InstructionStatus,
    Path,
    PersonTruth,
    Pose2D,
    Shape,
    SourceInfo,
    SourceSet,
    Truth,
)
from services.hmi.core import HmiCore, clamp_speed
from services.hmi.instructions import InstructionLimits, InstructionManager
from services.hmi.server import HmiServer, control_request, parse_shape
from services.hmi.view import build_view, level_for, map_frame, pack_bits, to_frame, unpack_bits, unpack_levels

KEYS = Keys()
# The paper's five instructions, the built-in kinds of common.contract.instructions, in their order.
INSTRUCTION_KINDS = ("go_to", "pass_through", "avoid", "going_to", "been_here")
HIDDEN_AT_LEVEL_1 = ("path", "robot_explored", "robot_claimed", "robot_partner_searched", "robot_progress", "instructions")


@pytest.fixture(scope="module")
def plaza():
    grid = load_map("plaza")
    cfg = load_config(None, [], sections=["search", "hmi"])
    return grid, search_grid_for(grid, cfg["search"]), cfg


def truth_for(search, explored_ids=(), person=(13.0, 17.5), robot=(13.0, 16.5), stamp=1.0) -> Truth:
    explored = np.zeros(search.n_cells, dtype=np.uint8)
    explored[list(explored_ids)] = 2
    return Truth(stamp=stamp, robot=Pose2D(stamp=stamp, x=robot[0], y=robot[1], theta=0.0),
                 people=[PersonTruth("partner", person[0], person[1], 0.0, 0.0, 0.0, True),
                         PersonTruth("walker0", 2.0, 2.0, 0.0, 0.0, 0.0, False)],
                 grid_hash=search.hash, explored=explored, progress=len(explored_ids) / search.n_cells)


def belief_for(search, explored_ids=(0, 1, 2), partner_searched=None) -> ExplorationMap:
    explored = np.zeros(search.n_cells, dtype=np.uint8)
    explored[list(explored_ids)] = 1
    extra = {} if partner_searched is None else {"partner_searched": partner_searched}
    return ExplorationMap(stamp=1.0, grid_hash=search.hash, explored=explored, claimed=np.zeros(search.n_cells, np.uint8),
                          progress=len(explored_ids) / search.n_cells, **extra)


PATH = Path(stamp=1.0, points=np.array([[13.0, 16.5], [13.0, 12.0], [20.0, 11.0]]), length_m=12.0, goal_kind="search")


def manager(grid, **limits) -> InstructionManager:
    return InstructionManager(grid, KEYS, InstructionLimits(**limits), id_prefix="h1-t")


# --- View ---------------------------------------------------------------------------------------------


def test_level_1_view_has_progress_avatar_robot_and_nothing_of_the_robots_mind(plaza):
    grid, search, _ = plaza
    entries = manager(grid).entries()
    view = build_view(level=1, search=search, truth=truth_for(search, [5, 6, 7]), explorer_map=belief_for(search),
                      path=PATH, instructions=entries, detection_radius=5.0)
    assert (view.person.x, view.person.y) == (13.0, 17.5)  # the partner, not the passer-by
    assert (view.robot.x, view.robot.y) == (13.0, 16.5)
    assert np.flatnonzero(view.joint_explored).tolist() == [5, 6, 7]
    assert view.progress == pytest.approx(3 / search.n_cells)
    assert view.path is None and view.robot_explored is None and view.tools == ()
    frame = to_frame(view)
    assert not set(HIDDEN_AT_LEVEL_1) & set(frame)
    assert np.flatnonzero(unpack_bits(frame["explored"], search.n_cells)).tolist() == [5, 6, 7]
    json.dumps(frame)  # the page gets JSON


def test_the_robots_belief_of_the_persons_search_is_shown_from_level_2_in_four_shades(plaza):
    grid, search, _ = plaza
    scaled = np.zeros(search.n_cells, dtype=np.uint8)
    scaled[[3, 4, 5, 6]] = [1, 85, 170, 255]  # p = 1/255, 1/3, 2/3, 1
    belief = belief_for(search, partner_searched=scaled)
    hidden = to_frame(build_view(level=1, search=search, truth=truth_for(search), explorer_map=belief))
    assert "robot_partner_searched" not in hidden
    frame = to_frame(build_view(level=2, search=search, truth=truth_for(search), explorer_map=belief))
    levels = unpack_levels(frame["robot_partner_searched"], search.n_cells)
    assert levels[[3, 4, 5, 6]].tolist() == [1, 1, 2, 3] and np.count_nonzero(levels) == 4
    # Without theory of mind the explorer sends none, and the page draws none.
    plain = to_frame(build_view(level=2, search=search, truth=truth_for(search), explorer_map=belief_for(search)))
    assert "robot_partner_searched" not in plain and "robot_explored" in plain


def test_level_2_adds_belief_and_path_level_3_adds_the_instructions(plaza):
    grid, search, _ = plaza
    m = manager(grid)
    placed = m.add("avoid", Shape("circle", x=20.0, y=11.0, r=2.0), now=1.0, level=3)
    sources = SourceSet(stamp=1.0, sources=[SourceInfo("s1", "uniform", "repulsive", "both", "cumulative", 1.0,
                                                       placed.instruction.shape, origin=placed.instruction.id)])
    kwargs = dict(search=search, truth=truth_for(search), explorer_map=belief_for(search, [0, 1]), path=PATH,
                  instructions=m.entries(), sources=sources)
    two = build_view(level=2, **kwargs)
    assert np.flatnonzero(two.robot_explored).tolist() == [0, 1]
    assert two.path.tolist() == PATH.points.tolist()
    assert two.instructions == () and "instructions" not in to_frame(two)
    three = to_frame(build_view(level=3, **kwargs))
    assert three["tools"] == list(INSTRUCTION_KINDS)
    assert [(i["kind"], i["active"], i["in_planner"]) for i in three["instructions"]] == [("avoid", True, True)]
    assert three["path"] == PATH.points.tolist()


def test_a_grid_mismatch_shows_no_exploration_and_says_why(plaza):
    _, search, _ = plaza
    truth = truth_for(search)
    truth.grid_hash = "another-grid"
    view = build_view(level=2, search=search, truth=truth, explorer_map=belief_for(search))
    assert view.joint_explored is None and "explored" not in to_frame(view)
    assert any("search grid" in note for note in view.notes)


def test_a_person_or_robot_outside_the_map_is_not_shown_and_the_note_says_why(plaza):
    """A truth with the partner at 4.6e18 m (found by fuzzing: the participant walked from there, overflowing)."""
    _, search, _ = plaza
    view = build_view(level=1, search=search, truth=truth_for(search, person=(4.6e18, 17.5), robot=(1e300, 0.0)))
    assert view.person is None and view.robot is None
    assert any("outside the map" in note for note in view.notes)


def test_the_setup_chooses_the_level_unless_fixed():
    assert level_for("collab_l1", 3) == 1
    assert level_for("collab_l2", 1) == 2
    assert level_for("person_only", 3) == 1  # alone: no robot to see or instruct
    assert level_for("robot_only", 2) == 2
    assert level_for("collab_l1", 3, follow_setup=False) == 3
    with pytest.raises(ValueError):
        level_for(None, 4)


def test_packed_bits_round_trip_and_the_map_frame_is_the_map(plaza):
    grid, search, _ = plaza
    mask = np.random.default_rng(1).random(search.n_cells) < 0.3
    assert np.array_equal(unpack_bits(pack_bits(mask), search.n_cells), mask)
    frame = map_frame(grid, search)
    image = np.asarray(Image.open(io.BytesIO(base64.b64decode(frame["png"]))))
    assert image.shape == grid.shape
    assert np.array_equal(image[::-1] == 255, grid.free)  # image row 0 is the top
    ny, nx = frame["cells"]["shape"]
    assert np.array_equal(unpack_bits(frame["cells"]["explorable"], ny * nx).reshape(ny, nx), search.explorable)
    assert frame["cells"]["hash"] == search.hash and frame["origins"]["A"][:2] == [13.0, 16.5]


# --- instructions -------------------------------------------------------------------------------------


def test_each_valid_instruction_publishes_the_event_and_the_latched_set(plaza):
    grid, _, _ = plaza
    m = manager(grid)
    for n, kind in enumerate(INSTRUCTION_KINDS, start=1):
        result = m.add(kind, Shape("circle", x=1.5, y=1.5 + n, r=1.0), now=10.0, level=3, ttl_s=30.0)
        assert result.ok, result.error
        (k1, event), (k2, current) = result.outputs
        assert (k1, k2) == (KEYS.hmi_instruction, KEYS.hmi_instructions)
        assert (event.kind, event.op, event.id, event.ttl_s, event.stamp) == (kind, "add", f"h1-t-{n}", 30.0, 10.0)
        assert [i.id for i in current.instructions] == [f"h1-t-{i}" for i in range(1, n + 1)]
        for _, msg in result.outputs:  # what goes on the bus passes the codec's validation
            assert codec.decode(codec.encode(msg), type(msg)).stamp == 10.0
    area = m.add("been_here", Shape("polygon", points=np.array([[1.0, 1.0], [6.0, 1.0], [6.0, 2.5]])), now=11.0, level=3)
    assert area.ok and area.instruction.shape.kind == "polygon"


@pytest.mark.parametrize("kind, shape, level, reason", [
    ("go_to", Shape("circle", x=5.0, y=5.0, r=1.0), 2, "level 2"),
    ("look_at", Shape("circle", x=1.5, y=1.5, r=1.0), 3, "unknown instruction"),
    ("avoid", Shape("circle", x=13.0, y=11.0, r=0.1), 3, "radius 0.10 m is outside"),
    ("avoid", Shape("circle", x=13.0, y=11.0, r=25.0), 3, "radius 25.00 m is outside"),
    ("avoid", Shape("circle", x=40.0, y=11.0, r=2.0), 3, "outside the map"),
    ("avoid", Shape("circle", x=math.nan, y=11.0, r=2.0), 3, "not a number"),
    ("go_to", Shape("circle", x=7.0, y=6.0, r=1.0), 3, "inside an obstacle"),
    ("pass_through", Shape("polygon", points=np.array([[1.0, 1.0], [2.0, 1.0], [2.0, 2.0]])), 3, "give a circle"),
    ("been_here", Shape("polygon", points=np.array([[1.0, 1.0], [2.0, 1.0]])), 3, "3 to 64 points"),
    ("been_here", Shape("polygon", points=np.array([[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]])), 3, "degenerate"),
    ("been_here", Shape("polygon", points=np.array([[1.0, 1.0], [6.0, 1.0], [1.0, 2.5], [6.0, 2.5]])), 3, "crosses itself"),
    ("avoid", Shape("polygon", points=np.random.default_rng(0).uniform(1.0, 5.0, (10_000, 2))), 3, "3 to 64 points"),
    ("going_to", Shape("polygon", points=np.array([[1.0, 1.0], [35.0, 1.0], [3.0, 5.0]])), 3, "outside the map"),
])
def test_an_invalid_instruction_is_refused_with_a_reason_and_publishes_nothing(plaza, kind, shape, level, reason):
    grid, _, _ = plaza
    m = manager(grid)
    result = m.add(kind, shape, now=1.0, level=level)
    assert not result.ok and reason in result.error
    assert list(result.outputs) == [] and m.entries() == [] and m.stats()["rejected"] == 1


def test_lifetimes_mean_what_people_mean_and_a_wrong_one_is_refused_with_the_reason(plaza):
    grid, _, _ = plaza
    m = manager(grid, default_ttl=120.0, max_ttl=3600.0)
    places = {"go_to": (1.5, 11.0), "pass_through": (13.0, 22.5), "been_here": (13.0, 1.5), "avoid": (21.0, 11.0),
              "going_to": (28.5, 11.0)}
    given = {kind: m.add(kind, Shape("circle", x=x, y=y, r=1.0), now=0.0, level=3).instruction
             for kind, (x, y) in places.items()}
    # Orders last until done, what was searched the episode long; the informative rest the page's default.
    assert {k: i.ttl_s for k, i in given.items()} == {"go_to": 0.0, "pass_through": 0.0, "been_here": 0.0,
                                                      "avoid": 120.0, "going_to": 120.0}
    assert [i.id for i in m.tick(10_000.0)[-1][1].instructions] == [given[k].id for k in ("go_to", "pass_through",
                                                                                            "been_here")]
    for ttl, reason in ((-1.0, ">= 0"), (1e12, "longer than 3600 s"), (math.nan, ">= 0"), (math.inf, ">= 0")):
        before = m.entries()
        result = m.add("avoid", Shape("circle", x=21.0, y=11.0, r=1.0), now=1.0, level=3, ttl_s=ttl)
        assert not result.ok and reason in result.error and list(result.outputs) == [] and m.entries() == before
    chosen = m.add("avoid", Shape("circle", x=21.0, y=11.0, r=1.0), now=1.0, level=3, ttl_s=45.0).instruction
    assert chosen.ttl_s == 45.0


def test_cancel_expiry_and_the_periodic_republication(plaza):
    grid, _, _ = plaza
    m = manager(grid, republish_period=1.0)
    keep = m.add("avoid", Shape("circle", x=13.0, y=11.0, r=2.0), now=0.0, level=3, ttl_s=0.0).instruction
    short = m.add("going_to", Shape("circle", x=20.0, y=11.0, r=2.0), now=0.0, level=3, ttl_s=5.0).instruction
    assert m.tick(0.5) == []  # nothing changed, republished at t=0 already
    assert [k for k, _ in m.tick(1.0)] == [KEYS.hmi_instructions]  # periodic
    expired = m.tick(5.0)
    assert [(k, getattr(msg, "op", None)) for k, msg in expired] == [(KEYS.hmi_instruction, "cancel"), (KEYS.hmi_instructions, None)]
    assert expired[0][1].id == short.id and [i.id for i in expired[1][1].instructions] == [keep.id]
    cancelled = m.cancel(keep.id, now=6.0)
    assert cancelled.ok and cancelled.outputs[0][1].op == "cancel" and cancelled.outputs[1][1].instructions == []
    assert not m.cancel(keep.id, now=7.0).ok  # twice: a clear error
    assert [e.statuses["hmi"][0] for e in m.entries()] == ["cancelled", "expired"]  # shown in the order given


def test_a_manager_that_never_instructed_stays_silent(plaza):
    grid, _, _ = plaza
    m = manager(grid)
    assert m.tick(0.0) == [] and m.tick(10.0) == [] and m.clear(11.0) == []
    m.add("avoid", Shape("circle", x=13.0, y=11.0, r=2.0), now=12.0, level=3)
    assert [k for k, _ in m.clear(13.0)] == [KEYS.hmi_instruction, KEYS.hmi_instructions]
    assert [k for k, _ in m.tick(14.5)] == [KEYS.hmi_instructions]  # from now on it owns the set


def test_consumer_answers_are_shown_and_end_the_instruction_when_final(plaza):
    grid, _, _ = plaza
    m = manager(grid)
    go = m.add("go_to", Shape("circle", x=1.5, y=1.5, r=1.0), now=0.0, level=3).instruction
    claim = m.add("going_to", Shape("circle", x=20.0, y=11.0, r=2.0), now=0.0, level=3).instruction
    assert m.on_status(InstructionStatus(1.0, go.id, "planner", "accepted"), 1.0) == []
    # The planner refusing an explorer instruction is not the owner's answer: it stays active.
    assert m.on_status(InstructionStatus(1.0, claim.id, "planner", "refused", "not mine"), 1.0) == []
    refused = m.on_status(InstructionStatus(1.0, claim.id, "explorer", "refused", "area not explorable"), 1.0)
    assert [i.id for i in refused[0][1].instructions] == [go.id]
    completed = m.on_status(InstructionStatus(3.0, go.id, "planner", "completed"), 3.0)
    assert completed[0][1].instructions == []
    entries = {e.instruction.id: e for e in m.entries()}
    assert entries[claim.id].statuses["explorer"] == ("refused", "area not explorable")
    assert entries[go.id].statuses["planner"] == ("completed", "")
    assert m.on_status(InstructionStatus(3.0, "h9-1", "planner", "accepted"), 3.0) == []
    assert m.stats()["unknown_status"] == 1


def test_active_instructions_are_bounded_and_history_is_trimmed(plaza):
    grid, _, _ = plaza
    m = manager(grid, max_active=2, history=1)
    for _ in range(2):
        assert m.add("avoid", Shape("circle", x=13.0, y=11.0, r=2.0), now=0.0, level=3).ok
    third = m.add("avoid", Shape("circle", x=13.0, y=11.0, r=2.0), now=0.0, level=3)
    assert not third.ok and "cancel one first" in third.error
    m.clear(1.0)
    assert len(m.entries()) == 1 and m.active() == []


def test_estop_latches_and_releases(plaza):
    grid, _, _ = plaza
    (key, latched), = manager(grid).estop(True, 2.0)
    (_, released), = manager(grid).estop(False, 3.0)
    assert key == KEYS.planner_estop and latched.latched and not released.latched and latched.source == "hmi/h1"


# --- teleop ----------------------------------------------------------------------------------------------


def test_commands_are_clamped_to_the_top_speed_and_nonsense_stops():
    assert clamp_speed(3.0, 4.0, 1.0) == pytest.approx((0.6, 0.8))
    assert clamp_speed(0.3, -0.4, 1.0) == (0.3, -0.4)
    assert clamp_speed(math.nan, 1.0, 1.0) == (0.0, 0.0)
    assert clamp_speed(math.inf, 0.0, 1.0) == (0.0, 0.0)


def test_page_requests_are_parsed_or_refused_with_the_reason():
    assert parse_shape({"kind": "circle", "x": 1, "y": 2, "r": 3}).r == 3.0
    assert parse_shape({"kind": "polygon", "points": [[0, 0], [1, 0], [0, 1]]}).points.shape == (3, 2)
    for bad in ({"kind": "square"}, {"kind": "polygon", "points": [1, 2]}, [1, 2]):
        with pytest.raises(ValueError):
            parse_shape(bad)
    assert control_request({"op": "reset", "origin": "B", "seed": 4, "setup": "person_only"}).origin == "B"
    for bad in ({"op": "explode"}, {"op": "reset", "setup": "robot_party"}, {"op": "reset", "seed": -1}):
        with pytest.raises(ValueError):
            control_request(bad)


# --- the server's websocket, in-process --------------------------------------------------------------------


async def _session_frames(server: HmiServer, requests: list[dict], wait_views: int = 3) -> list[dict]:
    got = []
    async with ClientSession() as session:
        async with session.ws_connect(server.url + "ws", params={"token": server.access.token}) as ws:
            for request in requests:
                await ws.send_str(json.dumps(request))
            while sum(1 for f in got if f["type"] == "view") < wait_views or \
                    sum(1 for f in got if f["type"] == "result") < sum(1 for r in requests if r["type"] != "cmd"):
                got.append(json.loads((await asyncio.wait_for(ws.receive(), 5.0)).data))
    return got


@contextlib.contextmanager
def serving(plaza, bus_config, level: int = 3, **hmi_values):
    """The HMI's service loop with its server on a free port, on the test router: (server, published)."""
    grid, search, cfg = plaza
    hmi = dict(cfg["hmi"], port=0, level=level, level_from_setup=False, view_hz=20.0, **hmi_values)
    # The view's topics as their publishers' latest values: the HMI fetches them before its first frame.
    peer = Bus(bus_config, "test", "inputs", KEYS)
    inputs = ((KEYS.sim_truth, truth_for(search, [3, 4])), (KEYS.explorer_map, belief_for(search)),
              (KEYS.planner_path, PATH), (KEYS.episode_state, EpisodeState(1.0, "ep1", "running", setup="collab_l1")))
    for key, msg in inputs:
        peer.serve_latest(key)
        peer.publish(key, msg)
    core = HmiCore(grid, search, KEYS, hmi, id_prefix="h1-ws")
    server = HmiServer(core, grid, search, hmi)
    loop = ServiceLoop(core, Bus(bus_config, "hmi", "h1", KEYS), KEYS, FollowClock(WallClock()), adapters=[server])
    published: list = []
    loop.taps.append(lambda key, msg: published.append((key, msg)))
    thread = threading.Thread(target=loop.run, daemon=True)
    thread.start()
    try:
        assert wait_for(lambda: server.url, 10.0), "the page is not served"
        for key, msg in inputs:  # again, as their publishers would: a fetch at start may time out on a loaded machine
            peer.publish(key, msg)
        yield server, published
    finally:
        loop.stop.set()
        thread.join(10.0)
        loop.bus.close()
        peer.close()
    assert not thread.is_alive()


def _serve(plaza, bus_config, level: int, requests: list[dict]):
    with serving(plaza, bus_config, level) as (server, published):
        frames = asyncio.run(_session_frames(server, requests))
    return frames, published


def test_level_1_frames_carry_no_path_and_no_belief_and_refuse_instructions(plaza, bus_config):
    frames, published = _serve(plaza, bus_config, 1, [{"type": "place", "kind": "go_to", "shape": {"kind": "circle", "x": 1.5, "y": 1.5, "r": 1}}])
    kinds = [f["type"] for f in frames]
    assert kinds[:2] == ["map", "config"]
    views = [f for f in frames if f["type"] == "view"]
    assert views and all(not set(HIDDEN_AT_LEVEL_1) & set(v) and v["tools"] == [] for v in views)
    assert all("person" in v and "robot" in v and "explored" in v for v in views)
    result = next(f for f in frames if f["type"] == "result")
    assert not result["ok"] and "level 1" in result["error"]
    assert not [m for _, m in published if isinstance(m, Instruction)]
    # A page that neither drove nor instructed publishes nothing, not even on closing: it may be a
    # spectator beside the person (or the virtual participant) who owns h1's avatar and instructions.
    assert published == []


def test_level_3_socket_places_cancels_stops_and_zeroes_on_close(plaza, bus_config):
    requests = [{"type": "cmd", "vx": 3.0, "vy": 4.0},
                {"type": "place", "kind": "avoid", "shape": {"kind": "circle", "x": 13.0, "y": 11.0, "r": 2.0}},
                {"type": "cancel", "id": "h1-ws-1"},
                {"type": "estop", "latched": True},
                {"type": "place", "kind": "avoid", "shape": {"kind": "circle", "x": 13.0, "y": 11.0, "r": 99.0}},
                {"type": "nonsense"}]
    frames, published = _serve(plaza, bus_config, 3, requests)
    results = [(f.get("request"), f["ok"]) for f in frames if f["type"] == "result"]
    assert results == [("place", True), ("cancel", True), ("estop", True), ("place", False), (None, False)]
    commands = [m for k, m in published if k == KEYS.human_cmd_vel]
    assert (commands[0].vx, commands[0].vy) == pytest.approx((0.6, 0.8))  # clamped to 1 m/s
    assert isinstance(commands[-1], HumanCommand) and (commands[-1].vx, commands[-1].vy) == (0.0, 0.0)  # closed: stop
    events = [(m.op, m.id) for k, m in published if k == KEYS.hmi_instruction]
    assert events == [("add", "h1-ws-1"), ("cancel", "h1-ws-1")]
    assert [m.latched for k, m in published if k == KEYS.planner_estop] == [True]
    views = [f for f in frames if f["type"] == "view"]
    assert views[-1]["tools"] == list(INSTRUCTION_KINDS) and "path" in views[-1] and "robot_explored" in views[-1], \
        [sorted(v) for v in views]


def test_the_episode_clock_runs_between_state_messages_and_stops_when_paused(plaza):
    _, search, _ = plaza
    running = EpisodeState(stamp=10.0, episode_id="ep1", phase="running", elapsed=5.0, timeout=6.0)
    frame = to_frame(build_view(level=1, search=search, truth=truth_for(search), episode=running, now=10.5))
    assert frame["episode"]["elapsed"] == pytest.approx(5.5)
    assert to_frame(build_view(level=1, search=search, truth=None, episode=running, now=20.0))["episode"]["elapsed"] == 6.0
    paused = EpisodeState(stamp=10.0, episode_id="ep1", phase="paused", elapsed=5.0)
    assert to_frame(build_view(level=1, search=search, truth=None, episode=paused, now=20.0))["episode"]["elapsed"] == 5.0


def test_a_port_in_use_is_a_clear_error_and_the_service_ends(router_endpoint):
    import socket
    import subprocess

    from tests.conftest import REPO, SRS

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = subprocess.run([*SRS, "hmi", "--map", "plaza", "--port", str(port), "--set", f'bus.connect=["{router_endpoint}"]'],
                              cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert f"srs hmi: error: cannot serve the page on 127.0.0.1:{port}" in proc.stderr
