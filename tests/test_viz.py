"""Rerun visualisation: one recording from several processes through one server, the frame, robustness.

Real things only: a real `rerun` gRPC server, real logging processes, the saved file read back
with Rerun's own reader and checked by `rerun rrd verify`.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from common.contract import messages as m
from common.contract.keys import Keys
from common.transport.net import free_tcp_port as free_port
from common.world.map_source import search_grid_for
from common.world.maps import load_map
from common.viz.frame import ENTITY_PATHS, image_transform, map_to_view
from common.viz.logger import ENV_RECORDING_ID, ENV_URL, VizLogger, new_recording_id
from common.viz.server import grpc_url, start_server, stop_server, verify_rrd, viewer_setup

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable

# Which process logs which messages in the two-process test: the simulator's own, and the rest.
SIM_ENTITIES = {"world/robot/pose", "world/robot/footprint", "world/robot/laser", "world/truth/people", "world/truth/robot",
                "world/truth/object", "world/truth/explored", "plots/progress/truth", "plots/progress/robot",
                "plots/progress/human"}
SERVICE_ENTITIES = set(ENTITY_PATHS) - SIM_ENTITIES - {"world/map", "events"}


def log_samples(viz: VizLogger, keys: Keys, role: str, steps: int = 8) -> None:
    """Log a short, plausible run on the plaza world: role 'sim' (pose, scan, truth, episode) or 'services'."""
    grid = load_map("plaza")
    sg = search_grid_for(grid, {"cell": 0.5})
    viz.set_map(grid)
    ox, oy, _ = grid.origins["A"]
    for i in range(steps):
        t = 0.5 * i
        x, y = ox + 0.2 * t, oy
        near = (np.linalg.norm(sg.centers - [x, y], axis=1) < 5).astype(np.uint8)
        if role == "sim":
            viz.log(keys.robot_pose, m.Pose2D(stamp=t, x=x, y=y, theta=0.0))
            viz.log(keys.robot_scan, m.LaserScan(stamp=t, angle_min=-1.0, angle_max=1.0, angle_increment=0.01,
                                                 range_min=0.1, range_max=10.0, ranges=np.full(201, 3.0, np.float32)))
            viz.log(keys.sim_truth, m.Truth(stamp=t, robot=m.Pose2D(stamp=t, x=x, y=y, theta=0.0),
                                            people=[m.PersonTruth(pid="partner", x=x + 2, y=y, theta=0, vx=0, vy=0, is_partner=True)],
                                            grid_hash=sg.hash, explored=near, progress=float(near.mean()),
                                            robot_fraction=float(near.mean()), human_fraction=0.0,
                                            object_xy=np.array([ox + 8.0, oy - 4.0])))
            viz.log(keys.episode_state, m.EpisodeState(stamp=t, episode_id="e1", phase="running", found=i == steps - 1,
                                                       found_by="robot", found_time=t, world="plaza"))
        else:
            viz.log(keys.tracker_people, m.PeopleTracks(stamp=t, tracks=[
                m.PersonTrack(track_id=1, x=x + 2, y=y, vx=0.3, vy=0.0, partner=True, state="confirmed"),
                m.PersonTrack(track_id=4, x=x - 2, y=y + 1, vx=0.0, vy=-0.2)], partner_id=1, partner_seen=True))
            viz.log(keys.explorer_map, m.ExplorationMap(stamp=t, grid_hash=sg.hash, explored=near, claimed=1 - near,
                                                        progress=float(near.mean()),
                                                        partner_searched=((1 - near) * (40 + 20 * i)).astype(np.uint8)))
            reward = (0.5 * (1 - near)).astype(np.float32)
            viz.log(keys.explorer_reward, m.RewardField(stamp=t, grid_hash=sg.hash, reward=reward, observability=reward,
                                                        isolation=reward))
            nodes = np.array([[x, y], [x + 1, y], [x + 1, y + 1], [x + 2, y + 0.5 * i]], dtype=np.float32)
            viz.log(keys.planner_tree, m.PlannerTree(stamp=t, nodes=nodes, parents=np.array([-1, 0, 1, 1], np.int32)))
            viz.log(keys.planner_path, m.Path(stamp=t, points=nodes[[0, 1, 3]].astype(float), goal_kind="search"))
            viz.log(keys.planner_stats, m.PlannerStats(stamp=t, nodes=2000, plan_time_s=0.04, status="ok"))
            goal = m.Shape(kind="circle", x=ox + 5, y=oy, r=1.0)
            viz.log(keys.planner_sources, m.SourceSet(stamp=t, sources=[
                m.SourceInfo(sid="go1", model="uniform", sign="attractive", policy="sel", nature="final", amplitude=1.0,
                             shape=goal)]))
            viz.log(keys.hmi_instructions, m.InstructionSet(stamp=t, hid="h1", instructions=[
                m.Instruction(id="i1", hid="h1", kind="go_to", op="add", shape=goal)]))
            if i == 1:
                viz.log(keys.hmi_instruction, m.Instruction(id="i1", hid="h1", kind="go_to", op="add", shape=goal, stamp=t))


def entity_rows(path: Path, temporal_only: bool = False) -> dict[str, int]:
    """Rows per entity path in the first recording of an .rrd (Rerun's own reader); static rows count
    unless temporal_only (styles and the map are static, per-message data is on sim_time)."""
    import rerun.chunk

    rows: dict[str, int] = {}
    for chunk in rerun.chunk.RrdReader(path).store().stream():
        if temporal_only and chunk.is_static:
            continue
        entity = chunk.entity_path.strip("/")
        rows[entity] = rows.get(entity, 0) + chunk.num_rows
    return rows


def _logging_process(role: str, url: str, recording_id: str) -> subprocess.Popen:
    code = ("import sys; from common.contract.keys import Keys; from common.viz.logger import VizLogger; "
            "from tests.test_viz import log_samples; keys = Keys(); "
            f"viz = VizLogger.from_env(keys, {role!r}); assert viz is not None; "
            f"log_samples(viz, keys, {role!r}); viz.close(); print(viz.stats()['errors'] if 'errors' in viz.stats() else 0)")
    env = {**os.environ, ENV_URL: url, ENV_RECORDING_ID: recording_id, "PYTHONPATH": str(REPO)}
    return subprocess.Popen([PYTHON, "-c", code], cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_two_processes_log_into_one_saved_recording(tmp_path):
    target = tmp_path / "run.rrd"
    recording_id = new_recording_id()
    server, url, finalize = viewer_setup("save", str(target), port=free_port(), log_dir=tmp_path / "logs",
                                         recording_id=recording_id)
    try:
        procs = [_logging_process(role, url, recording_id) for role in ("sim", "services")]
        for proc in procs:
            out, err = proc.communicate(timeout=60)
            assert proc.returncode == 0, err
            assert out.strip() == "0", f"logging errors in a child: {out} {err}"
    finally:
        saved = finalize()
    assert saved == target and target.is_file()
    assert server.poll() is not None, "finalize must stop the server"
    verify_rrd(target)  # raises unless `rerun rrd verify` accepts it
    rows = entity_rows(target)
    temporal = entity_rows(target, temporal_only=True)
    missing = [e for e in ENTITY_PATHS if (temporal if e != "world/map" else rows).get(e, 0) == 0]
    assert not missing, f"documented entities without data: {missing}; found {sorted(rows)}"
    assert not list(tmp_path.glob("*.stream.rrd")), "the intermediate stream file is removed"
    # Both processes logged into the same recording: the sim's and the services' entities, and events from both.
    import rerun.chunk

    reader = rerun.chunk.RrdReader(target)
    assert [r.recording_id for r in reader.recordings()] == [recording_id]
    assert [b.application_id for b in reader.blueprints()] == ["srs-search"]  # the default layout travels with it
    assert SIM_ENTITIES <= set(rows) and SERVICE_ENTITIES <= set(rows)
    assert rows["events"] >= 3  # episode start and found (sim), instruction (services)


def test_map_point_lands_at_documented_view_coordinates():
    assert np.allclose(map_to_view([[3.0, 4.0], [-1.5, 0.0]]), [[3.0, -4.0], [-1.5, 0.0]])
    # An image pixel holding a map point is drawn where the point is: grid -> flipped image -> transform.
    grid = load_map("plaza")
    translation, scale = image_transform(grid.origin, grid.shape[0], grid.resolution)
    for xy in [(0.05, 0.05), (13.0, 16.5), (29.95, 23.95)]:
        iy, ix = grid.world_to_pixel(np.array(xy))
        row_in_image = grid.shape[0] - 1 - int(iy)  # images are top row first
        centre_in_view = np.array(translation[:2]) + np.array(scale[:2]) * (np.array([int(ix), row_in_image]) + 0.5)
        assert np.allclose(centre_in_view, map_to_view(grid.pixel_center(iy, ix)), atol=1e-5)


def test_killing_the_server_does_not_raise_in_the_logging_process(tmp_path):
    port = free_port()
    server = start_server(port)
    binary_pid = server.pid
    viz = VizLogger(Keys(), recording_id=new_recording_id(), url=grpc_url(port))
    assert viz.wait_ready()
    pose = m.Pose2D(stamp=0.0, x=1.0, y=2.0, theta=0.0)
    viz.log(Keys().robot_pose, pose)
    stop_server(server)
    with pytest.raises(ProcessLookupError):
        os.killpg(binary_pid, 0)  # the whole process group is gone, not only a wrapper
    t0 = time.perf_counter()
    for i in range(200):
        viz.log(Keys().robot_pose, m.Pose2D(stamp=0.1 * i, x=1.0, y=2.0 + i, theta=0.0))
    viz.close(timeout_s=2.0)
    assert time.perf_counter() - t0 < 10.0
    assert viz.stats()["calls"] == 201


def test_bad_messages_are_counted_not_raised(tmp_path):
    keys = Keys()
    viz = VizLogger(keys, save_path=tmp_path / "bad.rrd")
    assert viz.wait_ready()
    grid = load_map("plaza")
    viz.set_map(grid)
    sg = viz.search_grid
    viz.log(keys.planner_tree, m.PlannerTree(stamp=1.0, nodes=np.zeros((3, 2), np.float32), parents=np.zeros(5, np.int32)))
    viz.log(keys.explorer_map, m.ExplorationMap(stamp=1.0, grid_hash="not-this-grid", explored=np.zeros(sg.n_cells, np.uint8),
                                                claimed=np.zeros(sg.n_cells, np.uint8)))
    viz.log(keys.explorer_map, m.ExplorationMap(stamp=1.0, grid_hash=sg.hash, explored=np.zeros(3, np.uint8),
                                                claimed=np.zeros(3, np.uint8)))
    viz.log(keys.robot_cmd_vel, m.Twist(stamp=1.0, v=0.1, w=0.0))
    stats = viz.stats()
    viz.close()
    assert stats["errors"] == 3 and stats["wrong_grid"] == 1 and stats["ignored"] == 1


def test_heavy_entities_are_rate_limited_and_the_last_value_is_kept(tmp_path):
    keys = Keys()
    path = tmp_path / "heavy.rrd"
    viz = VizLogger(keys, save_path=path, params={"heavy_max_hz": 0.5})
    assert viz.wait_ready()
    for i in range(20):
        nodes = np.array([[0, 0], [1, i]], dtype=np.float32)
        viz.log(keys.planner_tree, m.PlannerTree(stamp=0.1 * i, nodes=nodes, parents=np.array([-1, 0], np.int32)))
    viz.log(keys.planner_tree, m.PlannerTree(stamp=2.0, nodes=nodes, parents=np.array([-1, 0], np.int32)))  # unchanged
    stats = viz.stats()
    viz.close()
    assert stats["superseded"] == 18 and stats["pending"] == 1 and stats["unchanged"] == 1
    assert entity_rows(path, temporal_only=True)["world/planner/tree"] == 2  # the first, and the last one, written at close
    verify_rrd(path)


def test_messages_before_the_background_start_are_kept_latest_first(tmp_path):
    keys = Keys()
    path = tmp_path / "early.rrd"
    viz = VizLogger(keys, save_path=path)  # returns at once: rerun starts in the background
    for i in range(5):
        viz.log(keys.planner_path, m.Path(stamp=float(i), points=np.array([[0.0, 0.0], [1.0, float(i)]])))
    early = viz.stats()
    viz.close()
    if early["ready"]:
        pytest.skip("the background start finished before the first message (a fast machine): nothing to check")
    assert early["early_superseded"] == 4  # the latest path per key waits, older ones are superseded
    assert entity_rows(path, temporal_only=True)["world/planner/path"] == 1


def test_closing_before_the_start_finished_says_what_was_not_logged(tmp_path, caplog):
    keys = Keys()
    viz = VizLogger(keys, save_path=tmp_path / "late.rrd")
    viz.log(keys.planner_path, m.Path(stamp=0.0, points=np.array([[0.0, 0.0], [1.0, 1.0]])))
    with caplog.at_level("WARNING", logger="srs.viz"):
        viz.close(timeout_s=0.0)
    if viz.stats()["ready"]:
        pytest.skip("the background start finished before close (a fast machine): nothing to check")
    assert viz.counters["dropped_unstarted"] == 1
    assert "did not start within 0.0 s: 1 messages" in caplog.text
    viz.wait_ready(30.0)  # let the background start end before the test's folder goes


def test_from_env_needs_both_variables_and_respects_enabled(monkeypatch):
    monkeypatch.delenv(ENV_URL, raising=False)
    monkeypatch.setenv(ENV_RECORDING_ID, "r")
    assert VizLogger.from_env(Keys(), "planner") is None
    port = free_port()
    monkeypatch.setenv(ENV_URL, grpc_url(port))
    assert VizLogger.from_env(Keys(), "planner") is None  # nobody listens there: no logger buffering forever
    server = start_server(port)
    try:
        assert VizLogger.from_env(Keys(), "planner", {"viz": {"enabled": False}}) is None
        viz = VizLogger.from_env(Keys(), "planner", {"viz": {"enabled": True}})
        assert viz is not None and viz.service == "planner"
        viz.close()
    finally:
        stop_server(server)


def test_screenshot_renders_a_view(tmp_path):
    from app.screenshot_cli import render_views, vulkan_available

    why = vulkan_available()
    if why:
        pytest.skip(f"headless rendering unavailable: {why}")
    from PIL import Image

    keys = Keys()
    rrd = tmp_path / "shot.rrd"
    viz = VizLogger(keys, save_path=rrd)
    log_samples(viz, keys, "sim", steps=3)
    viz.close()
    overview, world = render_views(rrd, tmp_path / "shots", views=["overview", "world"], size="1280x800")
    assert overview.name == "overview.png" and world.name == "world.png"
    full = np.asarray(Image.open(overview).convert("RGB"))
    pixels = np.asarray(Image.open(world).convert("RGB"))
    assert full.shape[:2] == (1600, 2560) or full.shape[:2] == (800, 1280)  # logical points, at HiDPI scale 2 or 1
    assert pixels.shape[0] < full.shape[0] and pixels.shape[1] < full.shape[1]  # one view, cropped from the layout
    # The map's free space (light grey, drawn under the layers) fills much of the world view.
    light = (pixels.min(axis=-1) > 200).mean()
    assert light > 0.2, f"only {light:.1%} light pixels: the map is not drawn"


def test_viewer_modes_without_a_local_recording(tmp_path, monkeypatch):
    import urllib.request

    from common.viz import VizError
    from common.viz.server import web_viewer_url

    assert viewer_setup("none")[:2] == (None, None)
    assert viewer_setup("connect", "9999")[:2] == (None, grpc_url(9999))
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(VizError, match="display"):
        viewer_setup("spawn", port=free_port())
    with pytest.raises(VizError, match="expected one of"):
        viewer_setup("browser")
    web_port = free_port()
    server, url, finalize = viewer_setup("web", port=free_port(), web_viewer_port=web_port)
    try:
        page = web_viewer_url(web_port, url)
        deadline = time.monotonic() + 10
        while True:
            try:
                with urllib.request.urlopen(page, timeout=1) as response:
                    assert response.status == 200
                    break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
    finally:
        assert finalize() is None
    assert server.poll() is not None


def test_screenshot_command_is_registered():
    import argparse

    from app.screenshot_cli import register

    parser = argparse.ArgumentParser(prog="srs")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["screenshot", "run.rrd", "--out", "shots", "--views", "world"])
    assert args.rrd == "run.rrd" and args.out == "shots" and args.views == "world" and callable(args.func)
    assert args.func(parser.parse_args(["screenshot", "/nonexistent.rrd", "--out", "shots"])) == 1
