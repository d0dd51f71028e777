"""Acceptance: CLEAR-MOT of the tracker on a seeded simulator scene (plaza, partner + 8 passers-by).

The robot drives a loop round the plaza's blocks while the partner follows it; eight passers-by
walk their own routes, crossing, occluding each other and disappearing behind the blocks. The
truth per scan is every person whose legs at least 3 beams hit (the scan's range equals the
beam's distance to that person's leg); hypotheses are the tracker's confirmed tracks. Match gate
0.5 m (motmetrics' norm2squared_matrix takes SQUARED metres: 0.25).

docs/tracker.md lists this seed beside eight others: MOTA and the partner criterion hold on all
nine, IDF1 ≥ 0.80 on seven (the other two have passers-by gone from view for 4-30 s, who come back
as new tracks: no appearance model joins those).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.contract import params as _search_params  # noqa: F401  (declares [search])
from common.contract.config import load_config
from common.contract.keys import Keys
from common.runtime import LocalRunner
from common.world.map_source import search_grid_for
from common.world.maps import load_map
from services.tracker.core import TrackerCore
from services.tracker.scenes import GATE_M, MIN_BEAMS, beams_per_person, scene

mm = pytest.importorskip("motmetrics")
from services.sim import params as _sim_params  # noqa: E402,F401  (declares [sim])
from services.sim.core import SimCore  # noqa: E402
from services.tracker import params as _tracker_params  # noqa: E402,F401  (declares [tracker])

DURATION_S = 60.0
SEED = 11
GATE_M2 = GATE_M ** 2
ROUTE = np.array([(13.0, 16.5), (13.0, 22.5), (28.0, 22.5), (28.0, 11.0), (17.0, 11.0), (13.0, 13.3), (13.0, 16.5)])
ROBOT_SPEED = 0.5
PARTNER_OFFSET = np.array([-0.6, 1.0])  # behind-left of the robot, in the robot frame


def steer(pose, waypoint_index: int) -> tuple[float, float, int]:
    """Pure pursuit along ROUTE: (v, w, next waypoint index)."""
    x, y, th = pose
    target = ROUTE[waypoint_index % len(ROUTE)]
    if math.hypot(target[0] - x, target[1] - y) < 0.5:
        waypoint_index += 1
        target = ROUTE[waypoint_index % len(ROUTE)]
    bearing = math.atan2(target[1] - y, target[0] - x)
    err = (bearing - th + math.pi) % (2 * math.pi) - math.pi
    v = ROBOT_SPEED if abs(err) < 0.6 else 0.05
    return v, 2.0 * err, waypoint_index


def test_clear_mot_on_a_sim_scene_with_the_partner_and_eight_passers_by():
    cfg = load_config(None, ["sim.walkers=8", "sim.laser_hz=20.0", "sim.truth_hz=20.0"],
                      sections=["search", "sim", "tracker"])
    grid = load_map("plaza")
    keys = Keys()
    sim = SimCore(grid, search_grid_for(grid, cfg["search"]), cfg["sim"], cfg["search"], keys)
    ok, why = sim.reset(origin="A", seed=SEED, setup="collab_l3", mode="coverage", timeout=DURATION_S + 10)
    assert ok, why
    tracker = TrackerCore(cfg["tracker"], keys, grid)
    # The product's composition: the simulator and the tracker stepped together, messages routed by key.
    runner = LocalRunner([sim, tracker])
    acc = mm.MOTAccumulator(auto_id=True)
    truth_at_scan: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    frames = partner_visible = partner_right = 0

    def tap(key, msg, now):
        nonlocal frames, partner_visible, partner_right
        if key == keys.robot_scan:  # the truth at the scan: who is hit by >= MIN_BEAMS beams, where
            counts = beams_per_person(msg.ranges, msg.angles(), sim.robot.pose, sim.people.legs())
            visible = np.flatnonzero(counts >= MIN_BEAMS)
            truth_at_scan[msg.stamp] = (visible, sim.people.pos[visible].copy())
        elif key == keys.tracker_people:
            visible, gt_xy = truth_at_scan.pop(msg.stamp)
            frames += 1
            hyps = [t for t in msg.tracks if t.state == "confirmed"]
            hyp_xy = np.array([[t.x, t.y] for t in hyps]).reshape(-1, 2)
            acc.update(list(visible), [t.track_id for t in hyps], mm.distances.norm2squared_matrix(gt_xy, hyp_xy, max_d2=GATE_M2))
            if 0 in visible and sim.elapsed > 2.0:  # person 0 is the partner; give the tracker 2 s to find it
                partner_visible += 1
                ptrack = [t for t in msg.tracks if t.track_id == msg.partner_id]
                partner_xy = gt_xy[list(visible).index(0)]
                partner_right += bool(ptrack) and math.hypot(ptrack[0].x - partner_xy[0], ptrack[0].y - partner_xy[1]) < 0.5

    runner.taps.append(tap)
    waypoint = 1
    dt = 1.0 / cfg["sim"]["physics_hz"]
    while sim.elapsed < DURATION_S:
        v, w, waypoint = steer(sim.robot.pose, waypoint)
        sim.command_robot(v, w)
        x, y, th = sim.robot.pose
        c, s = math.cos(th), math.sin(th)
        goal = np.array([x + c * PARTNER_OFFSET[0] - s * PARTNER_OFFSET[1], y + s * PARTNER_OFFSET[0] + c * PARTNER_OFFSET[1]])
        vel = 1.5 * (goal - sim.people.pos[0])
        speed = float(np.hypot(*vel))
        if speed > 0.9:
            vel *= 0.9 / speed
        sim.command_human(float(vel[0]), float(vel[1]))
        runner.step(runner.now + dt)
    summary = mm.metrics.create().compute(acc, metrics=["mota", "idf1", "num_switches", "num_false_positives",
                                                        "num_misses", "num_objects"], name="plaza")
    row = summary.loc["plaza"]
    partner_share = partner_right / max(partner_visible, 1)
    print(f"plaza seed {SEED}, {frames} scans: MOTA {row.mota:.3f}, IDF1 {row.idf1:.3f}, switches {int(row.num_switches)}, "
          f"FP {int(row.num_false_positives)}, misses {int(row.num_misses)} of {int(row.num_objects)}; "
          f"partner correct {partner_share:.3f} of {partner_visible} visible scans; tracker {tracker.stats()}")
    assert frames >= DURATION_S * 20 * 0.95
    assert row.mota >= 0.85 and row.idf1 >= 0.80
    assert partner_visible > 0.5 * frames and partner_share >= 0.95


def test_clear_mot_among_unmapped_clutter_with_the_robot_standing_learned_against_geometric():
    """campus with its clutter (unmapped cafe sets, bins; mapped benches, trees, bollards), 8 passers-by, 60 s.

    The clutter layout is the world's own, not one the leg model was trained on. docs/tracker.md
    lists more seeds and plaza (bench/bench_tracker_scenes.py).
    """
    learned = scene("campus", clutter="all", walkers=8, seed=3, detector="learned", duration=60.0)
    geometric = scene("campus", clutter="all", walkers=8, seed=3, detector="geometric", duration=60.0)
    print("learned", learned, "\ngeometric", geometric)
    assert learned["frames"] >= 60 * 20 * 0.95 and learned["objects"] > 1000
    assert learned["mota"] >= 0.75 and learned["false_positives"] <= 0.02 * learned["objects"]
    assert geometric["mota"] <= 0.3  # chair and table legs fool the hand-tuned rules: the learned model is needed
    assert learned["sim_collisions"] == 0
