"""The simulator's checkpoint: a resumed core continues bit for bit; one that cannot resume ends its episode."""

from __future__ import annotations

import numpy as np
import pytest

import common.contract.params  # noqa: F401  (declares [search])
import services.sim.params  # noqa: F401  (declares [sim])
from common.contract import codec
from common.contract.config import load_config
from common.contract.keys import Keys
from common.world.map_source import search_grid_for
from common.world.maps import load_map
from services.sim.core import SimCore
from services.sim.recovery import CheckpointError, CheckpointStore, abort_from, capture, resume

KEYS = Keys()
LAUNCH = "l1"


@pytest.fixture(scope="module")
def plaza():
    return load_map("plaza")


def make(grid, *overrides: str, run_id: str = "run1") -> SimCore:
    cfg = load_config(None, ["sim.walkers=3", *overrides], sections=["search", "sim"])
    return SimCore(grid, search_grid_for(grid, cfg["search"]), cfg["sim"], cfg["search"], KEYS, run_id=run_id)


def drive(core: SimCore, steps: int) -> list:
    """Steps under commands that change with the step count (the same for any core at the same step)."""
    out = []
    for _ in range(steps):
        k = core.steps
        core.command_robot(0.5, 0.6 * np.sin(k / 30.0))
        core.command_human(0.6 * np.cos(k / 40.0), 0.5)
        out += core.advance(1)
    return out


def world(core: SimCore) -> dict:
    people = core.people
    return {"t": core.t, "steps": core.steps, "pose": core.robot.pose, "v": (core.robot.v, core.robot.w),
            "people": people.pos.copy(), "heading": people.heading.copy(), "routes": [r.copy() for r in people.routes],
            "explored": core.explored.copy(), "first_seen": core.first_seen_time.copy(), "by": core.first_seen_by.copy(),
            "episode": codec.encode(core.episode_state()), "truth": codec.encode(core.truth_message())}


def same(a: dict, b: dict) -> None:
    for key in a:
        if isinstance(a[key], np.ndarray):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        elif key == "routes":
            assert len(a[key]) == len(b[key]) and all(np.array_equal(x, y) for x, y in zip(a[key], b[key]))
        else:
            assert a[key] == b[key], key


def test_a_resumed_simulator_continues_exactly_where_the_checkpoint_was(plaza, tmp_path):
    original = make(plaza)
    assert original.reset("A", seed=5, setup="collab_l3", mode="task", timeout=600.0)[0]
    drive(original, 200)
    store = CheckpointStore(tmp_path / "r1-l1.npz")
    store.save(capture(original, LAUNCH))
    scans_before = [m for k, m in drive(original, 1) if k == KEYS.robot_scan]

    restarted = make(plaza, run_id="another")  # a new process: its own random run id, idle
    assert resume(restarted, store.load(), LAUNCH) == ""
    assert restarted.run_id == "run1" and restarted.episode_id == original.episode_id and restarted.phase == "running"
    scans_after = [m for k, m in drive(restarted, 1) if k == KEYS.robot_scan]
    assert len(scans_before) == len(scans_after)
    for a, b in zip(scans_before, scans_after):
        np.testing.assert_array_equal(a.ranges, b.ranges)  # the laser's noise generator came back too
    drive(original, 300)
    drive(restarted, 300)
    same(world(original), world(restarted))
    assert restarted.explored.any() and np.isfinite(restarted.first_seen_time).any()


def test_a_checkpoint_of_another_launch_map_or_configuration_is_not_resumed(plaza, tmp_path):
    original = make(plaza)
    original.reset("A", seed=1)
    drive(original, 50)
    checkpoint = capture(original, LAUNCH)
    assert resume(make(plaza), checkpoint, "l2") == "it was written by another launch"
    assert resume(make(plaza, "sim.walkers=4"), checkpoint, LAUNCH) == "the [sim] configuration changed since it was written"
    assert resume(make(load_map("courtyard")), checkpoint, LAUNCH).startswith("it is for another map")
    assert resume(make(plaza, "sim.speed=7"), checkpoint, LAUNCH) == "", "the speed is not part of the world"


def test_an_episode_that_cannot_be_resumed_is_ended_explicitly(plaza, tmp_path):
    original = make(plaza)
    original.reset("B", seed=2)
    drive(original, 50)
    checkpoint = capture(original, LAUNCH)
    restarted = make(plaza, "sim.walkers=4", run_id="new")
    assert abort_from(restarted, checkpoint, "the [sim] configuration changed")
    state = restarted.episode_state()
    assert (state.episode_id, state.run_id, state.number) == (original.episode_id, "run1", 1)
    assert state.phase == "finished" and state.ended.startswith("aborted: the simulator restarted")


def test_an_unreadable_checkpoint_is_an_error_that_names_the_file(tmp_path):
    path = tmp_path / "r1-l1.npz"
    path.write_bytes(b"not a zip")
    with pytest.raises(CheckpointError, match="r1-l1.npz is unreadable"):
        CheckpointStore(path).load()
    assert CheckpointStore(tmp_path / "missing.npz").load() is None
