"""Simulator benchmarks (DESIGN.md §6): the laser scan, a full physics step, the lockstep real-time factor.

    .venv/bin/python -m bench.bench_sim            # BRL map from ../shared if present, else the campus world

Cases (one JSON object each, via bench.common):
* sim_laser_scan_1081: one 1081-beam, 270°, 30 m scan with 10 people (20 legs) in view; budget 0.5 ms;
* sim_step_full: one 40 Hz physics step with the laser, the robot, the partner and 10 passers-by; budget 1 ms;
* sim_lockstep_rtf: sim seconds per wall second over a 60 s lockstep episode with the same load.
The peer: IR-SIM 2.12 steps a 541-beam, 270° lidar world in 1.9 ms on this machine (NOTES-tools.md).
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np

from bench.common import report, timeit
from common.contract.keys import Keys
from common.world.map_source import search_grid_for
from common.world.maps import load_map
from services.params import load_config
from services.sim.core import SimCore
from services.sim.laser import Laser, LaserSpec

BRL = Path(os.environ.get("SRS_SHARED", Path(__file__).resolve().parents[2] / "shared")) / \
    "maps/brl_upc_campus_nord/brl_upc_campus_nord.yaml"
IRSIM_STEP_MS = 1.9  # IR-SIM 2.12, 541 beams, measured here (NOTES-tools.md)
PEOPLE = 10


def open_spot(grid, rng, clearance=2.0):
    """A free place well away from walls, in the largest region."""
    iy, ix = np.nonzero((grid.clearance > clearance) & grid.largest_free_region())
    k = rng.integers(len(iy))
    return grid.pixel_center(iy[k], ix[k])


def main() -> None:
    spec_map = str(BRL) if BRL.exists() else "campus"
    grid = load_map(spec_map)
    rng = np.random.default_rng(0)
    sizes = {"map": grid.name, "map_px": list(grid.shape), "beams": 1081, "people": PEOPLE}

    laser = Laser(grid, LaserSpec())
    poses, leg_sets = [], []
    for _ in range(50):
        x, y = open_spot(grid, rng)
        poses.append((x, y, rng.uniform(-math.pi, math.pi)))
        people = np.array([x, y]) + rng.uniform(-6, 6, (PEOPLE, 2))
        legs = np.repeat(people, 2, axis=0) + rng.uniform(-0.15, 0.15, (2 * PEOPLE, 2))
        leg_sets.append(np.column_stack([legs, np.full(2 * PEOPLE, 0.06)]))
    noise = np.random.default_rng(1)
    k = iter(range(10**9))

    def one_scan():
        i = next(k) % len(poses)
        laser.scan(poses[i], leg_sets[i], noise)

    samples = timeit(one_scan, repeat=1000, warmup=20)
    report("sim_laser_scan_1081", samples, unit="ms", budget=0.5, sizes=sizes,
           note="1081 beams 270° 30 m with 20 leg circles in view, noise on")

    cfg = load_config(None, [f"sim.walkers={PEOPLE}"])
    search = search_grid_for(grid, cfg["search"])
    core = SimCore(grid, search, cfg["sim"], cfg["search"], Keys())
    x, y = open_spot(grid, rng, clearance=3.0)
    ok, why = core.reset("", float(x), float(y), 0.0, seed=0, setup="collab_l3", mode="coverage", timeout=1e6)
    assert ok, why
    step_index = iter(range(10**9))

    def one_step():
        i = next(step_index)
        core.command_robot(0.6, 0.8 * math.sin(i / 40))
        core.command_human(0.9 * math.cos(i / 70), 0.9 * math.sin(i / 70))
        core.advance(1)

    samples = timeit(one_step, repeat=2000, warmup=40)
    report("sim_step_full", samples, unit="ms", budget=1.0,
           sizes={**sizes, "walkers": PEOPLE, "partner": 1, "physics_hz": core.tick_hz},
           note=f"laser + robot + partner + {PEOPLE} passers-by + observation + messages; "
                f"IR-SIM steps a 541-beam world in {IRSIM_STEP_MS} ms here",
           irsim_step_ms=IRSIM_STEP_MS,
           vs_irsim=round(IRSIM_STEP_MS / (float(np.median(samples)) * 1e3), 2))

    sim_seconds = 60.0
    steps = round(sim_seconds * core.tick_hz)
    t0 = time.perf_counter()
    for _ in range(steps):
        one_step()
    wall = time.perf_counter() - t0
    report("sim_lockstep_rtf", [wall], unit="s", budget=None, sizes={**sizes, "walkers": PEOPLE, "sim_s": sim_seconds},
           real_time_factor=round(sim_seconds / wall, 1),
           note="sim seconds per wall second, in-process lockstep (the node adds publishing)")


if __name__ == "__main__":
    main()
