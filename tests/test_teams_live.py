"""A team over Zenoh (issue 19): `srs launch --robots 2 --people 2` on loopback, every agent alive in `srs status`,
and each robot's explorer holding the other's observations within 1 s."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import numpy as np

from common.contract.keys import Keys
from common.contract.messages import EXPLORED_BY_TEAM, ExplorationMap, TeamObservations
from common.transport.bus import Bus, BusConfig
from common.transport.net import free_tcp_port
from deploy.launch import read_launch_file
from deploy.team import expand_team
from tests.test_launch import REPO, _Lines

LAUNCH = """
[launch]
name = "team"
[hosts.local]
listen = ["tcp/127.0.0.1:{port}"]
[[services]]
name = "sim"
command = ["sim"]
[[services]]
name = "tracker"
command = ["tracker"]
[[services]]
name = "explorer"
command = ["explorer"]
[[services]]
name = "planner"
command = ["planner"]
[[services]]
name = "participant"
command = ["participant", "--level", "2", "--seed", "1"]
"""
AGENTS = {("sim", "r1"), *((s, r) for s in ("tracker", "explorer", "planner") for r in ("r1", "r2")),
          ("participant", "h1"), ("participant", "h2")}


def test_the_plan_runs_per_robot_and_per_person_services_once_each(tmp_path):
    path = tmp_path / "team.toml"
    path.write_text(LAUNCH.format(port=7447))
    plan = expand_team(read_launch_file(path), robots=3, people=2)
    names = [s.name for s in plan.services]
    assert names == ["sim", "tracker", "tracker-r2", "tracker-r3", "explorer", "explorer-r2", "explorer-r3", "planner",
                     "planner-r2", "planner-r3", "participant", "participant-h2"]
    by = {s.name: s.argv[3:] for s in plan.services}
    assert by["sim"][-4:] == ["--set", "sim.robots=3", "--set", "sim.people=2"]
    assert by["planner-r3"] == ["planner", "--set", "bus.robot_id=r3"] and by["planner"] == ["planner"]
    assert by["participant-h2"][-5:] == ["bus.human_id=h2", "--set", "hmi.person=partner-h2", "--seed", str(1 + 7919)]
    assert expand_team(read_launch_file(path)).services == read_launch_file(path).services  # one and one: as written


def test_two_robots_and_two_people_over_zenoh(tmp_path):
    port = free_tcp_port()
    launch = tmp_path / "team.toml"
    launch.write_text(LAUNCH.format(port=port))
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "launch", str(launch), "--robots", "2", "--people", "2",
                             "--viewer", "none", "--set", "sim.world=plaza", "--set", "explorer.persist=false",
                             "--set", "sim.mode=coverage", "--set", "sim.setup=collab_l2"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = _Lines(proc)
    bus = None
    try:
        deadline = time.monotonic() + 120
        alive: set = set()
        while time.monotonic() < deadline and alive != AGENTS:
            status = subprocess.run([sys.executable, "-m", "app.cli", "status", "--json", "--set",
                                     f'bus.connect=["{endpoint}"]'], capture_output=True, text=True, timeout=60)
            entries = json.loads(status.stdout or "[]")
            alive = {(e["service"], e["instance"]) for e in entries if e.get("state") == "running"}
        assert alive == AGENTS, "\n".join(out.lines[-40:])
        # What each robot's explorer says its robot observed, and what each believes, as they are published.
        keys = Keys()
        lock = threading.Lock()
        observed: dict[str, list] = {"r1": [], "r2": []}  # rid -> [(stamp, cells)] of its own sets
        believed: dict[str, list] = {"r1": [], "r2": []}  # rid -> [(stamp, team cells)] of its maps

        def on_observed(key, msg):
            with lock:
                observed[msg.rid].append((msg.stamp, np.unpackbits(msg.observed, count=msg.n_cells).astype(bool)))

        def on_map(key, msg):
            with lock:
                believed[key.split("/")[-2]].append((msg.stamp, (msg.explored & EXPLORED_BY_TEAM) != 0))

        bus = Bus(BusConfig(connect=[endpoint], listen=["tcp/127.0.0.1:0"], query_timeout=5.0), "test", "t1", keys)
        bus.subscribe_decoded(keys.team_observed, TeamObservations, on_observed)
        bus.subscribe_decoded(f"{keys.namespace}/explorer/*/map", ExplorationMap, on_map)
        time.sleep(12.0)
        for me, other in (("r1", "r2"), ("r2", "r1")):
            with lock:
                sets, maps = list(observed[other]), list(believed[me])
            assert len(sets) >= 5 and len(maps) >= 5, "\n".join(out.lines[-30:])
            assert any(cells.sum() > sets[0][1].sum() for _, cells in sets), f"robot {other} observed nothing new"
            # Every set of the other robot older than 1 s (sim time, ~ wall time at speed 1) is in this one's belief ...
            latest_t, latest_team = maps[-1]
            for t, cells in sets:
                if t <= latest_t - 1.0:
                    assert not np.any(cells & ~latest_team), f"{other}'s set at {t:.2f} s missing in {me}'s belief"
            # ... and each one was held within 1 s of its publication.
            for t, cells in sets[:-3]:
                holder = next((tm for tm, team in maps if tm >= t and not np.any(cells & ~team)), None)
                assert holder is not None and holder - t <= 1.0, f"{other}'s set at {t:.2f} s held by {me} only at {holder}"
        assert not any("Traceback" in line for line in out.lines), "\n".join(out.lines)
    finally:
        if bus is not None:
            bus.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        proc.stdout.close()
