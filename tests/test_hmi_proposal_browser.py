"""A proposal in a real browser (issue 18): the robot's split shown, accepted from the keyboard, in the robot's sources.

Processes: a router in this process, ``srs sim --map plaza``, ``srs planner`` with proposals on and
``srs hmi`` at level 3 as subprocesses; the test stands in for the tracker and the explorer (it
publishes the partner's track and an all-unexplored belief, as they would). Debian's chromium
through Playwright; skipped without it.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from common.contract.keys import Keys
from common.contract.messages import (ExplorationMap, PeopleTracks, PersonTrack, Proposal, ProposalAnswer, SourceSet,
                                      Truth)
from common.runtime.node import wait_for
from common.transport.bus import Bus, BusConfig, open_router
from tests.conftest import free_port, stop_processes
from tests.test_hmi_browser import CHROMIUM, CHROMIUM_ARGS, _start, _wait_serving

KEYS = Keys()
pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} is absent: browser tests skipped")


class Stage:
    """The test's bus session: what the planner and the page publish, and the tracker's and explorer's part."""

    def __init__(self, endpoint: str):
        self.bus = Bus(BusConfig(connect=[endpoint], listen=["tcp/127.0.0.1:0"]), "test", "proposal", KEYS)
        self.lock = threading.Lock()
        self.got: dict[str, list] = {}
        for key, cls in ((KEYS.planner_proposal, Proposal), (KEYS.proposal_answer, ProposalAnswer),
                         (KEYS.planner_sources, SourceSet), (KEYS.sim_truth, Truth)):
            self.bus.subscribe_decoded(key, cls, self._add)

    def _add(self, key: str, msg) -> None:
        with self.lock:
            self.got.setdefault(key, []).append(msg)

    def messages(self, key: str) -> list:
        with self.lock:
            return list(self.got.get(key, []))

    def feed(self) -> None:
        """The partner's track and the explorer's belief (nothing explored), as the tracker and explorer publish them."""
        truth = self.messages(KEYS.sim_truth)[-1]
        partner = next(p for p in truth.people if p.is_partner)
        track = PersonTrack(track_id=1, x=partner.x, y=partner.y, vx=0.0, vy=0.0, confidence=1.0, state="confirmed",
                            last_detection=truth.stamp, partner=True)
        self.bus.publish(KEYS.tracker_people, PeopleTracks(stamp=truth.stamp, tracks=[track], partner_id=1, partner_seen=True))
        n = truth.explored.size
        self.bus.publish(KEYS.explorer_map, ExplorationMap(stamp=truth.stamp, grid_hash=truth.grid_hash,
                                                           explored=np.zeros(n, np.uint8), claimed=np.zeros(n, np.uint8)))


def test_a_proposal_is_shown_accepted_from_the_keyboard_and_becomes_the_robots_source(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([endpoint])
    procs = []
    try:
        procs.append(_start(["sim", "--map", "plaza", "--setup", "collab_l3", "--mode", "coverage", "--timeout", "3600"],
                            endpoint, tmp_path / "sim.log"))
        procs.append(_start(["planner", "--map", "plaza", "--set", "planner.proposals=true", "--set",
                             "planner.proposal_first=1", "--set", "planner.proposal_ttl=600", "--set",
                             "planner.proposal_min_cells=20"], endpoint, tmp_path / "planner.log"))
        procs.append(_start(["hmi", "--map", "plaza", "--level", "3", "--port", "0"], endpoint, tmp_path / "hmi.log"))
        url = _wait_serving(procs[-1], tmp_path / "hmi.log")
        stage = Stage(endpoint)
        assert wait_for(lambda: stage.messages(KEYS.sim_truth), 20.0), (tmp_path / "sim.log").read_text()

        def proposed():
            stage.feed()
            return any(p.state == "open" for p in stage.messages(KEYS.planner_proposal))

        assert wait_for(proposed, 30.0, interval=0.5), (tmp_path / "planner.log").read_text()[-3000:]
        proposal = next(p for p in stage.messages(KEYS.planner_proposal) if p.state == "open")
        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
            page = browser.new_page()
            page.goto(url)
            page.wait_for_function("document.getElementById('map').dataset.loaded === '1' && window.srs.frames > 1",
                                   timeout=10000)
            page.wait_for_selector("#proposal:not([hidden])", timeout=10000)
            assert page.inner_text("#proposal-says") == f"“{proposal.says}”"
            assert page.get_attribute("#proposal", "data-state") == "open"
            # From the keyboard only: Tab to the Accept button, Enter.
            page.locator("#map").focus()
            for _ in range(40):
                if page.evaluate("document.activeElement.id") == "proposal-accept":
                    break
                page.keyboard.press("Tab")
            assert page.evaluate("document.activeElement.id") == "proposal-accept"
            page.keyboard.press("Enter")
            assert wait_for(lambda: any(a.answer == "accept" and a.proposal_id == proposal.id
                                        for a in stage.messages(KEYS.proposal_answer)), 10.0)
            page.wait_for_function("document.getElementById('proposal').dataset.state === 'accepted'", timeout=10000)
            page.wait_for_function("document.getElementById('proposal-agreed').textContent.startsWith('In the robot')",
                                   timeout=10000)
            source = next(s for s in stage.messages(KEYS.planner_sources)[-1].sources if s.origin == proposal.id)
            assert source.sign == "repulsive" and np.allclose(source.shape.points, proposal.person_part.points)
            # A second answer to the same proposal: no longer open, refused with the reason on the page.
            page.evaluate(f"window.srs.ws.send(JSON.stringify({{type: 'answer', id: '{proposal.id}', answer: 'reject'}}))")
            page.wait_for_function("document.getElementById('proposal-error').textContent.includes('no longer open')",
                                   timeout=5000)
            page.evaluate("window.srs.ws.send(JSON.stringify({type: 'answer', id: 'r1-prop99', answer: 'accept'}))")
            page.wait_for_function("document.getElementById('proposal-error').textContent.includes(\"no proposal 'r1-prop99'\")",
                                   timeout=5000)
            assert [a.proposal_id for a in stage.messages(KEYS.proposal_answer)] == [proposal.id]  # nothing else sent
            browser.close()
        stage.bus.close()
    finally:
        stop_processes(procs)
        router.close()
