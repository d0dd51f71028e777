"""Instruction kinds declared once (common.contract.instructions): the registry, and a new kind end to end.

The new kind is ``tests/kinds/inspect.py`` — one file — registered by one configuration line,
``--set instructions.kinds=["tests.kinds.inspect"]``, given to every process. Its shape rule (circles
of 2-6 m whose centre may lie in an obstacle) and its completion rule (the robot inside the circle,
facing its centre) are its own. End to end, with real processes over a real Zenoh router: the
simulator, explorer, planner and HMI on plaza; the page in Debian's chromium (Playwright) shows the
kind's tool and legend from the server and places one around the fountain; the planner publishes
its source in the SourceSet, the explorer claims its cells, the planner completes it once the robot
has driven in facing the fountain; the planner and explorer log into one Rerun recording (the test
adds the HMI's instruction set, as a viewer on the bus would), which is read back from the saved
.rrd.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest

import common.contract.params  # noqa: F401  (declares [instructions] and [search])
import services.hmi.params  # noqa: F401  (declares [hmi])
from common.contract import codec, instructions
from common.contract.config import ConfigError, load_config
from common.contract.instructions import InstructionKind, KindError, Motion, PlannerSource, ShapeRule
from common.contract.keys import Keys
from common.contract.messages import (EStop, ExplorationMap, Instruction, InstructionSet, InstructionStatus, PlannerStats,
                                      Pose2D, Shape, SourceSet)
from common.runtime.node import wait_for
from common.transport.bus import Bus, BusConfig, open_router
from common.transport.net import free_tcp_port
from common.viz.logger import ENV_RECORDING_ID, ENV_URL, VizLogger, new_recording_id
from common.viz.server import viewer_setup
from common.viz.style import SOURCE_COLORS
from common.world.map_source import search_grid_for
from common.world.maps import load_map
from services.hmi.instructions import InstructionLimits, InstructionManager
from tests.conftest import SRS, bus_overrides, stop_processes
from tests.test_hmi_browser import CHROMIUM, CHROMIUM_ARGS, _place, _wait_serving

REPO = Path(__file__).resolve().parents[1]
KEYS = Keys()
KIND_MODULE = "tests.kinds.inspect"
REGISTRATION = ["--set", f'instructions.kinds=["{KIND_MODULE}"]']
FIVE = ("go_to", "pass_through", "avoid", "going_to", "been_here")
FOUNTAIN = (13.0, 11.0)  # plaza's fountain (an obstacle of radius 1 m), south of origin A down the passage
INSPECT_RADIUS = 3.5


@pytest.fixture
def with_inspect():
    """The registry with the inspect kind loaded as a service loads it (its config); restored afterwards."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(instructions, "_KINDS", dict(instructions._KINDS))
        load_config(None, [f'instructions.kinds=["{KIND_MODULE}"]'])
        yield instructions.kind("inspect")


# --- the registry -------------------------------------------------------------------------------------

def test_the_five_kinds_of_the_paper_are_the_built_in_entries():
    assert instructions.names()[:5] == FIVE
    assert [k.consumers for k in map(instructions.kind, FIVE)] == [("planner",)] * 3 + [("explorer",)] * 2
    go_to = instructions.kind("go_to")
    assert (go_to.source.nature, go_to.source.sign, go_to.source.policy, go_to.source.tree_root) == ("final", "attractive", "sel", True)
    assert go_to.shapes == ShapeRule(polygon=False, free_centre=True) and go_to.completion is instructions.stayed_inside
    assert instructions.kind("pass_through").completion is instructions.driven_through
    assert instructions.kind("avoid").completion is None  # only cancel or expiry ends an avoid
    assert [instructions.kind(k).belief for k in ("going_to", "been_here")] == ["claim", "explored"]
    assert {u: instructions.for_participant(u).name for u in instructions.PARTICIPANT_USES} == {
        "claim_target": "going_to", "keep_robot_away": "avoid", "report_cleared": "been_here"}
    with pytest.raises(KindError, match="unknown instruction kind 'inspect'"):
        instructions.kind("inspect")


