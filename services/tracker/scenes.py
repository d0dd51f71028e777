"""Simulated tracking scenes scored with CLEAR-MOT, for the tracker's tests and benchmarks.

The simulator (`services.sim.core.SimCore`, with its world's clutter) and the tracker
(`TrackerCore` on the served map) stepped together by a `LocalRunner`, the robot standing at an
origin while passers-by walk their routes. The truth per scan is every person whose legs at
least `MIN_BEAMS` beams hit (the scan's range equals the beam's distance to that person's leg);
hypotheses are the confirmed tracks; matches within `GATE_M` (motmetrics' norm2squared_matrix
takes squared metres)::

    row = standing_scene("plaza", clutter="all", walkers=8, seed=3, detector="learned", duration=60.0)
    row["mota"], row["idf1"], row["false_positives"], row["misses"], row["objects"]

Clutter: the world's own (`common.world.world`) in ``clutter`` mode, plus ``extra_clutter``
generated items (unmapped) with ``seed``; test and benchmark seeds lie outside `TRAINING_SEEDS`.
"""

from __future__ import annotations

import numpy as np

GATE_M = 0.5
MIN_BEAMS = 3
HIT_TOLERANCE_M = 0.05  # 5 sigma of the simulated range noise


def beams_per_person(ranges: np.ndarray, angles: np.ndarray, pose, legs: np.ndarray) -> np.ndarray:
    """How many beams end on each person's legs (legs rows 2i, 2i+1 are person i's)."""
    if len(legs) == 0:
        return np.zeros(0, dtype=np.int64)
    x, y, th = pose
    dx, dy = np.cos(angles + th), np.sin(angles + th)
    cx, cy, r = legs[:, 0] - x, legs[:, 1] - y, legs[:, 2]
    proj = dx[:, None] * cx[None] + dy[:, None] * cy[None]
    disc = proj ** 2 - (cx * cx + cy * cy - r * r)[None]
    with np.errstate(invalid="ignore"):
        t = np.where((disc >= 0) & (proj > 0), proj - np.sqrt(np.maximum(disc, 0)), np.inf)
    nearest = np.argmin(t, axis=1)
    t_min = t[np.arange(len(angles)), nearest]
    with np.errstate(invalid="ignore"):  # no-returns (±inf) against legs out of reach (inf)
        hit = np.isfinite(t_min) & (np.abs(ranges - t_min) < HIT_TOLERANCE_M)
    return np.bincount(nearest[hit] // 2, minlength=len(legs) // 2)


def standing_scene(world_name: str, *, clutter: str = "all", walkers: int = 8, seed: int = 0,
                   detector: str = "learned", duration: float = 60.0, origin: str = "A", extra_clutter: int = 0,
                   overrides: tuple[str, ...] = ()) -> dict:
    """CLEAR-MOT of the tracker with the robot standing at ``origin`` (see the module docstring)."""
    import motmetrics as mm

    from common.contract import params as _search_params  # noqa: F401  (declares [search])
    from common.contract.config import load_config
    from common.contract.keys import Keys
    from common.runtime import LocalRunner
    from common.world.map_source import search_grid_for
    from common.world.world import TRAINING_SEEDS, generate_clutter, load_world
    from services.sim import params as _sim_params  # noqa: F401  (declares [sim])
    from services.sim.core import SimCore
    from services.tracker import params as _tracker_params  # noqa: F401  (declares [tracker])
    from services.tracker.core import TrackerCore

    if extra_clutter and seed in TRAINING_SEEDS:
        raise ValueError(f"seed {seed} is a training layout seed: scenes use other ones")
    cfg = load_config(None, [f"sim.walkers={walkers}", "sim.laser_hz=20.0", f'tracker.detector="{detector}"',
                             *overrides], sections=["search", "sim", "tracker"])
    world = load_world(world_name, clutter)
    if extra_clutter:
        declared = load_world(world_name, "all").clutter
        world = load_world(world_name, clutter, extra=generate_clutter(world.walls, seed, extra_clutter, among=declared))
    keys = Keys()
    sim = SimCore(world.map, search_grid_for(world.map, cfg["search"]), cfg["sim"], cfg["search"], keys, world=world)
    ok, why = sim.reset(origin=origin, seed=seed, setup="robot_only", mode="coverage", timeout=duration + 10)
    if not ok:
        raise ValueError(why)
    tracker = TrackerCore(cfg["tracker"], keys, world.map)
    runner = LocalRunner([sim, tracker])
    acc = mm.MOTAccumulator(auto_id=True)
    truth_at_scan: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    frames = 0

    def tap(key, msg, now):
        nonlocal frames
        if key == keys.robot_scan:
            counts = beams_per_person(msg.ranges, msg.angles(), sim.robot.pose, sim.people.legs())
            visible = np.flatnonzero(counts >= MIN_BEAMS)
            truth_at_scan[msg.stamp] = (visible, sim.people.pos[visible].copy())
        elif key == keys.tracker_people:
            visible, gt_xy = truth_at_scan.pop(msg.stamp)
            frames += 1
            hyps = [t for t in msg.tracks if t.state == "confirmed"]
            hyp_xy = np.array([[t.x, t.y] for t in hyps]).reshape(-1, 2)
            acc.update(list(visible), [t.track_id for t in hyps],
                       mm.distances.norm2squared_matrix(gt_xy, hyp_xy, max_d2=GATE_M ** 2))

    runner.taps.append(tap)
    dt = 1.0 / cfg["sim"]["physics_hz"]
    while sim.elapsed < duration:
        runner.step(runner.now + dt)
    summary = mm.metrics.create().compute(acc, metrics=["mota", "idf1", "num_switches", "num_false_positives",
                                                        "num_misses", "num_objects"], name="scene")
    row = summary.loc["scene"]
    return {"world": world_name, "clutter": clutter, "clutter_items": len(world.clutter), "walkers": walkers,
            "seed": seed, "detector": detector, "seconds": duration, "frames": frames,
            "mota": round(float(row.mota), 4), "idf1": round(float(row.idf1), 4),
            "id_switches": int(row.num_switches), "false_positives": int(row.num_false_positives),
            "misses": int(row.num_misses), "objects": int(row.num_objects),
            "sim_collisions": sim.stats()["collisions"]}
