"""Benchmark: what the secure topology costs, as a pub -> sub -> pub -> sub round trip between two processes.

    .venv/bin/python -m bench.bench_bus_secure              # 2,000 round trips per case, 64 B and 4.5 KB
    .venv/bin/python -m bench.bench_bus_secure --n 500

Three cases, each with a router hosted in this process on a free loopback port and an echo in a
process of its own (what it receives on the robot's cmd_vel it puts back on the robot's pose):

- ``peer``: plain TCP, both sessions in peer mode as in deploy/local.toml (they find each other
  through the router and talk directly);
- ``client``: plain TCP, both clients of the router (every message goes through it);
- ``secure``: deploy/secure.toml's way, from `srs secure init`: clients over TLS with mutual
  authentication and user/password, the router's access control on (this process is the planner,
  the echo the simulator).

The payload sizes are a Twist-sized message and about a 1081-beam scan. Budget: the secure round
trip's median stays under 2 ms (a 20 Hz control loop has 50 ms).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bench.common import report
from common.contract.keys import Keys
from common.transport.bus import Bus, BusConfig, open_router
from common.transport.net import free_tcp_port

REPO = Path(__file__).resolve().parents[1]
KEYS = Keys()
SIZES = (64, 4500)
BUDGET_MS = 2.0


def open_bus(case: str, endpoint: str, profile: str, who: str) -> Bus:
    if case == "secure":
        config = BusConfig(zenoh_config=profile, connect=[endpoint])
    else:
        config = BusConfig(mode="peer" if case == "peer" else "client", connect=[endpoint], listen=["tcp/127.0.0.1:0"])
    return Bus(config, who, "bench", KEYS, announce=False)


def echo(case: str, endpoint: str, profile: str) -> int:
    """The other process: put back on the pose whatever arrives on cmd_vel, until stdin closes."""
    bus = open_bus(case, endpoint, profile, "sim")
    bus.subscribe(KEYS.robot_cmd_vel, lambda key, payload: bus.publish_bytes(KEYS.robot_pose, payload))
    print("ready", flush=True)
    sys.stdin.read()
    bus.close()
    return 0


def round_trips(case: str, endpoint: str, profiles: dict[str, str], n: int, size: int) -> np.ndarray:
    argv = [sys.executable, "-m", "bench.bench_bus_secure", "--echo", case, endpoint, profiles.get("sim", "")]
    proc = subprocess.Popen(argv, cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    bus = open_bus(case, endpoint, profiles.get("planner", ""), "planner")
    try:
        assert proc.stdout.readline().strip() == "ready"
        back = threading.Event()
        expected: list[bytes] = [b""]
        bus.subscribe(KEYS.robot_pose, lambda key, payload: payload == expected[0] and back.set())
        for _ in range(200):  # until the echo's subscription and ours are routed
            expected[0] = b"warm" + bytes(size)
            back.clear()
            bus.publish_bytes(KEYS.robot_cmd_vel, expected[0])
            if back.wait(0.05):
                break
        samples = np.empty(n)
        for i in range(n + 50):
            expected[0] = i.to_bytes(4, "little") + bytes(size - 4)
            back.clear()
            t0 = time.perf_counter()
            bus.publish_bytes(KEYS.robot_cmd_vel, expected[0])
            if not back.wait(2.0):
                raise RuntimeError(f"{case}: round trip {i} lost")
            if i >= 50:  # warm-up
                samples[i - 50] = time.perf_counter() - t0
        return samples
    finally:
        bus.close()
        proc.stdin.close()
        proc.wait(timeout=10)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2000, help="round trips per case and size")
    parser.add_argument("--echo", nargs=3, metavar=("CASE", "ENDPOINT", "PROFILE"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.echo:
        return echo(*args.echo)
    from deploy.launch import read_launch_file
    from deploy.secure import init

    results: dict[tuple[str, int], float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "secure"
        os.environ["SRS_SECURE_DIR"] = str(folder)  # deploy/secure.toml names its configs through it
        init(folder, read_launch_file(REPO / "deploy" / "secure.toml", check_files=False), {}, KEYS)
        profiles = {"planner": str(folder / "planner.json5"), "sim": str(folder / "sim.json5")}
        for case in ("peer", "client", "secure"):
            proto = "tls" if case == "secure" else "tcp"
            endpoint = f"{proto}/127.0.0.1:{free_tcp_port()}"
            router = open_router([endpoint], str(folder / "router-local.json5") if case == "secure" else "")
            try:
                for size in SIZES:
                    samples = round_trips(case, endpoint, profiles if case == "secure" else {}, args.n, size)
                    out = report(f"bus_round_trip_{case}_{size}B", samples, unit="ms",
                                 budget=BUDGET_MS if case == "secure" else None,
                                 sizes={"payload_bytes": size, "round_trips": args.n},
                                 topology={"peer": "peers, plain TCP", "client": "clients of the router, plain TCP",
                                           "secure": "clients of the router, mutual TLS, user/password, ACL"}[case])
                    results[case, size] = out["median_ms"]
            finally:
                router.close()
    for size in SIZES:
        print(json.dumps({"name": f"bus_secure_cost_{size}B", "median_ms_peer": results["peer", size],
                          "median_ms_secure": results["secure", size],
                          "secure_over_peer": round(results["secure", size] / results["peer", size], 2)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
