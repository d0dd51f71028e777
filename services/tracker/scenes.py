"""Simulated tracking scenes scored with CLEAR-MOT and recall by range, for the tracker's tests and benchmarks.

The simulator (`services.sim.core.SimCore`, with its world's clutter) and the tracker
(`TrackerCore` on the served map) stepped together by a `LocalRunner`, the robot standing at an
origin or driving (``drive=True``: routes on the simulator's route graph of the world with all
its clutter, to goals drawn with ``seed``) while passers-by walk their routes::

    row = scene("plaza", clutter="all", walkers=8, seed=3, detector="learned", duration=60.0, drive=True)
    row["mota"], row["idf1"], row["false_positives"], row["misses"], row["objects"]
    row["recall_by_range"]    # {"0-10": 0.97, "10-20": ..., "20-30": ...}: walking people, see below

CLEAR-MOT: the truth per scan is every person whose legs at least ``min_beams`` beams hit (the
scan's range equals the beam's distance to that person's leg); hypotheses are the confirmed
tracks; matches within `GATE_M` (motmetrics' norm2squared_matrix takes squared metres).
Recall by range: over the scans in which a walking person (moving faster than `WALKING_MPS`) is
hit by at least one beam, the share with a confirmed track within `GATE_M`, by the person's
distance from the laser in `RANGE_BANDS`. ``static_tracks`` counts confirmed tracks that never
came within `GATE_M` of a person: tracks on walls and clutter.

Clutter: the world's own (`common.world.world`) in ``clutter`` mode, plus ``extra_clutter``
generated items (unmapped) with ``seed``; test and benchmark seeds lie outside `TRAINING_SEEDS`.
"""

from __future__ import annotations

import math

import numpy as np

GATE_M = 0.5
MIN_BEAMS = 3
HIT_TOLERANCE_M = 0.05  # 5 sigma of the simulated range noise
RANGE_BANDS = ((0.0, 10.0), (10.0, 20.0), (20.0, 30.0))
WALKING_MPS = 0.3  # a person moving at least this fast (over the last scan) is walking
DRIVE_SPEED_MPS = 0.6
DRIVE_MARGIN_M = 0.25  # the driving robot's routes keep this much more than its radius from walls and clutter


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


class Driver:
    """Drives the simulated robot from goal to goal along the route graph (pure pursuit)."""

    def __init__(self, world, robot_radius: float, seed: int):
        from services.sim.people import RouteGraph

        self.graph = RouteGraph(world.physical, robot_radius + DRIVE_MARGIN_M)
        self.rng = np.random.default_rng(seed + 7919)
        self.route = np.zeros((0, 2))
        self.index = 0

    def command(self, pose) -> tuple[float, float]:
        x, y, th = pose
        while self.index < len(self.route) and math.hypot(*(self.route[self.index] - (x, y))) < 0.6:
            self.index += 1
        if self.index >= len(self.route):
            self._new_route((x, y))
            if not len(self.route):
                return 0.0, 0.5
        tx, ty = self.route[self.index]
        err = (math.atan2(ty - y, tx - x) - th + math.pi) % (2 * math.pi) - math.pi
        return (DRIVE_SPEED_MPS if abs(err) < 0.5 else 0.0), float(np.clip(2.0 * err, -1.0, 1.0))

    def _new_route(self, xy) -> None:
        start = self.graph.node_at(np.asarray(xy))
        self.route, self.index = np.zeros((0, 2)), 0
        if start < 0:
            return
        for _ in range(20):
            goal = int(self.rng.choice(self.graph.main_nodes))
            route = self.graph.route(start, goal)
            if len(route) >= 5:
                self.route, self.index = route[::2], 1
                return


