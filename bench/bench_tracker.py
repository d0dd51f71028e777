"""Benchmark: one tracker update (detection + tracking + partner) per 1081-beam scan with 10 people.

    .venv/bin/python -m bench.bench_tracker            # one JSON object per case

Cases: with a map (static removal by the clearance transform, the online path) and without
(learnt background, the offline path), geometric detector; and the learned detector with a map
among 40 unmapped clutter items (a generated layout, seed outside the training seeds: chairs,
tables, cafe sets, benches, bins, bollards, trees) in a 30 x 20 m room, cast by the simulator's
laser; and that case with far people by motion and the partner re-identified anywhere
(`far_by_motion`, `partner_reacquire = "reachable"`), and with the settings all issue-13 targets are
measured with (also `leg_probability = 0.2`, `confirm_moves = 2`: docs/tracker.md). The other scenes are synthetic (`services.tracker.synthetic`): a 20 x 15 m room with a
pillar. 10 people walk straight lines, 20 Hz scans. Each timed call is `TrackerCore.process_scan`
on a precomputed scan after 40 warm-up scans (tracks confirmed). Budget (DESIGN.md §6): 1 ms.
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
CLUTTER_ROOM = Room(bounds=(0.0, 0.0, 30.0, 20.0))
CLUTTER_ITEMS = 40
CLUTTER_SEED = 40  # not a training layout seed
CLUTTER_LASER = (1.0, 10.0, 0.0)


def walking(n: int, rng, bounds) -> list[np.ndarray]:
    """People (x, y, heading, gait phase) per scan, walking straight and bouncing off the room's walls."""
    x0, y0, x1, y1 = bounds
    pos = np.column_stack([rng.uniform(x0 + 3.0, x1 - 2.0, PEOPLE), rng.uniform(y0 + 1.5, y1 - 1.5, PEOPLE)])
    vel = rng.normal(0.0, 0.7, (PEOPLE, 2))
    frames = []
    for k in range(n):
        pos = pos + vel * DT
        out = (pos < [x0 + 1.0, y0 + 1.0]) | (pos > [x1 - 1.0, y1 - 1.0])
        vel[out] *= -1
        frames.append(np.column_stack([pos, np.arctan2(vel[:, 1], vel[:, 0]), np.full(PEOPLE, 5.6 * k * DT)]))
    return frames


def scenes(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return [synth_scan(ROOM, LASER, people, stamp=k * DT, beams=BEAMS, rng=rng)
            for k, people in enumerate(walking(n, rng, ROOM.bounds))]


def cluttered_scenes(n: int, seed: int = 0):
    """The 30 x 20 m room with CLUTTER_ITEMS unmapped items, cast by the simulator's laser; (scans, served map)."""
    from common.world.world import TRAINING_SEEDS, generate_clutter, world_with_clutter
    from services.sim.laser import Laser, LaserSpec
    from services.tracker.synthetic import legs_of

    assert CLUTTER_SEED not in TRAINING_SEEDS
    walls = CLUTTER_ROOM.grid(resolution=0.05)
    world = world_with_clutter(walls, generate_clutter(walls, CLUTTER_SEED, CLUTTER_ITEMS), "all")
    spec = LaserSpec(beams=BEAMS)
    laser = Laser(world.walls, spec, world.circles(), world.segments())
    rng = np.random.default_rng(seed)
    scans = [spec.message(laser.scan(CLUTTER_LASER, legs_of(people), rng), k * DT, DT)
             for k, people in enumerate(walking(n, rng, CLUTTER_ROOM.bounds))]
    return scans, world.map


def bench_case(name: str, grid, cluttered=None, laser=LASER, overrides=()) -> None:
    cfg = load_config(None, list(overrides))["tracker"]
    core = TrackerCore(cfg, Keys(), grid)
    core.on_message(core.keys.robot_pose, Pose2D(stamp=0.0, x=laser[0], y=laser[1], theta=laser[2]), 0.0)
    scans = cluttered or scenes(WARMUP_SCANS + TIMED_SCANS)
    for scan in scans[:WARMUP_SCANS]:
        core.process_scan(scan)
    feed = iter(scans[WARMUP_SCANS:])
    published: list = []  # each call's PeopleTracks (appending costs ~0.1 µs of the timed ~1 ms)
    samples = timeit(lambda: published.append(core.process_scan(next(feed))), repeat=TIMED_SCANS, warmup=0)
    last = published[-1]
    report(name, samples, unit="ms", budget=BUDGET_MS,
           sizes={"beams": BEAMS, "people": PEOPLE, "tracks": len(last.tracks),
                  "confirmed": sum(t.state == "confirmed" for t in last.tracks), "detector": cfg["detector"],
                  "clutter_items": CLUTTER_ITEMS if cluttered else 0})


def main() -> None:
    bench_case("tracker_update_1081_beams_10_people_map", ROOM.grid(resolution=0.05))
    bench_case("tracker_update_1081_beams_10_people_no_map", None)
    scans, served = cluttered_scenes(WARMUP_SCANS + TIMED_SCANS)
    bench_case("tracker_update_1081_beams_10_people_40_clutter_learned_map", served, scans, CLUTTER_LASER,
               ['tracker.detector="learned"'])
    bench_case("tracker_update_1081_beams_10_people_40_clutter_geometric_map", served, scans, CLUTTER_LASER)
    bench_case("tracker_update_1081_beams_10_people_40_clutter_learned_far_reachable_map", served, scans, CLUTTER_LASER,
               ['tracker.detector="learned"', "tracker.far_by_motion=true", 'tracker.partner_reacquire="reachable"'])
    bench_case("tracker_update_1081_beams_10_people_40_clutter_real_settings_map", served, scans, CLUTTER_LASER,
               ['tracker.detector="learned"', "tracker.far_by_motion=true", 'tracker.partner_reacquire="reachable"',
                "tracker.leg_probability=0.2", "tracker.confirm_moves=2"])


if __name__ == "__main__":
    main()
