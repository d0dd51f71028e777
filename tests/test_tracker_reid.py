"""The partner recognised again after any separation (tracker.partner_reacquire = "reachable").

TrackerCore on synthetic scans of a 30 x 15 m room split by a wall (x = 14 m, open above
y = 10 m), the robot's laser at (3, 5) looking along +x. The partner starts beside the robot,
walks off at 1.2 m/s and is out of sight for a minute or five; a passer-by strolling at 0.5 m/s
turns up nearby first, and the partner comes back round the wall's end.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.contract import codec
from common.contract.config import load_config
from common.contract.keys import Keys
from common.contract.messages import PeopleTracks, Pose2D
from services.tracker import params as _params  # noqa: F401  (declares [tracker])
from services.tracker.core import TrackerCore
from services.tracker.synthetic import Room, synth_scan

ROOM = Room(bounds=(0.0, 0.0, 30.0, 15.0), pillars=[(14.0, 0.0, 14.3, 10.0)])
GRID = ROOM.grid(resolution=0.05)
KEYS = Keys()
DT = 0.05
LOST_AT = 10.0  # the partner leaves the laser's view


def make_core(mode: str, laser=(3.0, 5.0, 0.0)) -> TrackerCore:
    cfg = load_config(None, [f'tracker.partner_reacquire="{mode}"'], sections=["tracker"])["tracker"]
    core = TrackerCore(cfg, KEYS, GRID)
    core.on_message(KEYS.robot_pose, Pose2D(stamp=0.0, x=laser[0], y=laser[1], theta=laser[2]), 0.0)
    return core


def along(points, speed: float, t: float) -> np.ndarray:
    """(x, y, heading, gait phase) after walking t seconds along the polyline ``points`` at ``speed``."""
    points = np.asarray(points, dtype=float)
    left = speed * max(t, 0.0)
    for a, b in zip(points[:-1], points[1:]):
        step = float(np.hypot(*(b - a)))
        if left <= step:
            xy = a + (b - a) * (left / step)
            return np.array([*xy, math.atan2(*(b - a)[::-1]), 2 * math.pi * 0.9 * t])
        left -= step
    a, b = points[-2], points[-1]
    return np.array([*b, math.atan2(*(b - a)[::-1]), 0.0])


def partner_at(t: float, back: float):
    if t < 3.0:
        return np.array([3.8, 6.3, 0.0, 0.0])  # beside the robot
    if t < LOST_AT:
        return along([(3.8, 6.3), (12.0, 6.3)], 1.2, t - 3.0)
    if t < back:
        return None  # out of sight
    return along([(16.0, 12.5), (4.0, 12.5)], 1.2, t - back)  # round the wall's end


def run(core: TrackerCore, back: float, end: float, passer_from: float | None, laser=(3.0, 5.0, 0.0)):
    rng = np.random.default_rng(1)
    outs = []
    for k in range(int(round(end / DT))):
        t = k * DT
        people = [p for p in (partner_at(t, back),) if p is not None]
        if passer_from is not None and t >= passer_from:
            people.append(along([(7.0, 2.0), (13.0, 2.0)], 0.5, t - passer_from))
        outs.append(core.process_scan(synth_scan(ROOM, laser, np.array(people).reshape(-1, 4), stamp=t, rng=rng)))
    return outs


def track(out: PeopleTracks, track_id: int):
    return next((t for t in out.tracks if t.track_id == track_id), None)


@pytest.mark.parametrize("gap", [60.0, 300.0])
def test_the_partner_is_recognised_again_after_a_minute_or_five_with_a_passer_by_nearby(gap):
    back = LOST_AT + gap
    core = make_core("reachable")
    outs = run(core, back, back + 8.0, passer_from=back - 3.0)
    first = outs[int(2.5 / DT)].partner_id
    assert first >= 0 and outs[int(2.5 / DT)].partner_confidence == 1.0
    lost = outs[int((LOST_AT + 5.0) / DT)]
    assert lost.partner_id == -1 and lost.partner_confidence == 0.0
    # The passer-by turns up first and is taken, with less than full confidence ...
    early = outs[int((back - 1.5) / DT)]
    passer_xy = along([(7.0, 2.0), (13.0, 2.0)], 0.5, 1.5)[:2]
    assert early.partner_id == first and 0.0 < early.partner_confidence < 1.0
    assert math.hypot(track(early, first).x - passer_xy[0], track(early, first).y - passer_xy[1]) < 0.5
    # ... and given back when the evidence turns: the partner walks as the partner did.
    end = outs[-1]
    truth = partner_at(back + 8.0 - DT, back)
    partner = track(end, end.partner_id)
    assert end.partner_id == first and math.hypot(partner.x - truth[0], partner.y - truth[1]) < 0.4
    assert end.partner_confidence > 0.5 and end.partner_seen
    passer_now = along([(7.0, 2.0), (13.0, 2.0)], 0.5, back + 8.0 - DT - (back - 3.0))[:2]
    others = [t for t in end.tracks if t.track_id != first and math.hypot(t.x - passer_now[0], t.y - passer_now[1]) < 0.5]
    assert others, "the passer-by keeps a track of their own"
    stats = core.stats()
    assert stats["partner_undone"] + stats["partner_switches"] >= 1
    assert all(0.0 <= o.partner_confidence <= 1.0 for o in outs)
    # The same minute with the nearby rule (15 s, a few metres): the partner is never found again.
    if gap == 60.0:
        nearby = run(make_core("nearby"), back, back + 8.0, passer_from=back - 3.0)
        assert nearby[-1].partner_id == -1


def test_a_track_beyond_reach_along_the_map_is_not_the_partner_however_near_in_a_straight_line():
    """Lost left of the wall, a person 2 m away but right of it 3 s later: 8 m round the wall's end."""
    laser = (14.15, 13.5, -math.pi / 2)  # above the wall's end, looking down both sides
    ends = {}
    for mode in ("reachable", "nearby"):
        core = make_core(mode, laser)
        rng = np.random.default_rng(2)
        outs = []
        for k in range(int(11.0 / DT)):
            t = k * DT
            people = []
            if t < 6.0:  # beside the laser, then down the left side
                people.append(along([(13.0, 12.8), (13.0, 6.0)], 1.2, max(0.0, t - 1.5)))
            if t >= 9.0:  # right of the wall, 3 s later
                people.append(along([(14.8, 5.0), (14.8, 2.0)], 0.8, t - 9.0))
            outs.append(core.process_scan(synth_scan(ROOM, laser, np.array(people).reshape(-1, 4), stamp=t, rng=rng)))
        assert outs[int(5.5 / DT)].partner_id >= 0 and any(t.state == "confirmed" for t in outs[-1].tracks)
        ends[mode] = outs[-1].partner_id
    assert ends["reachable"] == -1
    assert ends["nearby"] >= 0  # the circle of a few metres takes the stranger beyond the wall


def test_people_tracks_carry_the_partner_confidence_and_old_payloads_decode():
    msg = PeopleTracks(stamp=1.0, tracks=[], partner_id=3, partner_seen=True, partner_confidence=0.75)
    assert codec.decode(codec.encode(msg), PeopleTracks).partner_confidence == 0.75
    import msgpack

    raw = msgpack.unpackb(codec.encode(msg), raw=False)
    del raw["partner_confidence"]  # a payload from before the field
    assert codec.decode(msgpack.packb(raw, use_bin_type=True), PeopleTracks).partner_confidence == 0.0
