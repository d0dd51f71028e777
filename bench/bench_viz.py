"""Cost of Rerun logging (common.viz.logger) against a real headless server, on the campus (BRL-size) world.

    .venv/bin/python bench/bench_viz.py            # one JSON object per case
    .venv/bin/python bench/bench_viz.py --seconds 20

Cases: the full cost (CPU time of the calling thread) of one log() per message type with rate
limits lifted (what a call costs when it does log), then the realistic mix one process would log if it published everything —
40 Hz scans (1081 beams), poses and tracks (10 people), 10 Hz truth, 2 Hz S-RRT* tree (5,000
nodes), 1 Hz exploration map and reward field — paced in real time with the default [viz]
limits. The mix reports ``fraction``: the share of wall time spent inside VizLogger.log (budget
5 % of a service's time; a real service logs only its own part of the mix).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import machine, report  # noqa: E402
from common.contract import messages as m  # noqa: E402
from common.contract.keys import Keys  # noqa: E402
from common.transport.net import free_tcp_port as free_port  # noqa: E402
from common.viz.logger import VizLogger, new_recording_id  # noqa: E402
from common.viz.server import grpc_url, start_server, stop_server  # noqa: E402
from common.world.map_source import search_grid_for  # noqa: E402
from common.world.maps import load_map  # noqa: E402

BEAMS, PEOPLE, TREE_NODES = 1081, 10, 5000
FRACTION_BUDGET = 0.05
WARMUP = 20


def make_messages(grid, sg, rng, t: float) -> dict[str, tuple[str, object]]:
    keys = Keys()
    x0, y0, _ = grid.origins["A"]
    x, y = x0 + 0.3 * math.sin(t), y0 + 0.3 * math.cos(t)
    explored = (rng.random(sg.n_cells) < min(1.0, 0.01 * t + 0.05)).astype(np.uint8)
    tracks = [m.PersonTrack(track_id=i, x=x + rng.normal() * 5, y=y + rng.normal() * 5, vx=0.5, vy=0.1, partner=i == 0,
                            state="confirmed") for i in range(PEOPLE)]
    nodes = (np.array([x, y]) + rng.normal(size=(TREE_NODES, 2)) * 15).astype(np.float32)
    parents = np.concatenate([[-1], rng.integers(0, np.arange(1, TREE_NODES))]).astype(np.int32)
    reward = (rng.random(sg.n_cells) * math.log(2) * (explored == 0)).astype(np.float32)
    return {
        "scan": (keys.robot_scan, m.LaserScan(stamp=t, angle_min=-2.36, angle_max=2.36, angle_increment=4.72 / (BEAMS - 1),
                                              range_min=0.05, range_max=30.0,
                                              ranges=rng.uniform(0.5, 40.0, BEAMS).astype(np.float32))),
        "pose": (keys.robot_pose, m.Pose2D(stamp=t, x=x, y=y, theta=t)),
        "tracks": (keys.tracker_people, m.PeopleTracks(stamp=t, tracks=tracks, partner_id=0, partner_seen=True)),
        "truth": (keys.sim_truth, m.Truth(stamp=t, robot=m.Pose2D(stamp=t, x=x, y=y, theta=t), grid_hash=sg.hash,
                                          people=[m.PersonTruth(pid=f"walker{i}", x=x + i, y=y, theta=0, vx=0, vy=0)
                                                  for i in range(PEOPLE)],
                                          explored=explored, progress=float(explored.mean()))),
        "tree": (keys.planner_tree, m.PlannerTree(stamp=t, nodes=nodes, parents=parents)),
        "exploration": (keys.explorer_map, m.ExplorationMap(stamp=t, grid_hash=sg.hash, explored=explored,
                                                            claimed=np.zeros(sg.n_cells, np.uint8),
                                                            progress=float(explored.mean()))),
        "reward": (keys.explorer_reward, m.RewardField(stamp=t, grid_hash=sg.hash, reward=reward, observability=reward,
                                                       isolation=reward)),
    }


# message -> rate in Hz in the realistic mix, and the service that publishes (and so logs) it
MIX_RATES = {"scan": 40.0, "pose": 40.0, "tracks": 40.0, "truth": 10.0, "tree": 2.0, "exploration": 1.0, "reward": 1.0}
PUBLISHER = {"scan": "sim", "pose": "sim", "truth": "sim", "tracks": "tracker", "tree": "planner",
             "exploration": "explorer", "reward": "explorer"}


def per_message_cost(url: str, grid, sg, repeat: int) -> None:
    rng = np.random.default_rng(1)
    unlimited = {"heavy_max_hz": 1000.0, "light_max_hz": 1000.0, "scalar_max_hz": 1000.0}
    viz = VizLogger(Keys(), recording_id=new_recording_id(), url=url, grid=grid, params=unlimited)
    sizes = {"beams": BEAMS, "people": PEOPLE, "tree_nodes": TREE_NODES, "cells": sg.n_cells, "grid": list(sg.shape)}
    viz.log(*make_messages(grid, sg, rng, 0.0)["pose"])  # scans are placed with the latest pose
    for name in MIX_RATES:
        batches = [make_messages(grid, sg, rng, 0.01 * i)[name] for i in range(repeat + WARMUP)]
        samples = []
        for key, msg in batches:
            # Every message differs (new arrays), so no "unchanged" shortcut; the rate limits are lifted,
            # but a log within 1 ms of the previous one would wait: space them.
            time.sleep(0.0012)
            t0 = time.thread_time()  # CPU time: a loaded 2-core machine would inflate wall time
            viz.log(key, msg)
            samples.append(time.thread_time() - t0)
        samples = samples[WARMUP:]  # first calls pay one-time setup (pyarrow, annotation contexts, styles)
        report(f"viz_log_{name}", samples, unit="ms", sizes=sizes, clock="thread CPU time")
    viz.close()


def run_mix(loggers: dict[str, VizLogger] | None, grid, sg, seconds: float) -> tuple[float, float]:
    """Publish the mix in real time for ``seconds``, each message logged by its publisher's logger if
    loggers are given; returns (wall s, process CPU s)."""
    rng = np.random.default_rng(2)
    period = 1.0 / max(MIX_RATES.values())
    next_due = {name: 0.0 for name in MIX_RATES}
    start, cpu_start = time.perf_counter(), time.process_time()
    step = 0
    while time.perf_counter() - start < seconds:
        t = step * period
        messages = make_messages(grid, sg, rng, t)  # message construction is the publisher's cost, not logging's
        for name, rate in MIX_RATES.items():
            if t >= next_due[name]:
                next_due[name] += 1.0 / rate
                if loggers is not None:
                    loggers[PUBLISHER[name]].log(*messages[name])
        step += 1
        time.sleep(max(0.0, start + step * period - time.perf_counter()))
    return time.perf_counter() - start, time.process_time() - cpu_start


def mix(url: str, grid, sg, seconds: float) -> None:
    # The same loop without logging first: the difference in process CPU is everything logging
    # costs, including the SDK's own encoder and network threads.
    _, baseline_cpu = run_mix(None, grid, sg, seconds)
    recording_id = new_recording_id()
    loggers = {service: VizLogger(Keys(), recording_id=recording_id, url=url, grid=grid, service=service)
               for service in sorted(set(PUBLISHER.values()))}
    before = {service: viz.stats() for service, viz in loggers.items()}
    elapsed, cpu = run_mix(loggers, grid, sg, seconds)
    per_service, total_cpu, total_wall, calls, rerun_calls = {}, 0.0, 0.0, 0, 0
    for service, viz in loggers.items():
        viz.flush()
        after = viz.stats()
        log_cpu = after["log_cpu_s"] - before[service]["log_cpu_s"]
        log_wall = after["log_time_s"] - before[service]["log_time_s"]
        per_service[service] = round(log_cpu / elapsed, 4)
        total_cpu, total_wall = total_cpu + log_cpu, total_wall + log_wall
        calls += after["calls"] - before[service].get("calls", 0)
        rerun_calls += after["rerun_calls"] - before[service].get("rerun_calls", 0)
        viz.close()
    worst = max(per_service.values())
    print(json.dumps({
        "name": "viz_mix_fraction",
        # CPU of the calling thread inside log(), per wall second, for each publishing service
        "cpu_fraction_per_service": per_service, "cpu_fraction_worst_service": worst,
        "cpu_fraction_all_in_one": round(total_cpu / elapsed, 4),
        "wall_fraction_all_in_one": round(total_wall / elapsed, 4),  # inflated when the machine is loaded
        # all logging CPU of the process (incl. the SDK's encoder and network threads) over the no-logging run
        "process_cpu_fraction_all_in_one": round(max(0.0, cpu - baseline_cpu) / elapsed, 4),
        "budget_fraction": FRACTION_BUDGET, "within_budget": worst <= FRACTION_BUDGET,
        "elapsed_s": round(elapsed, 2), "calls": calls, "rerun_calls": rerun_calls,
        "load_average_1min": round(os.getloadavg()[0], 2),
        "sizes": {"rates_hz": MIX_RATES, "beams": BEAMS, "people": PEOPLE, "tree_nodes": TREE_NODES, "cells": sg.n_cells},
        "machine": machine(),
    }))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="wall seconds of the realistic mix")
    parser.add_argument("--repeat", type=int, default=150, help="calls per message type")
    args = parser.parse_args()
    grid = load_map("campus")
    sg = search_grid_for(grid, {"cell": 0.5})
    port = free_port()
    server = start_server(port)
    try:
        per_message_cost(grpc_url(port), grid, sg, args.repeat)
        mix(grpc_url(port), grid, sg, args.seconds)
    finally:
        stop_server(server)


if __name__ == "__main__":
    main()
