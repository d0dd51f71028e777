"""Benchmark: one tracker update (detection + tracking + partner) per 1081-beam scan with 10 people.

    .venv/bin/python -m bench.bench_tracker            # one JSON object per case

Cases: with a map (static removal by the clearance transform, the online path) and without
(learnt background, the offline path). The scenes are synthetic (`services.tracker.synthetic`):
a 20 x 15 m room with a pillar, 10 people walking straight lines, 20 Hz scans. Each timed call is
`TrackerCore.process_scan` on a precomputed scan after 40 warm-up scans (tracks confirmed).
Budget (DESIGN.md §6): 1 ms.
"""

from __future__ import annotations

import numpy as np

from bench.common import report, timeit
from common.contract.keys import Keys
from common.contract.messages import Pose2D
from services.params import load_config
from services.tracker.core import TrackerCore
from services.tracker.synthetic import Room, synth_scan

BUDGET_MS = 1.0
PEOPLE = 10
BEAMS = 1081
DT = 0.05
WARMUP_SCANS = 40
TIMED_SCANS = 400
ROOM = Room(bounds=(0.0, 0.0, 20.0, 15.0), pillars=[(9.0, 6.0, 10.0, 7.0)])
LASER = (1.0, 7.5, 0.0)


def scenes(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    pos = np.column_stack([rng.uniform(3.0, 18.0, PEOPLE), rng.uniform(1.5, 13.5, PEOPLE)])
    vel = rng.normal(0.0, 0.7, (PEOPLE, 2))
    scans = []
    for k in range(n):
        pos = pos + vel * DT
        out = (pos < [1.0, 1.0]) | (pos > [19.0, 14.0])
        vel[out] *= -1
        people = np.column_stack([pos, np.arctan2(vel[:, 1], vel[:, 0]), np.full(PEOPLE, 5.6 * k * DT)])
        scans.append(synth_scan(ROOM, LASER, people, stamp=k * DT, beams=BEAMS, rng=rng))
    return scans


def bench_case(name: str, grid) -> None:
    cfg = load_config(None, [])["tracker"]
    core = TrackerCore(cfg, Keys(), grid)
    core.on_message(core.keys.robot_pose, Pose2D(stamp=0.0, x=LASER[0], y=LASER[1], theta=LASER[2]), 0.0)
    scans = scenes(WARMUP_SCANS + TIMED_SCANS)
    for scan in scans[:WARMUP_SCANS]:
        core.process_scan(scan)
    feed = iter(scans[WARMUP_SCANS:])
    published: list = []  # each call's PeopleTracks (appending costs ~0.1 µs of the timed ~1 ms)
    samples = timeit(lambda: published.append(core.process_scan(next(feed))), repeat=TIMED_SCANS, warmup=0)
    last = published[-1]
    report(name, samples, unit="ms", budget=BUDGET_MS,
           sizes={"beams": BEAMS, "people": PEOPLE, "tracks": len(last.tracks),
                  "confirmed": sum(t.state == "confirmed" for t in last.tracks)})


def main() -> None:
    bench_case("tracker_update_1081_beams_10_people_map", ROOM.grid(resolution=0.05))
    bench_case("tracker_update_1081_beams_10_people_no_map", None)


if __name__ == "__main__":
    main()