def test_a_kind_is_checked_when_declared_and_when_registered(with_inspect):
    source = PlannerSource("attractive", "sel", "final", "uniform", 1.0)
    with pytest.raises(KindError, match="snake_case"):
        InstructionKind("look-here", "Look", "Look here", (1, 2, 3), source=source)
    with pytest.raises(KindError, match="nobody acts on it"):
        InstructionKind("look", "Look", "Look here", (1, 2, 3))
    with pytest.raises(KindError, match="needs a source"):
        InstructionKind("look", "Look", "Look here", (1, 2, 3), belief="claim", completion=instructions.stayed_inside)
    with pytest.raises(KindError, match="colour"):
        InstructionKind("look", "Look", "Look here", (1, 2, 300), source=source)
    instructions.register(with_inspect)  # the same definition again: nothing happens
    with pytest.raises(KindError, match="declared twice"):
        instructions.register(InstructionKind("inspect", "Inspect", "Inspect", (0, 0, 0), source=source))
    with pytest.raises(KindError, match="already 'been_here'"):
        instructions.register(InstructionKind("seen", "Seen", "Seen", (0, 0, 0), belief="explored", participant="report_cleared"))


def test_messages_check_the_kind_against_the_registry_at_decode(with_inspect):
    wire = codec.encode(Instruction("i1", "h1", "inspect", "add", Shape("circle", x=13.0, y=11.0, r=3.0)))
    assert codec.decode(wire, Instruction).kind == "inspect"
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(instructions, "_KINDS", {k: v for k, v in instructions._KINDS.items() if k != "inspect"})
        with pytest.raises(codec.DecodeError, match=r"Instruction\.kind: 'inspect' is not one of 'go_to'"):
            codec.decode(wire, Instruction)


def test_a_kind_module_that_is_not_there_is_a_config_error_naming_it():
    with pytest.raises(ConfigError, match=r"instructions\.kinds.*cannot import instruction-kind module 'tests\.kinds\.nope'"):
        load_config(None, ['instructions.kinds=["tests.kinds.nope"]'])
    with pytest.raises(ConfigError, match="defines no KINDS"):
        load_config(None, ['instructions.kinds=["tests.conftest"]'])


def test_inspect_has_its_own_shape_rule_at_the_hmi(with_inspect):
    grid = load_map("plaza")
    manager = InstructionManager(grid, KEYS, InstructionLimits.from_section(load_config(None, [])["hmi"]), id_prefix="h1-t")
    fountain = Shape("circle", x=FOUNTAIN[0], y=FOUNTAIN[1], r=INSPECT_RADIUS)
    assert manager.add("go_to", fountain, now=0.0, level=3).error.endswith("the place is inside an obstacle")
    placed = manager.add("inspect", fountain, now=0.0, level=3)  # the thing to inspect may be an obstacle
    assert placed.ok and placed.instruction.ttl_s == 90.0  # the kind's default lifetime, not [hmi] default_ttl (120 s)
    small = manager.add("inspect", Shape("circle", x=1.5, y=11.0, r=1.0), now=0.0, level=3)
    assert small.error == "an inspect place needs a radius of at least 2 m, got 1.00 m"
    area = manager.add("inspect", Shape("polygon", points=np.array([[1.0, 10.0], [2.0, 10.0], [2.0, 12.0]])), now=0.0, level=3)
    assert area.error == "an inspect instruction is a place: give a circle, not an area"


def test_inspect_completes_once_the_robot_faces_the_centre_from_inside(with_inspect):
    place = Instruction("i1", "h1", "inspect", "add", Shape("circle", x=10.0, y=0.0, r=3.0))

    def motion(x: float, theta: float) -> Motion:
        return Motion(0.0, x, 0.0, theta, np.array([[x, 0.0]]), math.nan, {})

    rule = with_inspect.completion
    assert rule(place, motion(6.0, 0.0)) == ""  # facing it, but 4 m away: outside the circle
    assert rule(place, motion(7.5, 0.0)) == "the robot looked at the place"
    assert rule(place, motion(7.5, math.radians(40))) != "" and rule(place, motion(7.5, math.radians(50))) == ""
    assert rule(place, motion(7.5, math.pi)) == ""  # inside, but looking away


# --- a new kind end to end --------------------------------------------------------------------------------

class Bus_:
    """What the test hears on the bus, per key, in arrival order."""

    def __init__(self, endpoint: str):
        self.bus = Bus(BusConfig(connect=[endpoint], listen=["tcp/127.0.0.1:0"]), "test", "kinds", KEYS)
        self.lock = threading.Lock()
        self.got: dict[str, list] = {}
        for key, cls in ((KEYS.hmi_instruction, Instruction), (KEYS.hmi_instructions, InstructionSet),
                         (KEYS.instruction_status, InstructionStatus), (KEYS.planner_sources, SourceSet),
                         (KEYS.planner_stats, PlannerStats), (KEYS.explorer_map, ExplorationMap),
                         (KEYS.robot_pose, Pose2D)):
            self.bus.subscribe_decoded(key, cls, lambda k, msg, cls=cls: self._add(cls.__name__, msg))

    def _add(self, kind: str, msg) -> None:
        with self.lock:
            self.got.setdefault(kind, []).append(msg)

    def all(self, kind: str) -> list:
        with self.lock:
            return list(self.got.get(kind, []))

    def last(self, kind: str):
        got = self.all(kind)
        return got[-1] if got else None

    def statuses(self, iid: str, consumer: str) -> list[tuple[str, str]]:
        return [(s.state, s.reason) for s in self.all("InstructionStatus") if s.instruction_id == iid and s.consumer == consumer]


