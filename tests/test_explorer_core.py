"""The explorer core on the plaza world, stepped by the LocalRunner: observations, partner inference,
instructions, episodes, persistence, bad input, and `srs explorer fields` as a process."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

import common.contract.params  # noqa: F401  (declares [search])
import services.explorer.params  # noqa: F401  (declares [explorer])
from common.contract.config import load_config
from common.contract.keys import Keys
from common.world.maps import load_map
from common.contract.messages import (EXPLORED_BY_INSTRUCTION, EXPLORED_BY_PARTNER, EXPLORED_BY_ROBOT, EpisodeState,
                                      ExplorationMap, Instruction, InstructionSet, InstructionStatus, PeopleTracks,
                                      PersonTrack, Pose2D, Shape)
from common.runtime.local import LocalRunner
from common.world.search_grid import SearchGrid
from services.explorer.core import ExplorerCore
from services.explorer.reward import search_fields, uniform_belief
from services.explorer.state import StateStore, default_state_path
from tests.conftest import REPO, SRS

KEYS = Keys()
# Free spots of the plaza world (30 x 24 m, blocks in a 2 x 2 layout with a court): far apart.
ROBOT_XY = (2.0, 2.0)
PARTNER_XY = (28.0, 22.0)
CLAIM_XY = (21.0, 14.0)


@pytest.fixture(scope="module")
def search() -> SearchGrid:
    return SearchGrid(load_map("plaza"), cell=0.5)


def make(search, tmp_path, *overrides):
    cfg = load_config(overrides=list(overrides), sections=["search", "explorer"])
    core = ExplorerCore(search, KEYS, cfg["explorer"], cfg["search"], store=StateStore(tmp_path / "r1.npz"))
    runner = LocalRunner([core], encode=True)
    return core, runner


def send(runner, key, msg, now):
    runner.publish(key, msg)
    runner.step(now)


def status(runner, iid) -> InstructionStatus | None:
    return runner.latest.get(KEYS.instruction_status_for(iid))


def latest_map(runner) -> ExplorationMap:
    return runner.latest[KEYS.explorer_map]


def people(stamp, xy, *, seen=True, state="confirmed", last_detection=None):
    track = PersonTrack(track_id=4, x=xy[0], y=xy[1], vx=0.0, vy=0.0, confidence=0.9, state=state,
                        last_detection=stamp if last_detection is None else last_detection, partner=True)
    return PeopleTracks(stamp=stamp, tracks=[track], partner_id=4, partner_seen=seen)


def instruction(iid, kind, shape, *, op="add", ttl=0.0, stamp=0.0):
    return Instruction(id=iid, hid="h1", kind=kind, op=op, shape=shape, ttl_s=ttl, stamp=stamp)


def circle(xy, r):
    return Shape(kind="circle", x=xy[0], y=xy[1], r=r)


def test_robot_observations_mark_its_visible_cells(search, tmp_path):
    core, runner = make(search, tmp_path)
    send(runner, KEYS.robot_pose, Pose2D(stamp=0.0, x=ROBOT_XY[0], y=ROBOT_XY[1], theta=0.0), 0.0)
    seen = search.visible_from(ROBOT_XY, 5.0)
    belief = latest_map(runner)
    assert np.flatnonzero(belief.explored).tolist() == seen.tolist()
    assert np.all(belief.explored[seen] == EXPLORED_BY_ROBOT)
    assert belief.progress == pytest.approx(seen.size / search.n_cells)
    assert belief.contributions == {"robot": pytest.approx(seen.size / search.n_cells), "partner": 0.0, "instruction": 0.0}
    assert belief.grid_hash == search.hash
    reward = runner.latest[KEYS.explorer_reward]
    expected = search_fields(search.obs(5.0), uniform_belief(belief.explored == 0))
    np.testing.assert_allclose(reward.reward, expected.reward, atol=1e-6)
    np.testing.assert_allclose(reward.observability, expected.observability, atol=1e-6)
    np.testing.assert_allclose(reward.isolation, expected.isolation, atol=1e-6)
    assert not np.any(reward.reward[seen[search.obs(5.0)[seen].sum(axis=1).A1 == 0]])


def test_partner_inference_only_while_seen_by_a_detection(search, tmp_path):
    core, runner = make(search, tmp_path)
    window = core.params["partner_seen_window"]
    send(runner, KEYS.tracker_people, people(1.0, PARTNER_XY, seen=False), 1.0)
    send(runner, KEYS.tracker_people, people(1.1, PARTNER_XY, state="coasting"), 1.1)
    send(runner, KEYS.tracker_people, people(1.2, PARTNER_XY, last_detection=1.2 - window - 0.05), 1.2)
    assert KEYS.explorer_map not in runner.latest or not latest_map(runner).explored.any()
    assert core.counters["partner_not_seen"] == 1 and core.counters["partner_not_detected"] == 2
    send(runner, KEYS.tracker_people, people(1.3, PARTNER_XY, last_detection=1.3 - window / 2), 1.3)
    seen = search.visible_from(PARTNER_XY, 5.0)
    belief = latest_map(runner)
    assert np.flatnonzero(belief.explored).tolist() == seen.tolist()
    assert np.all(belief.explored[seen] == EXPLORED_BY_PARTNER)
    assert belief.contributions["partner"] == pytest.approx(belief.progress)


def test_without_partner_inference_the_tracks_are_not_listened_to(search, tmp_path):
    """The no-inference ablation is configuration: the core does not subscribe to the tracks, so it runs so live too."""
    core, runner = make(search, tmp_path, "explorer.partner_inference=false")
    assert KEYS.tracker_people not in {s.key for s in core.subscriptions}
    send(runner, KEYS.tracker_people, people(1.3, PARTNER_XY, last_detection=1.3), 1.3)
    send(runner, KEYS.robot_pose, Pose2D(stamp=2.0, x=ROBOT_XY[0], y=ROBOT_XY[1], theta=0.0), 2.0)
    belief = latest_map(runner)
    assert belief.explored.any() and not np.any(belief.explored & EXPLORED_BY_PARTNER)
    assert core.counters["received.people"] == 0 and core.counters["received.pose"] == 1
    inferring, _ = make(search, tmp_path / "default")
    assert KEYS.tracker_people in {s.key for s in inferring.subscriptions}


def test_going_to_claims_until_cancel_or_expiry(search, tmp_path):
    core, runner = make(search, tmp_path)
    place = circle(CLAIM_XY, 3.0)
    cells = np.flatnonzero(place.contains(search.centers))
    send(runner, KEYS.hmi_instruction, instruction("g1", "going_to", place, stamp=0.0), 0.0)
    assert status(runner, "g1").state == "accepted" and status(runner, "g1").consumer == "explorer"
    belief = latest_map(runner)
    assert np.flatnonzero(belief.claimed).tolist() == cells.tolist()
    assert not belief.explored.any()  # claimed is not explored: shown apart
    to_search = np.ones(search.n_cells, dtype=bool)
    to_search[cells] = False
    expected = search_fields(search.obs(5.0), uniform_belief(to_search))
    np.testing.assert_allclose(runner.latest[KEYS.explorer_reward].observability, expected.observability, atol=1e-6)

    send(runner, KEYS.hmi_instruction, instruction("g1", "going_to", place, op="cancel", stamp=0.5), 0.5)
    assert status(runner, "g1").state == "cancelled"
    runner.step(0.7)
    assert not latest_map(runner).claimed.any()

    send(runner, KEYS.hmi_instruction, instruction("g2", "going_to", place, ttl=2.0, stamp=1.0), 1.0)
    runner.run(until=2.9, dt=0.1)
    assert status(runner, "g2").state == "accepted" and latest_map(runner).claimed.any()
    runner.run(until=3.2, dt=0.1)
    assert status(runner, "g2").state == "expired"
    assert not latest_map(runner).claimed.any()


def test_been_here_marks_explored_and_cancel_reverts(search, tmp_path):
    core, runner = make(search, tmp_path)
    square = Shape(kind="polygon", points=np.array([[17.0, 10.0], [24.0, 10.0], [24.0, 17.0], [17.0, 17.0]]))
    cells = np.flatnonzero(square.contains(search.centers))
    send(runner, KEYS.hmi_instruction, instruction("b1", "been_here", square), 0.0)
    assert status(runner, "b1").state == "accepted"
    belief = latest_map(runner)
    assert np.flatnonzero(belief.explored).tolist() == cells.tolist()
    assert np.all(belief.explored[cells] == EXPLORED_BY_INSTRUCTION)
    assert belief.contributions["instruction"] == pytest.approx(cells.size / search.n_cells)
    # The robot sees part of it too; cancelling the instruction keeps what the robot saw.
    send(runner, KEYS.robot_pose, Pose2D(stamp=0.5, x=20.5, y=13.5, theta=0.0), 0.5)
    send(runner, KEYS.hmi_instruction, instruction("b1", "been_here", square, op="cancel"), 1.0)
    assert status(runner, "b1").state == "cancelled"
    runner.step(1.2)
    robot_seen = search.visible_from((20.5, 13.5), 5.0)
    assert np.flatnonzero(latest_map(runner).explored).tolist() == robot_seen.tolist()


@pytest.mark.parametrize("shape, reason", [
    (circle((-5.0, 3.0), 2.0), "outside the map"),
    (circle((5.0, 5.0), 45.0), "radius 45.00 m is outside"),
    (circle((5.0, 5.0), 0.1), "radius 0.10 m is outside"),
    (Shape(kind="polygon", points=np.array([[1.0, 1.0], [4.0, 1.0]])), "3 to 64 points"),
    (circle((7.0, 7.0), 0.6), "covers no explorable cell"),  # inside a building block
])
def test_invalid_places_are_refused_with_a_reason(search, tmp_path, shape, reason):
    core, runner = make(search, tmp_path)
    send(runner, KEYS.hmi_instruction, instruction("bad", "going_to", shape), 0.0)
    answer = status(runner, "bad")
    assert answer.state == "refused" and reason in answer.reason
    assert not core.claimed.any() and not core.explored.any()


def test_planner_instructions_are_not_answered_and_repeats_answer_once(search, tmp_path):
    core, runner = make(search, tmp_path)
    send(runner, KEYS.hmi_instruction, instruction("p1", "go_to", circle(CLAIM_XY, 2.0)), 0.0)
    assert status(runner, "p1") is None
    send(runner, KEYS.hmi_instruction, instruction("g1", "going_to", circle(CLAIM_XY, 2.0)), 0.1)
    first = status(runner, "g1")
    send(runner, KEYS.hmi_instruction, instruction("g1", "going_to", circle(CLAIM_XY, 2.0)), 0.2)
    assert status(runner, "g1").stamp == first.stamp
    assert core.counters["instruction_repeats"] == 1


def test_instruction_set_applies_and_releases(search, tmp_path):
    core, runner = make(search, tmp_path)
    claim = instruction("g1", "going_to", circle(CLAIM_XY, 2.0), stamp=0.0)
    send(runner, KEYS.hmi_instructions, InstructionSet(stamp=0.5, hid="h1", instructions=[claim]), 0.5)
    assert status(runner, "g1").state == "accepted" and core.claimed.any()
    newer = instruction("g2", "going_to", circle(PARTNER_XY, 2.0), stamp=0.8)
    send(runner, KEYS.hmi_instruction, newer, 0.8)
    # A set published before g2 existed drops g1 but must not drop g2.
    send(runner, KEYS.hmi_instructions, InstructionSet(stamp=0.7, hid="h1", instructions=[]), 1.0)
    assert status(runner, "g1").state == "cancelled"
    assert status(runner, "g2").state == "accepted"
    assert np.array_equal(np.flatnonzero(core.claimed), np.flatnonzero(newer.shape.contains(search.centers)))


def test_new_episode_resets_and_same_episode_keeps(search, tmp_path):
    core, runner = make(search, tmp_path)
    send(runner, KEYS.episode_state, EpisodeState(stamp=0.0, episode_id="e1", phase="running"), 0.0)
    send(runner, KEYS.robot_pose, Pose2D(stamp=0.1, x=ROBOT_XY[0], y=ROBOT_XY[1], theta=0.0), 0.2)
    send(runner, KEYS.hmi_instruction, instruction("g1", "going_to", circle(CLAIM_XY, 2.0)), 0.4)
    send(runner, KEYS.episode_state, EpisodeState(stamp=0.5, episode_id="e1", phase="running"), 0.6)
    assert latest_map(runner).progress > 0 and latest_map(runner).claimed.any()
    send(runner, KEYS.episode_state, EpisodeState(stamp=1.0, episode_id="e2", phase="running"), 1.0)
    belief = latest_map(runner)
    assert belief.episode_id == "e2" and belief.progress == 0 and not belief.claimed.any()
    assert runner.latest[KEYS.explorer_reward].reward.max() == pytest.approx(np.log(2), abs=1e-6)


def test_heartbeat_at_least_one_hz(search, tmp_path):
    core, runner = make(search, tmp_path)
    stamps = []
    runner.taps.append(lambda key, msg, now: stamps.append(now) if key == KEYS.explorer_map else None)
    runner.run(until=5.0, dt=0.05)
    assert len(stamps) >= 5 and np.max(np.diff(stamps)) <= 1.0 + 1e-9


def test_bad_input_is_rejected_and_counted(search, tmp_path):
    core, runner = make(search, tmp_path)
    send(runner, KEYS.robot_pose, Pose2D(stamp=0.0, x=ROBOT_XY[0], y=ROBOT_XY[1], theta=0.0), 0.0)
    before = core.explored.copy()
    send(runner, KEYS.robot_pose, Pose2D(stamp=0.1, x=15.0, y=12.0, theta=0.0, frame_id="odom"), 0.1)
    send(runner, KEYS.robot_pose, Pose2D(stamp=0.2, x=500.0, y=12.0, theta=0.0), 0.2)
    tracks = people(0.3, PARTNER_XY)
    tracks.partner_id = 9
    send(runner, KEYS.tracker_people, tracks, 0.3)
    assert np.array_equal(core.explored, before)
    assert core.counters["rejected.pose"] == 2 and core.counters["rejected.people"] == 1


def test_state_survives_a_new_core_of_the_same_episode(search, tmp_path):
    core, runner = make(search, tmp_path)
    send(runner, KEYS.episode_state, EpisodeState(stamp=0.0, episode_id="e1", phase="running"), 0.0)
    send(runner, KEYS.robot_pose, Pose2D(stamp=0.1, x=ROBOT_XY[0], y=ROBOT_XY[1], theta=0.0), 0.2)
    send(runner, KEYS.tracker_people, people(0.3, PARTNER_XY), 0.4)
    send(runner, KEYS.hmi_instruction, instruction("g1", "going_to", circle(CLAIM_XY, 2.0)), 0.5)
    send(runner, KEYS.hmi_instruction, instruction("bad", "been_here", circle((-9.0, 0.0), 2.0)), 0.55)
    # The instruction was written at once, before any publication came due.
    published = latest_map(runner)

    again, rerun = make(search, tmp_path)
    assert again.episode_id == "e1"
    np.testing.assert_array_equal(again.explored, core.explored)
    np.testing.assert_array_equal(again.claimed, core.claimed)
    assert again.answered == {"g1": "accepted", "bad": "refused"}
    send(rerun, KEYS.episode_state, EpisodeState(stamp=1.0, episode_id="e1", phase="running"), 1.0)
    send(rerun, KEYS.hmi_instruction, instruction("g1", "going_to", circle(CLAIM_XY, 2.0)), 1.1)
    assert status(rerun, "g1") is None  # answered before the restart: not again
    rerun.step(2.5)
    restored = latest_map(rerun)
    np.testing.assert_array_equal(restored.explored, core.explored)
    np.testing.assert_array_equal(restored.claimed, core.claimed)
    assert restored.progress == pytest.approx(published.progress if published.explored.any() else core.progress)

    fresh, refresh = make(search, tmp_path)
    send(refresh, KEYS.episode_state, EpisodeState(stamp=2.0, episode_id="e9", phase="running"), 2.0)
    assert not fresh.explored.any() and not fresh.claimed.any()


def test_state_for_another_grid_or_corrupt_is_ignored(search, tmp_path):
    core, runner = make(search, tmp_path)
    send(runner, KEYS.robot_pose, Pose2D(stamp=0.0, x=ROBOT_XY[0], y=ROBOT_XY[1], theta=0.0), 0.0)
    assert (tmp_path / "r1.npz").exists()
    coarse = SearchGrid(load_map("plaza"), cell=1.0)
    other, _ = make(coarse, tmp_path)
    assert not other.explored.any()
    (tmp_path / "r1.npz").write_bytes(b"not an npz")
    broken, _ = make(search, tmp_path)
    assert not broken.explored.any()


def test_fields_command_writes_the_documented_arrays(search, tmp_path):
    out, png = tmp_path / "fields.npz", tmp_path / "fields.png"
    mask = np.zeros(search.shape, dtype=bool)
    iy, ix = np.divmod(search.flat, search.shape[1])
    disc = np.hypot(search.centers[:, 0] - 5.0, search.centers[:, 1] - 6.0) <= 4.0
    mask[iy[disc], ix[disc]] = True
    np.save(tmp_path / "mask.npy", mask)
    # The same explored cells given both ways; the PNG is drawn once (matplotlib is slow to import).
    for explored in (["--explored", str(tmp_path / "mask.npy"), "--png", str(png)], ["--explored-disc", "5,6,4"]):
        done = subprocess.run([*SRS, "explorer", "fields", "plaza", *explored, "--cell", "0.5", "--radius", "5",
                               "--out", str(out)], cwd=REPO, capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stderr
        assert json.loads(done.stdout.strip().splitlines()[-1])["cells"] == search.n_cells
        with np.load(out) as fields:
            assert set(fields.files) >= {"O", "I", "S", "R", "explorable", "origin", "cell"}
            np.testing.assert_array_equal(fields["explorable"], search.explorable)
            assert tuple(fields["origin"]) == search.origin and float(fields["cell"]) == 0.5
            expected = search_fields(search.obs(5.0), uniform_belief(~disc))
            np.testing.assert_allclose(fields["R"], search.to_image(expected.reward), atol=1e-12)
            np.testing.assert_allclose(fields["I"], search.to_image(expected.isolation), atol=1e-12)
            # Row 0 is the lowest y: a cell's value sits at origin + (ix, iy)·cell.
            cell = int(np.argmax(expected.observability))
            y, x = np.divmod(search.flat[cell], search.shape[1])
            assert fields["O"][y, x] == expected.observability[cell]
        assert png.stat().st_size > 10_000
    bad = subprocess.run([*SRS, "explorer", "fields", "plaza", "--origin", "7,7", "--out", str(out)], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "not in free space" in bad.stderr


def test_state_path_follows_config_then_environment(tmp_path, monkeypatch):
    grid_hash = "9aab5499522c01268bb5a842ff490913"
    monkeypatch.setenv("SRS_STATE_DIR", str(tmp_path / "env"))
    assert default_state_path("r2", grid_hash) == tmp_path / "env" / "explorer" / "r2-9aab5499522c.npz"
    assert default_state_path("r2", grid_hash, str(tmp_path / "cfg")) == tmp_path / "cfg" / "r2-9aab5499522c.npz"
    monkeypatch.delenv("SRS_STATE_DIR")
    assert default_state_path("r2", grid_hash) == Path.home() / ".cache" / "srs-search" / "explorer" / "r2-9aab5499522c.npz"


def test_each_world_keeps_its_own_state_file_in_a_shared_state_dir(search, tmp_path, caplog):
    """A demo on plaza after one on another world: no "state file is for another grid", and each world gets its own back."""
    cfg = load_config(overrides=[], sections=["search", "explorer"])
    other = SearchGrid(load_map("campus"), cell=0.5)

    def explorer(grid: SearchGrid) -> tuple[ExplorerCore, LocalRunner]:
        core = ExplorerCore(grid, KEYS, cfg["explorer"], cfg["search"],
                            store=StateStore(default_state_path("r1", grid.hash, str(tmp_path))))
        return core, LocalRunner([core], encode=True)

    for grid, xy in ((search, ROBOT_XY), (other, tuple(other.centers[0]))):
        core, runner = explorer(grid)
        send(runner, KEYS.episode_state, EpisodeState(stamp=0.0, episode_id=f"on-{grid.grid.name}", phase="running"), 0.0)
        send(runner, KEYS.robot_pose, Pose2D(stamp=0.5, x=float(xy[0]), y=float(xy[1]), theta=0.0), 0.5)
        assert core.progress > 0
    assert len(list(tmp_path.glob("r1-*.npz"))) == 2
    with caplog.at_level("INFO", logger="srs.explorer"):
        back, _ = explorer(search)
    assert back.episode_id == f"on-{search.grid.name}" and back.progress > 0
    assert not [r for r in caplog.records if r.levelname == "WARNING"], caplog.text


def test_theory_of_mind_predicts_the_unseen_partner_and_weighs_the_reward(search, tmp_path):
    core, runner = make(search, tmp_path, "explorer.theory_of_mind=true")
    send(runner, KEYS.robot_pose, Pose2D(stamp=0.0, x=ROBOT_XY[0], y=ROBOT_XY[1], theta=0.0), 0.0)
    send(runner, KEYS.tracker_people, people(0.0, PARTNER_XY), 0.1)
    certain = (latest_map(runner).explored & EXPLORED_BY_PARTNER) != 0
    before = core.partner_searched().copy()
    np.testing.assert_array_equal(before > 0, certain)  # seen, nothing predicted yet
    for k in range(1, 40):  # 20 s out of sight
        send(runner, KEYS.tracker_people, people(k * 0.5, PARTNER_XY, seen=False), k * 0.5)
    q = core.partner_searched()
    predicted = (q > 0) & ~certain
    assert predicted.sum() > 50 and np.all(q[certain] == 1.0) and q[~certain].max() < 1.0
    # The reward's belief is B ∝ (1 − robot)(1 − q_h): the prediction lowers the observability there.
    robot = (latest_map(runner).explored & EXPLORED_BY_ROBOT) != 0
    u = (~robot) * (1.0 - q)
    expected = search_fields(search.obs(5.0), u / u.sum())
    reward = runner.latest[KEYS.explorer_reward]
    np.testing.assert_allclose(reward.observability, expected.observability, rtol=0, atol=2e-3 * expected.observability.max())
    # The paper's belief (theory of mind off) is untouched by the same messages.
    plain, plain_runner = make(search, tmp_path / "plain")
    send(plain_runner, KEYS.tracker_people, people(0.0, PARTNER_XY), 0.1)
    np.testing.assert_array_equal(plain.partner_searched(), certain.astype(float))


def test_the_predicted_search_is_published_and_survives_a_restart(search, tmp_path):
    core, runner = make(search, tmp_path, "explorer.theory_of_mind=true")
    send(runner, KEYS.episode_state, EpisodeState(stamp=0.0, episode_id="e1", phase="running"), 0.0)
    send(runner, KEYS.robot_pose, Pose2D(stamp=0.0, x=ROBOT_XY[0], y=ROBOT_XY[1], theta=0.0), 0.0)
    send(runner, KEYS.tracker_people, people(0.0, PARTNER_XY), 0.1)
    for k in range(1, 40):  # 20 s out of sight: a prediction grows
        send(runner, KEYS.tracker_people, people(k * 0.5, PARTNER_XY, seen=False), k * 0.5)
    runner.step(21.0)
    published = latest_map(runner).partner_searched
    q = core.partner_searched()
    assert published.shape == (search.n_cells,) and published.dtype == np.uint8
    np.testing.assert_array_equal(published, np.rint(q * 255).astype(np.uint8))
    assert ((published > 0) & (published < 255)).sum() > 50  # predicted, not only certain

    core._save()  # as a crash would find it after the last write
    again, rerun = make(search, tmp_path, "explorer.theory_of_mind=true")
    assert again.counters["restored"] == 1
    np.testing.assert_allclose(again.partner_searched(), published / 255.0, atol=1e-6)
    send(rerun, KEYS.episode_state, EpisodeState(stamp=21.5, episode_id="e1", phase="running"), 21.5)
    rerun.step(23.0)
    np.testing.assert_array_equal(latest_map(rerun).partner_searched, published)
    # Without theory of mind nothing is published, and a prediction in the file is not taken back.
    plain, plain_runner = make(search, tmp_path)
    plain_runner.step(24.0)
    assert latest_map(plain_runner).partner_searched.size == 0
    np.testing.assert_array_equal(plain.partner_searched(), (plain.explored & EXPLORED_BY_PARTNER) != 0)
