"""Benchmark: a scan showing an obstacle inside the safety distance -> a zero cmd_vel, over Zenoh.

    .venv/bin/python -m bench.bench_planner_latency                 # plaza, 60 stops, p99 budget 20 ms
    .venv/bin/python -m bench.bench_planner_latency --load 2        # beside two busy-loop processes (issue 16)
    .venv/bin/python -m bench.bench_planner_latency --map campus    # plans take longer there
    .venv/bin/python -m bench.bench_planner_latency --set planner.nodes=5000 --set planner.plan_slice=0   # plans at once

Hosts a router on loopback, starts `srs planner --map MAP` (``python -m app.cli`` from this checkout,
with the ``--set`` overrides) as its own process (wall clock),
feeds it a pose (see START_BY_MAP) and clear scans at 20 Hz and a go-to 8 m ahead until it drives, then publishes one
scan with a return 0.1 m in front of the robot and times the first Twist with v = 0 after it
(publish to receive, both stamps on this process's clock). Clear scans resume, the robot starts
again, and the next stop is timed. With ``--load N``, N processes spinning in a busy loop share the
machine meanwhile. The budget is issue 16's p99 of 20 ms (DESIGN.md §6 allows 50 ms).
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from bench.common import report
from common.contract.keys import Keys
from common.contract.messages import Instruction, LaserScan, Pose2D, Shape, Twist
from common.transport.bus import Bus, BusConfig, open_router
from common.transport.net import free_tcp_port
from common.world.maps import load_map

REPO = Path(__file__).resolve().parents[1]
BEAMS = 541
# The pose is held still, so the go-to must lie straight ahead on free ground: the plaza's origin A
# faces a wall, its south strip does not. Other maps start at their origin A.
START_BY_MAP = {"plaza": (6.0, 1.5, 0.0)}


def scan(stamp: float, obstacle: bool) -> LaserScan:
    ranges = np.full(BEAMS, np.inf, dtype=np.float32)
    if obstacle:
        ranges[BEAMS // 2 - 3: BEAMS // 2 + 4] = 0.4  # 0.1 m from the front of a 0.3 m robot
    return LaserScan(stamp=stamp, angle_min=-math.radians(135), angle_max=math.radians(135),
                     angle_increment=math.radians(270) / (BEAMS - 1), range_min=0.05, range_max=30.0, ranges=ranges)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stops", type=int, default=60)
    parser.add_argument("--map", default="plaza", help="built-in world (the robot starts at its origin A, on the plaza "
                                                        "in the south strip)")
    parser.add_argument("--load", type=int, default=0, metavar="N", help="busy-loop processes beside the planner")
    parser.add_argument("--set", action="append", default=[], metavar="planner.KEY=VALUE",
                        help="override a parameter of the planner process (repeatable), e.g. --set planner.nodes=5000")
    args = parser.parse_args()
    x, y, theta = START_BY_MAP.get(args.map) or load_map(args.map).origins["A"]
    start = (x, y, theta)
    goal_xy = (x + 8.0 * math.cos(theta), y + 8.0 * math.sin(theta))
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = open_router([endpoint])
    keys = Keys()
    overrides = [arg for item in args.set for arg in ("--set", item)]
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "planner", "--map", args.map, "--log-level", "WARNING",
                             "--set", f'bus.connect=["{endpoint}"]', "--set", "bus.use_sim_time=false", *overrides], cwd=REPO)
    load = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.load)]
    bus = Bus(BusConfig(connect=[endpoint], listen=["tcp/127.0.0.1:0"]), "bench", "latency", keys)
    lock = threading.Lock()
    cmds: list[tuple[float, float]] = []  # (receive time, v)

    def on_cmd(key: str, msg: Twist) -> None:
        with lock:
            cmds.append((time.monotonic(), msg.v))

    bus.subscribe_decoded(keys.robot_cmd_vel, Twist, on_cmd)
    obstacle = threading.Event()
    stop = threading.Event()

    def feed() -> None:
        while not stop.is_set():
            now = time.time()
            bus.publish(keys.robot_pose, Pose2D(stamp=now, x=start[0], y=start[1], theta=start[2]))
            if not obstacle.is_set():
                bus.publish(keys.robot_scan, scan(now, False))
            time.sleep(0.05)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    latencies = []
    try:
        deadline = time.monotonic() + 60.0
        goal = Instruction("bench-goal", "h1", "go_to", "add", Shape("circle", x=goal_xy[0], y=goal_xy[1], r=0.5), stamp=time.time())
        while time.monotonic() < deadline:
            bus.publish(keys.hmi_instruction, goal)
            time.sleep(0.5)
            with lock:
                if cmds and cmds[-1][1] > 0.0:
                    break
        else:
            raise SystemExit("the planner never started driving")
        for _ in range(args.stops):
            with lock:
                moving = cmds and cmds[-1][1] > 0.0
            while not moving:
                time.sleep(0.02)
                with lock:
                    moving = cmds[-1][1] > 0.0
            time.sleep(np.random.default_rng(len(latencies)).uniform(0.05, 0.3))  # any phase of the control loop
            obstacle.set()
            with lock:
                mark = len(cmds)
            sent = time.monotonic()
            bus.publish(keys.robot_scan, scan(time.time(), True))
            got = None
            while time.monotonic() - sent < 2.0 and got is None:
                time.sleep(0.0005)
                with lock:
                    got = next((t for t, v in cmds[mark:] if v == 0.0), None)
            if got is None:
                raise SystemExit("no zero cmd_vel within 2 s of the obstacle")
            latencies.append(got - sent)
            time.sleep(0.3)
            obstacle.clear()
    finally:
        stop.set()
        feeder.join(timeout=1.0)
        proc.terminate()
        proc.wait(timeout=10)
        for busy in load:
            busy.kill()
            busy.wait()
        bus.close()
        router.close()
    report("planner_obstacle_to_zero_cmd_vel", latencies, unit="ms", budget=20.0,
           sizes={"stops": len(latencies), "beams": BEAMS, "map": args.map, "transport": "zenoh tcp loopback",
                  "busy_loops": args.load, "overrides": args.set},
           budget_is="p99")
    return 0


if __name__ == "__main__":
    sys.exit(main())
