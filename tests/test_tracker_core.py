"""TrackerCore on synthetic scenes: track life cycle, crossings, occlusion, partner rules, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.contract import codec
from common.contract.config import load_config
from common.contract.keys import Keys
from common.contract.messages import EpisodeState, LaserScan, PartnerChoice, PeopleTracks, Pose2D
from common.runtime import LocalRunner
from services.tracker import params as _params  # noqa: F401  (declares [tracker])
from services.tracker.core import TrackerCore
from services.tracker.synthetic import Room, synth_scan

ROOM = Room(bounds=(0.0, 0.0, 20.0, 15.0), pillars=[(9.0, 6.0, 10.0, 7.0)])
GRID = ROOM.grid(resolution=0.05)
KEYS = Keys()
DT = 0.05  # 20 Hz scans
ROBOT = (2.0, 7.5, 0.0)


def config(*overrides: str) -> dict:
    return load_config(None, list(overrides), sections=["tracker"])["tracker"]


def make_core(*overrides: str, grid=GRID) -> TrackerCore:
    core = TrackerCore(config(*overrides), KEYS, grid)
    core.on_message(KEYS.robot_pose, Pose2D(stamp=0.0, x=ROBOT[0], y=ROBOT[1], theta=ROBOT[2]), 0.0)
    return core


def person_at(path, t: float) -> np.ndarray:
    """(x, y, heading, gait phase) of a person walking a straight line path = (start, velocity)."""
    (x0, y0), (vx, vy) = path
    speed = math.hypot(vx, vy)
    return np.array([x0 + vx * t, y0 + vy * t, math.atan2(vy, vx) if speed else 0.0, 2 * math.pi * 0.9 * t * (speed > 0)])


def run(core: TrackerCore, paths, duration: float, start: float = 0.0, seed: int = 0, visible=None) -> list[PeopleTracks]:
    rng = np.random.default_rng(seed)
    outs = []
    for k in range(int(round(duration / DT))):
        t = start + k * DT
        people = [person_at(p, t) for i, p in enumerate(paths) if visible is None or visible(i, t)]
        out = core.process_scan(synth_scan(ROOM, ROBOT, np.array(people).reshape(-1, 4), stamp=t, rng=rng))
        outs.append(out)
    return outs


def confirmed(out: PeopleTracks):
    return [t for t in out.tracks if t.state == "confirmed"]


def nearest_track(out: PeopleTracks, xy, states=("confirmed", "coasting")):
    tracks = [t for t in out.tracks if t.state in states]
    if not tracks:
        return None, math.inf
    d = [math.hypot(t.x - xy[0], t.y - xy[1]) for t in tracks]
    i = int(np.argmin(d))
    return tracks[i], d[i]


def test_a_walking_person_is_confirmed_after_n_of_m_and_tracked_with_velocity():
    core = make_core()
    path = ((5.0, 3.0), (0.8, 0.3))
    outs = run(core, [path], 4.0)
    n = config()["confirm_hits"]
    assert all(t.state == "tentative" for t in outs[n - 2].tracks) and confirmed(outs[n - 1])
    final = confirmed(outs[-1])
    assert len(final) == 1 and len({t.track_id for o in outs for t in confirmed(o)}) == 1
    truth = person_at(path, 4.0 - DT)
    assert math.hypot(final[0].x - truth[0], final[0].y - truth[1]) < 0.15
    assert math.hypot(final[0].vx - 0.8, final[0].vy - 0.3) < 0.25
    assert final[0].last_detection == pytest.approx(4.0 - DT)
    assert 0.9 <= final[0].confidence <= 1.0
    assert np.all(np.linalg.eigvalsh(final[0].covariance) > 0)


def test_two_people_crossing_keep_their_ids():
    core = make_core()
    # Their paths cross at (11.2, 11); they pass 0.75 m apart at t = 5.9 s, the nearer hiding the other.
    paths = [((6.0, 11.0), (0.8, 0.0)), ((11.2, 14.2), (0.0, -0.64))]
    outs = run(core, paths, 10.0)
    ids = []
    for t_check in (2.0, 8.0):
        out = outs[int(round(t_check / DT))]
        ids.append([nearest_track(out, person_at(p, t_check)[:2]) for p in paths])
    for (track_a, d_a), (track_b, d_b) in zip(ids[0], ids[1]):
        assert d_a < 0.3 and d_b < 0.3 and track_a.track_id == track_b.track_id


def test_an_occluded_person_coasts_and_keeps_the_id_then_an_absent_one_is_deleted():
    cfg = config()
    core = make_core()
    path = ((5.0, 12.0), (0.0, -0.7))
    hidden = lambda i, t: not (3.0 <= t < 4.0)  # noqa: E731  one second behind nothing: just gone from the scan
    outs = run(core, [path], 6.0, visible=hidden)
    before = nearest_track(outs[int(2.9 / DT)], person_at(path, 2.9)[:2])[0]
    during = [t for t in outs[int(3.5 / DT)].tracks if t.track_id == before.track_id]
    assert during and during[0].state == "coasting" and during[0].confidence < before.confidence
    after, d = nearest_track(outs[int(5.0 / DT)], person_at(path, 5.0)[:2])
    assert after.track_id == before.track_id and d < 0.3
    # Gone for good: deleted once coast_time has passed without a detection.
    outs = run(core, [path], cfg["coast_time"] + 0.5, start=6.0, visible=lambda i, t: False)
    assert outs[-1].tracks == []


def test_partner_is_the_person_beside_the_robot_and_survives_a_passer_by_crossing():
    core = make_core()
    core.on_message(KEYS.episode_state, EpisodeState(stamp=0.0, episode_id="e1", phase="running"), 0.0)
    partner_path = ((3.2, 8.3), (0.5, 0.0))  # starts 1.4 m from the robot, walks away along y = 8.3
    passer_path = ((9.0, 12.0), (0.0, -0.8))  # crosses the partner's line at t ~ 4.6 s
    outs = run(core, [partner_path, passer_path], 10.0)
    partner_ids = {o.partner_id for o in outs[10:]}
    assert len(partner_ids) == 1 and -1 not in partner_ids
    seen = np.mean([o.partner_seen for o in outs[10:]])
    assert seen > 0.95
    final = {t.track_id: t for t in outs[-1].tracks}
    p = final[outs[-1].partner_id]
    truth = person_at(partner_path, 10.0 - DT)
    assert p.partner and math.hypot(p.x - truth[0], p.y - truth[1]) < 0.3
    assert sum(t.partner for t in outs[-1].tracks) == 1


def test_a_passer_by_nearer_than_the_partner_at_the_start_does_not_become_the_partner():
    core = make_core()
    core.on_message(KEYS.episode_state, EpisodeState(stamp=0.0, episode_id="e1", phase="running"), 0.0)
    partner_path = ((3.0, 8.7), (0.0, 0.0))  # 1.2 m from the robot, stays
    passer_path = ((2.9, 6.7), (1.0, -0.4))  # 0.8 m from the robot at first, walks off
    outs = run(core, [partner_path, passer_path], 6.0)
    final = {t.track_id: t for t in outs[-1].tracks}
    partner = final[outs[-1].partner_id]
    assert math.hypot(partner.x - 3.0, partner.y - 8.7) < 0.2
    early = outs[int(0.5 / DT)]
    passer_early = nearest_track(early, person_at(passer_path, 0.5)[:2])[0]
    assert early.partner_id == passer_early.track_id  # the nearest wins at first ...
    assert all(o.partner_id == partner.track_id for o in outs[int(3.0 / DT):])  # ... the one who stays wins


def test_partner_is_reacquired_under_its_id_near_where_it_was_lost_but_never_a_passer_by_seen_meanwhile():
    core = make_core("tracker.coast_time=0.5")
    core.on_message(KEYS.episode_state, EpisodeState(stamp=0.0, episode_id="e1", phase="running"), 0.0)
    partner_path = ((3.0, 9.0), (0.6, 0.0))
    passer_path = ((14.0, 3.0), (0.0, 0.5))  # far away the whole time
    # The partner vanishes for 2 s (longer than coast_time: the track dies) and comes back further on.
    outs = run(core, [partner_path, passer_path], 8.0, visible=lambda i, t: i == 1 or not (2.0 <= t < 4.0))
    first = outs[int(1.5 / DT)].partner_id
    assert first > 0
    lost = outs[int(3.5 / DT)]
    assert lost.partner_id == -1 and not lost.partner_seen
    back = outs[-1]
    assert back.partner_id == first and back.partner_seen  # re-acquired under the partner's old id
    p = {t.track_id: t for t in back.tracks}[back.partner_id]
    assert math.hypot(p.x - person_at(partner_path, 8.0 - DT)[0], p.y - 9.0) < 0.3
    assert core.stats()["partner_reacquisitions"] == 1
    # A track that existed elsewhere while the partner was lost is never adopted.
    core = make_core("tracker.coast_time=0.5")
    core.on_message(KEYS.episode_state, EpisodeState(stamp=0.0, episode_id="e1", phase="running"), 0.0)
    outs = run(core, [partner_path, ((6.5, 12.0), (0.0, -0.9))], 8.0, visible=lambda i, t: i == 1 or t < 2.0)
    passer_id = nearest_track(outs[int(2.5 / DT)], person_at(((6.5, 12.0), (0.0, -0.9)), 2.5)[:2])[0].track_id
    assert all(o.partner_id != passer_id for o in outs)
    assert outs[-1].partner_id == -1


def test_set_partner_names_a_track_and_a_new_episode_starts_over():
    core = make_core()
    paths = [((3.0, 8.3), (0.0, 0.0)), ((12.0, 4.0), (0.3, 0.3))]
    outs = run(core, paths, 2.0)
    far = nearest_track(outs[-1], (12.6, 4.6))[0]
    assert outs[-1].partner_id != far.track_id
    core.set_partner(far.track_id)
    outs = run(core, paths, 1.0, start=2.0)
    assert outs[-1].partner_id == far.track_id
    core.on_message(KEYS.episode_state, EpisodeState(stamp=3.0, episode_id="e2", phase="running"), 3.0)
    outs = run(core, paths, 2.0, start=3.0)
    assert min(t.track_id for t in outs[-1].tracks) == 1  # ids restart with the episode
    beside = nearest_track(outs[-1], (3.0, 8.3))[0]
    assert outs[-1].partner_id == beside.track_id
    assert core.stats()["episodes"] == 1


def test_an_operator_names_the_partner_over_the_partner_key():
    core = make_core()
    paths = [((3.0, 8.3), (0.0, 0.0)), ((12.0, 4.0), (0.3, 0.3))]
    outs = run(core, paths, 2.0)
    far = nearest_track(outs[-1], (12.6, 4.6))[0]
    assert core.on_message(KEYS.tracker_partner, PartnerChoice(stamp=2.0, track_id=-4), 2.0) == []
    assert core.stats()["bad_partner_choice"] == 1
    core.on_message(KEYS.tracker_partner, PartnerChoice(stamp=2.0, track_id=far.track_id, source="hmi"), 2.0)
    outs = run(core, paths, 1.0, start=2.0)
    assert outs[-1].partner_id == far.track_id


def test_bad_scans_are_dropped_and_counted_and_state_is_kept():
    core = make_core()
    paths = [((5.0, 3.0), (0.5, 0.2))]
    outs = run(core, paths, 1.0)
    before = [(t.track_id, t.x, t.y) for t in outs[-1].tracks]
    good = synth_scan(ROOM, ROBOT, np.array([person_at(paths[0], 1.0)]), stamp=1.0)
    wrong_count = LaserScan(stamp=1.0, angle_min=good.angle_min, angle_max=good.angle_max,
                            angle_increment=good.angle_increment, range_min=0.1, range_max=30.0, ranges=good.ranges[:500])
    assert core.process_scan(wrong_count) is None
    older = LaserScan(stamp=0.5, angle_min=good.angle_min, angle_max=good.angle_max, angle_increment=good.angle_increment,
                      range_min=0.1, range_max=30.0, ranges=good.ranges)
    assert core.process_scan(older) is None
    stats = core.stats()
    assert stats["dropped_inconsistent"] == 1 and stats["dropped_out_of_sequence"] == 1
    assert [(t.track_id, t.x, t.y) for t in core._message(1.0, "map").tracks] == before
    # Through on_message too (what the node and the local runner call).
    assert core.on_message(KEYS.robot_scan, wrong_count, 1.0) == []
    assert core.stats()["dropped_inconsistent"] == 2
    # No pose yet: dropped and counted (process_scan), or dropped once a later scan comes first (on_message).
    fresh = TrackerCore(config(), KEYS, GRID)
    assert fresh.process_scan(good) is None and fresh.stats()["dropped_no_pose"] == 1
    fresh = TrackerCore(config(), KEYS, GRID)
    fresh.on_message(KEYS.robot_scan, good, 1.0)
    later = LaserScan(stamp=1.1, angle_min=good.angle_min, angle_max=good.angle_max, angle_increment=good.angle_increment,
                      range_min=0.1, range_max=30.0, ranges=good.ranges)
    assert fresh.on_message(KEYS.robot_scan, later, 1.1) == [] and fresh.stats()["dropped_no_pose"] == 1


@pytest.mark.parametrize("beams,fov", [(512, 180.0), (768, 270.0), (1081, 270.0)])
def test_any_consistent_beam_count_and_garbage_ranges_never_give_nan(beams, fov):
    core = make_core()
    rng = np.random.default_rng(beams)
    for k in range(40):
        scan = synth_scan(ROOM, ROBOT, np.array([person_at(((5.0, 5.0), (0.5, 0.5)), k * DT)]), stamp=k * DT,
                          beams=beams, fov_deg=fov, rng=rng)
        ranges = scan.ranges.copy()
        bad = rng.random(beams)
        ranges[bad < 0.1] = np.nan
        ranges[(bad >= 0.1) & (bad < 0.2)] = 0.0
        ranges[(bad >= 0.2) & (bad < 0.25)] = -np.inf
        ranges[(bad >= 0.25) & (bad < 0.3)] = 1e6
        scan.ranges = ranges
        out = core.process_scan(scan)
        assert out is not None
        # The wire codec rejects NaN in track fields: encoding proves every number is finite.
        back = codec.decode(codec.encode(out), PeopleTracks)
        assert all(np.all(np.isfinite([t.x, t.y, t.vx, t.vy])) for t in back.tracks)
    assert confirmed(out)


def test_a_scan_waits_for_the_pose_of_its_stamp_and_poses_between_are_interpolated():
    core = TrackerCore(config(), KEYS, GRID)
    person = np.array([person_at(((6.0, 4.0), (0.0, 0.0)), 0.0)])
    # The robot turned between the scans: the laser pose must be the one at each scan's stamp.
    first = synth_scan(ROOM, (2.0, 7.5, 0.0), person, stamp=0.0)
    assert core.on_message(KEYS.robot_scan, first, 0.0) == []  # held: its pose has not arrived
    out = core.on_message(KEYS.robot_pose, Pose2D(stamp=0.0, x=2.0, y=7.5, theta=0.0), 0.0)
    assert len(out) == 1 and out[0][0] == KEYS.tracker_people
    core.on_message(KEYS.robot_pose, Pose2D(stamp=0.1, x=2.0, y=7.5, theta=0.4), 0.1)
    mid = core.pose_at(0.05)
    assert (mid.x, mid.y) == (2.0, 7.5) and mid.theta == pytest.approx(0.2)
    for k, theta in ((1, 0.4), (2, 0.8), (3, 1.2)):
        scan = synth_scan(ROOM, (2.0, 7.5, theta), person, stamp=0.1 * k)
        out = core.on_message(KEYS.robot_scan, scan, 0.1 * k)
        out += core.on_message(KEYS.robot_pose, Pose2D(stamp=0.1 * k + 0.1, x=2.0, y=7.5, theta=theta + 0.4), 0.1 * k)
        assert len(out) == 1
    det = core.last_detections.people
    assert len(det) == 1 and np.hypot(*(det[0] - person[0, :2])) < 0.1
    assert core.stats()["dropped_no_pose"] == 0
    # A held scan is processed with the latest pose when the next scan comes first.
    late = TrackerCore(config(), KEYS, GRID)
    late.on_message(KEYS.robot_pose, Pose2D(stamp=0.0, x=2.0, y=7.5, theta=0.0), 0.0)
    assert late.on_message(KEYS.robot_scan, synth_scan(ROOM, ROBOT, person, stamp=0.1), 0.1) == []
    assert len(late.on_message(KEYS.robot_scan, synth_scan(ROOM, ROBOT, person, stamp=0.2), 0.2)) == 1
    assert late.stats()["scans"] == 1 and late.pending_scan is not None


def test_the_local_runner_path_publishes_one_message_per_scan():
    core = make_core()
    runner = LocalRunner([core], encode=True)
    rng = np.random.default_rng(0)
    got = []
    runner.taps.append(lambda key, msg, now: got.append(msg) if key == KEYS.tracker_people else None)
    for k in range(20):
        t = k * DT
        runner.publish(KEYS.robot_pose, Pose2D(stamp=t, x=ROBOT[0], y=ROBOT[1], theta=ROBOT[2]))
        runner.publish(KEYS.robot_scan, synth_scan(ROOM, ROBOT, np.array([person_at(((5, 4), (0.5, 0)), t)]), stamp=t, rng=rng))
        runner.step(t)
    assert len(got) == 20 and confirmed(got[-1]) and got[-1].frame_id == "map"


@settings(max_examples=40, deadline=None)
@given(beams=st.integers(2, 1500), angle_min=st.floats(-3.2, 3.2), span=st.floats(-6.3, 6.3).filter(lambda v: abs(v) > 1e-3),
       range_max=st.floats(0.5, 1e6), seed=st.integers(0, 2**32 - 1))
def test_random_scans_never_crash_the_core_nor_leak_nan(beams, angle_min, span, range_max, seed):
    core = make_core()
    rng = np.random.default_rng(seed)
    specials = np.array([np.nan, np.inf, -np.inf, 0.0, -1.0, 1e30, 3.4e38], dtype=np.float32)
    for k in range(3):
        ranges = rng.uniform(0.0, 40.0, beams).astype(np.float32)
        pick = rng.random(beams) < rng.random()
        ranges[pick] = rng.choice(specials, size=int(pick.sum()))
        scan = LaserScan(stamp=0.1 * k, angle_min=angle_min, angle_max=angle_min + span, angle_increment=span / (beams - 1),
                         range_min=0.05, range_max=range_max, ranges=ranges)
        out = core.process_scan(scan)
        assert out is not None
        codec.decode(codec.encode(out), PeopleTracks)  # validates: every number finite


def test_the_partner_message_survives_the_wire():
    """partner_seen and ids must be plain Python types (msgpack refuses numpy scalars)."""
    core = make_core()
    core.on_message(KEYS.episode_state, EpisodeState(stamp=0.0, episode_id="e1", phase="running"), 0.0)
    outs = run(core, [((3.0, 8.5), (0.0, 0.0))], 1.0)
    assert outs[-1].partner_seen is True and type(outs[-1].partner_id) is int
    back = codec.decode(codec.encode(outs[-1]), PeopleTracks)
    assert back.partner_seen and back.tracks[0].partner and back.partner_id == back.tracks[0].track_id