def _start(args: list[str], endpoint: str, log: Path, env: dict) -> subprocess.Popen:
    with open(log, "w") as out:
        return subprocess.Popen([*SRS, *args, *bus_overrides(endpoint), *REGISTRATION], stdout=out,
                                stderr=subprocess.STDOUT, env=env, cwd=REPO)


def _rows(path: Path, entity: str) -> list[dict]:
    """The logged rows of one entity in a saved recording, column name -> values (Rerun's own reader)."""
    import rerun.chunk

    rows = []
    for chunk in rerun.chunk.RrdReader(path).store().stream():
        if chunk.entity_path.strip("/") != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        columns = {name: batch.column(name).to_pylist() for name in batch.schema.names}
        rows += [{name: values[i] for name, values in columns.items()} for i in range(batch.num_rows)]
    return rows


def _packed(rgb: tuple[int, int, int]) -> int:
    return (rgb[0] << 24) | (rgb[1] << 16) | (rgb[2] << 8) | 255


@pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} is absent: browser tests skipped (apt-get install chromium)")
def test_a_kind_added_in_one_file_works_end_to_end(with_inspect, tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = open_router([endpoint])
    recording_id = new_recording_id()
    rrd = tmp_path / "inspect.rrd"
    server, url, finalize = viewer_setup("save", str(rrd), port=free_tcp_port(), log_dir=tmp_path / "rerun",
                                         recording_id=recording_id)
    plain = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(REPO), SRS_STATE_DIR=str(tmp_path / "state"))
    logged = dict(plain, **{ENV_URL: url, ENV_RECORDING_ID: recording_id})
    procs: list[subprocess.Popen] = []
    listener = viewer = None
    try:
        procs.append(_start(["sim", "--map", "plaza", "--setup", "collab_l3", "--mode", "coverage", "--timeout", "3600"],
                            endpoint, tmp_path / "sim.log", plain))
        procs.append(_start(["explorer", "--map", "plaza", "--set", "explorer.persist=false"], endpoint,
                            tmp_path / "explorer.log", logged))
        procs.append(_start(["hmi", "--map", "plaza", "--level", "3", "--port", "0"], endpoint, tmp_path / "hmi.log", plain))
        # The operator's page: the test also releases the e-stop, which the person's page may not.
        page_url = _wait_serving(procs[-1], tmp_path / "hmi.log", timeout=60.0, role="operator")
        listener = Bus_(endpoint)
        # Hold the robot at origin A until the instruction is placed: the planner starts with a latched e-stop.
        listener.bus.serve_latest(KEYS.planner_estop)
        listener.bus.publish(KEYS.planner_estop, EStop(stamp=0.0, latched=True, source="test", reason="wait for the instruction"))
        procs.append(_start(["planner", "--map", "plaza"], endpoint, tmp_path / "planner.log", logged))
        assert wait_for(lambda: (listener.last("PlannerStats") or PlannerStats(0.0, 0, 0.0)).estop, 60.0), \
            (tmp_path / "planner.log").read_text()
        viewer = VizLogger(KEYS, recording_id=recording_id, url=url, grid=load_map("plaza"))

        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
            page = browser.new_page()
            page.goto(page_url)
            page.wait_for_function("document.getElementById('map').dataset.loaded === '1' && window.srs.frames > 1",
                                   timeout=10000)
            # The page shows the kind as the server describes it: tool and legend, in the kind's colour.
            tool = page.locator(".tool[data-kind=inspect]")
            assert tool.inner_text() == "Inspect this place"
            assert tool.evaluate("b => getComputedStyle(b).backgroundColor") == "rgb(0, 150, 136)"
            assert page.locator("#legend-kinds li[data-kind=inspect]").inner_text() == "Inspect"
            assert page.locator(".tool").count() == 6
            # Its own shape rule, on the page: too small a circle is refused with the kind's reason.
            _place(page, "inspect", 1.5, 11.0, 1.0)
            page.wait_for_function("document.getElementById('error').textContent.includes('at least 2 m')")
            assert listener.all("Instruction") == []
            # Around the fountain (an obstacle: a go-to could not go there). The tool is still selected:
            # a second click on it would put it away, so pick another first.
            page.click(".tool[data-kind=avoid]")
            _place(page, "inspect", *FOUNTAIN, INSPECT_RADIUS)
            assert wait_for(lambda: listener.all("Instruction"), 5.0)
            (placed,) = listener.all("Instruction")
            assert (placed.kind, placed.op, placed.shape.kind, placed.ttl_s) == ("inspect", "add", "circle", 90.0)
            assert (placed.shape.x, placed.shape.y, placed.shape.r) == pytest.approx((*FOUNTAIN, INSPECT_RADIUS), abs=0.15)
            iid, sid = placed.id, f"inspect-{placed.id}"

            # The planner makes it the source its kind declares; the explorer claims the circle's cells.
            def planned():
                sources = listener.last("SourceSet")
                return sources is not None and next((s for s in sources.sources if s.sid == sid), None)

            assert wait_for(planned, 10.0), (tmp_path / "planner.log").read_text()
            source = planned()
            assert (source.model, source.sign, source.policy, source.nature, source.amplitude, source.origin) == (
                "gaussian", "attractive", "sel", "final", 300.0, iid)
            assert source.params["sigma"] == 5.0 and source.params["ttl"] == 90.0
            assert wait_for(lambda: listener.statuses(iid, "explorer"), 10.0)
            assert listener.statuses(iid, "explorer")[0] == ("accepted", "")
            search = search_grid_for(load_map("plaza"), load_config(None, [])["search"])
            inside = np.flatnonzero(placed.shape.contains(search.centers))
            def claimed() -> np.ndarray:
                belief = listener.last("ExplorationMap")
                return np.flatnonzero(belief.claimed) if belief is not None else np.empty(0, np.int64)

            assert wait_for(lambda: np.array_equal(claimed(), inside), 5.0)

            # Released, the robot drives down the passage into the circle facing the fountain: done.
            page.click("#release")
            assert wait_for(lambda: ("completed", "the robot looked at the place") in listener.statuses(iid, "planner"), 60.0), \
                (listener.statuses(iid, "planner"), listener.last("Pose2D"), (tmp_path / "planner.log").read_text()[-3000:])
            pose = listener.last("Pose2D")
            assert math.hypot(pose.x - FOUNTAIN[0], pose.y - FOUNTAIN[1]) <= INSPECT_RADIUS + 0.5
            page.wait_for_function(f"document.querySelector('#instructions li[data-id=\"{iid}\"]').textContent"
                                   ".includes('planner: completed (the robot looked at the place)')", timeout=5000)
            # Done: the HMI drops it from its set, the planner's source goes, the explorer releases its claim.
            assert wait_for(lambda: not planned() and listener.last("SourceSet").sources, 10.0)
            assert wait_for(lambda: claimed().size == 0, 10.0)
            assert listener.statuses(iid, "explorer")[-1] == ("cancelled", "no longer in the HMI's active set")
            browser.close()
        for instruction_set in listener.all("InstructionSet"):  # what a viewer on the bus draws of the HMI's set
            viewer.log(KEYS.hmi_instructions, instruction_set)
    finally:
        if viewer is not None:
            viewer.close()
        if listener is not None:
            listener.bus.close()
        stop_processes(procs, grace=10.0)
        router.close()
        saved = finalize()
    assert saved == rrd
    # Drawn in Rerun: the instruction in its kind's colour and label (with the life it has left: inspect's
    # default is 90 s), the planner's source, the explorer's claim.
    drawn = [(label, colour) for row in _rows(rrd, "world/instructions")
             for label, colour in zip(row.get("LineStrips2D:labels") or [], row.get("LineStrips2D:colors") or [])]
    assert any(re.fullmatch(rf"Inspect \({iid}, \d+ s left\)", label) and colour == _packed(with_inspect.colour)
               for label, colour in drawn), drawn
    sources = [(label, colour) for row in _rows(rrd, "world/planner/sources")
               for label, colour in zip(row.get("LineStrips2D:labels") or [], row.get("LineStrips2D:colors") or [])]
    assert (f"{sid} (gaussian, final)", _packed(SOURCE_COLORS[("attractive", "final")][:3])) in sources
    assert _rows(rrd, "world/belief/claimed"), "the explorer's claim is not in the recording"