def scene(world_name: str, *, clutter: str = "all", walkers: int = 8, seed: int = 0, detector: str = "learned",
          duration: float = 60.0, origin: str = "A", extra_clutter: int = 0, drive: bool = False,
          min_beams: int = MIN_BEAMS, overrides: tuple[str, ...] = ()) -> dict:
    """CLEAR-MOT and recall by range of the tracker on one scene (see the module docstring)."""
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
    driver = Driver(world, cfg["sim"]["robot_radius"], seed) if drive else None
    runner = LocalRunner([sim, tracker])
    acc = mm.MOTAccumulator(auto_id=True)
    truth_at_scan: dict[float, tuple] = {}
    band_seen = np.zeros(len(RANGE_BANDS), dtype=np.int64)
    band_found = np.zeros(len(RANGE_BANDS), dtype=np.int64)
    near_person: dict[int, bool] = {}  # confirmed track id -> ever within GATE_M of a person
    frames = 0
    last_pos = {"xy": sim.people.pos.copy(), "t": sim.elapsed}

    def tap(key, msg, now):
        nonlocal frames
        if key == keys.robot_scan:
            counts = beams_per_person(msg.ranges, msg.angles(), sim.robot.pose, sim.people.legs())
            pos = sim.people.pos.copy()
            dt = max(sim.elapsed - last_pos["t"], 1e-6)
            speed = np.hypot(*(pos - last_pos["xy"]).T) / dt if len(pos) == len(last_pos["xy"]) else np.zeros(len(pos))
            last_pos.update(xy=pos, t=sim.elapsed)
            rng = np.hypot(pos[:, 0] - sim.robot.pose[0], pos[:, 1] - sim.robot.pose[1])
            truth_at_scan[msg.stamp] = (counts, pos, speed, rng)
        elif key == keys.tracker_people:
            counts, pos, speed, rng = truth_at_scan.pop(msg.stamp)
            frames += 1
            visible = np.flatnonzero(counts >= min_beams)
            hyps = [t for t in msg.tracks if t.state == "confirmed"]
            hyp_xy = np.array([[t.x, t.y] for t in hyps]).reshape(-1, 2)
            acc.update(list(visible), [t.track_id for t in hyps],
                       mm.distances.norm2squared_matrix(pos[visible], hyp_xy, max_d2=GATE_M ** 2))
            d = np.full((len(pos), len(hyps)), np.inf)
            if d.size:
                d = np.hypot(pos[:, None, 0] - hyp_xy[None, :, 0], pos[:, None, 1] - hyp_xy[None, :, 1])
            for j, t in enumerate(hyps):
                near_person[t.track_id] = near_person.get(t.track_id, False) or bool(np.any(d[:, j] <= GATE_M))
            found = np.any(d <= GATE_M, axis=1)
            for b, (lo, hi) in enumerate(RANGE_BANDS):
                mine = (counts >= 1) & (speed >= WALKING_MPS) & (rng >= lo) & (rng < hi)
                band_seen[b] += int(mine.sum())
                band_found[b] += int((mine & found).sum())

    runner.taps.append(tap)
    dt = 1.0 / cfg["sim"]["physics_hz"]
    while sim.elapsed < duration:
        if driver is not None:
            sim.command_robot(*driver.command(sim.robot.pose))
        runner.step(runner.now + dt)
    summary = mm.metrics.create().compute(acc, metrics=["mota", "idf1", "num_switches", "num_false_positives",
                                                        "num_misses", "num_objects"], name="scene")
    row = summary.loc["scene"]
    bands = {f"{lo:g}-{hi:g}": (round(float(f / s), 4) if s else None)
             for (lo, hi), f, s in zip(RANGE_BANDS, band_found, band_seen)}
    return {"world": world_name, "clutter": clutter, "clutter_items": len(world.clutter), "walkers": walkers,
            "seed": seed, "detector": detector, "drive": drive, "seconds": duration, "frames": frames,
            "mota": round(float(row.mota), 4), "idf1": round(float(row.idf1), 4),
            "id_switches": int(row.num_switches), "false_positives": int(row.num_false_positives),
            "misses": int(row.num_misses), "objects": int(row.num_objects),
            "recall_by_range": bands, "walking_samples_by_range": dict(zip(bands, band_seen.tolist())),
            "static_tracks": sum(not v for v in near_person.values()), "confirmed_tracks": len(near_person),
            "sim_collisions": sim.stats()["collisions"]}
