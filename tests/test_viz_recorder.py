"""One Rerun recording per episode: `common.viz.recorder.EpisodeRecorder` in-process, and in `srs hmi --study`.

The in-process tests feed two synthetic episodes and read the files back with Rerun's own reader
(`rerun.chunk.RrdReader`) and `rerun rrd verify`. The bus test runs ``srs sim --map plaza`` and
``srs hmi --study DIR`` against the test router, begins a session through the page's websocket,
starts two episodes on the simulator's control queryable and checks the session folder.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import time
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

from common.contract.keys import Keys
import common.contract.messages as m
from common.transport.bus import Bus
from common.viz.server import verify_rrd
from common.viz.recorder import EpisodeRecorder, recording_name
from common.world.map_source import search_grid_for
from common.world.maps import load_map
from tests.conftest import REPO, SRS, bus_overrides, free_port, stop_processes

KEYS = Keys()

def timeline_rows(path: Path) -> tuple[dict[str, int], float, float]:
    """Temporal rows per entity and the range of sim_time (seconds) in a recording."""
    import rerun.chunk

    rows: dict[str, int] = {}
    low, high = float("inf"), float("-inf")
    for chunk in rerun.chunk.RrdReader(path).store().stream():
        if chunk.is_static:
            continue
        entity = chunk.entity_path.strip("/")
        rows[entity] = rows.get(entity, 0) + chunk.num_rows
        batch = chunk.to_record_batch()
        if "sim_time" in batch.schema.names:
            times = batch.column("sim_time").cast("int64").to_numpy() / 1e9
            low, high = min(low, times.min()), max(high, times.max())
    return rows, low, high


def feed_episode(recorder: EpisodeRecorder, episode_id: str, t0: float, steps: int, laser: bool, truth: bool,
                 grid, search) -> None:
    ox, oy, _ = grid.origins["A"]
    for i in range(steps):
        t = t0 + 0.1 * i
        phase = "finished" if i == steps - 1 else "running"
        recorder.feed(KEYS.episode_state, m.EpisodeState(stamp=t, episode_id=episode_id, phase=phase, world="plaza"))
        recorder.feed(KEYS.robot_pose, m.Pose2D(stamp=t, x=ox + 0.1 * i, y=oy, theta=0.0))
        if laser:
            recorder.feed(KEYS.robot_scan, m.LaserScan(stamp=t, angle_min=-1.0, angle_max=1.0, angle_increment=0.01,
                                                       range_min=0.1, range_max=10.0, ranges=np.full(201, 3.0, np.float32)))
        if truth:
            near = (np.linalg.norm(search.centers - [ox, oy], axis=1) < 4).astype(np.uint8)
            recorder.feed(KEYS.sim_truth, m.Truth(
                stamp=t, robot=m.Pose2D(stamp=t, x=ox, y=oy, theta=0.0), grid_hash=search.hash, explored=near,
                people=[m.PersonTruth(pid="partner", x=ox + 2, y=oy, theta=0, vx=0, vy=0, is_partner=True)],
                progress=float(near.mean()), robot_fraction=float(near.mean()), human_fraction=0.0))


def test_two_episodes_give_two_verified_recordings_each_with_only_its_data(tmp_path):
    grid = load_map("plaza")
    search = search_grid_for(grid, {"cell": 0.5})
    recorder = EpisodeRecorder(KEYS, tmp_path, {"search": {"cell": 0.5}})
    recorder.set_map(grid)
    recorder.feed(KEYS.robot_pose, m.Pose2D(stamp=0.0, x=1.0, y=1.0, theta=0.0))  # before any episode: dropped
    feed_episode(recorder, "ep1-collab_l3-A-s1", 10.0, 5, laser=True, truth=False, grid=grid, search=search)
    # After the finish plus the linger: not part of episode 1, and not yet of episode 2.
    recorder.feed(KEYS.robot_scan, m.LaserScan(stamp=15.0, angle_min=-1.0, angle_max=1.0, angle_increment=0.01,
                                               range_min=0.1, range_max=10.0, ranges=np.full(201, 3.0, np.float32)))
    feed_episode(recorder, "ep2-collab_l3-B-s2", 20.0, 5, laser=False, truth=True, grid=grid, search=search)
    recorder.close()
    stats = recorder.stats()
    assert stats["recordings"] == 2 and stats["errors"] == 0 and stats["viz_errors"] == 0
    assert stats["before_episode"] == 1 and stats["outside_recordings"] == 1

    first, second = tmp_path / recording_name("ep1-collab_l3-A-s1"), tmp_path / recording_name("ep2-collab_l3-B-s2")
    assert recorder.paths == [first, second] and sorted(tmp_path.iterdir()) == [first, second]
    for path in (first, second):
        verify_rrd(path)  # raises unless `rerun rrd verify` accepts it
    rows1, low1, high1 = timeline_rows(first)
    rows2, low2, high2 = timeline_rows(second)
    assert {"world/robot/pose", "world/robot/laser", "events"} <= set(rows1) and not any(e.startswith("world/truth") for e in rows1)
    assert {"world/robot/pose", "world/truth/people", "world/truth/explored", "events"} <= set(rows2)
    assert "world/robot/laser" not in rows2
    assert 10.0 <= low1 <= high1 <= 10.5 and 20.0 <= low2 <= high2 <= 20.5  # each holds only its own episode's times

    import rerun.chunk

    static_entities = {c.entity_path.strip("/") for c in rerun.chunk.RrdReader(second).store().stream() if c.is_static}
    assert "world/map" in static_entities  # every recording carries the map


def test_payloads_are_decoded_by_the_key_registry_and_bad_input_is_counted(tmp_path):
    from common.contract import codec

    recorder = EpisodeRecorder(KEYS, tmp_path, {})
    recorder.feed_payload(KEYS.episode_state, codec.encode(m.EpisodeState(stamp=1.0, episode_id="e/1", phase="running")))
    recorder.feed_payload(KEYS.robot_pose, codec.encode(m.Pose2D(stamp=1.1, x=1.0, y=2.0, theta=0.0)))
    recorder.feed_payload(KEYS.robot_pose, b"not msgpack")
    recorder.feed_payload(KEYS.robot_pose, codec.encode(m.Twist(stamp=1.2, v=0.1, w=0.0)))  # the wrong type for the key
    recorder.feed_payload(KEYS.sim_clock, codec.encode(m.Clock(stamp=1.2)))  # no layer draws it: not even decoded
    recorder.feed_payload(f"{KEYS.namespace}/not/a/key", b"")
    recorder.close()
    stats = recorder.stats()
    assert stats["recorded"] == 2 and stats["bad_payloads"] == 2 and stats["errors"] == 2
    assert stats["not_drawn"] == 1 and stats["unknown_key"] == 1
    path = tmp_path / "episode-e_1.rrd"  # '/' cannot be in a file name
    verify_rrd(path)
    assert "world/robot/pose" in timeline_rows(path)[0]


def test_existing_recordings_are_never_overwritten_and_failures_never_raise(tmp_path):
    taken = tmp_path / recording_name("ep1")
    taken.write_bytes(b"an earlier session's recording")
    recorder = EpisodeRecorder(KEYS, tmp_path, {})
    recorder.feed(KEYS.episode_state, m.EpisodeState(stamp=0.0, episode_id="ep1", phase="running"))
    recorder.feed(KEYS.robot_pose, m.Pose2D(stamp=0.1, x=1.0, y=1.0, theta=0.0))
    recorder.close()
    assert taken.read_bytes() == b"an earlier session's recording"
    assert recorder.paths == [tmp_path / "episode-ep1-1.rrd"]
    verify_rrd(recorder.paths[0])

    blocker = tmp_path / "a-file"
    blocker.write_text("")
    broken = EpisodeRecorder(KEYS, blocker / "below-a-file", {})  # the folder cannot be made
    broken.feed(KEYS.episode_state, m.EpisodeState(stamp=0.0, episode_id="ep2", phase="running"))
    broken.feed(KEYS.robot_pose, m.Pose2D(stamp=0.1, x=1.0, y=1.0, theta=0.0))
    broken.close()
    assert broken.stats()["errors"] == 1 and broken.stats()["episodes_not_recorded"] == 1

    skipped = EpisodeRecorder(KEYS, lambda: None, {})  # no folder for this episode (no study session yet)
    skipped.feed(KEYS.episode_state, m.EpisodeState(stamp=0.0, episode_id="ep3", phase="running"))
    skipped.close()
    assert skipped.stats()["episodes_not_recorded"] == 1 and skipped.paths == []


# --- over Zenoh: srs sim + srs hmi --study ----------------------------------------------------------

def _start(args: list[str], endpoint: str, log: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(log, "w") as out:  # the child keeps its own copy of the descriptor
        return subprocess.Popen([*SRS, *args, *bus_overrides(endpoint)], cwd=REPO, stdout=out, stderr=subprocess.STDOUT,
                                env=env)


def _wait_for_line(proc: subprocess.Popen, log: Path, text: str, timeout: float = 30.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in log.read_text().splitlines():
            if text in line:
                return line.split(text, 1)[1].strip()
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    raise AssertionError(f"{text!r} never appeared:\n{log.read_text()}")


async def _begin_session(url: str) -> dict:
    import aiohttp

    async with aiohttp.ClientSession() as client:
        page = urlsplit(url)  # http://host:port/?token=...
        async with client.ws_connect(f"ws://{page.netloc}/ws?{page.query}") as ws:
            await ws.send_str(json.dumps({"type": "study", "action": "begin", "participant": "p01", "age": 30,
                                          "knowledge": 4}))
            async for message in ws:
                reply = json.loads(message.data)
                if reply.get("type") == "study":
                    return reply
    raise AssertionError("the page's websocket closed before answering the study request")


def _wait_for(condition, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.1)
    return False


def test_srs_hmi_study_records_each_episode_into_the_session_folder(tmp_path, router_endpoint, bus_config):
    study_dir = tmp_path / "study"
    procs = []
    bus = None
    try:
        procs.append(_start(["sim", "--map", "plaza"], router_endpoint, tmp_path / "sim.log"))
        bus = Bus(bus_config, "test", "recorder", KEYS)
        # The simulator's own first episode runs before the HMI starts, so the HMI knows it began before the session.
        assert _wait_for(lambda: bus.get(KEYS.episode_state, m.EpisodeState, timeout=0.5), 20.0), \
            (tmp_path / "sim.log").read_text()
        hmi_log = tmp_path / "hmi.log"
        procs.append(_start(["hmi", "--map", "plaza", "--study", str(study_dir), "--set", f"hmi.port={free_port()}"],
                            router_endpoint, hmi_log))
        url = _wait_for_line(procs[1], hmi_log, "HMI serving on")
        state = asyncio.run(_begin_session(url))
        assert state["active"], state
        session = Path(state["folder"])
        episodes = []
        for origin, seed in (("A", 1), ("B", 2)):
            replies = []
            assert _wait_for(lambda: replies.extend(bus.get(KEYS.sim_control, m.ControlReply,
                                                            m.ControlRequest(op="reset", origin=origin, seed=seed))) or
                             replies, 20.0), (tmp_path / "sim.log").read_text()
            assert replies[0].ok, replies[0].message
            episodes.append(replies[0].state.episode_id)
            path = session / recording_name(episodes[-1])
            assert _wait_for(path.exists, 15.0), f"no {path.name} in {sorted(session.iterdir())}:\n{hmi_log.read_text()}"
            time.sleep(1.5)  # some of the episode's truth, poses and scans
        procs[1].send_signal(signal.SIGINT)
        assert procs[1].wait(30) == 0, hmi_log.read_text()
    finally:
        if bus is not None:
            bus.close()
        stop_processes(procs, grace=10.0)
    # The episode the simulator started on its own ran before the session began: not recorded.
    recordings = sorted(session.glob("*.rrd"))
    assert recordings == sorted(session / recording_name(e) for e in episodes), recordings
    for path in recordings:
        verify_rrd(path)
        rows = timeline_rows(path)[0]
        assert {"world/robot/pose", "world/truth/people", "events"} <= set(rows), (path.name, rows)
