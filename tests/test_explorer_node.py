"""The explorer as a real process over Zenoh: it publishes its belief, and after a SIGKILL mid-episode a
restarted explorer publishes exactly the same map (DESIGN.md §3: nothing is lost on a crash)."""

from __future__ import annotations

import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np

from common.contract import codec
from common.contract.keys import Keys
from common.transport.bus import Bus
from common.world.map_source import map_to_message
from common.world.maps import load_map
from common.contract.messages import (EpisodeState, ExplorationMap, Instruction, InstructionStatus, PeopleTracks, PersonTrack,
                             Pose2D, RewardField, Shape)
from common.runtime.node import wait_for
from common.world.search_grid import SearchGrid
from tests.conftest import REPO, SRS, bus_overrides

KEYS = Keys()
START_TIMEOUT = 60.0  # a cold start imports numba kernels and loads the plaza's observability graph


class Listener:
    """Collects what the explorer publishes (Zenoh callbacks run in Zenoh's threads)."""

    def __init__(self, bus: Bus):
        self.lock = threading.Lock()
        self.maps: list[ExplorationMap] = []
        self.statuses: list[InstructionStatus] = []
        self.rewards: list[RewardField] = []
        bus.subscribe_decoded(KEYS.explorer_map, ExplorationMap, lambda k, m: self._add(self.maps, m))
        bus.subscribe_decoded(KEYS.explorer_reward, RewardField, lambda k, m: self._add(self.rewards, m))
        bus.subscribe_decoded(KEYS.instruction_status, InstructionStatus, lambda k, m: self._add(self.statuses, m))

    def _add(self, into, msg):
        with self.lock:
            into.append(msg)

    def last_map(self, since: float = -np.inf) -> ExplorationMap | None:
        with self.lock:
            fresh = [m for m in self.maps if m.stamp > since]
        return fresh[-1] if fresh else None


def start_explorer(endpoint: str, state_dir: Path, log: Path, map_spec: str | None) -> subprocess.Popen:
    map_args = ["--map", map_spec] if map_spec else []  # none: the explorer asks the srs/map queryable
    with open(log, "w") as stderr:  # the child keeps its own descriptor
        return subprocess.Popen(
            [*SRS, "explorer", *map_args, *bus_overrides(endpoint), "--set", "bus.use_sim_time=false",
             "--set", f'explorer.state_dir="{state_dir}"', "--log-level", "WARNING"],
            cwd=REPO, stdout=subprocess.DEVNULL, stderr=stderr)


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=10)


def test_a_killed_explorer_restarts_with_exactly_its_map(bus_config, router_endpoint, tmp_path):
    search = SearchGrid(load_map("plaza"), cell=0.5)
    bus = Bus(bus_config, "test", "explorer-test", KEYS)
    listener = Listener(bus)
    explorer = start_explorer(router_endpoint, tmp_path, tmp_path / "first.log", "plaza")
    try:
        assert wait_for(lambda: listener.last_map() is not None or explorer.poll() is not None, START_TIMEOUT), \
            "the explorer published no map"
        assert explorer.poll() is None, (tmp_path / "first.log").read_text()
        time.sleep(0.3)  # its subscriptions reach us through the router
        bus.publish(KEYS.episode_state, EpisodeState(stamp=time.time(), episode_id="e7", phase="running"))
        assert wait_for(lambda: (listener.last_map() or ExplorationMap(0, "")).episode_id == "e7", 10.0)
        robot_path = [(2.0, 2.0), (2.0, 11.0), (13.0, 11.5)]
        for x, y in robot_path:
            bus.publish(KEYS.robot_pose, Pose2D(stamp=time.time(), x=x, y=y, theta=0.0))
            time.sleep(0.05)
        now = time.time()
        partner = PersonTrack(track_id=2, x=28.0, y=22.0, vx=0.0, vy=0.0, state="confirmed", last_detection=now,
                              partner=True)
        bus.publish(KEYS.tracker_people, PeopleTracks(stamp=now, tracks=[partner], partner_id=2, partner_seen=True))
        claim = Shape(kind="circle", x=21.0, y=15.0, r=2.5)
        bus.publish(KEYS.hmi_instruction, Instruction(id="g1", hid="h1", kind="going_to", op="add", shape=claim,
                                                      stamp=time.time()))

        expected = np.zeros(search.n_cells, dtype=np.uint8)
        for xy in robot_path:
            expected[search.visible_from(xy, 5.0)] |= 1
        expected[search.visible_from((28.0, 22.0), 5.0)] |= 2
        claimed = claim.contains(search.centers).astype(np.uint8)

        def caught_up() -> bool:
            last = listener.last_map()
            return last is not None and np.array_equal(last.explored, expected) and np.array_equal(last.claimed, claimed)

        assert wait_for(caught_up, 10.0), "the explorer's map never showed the observations and the claim"
        assert any(s.instruction_id == "g1" and s.state == "accepted" for s in listener.statuses)
        before = listener.last_map()
        killed_at = time.time()
        stop(explorer)  # SIGKILL: no chance to save anything on the way out

        # The restart takes the map from the bus this time, as on a robot without map files: same grid, same state.
        bus.serve(KEYS.map, lambda request: codec.encode(map_to_message(search.grid)))
        explorer = start_explorer(router_endpoint, tmp_path, tmp_path / "second.log", None)
        assert wait_for(lambda: listener.last_map(since=killed_at) is not None or explorer.poll() is not None,
                        START_TIMEOUT), "the restarted explorer published no map"
        assert explorer.poll() is None, (tmp_path / "second.log").read_text()
        time.sleep(0.3)
        bus.publish(KEYS.episode_state, EpisodeState(stamp=time.time(), episode_id="e7", phase="running"))
        time.sleep(1.2)  # at least one heartbeat after the episode state
        after = listener.last_map(since=killed_at)
        for restored in (after, bus.get(KEYS.explorer_map, ExplorationMap)[0]):  # published, and served to late joiners
            assert restored.episode_id == before.episode_id == "e7"
            assert restored.grid_hash == before.grid_hash == search.hash
            np.testing.assert_array_equal(restored.explored, before.explored)
            np.testing.assert_array_equal(restored.claimed, before.claimed)
            assert restored.progress == before.progress and restored.contributions == before.contributions
        # Nothing answered twice: the restart knows it already accepted g1, and still answers new instructions.
        bus.publish(KEYS.hmi_instruction, Instruction(id="g1", hid="h1", kind="going_to", op="add", shape=claim,
                                                      stamp=time.time()))
        outside = Shape(kind="circle", x=-20.0, y=5.0, r=2.0)
        bus.publish(KEYS.hmi_instruction, Instruction(id="g2", hid="h1", kind="going_to", op="add", shape=outside,
                                                      stamp=time.time()))
        assert wait_for(lambda: any(s.instruction_id == "g2" for s in listener.statuses), 10.0)
        assert [s.state for s in listener.statuses if s.instruction_id == "g2"] == ["refused"]
        assert [s.state for s in listener.statuses if s.instruction_id == "g1"] == ["accepted"]
    finally:
        stop(explorer)
        bus.close()
