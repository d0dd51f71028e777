"""Whether the robot knows its partner, as the page tells the person, and "that's me" (services.hmi.partner)."""

from __future__ import annotations

import json
import math

import pytest

from common.contract.keys import Keys
from common.contract.messages import PartnerChoice, PeopleTracks, PersonTrack
from common.world.map_source import search_grid_for
from common.world.maps import load_map
from services.hmi.core import HmiCore
from services.hmi.partner import PartnerWatch
from services.hmi.view import build_view, to_frame
from services.params import load_config

KEYS = Keys()


def tracks(partner_id: int, confidence: float = 1.0, ids=(4, 7)) -> PeopleTracks:
    people = [PersonTrack(track_id=i, x=2.0 + i, y=3.0, vx=0.0, vy=0.0, partner=i == partner_id) for i in ids]
    return PeopleTracks(stamp=0.0, tracks=people, partner_id=partner_id, partner_confidence=confidence)


def test_the_partner_is_lost_only_after_lost_after_without_a_sure_partner_track():
    watch = PartnerWatch(lost_after=3.0, min_confidence=0.5)
    assert watch.status(0.0) is None  # no tracker heard: nothing to say
    watch.update(tracks(4), 10.0)
    assert watch.status(10.0).identified and not watch.status(10.0).lost
    watch.update(tracks(-1), 11.0)
    flicker = watch.status(12.5)
    assert not flicker.identified and not flicker.lost and flicker.lost_for_s == pytest.approx(2.5)
    watch.update(tracks(4, confidence=0.3), 13.0)  # a doubtful re-identification is no partner
    lost = watch.status(14.0)
    assert lost.lost and lost.lost_for_s == pytest.approx(4.0) and lost.confidence == pytest.approx(0.3)
    assert [t.track_id for t in lost.tracks] == [4, 7]
    watch.update(tracks(7, confidence=0.9), 15.0)
    assert watch.status(15.0).identified and watch.status(40.0).lost_for_s == 0.0
    watch.reset()
    assert watch.status(41.0) is None


def test_the_loss_counts_from_the_first_message_heard():
    watch = PartnerWatch(lost_after=3.0, min_confidence=0.5)
    watch.update(tracks(-1), 100.0)
    assert not watch.status(101.0).lost and watch.status(103.5).lost


@pytest.mark.parametrize("bad, reason", [(9, "does not see a track #9 now (it sees #4, #7)"), ("4", "whole number"),
                                         (True, "whole number"), (4.5, "whole number"), (None, "whole number")])
def test_only_a_track_the_robot_sees_now_can_be_named(bad, reason):
    watch = PartnerWatch(lost_after=3.0, min_confidence=0.5)
    with pytest.raises(ValueError, match="does not see a track #4 now \\(it sees none\\)"):
        watch.choose(4, 0.0, "hmi/h1")
    watch.update(tracks(-1), 1.0)
    with pytest.raises(ValueError, match=reason.replace("(", "\\(").replace(")", "\\)")):
        watch.choose(bad, 1.0, "hmi/h1")
    assert watch.choose(7, 1.0, "hmi/h1") == PartnerChoice(stamp=1.0, track_id=7, source="hmi/h1")


def test_the_core_sends_the_choice_to_the_tracker_and_shows_the_status_from_level_2():
    grid = load_map("plaza")
    cfg = load_config(None, ["hmi.level=2", "hmi.level_from_setup=false"])
    core = HmiCore(grid, search_grid_for(grid, cfg["search"]), KEYS, cfg["hmi"])
    assert any(s.key == KEYS.tracker_people for s in core.subscriptions)
    core.on_message(KEYS.tracker_people, tracks(-1), 5.0)
    frame = to_frame(core.view(9.0))
    assert frame["partner"]["lost"] and frame["partner"]["lost_for_s"] == pytest.approx(4.0)
    assert [t["id"] for t in frame["partner"]["tracks"]] == [4, 7]
    json.dumps(frame)
    [(key, choice)] = core.that_is_me(4, 9.5)
    assert key == KEYS.tracker_partner and choice.track_id == 4 and choice.source == "hmi/h1"
    with pytest.raises(ValueError):
        core.that_is_me(99, 9.6)
    assert core.stats()["partner_named"] == 1
    # Level 1 shows nothing of what the robot perceives.
    status = core.partner.status(9.0)
    level1 = build_view(level=1, search=core.search, truth=None, partner_status=status)
    assert level1.partner is None and "partner" not in to_frame(level1)
    assert not math.isnan(status.lost_for_s)
