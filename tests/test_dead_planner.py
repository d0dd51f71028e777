"""A dead planner means a stopped base: the bridge watches the planner's liveliness token and sends zero
Twists within milliseconds of a real kill -9, long before its command timeout; a planner that hangs
with its token up is stopped by the timeout. Real processes on a loopback router."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from common.runtime.node import wait_for
from tests.conftest import REPO, SRS, bus_overrides
from tests.test_bridge_node import FakeRos

# A stand-in planner: the planner's liveliness name, a 0.4 m/s command at the control rate.
PLANNER = textwrap.dedent("""
    import sys, time
    from common.contract.messages import Twist
    from common.transport.bus import Bus, BusConfig
    bus = Bus(BusConfig(connect=[sys.argv[1]], listen=["tcp/127.0.0.1:0"]), "planner", "r1")
    print("up", flush=True)
    while True:
        bus.publish(bus.keys.robot_cmd_vel, Twist(stamp=time.time(), v=0.4, w=0.0))
        time.sleep(0.1)
""")


def planner(endpoint: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", PLANNER, endpoint], cwd=REPO, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "up"
    return proc


def test_the_bridge_stops_the_base_at_once_when_the_planner_is_killed(router_endpoint, tmp_path):
    log = tmp_path / "bridge.log"
    # A 1 s command timeout: a stop sooner than that can only come from the liveliness token.
    with open(log, "w") as out:
        bridge = subprocess.Popen([*SRS, "bridge", "ros2", *bus_overrides(router_endpoint), "--set", "bus.use_sim_time=false",
                                   "--set", "bridge.cmd_timeout=1.0"], cwd=REPO, stdout=out, stderr=subprocess.STDOUT, text=True)
    fake = FakeRos(router_endpoint)
    procs = []
    try:
        def moving_since(t: float) -> bool:
            return any(c[1].v == 0.4 for c in fake.commands() if c[0] > t)

        procs.append(planner(router_endpoint))
        assert wait_for(lambda: moving_since(0.0), 20.0), log.read_text()
        procs[-1].send_signal(signal.SIGKILL)
        killed = time.monotonic()
        assert wait_for(lambda: any(c[1].v == 0.0 for c in fake.commands() if c[0] > killed), 2.0), log.read_text()
        first_zero = next(c[0] for c in fake.commands() if c[0] > killed and c[1].v == 0.0)
        assert first_zero - killed < 0.15, f"zero Twist {first_zero - killed:.3f} s after kill -9 (timeout 1 s)"
        time.sleep(0.3)
        assert not moving_since(first_zero), "nothing moves the base after the stop"

        # A new planner is obeyed again; one that hangs with its token up is stopped by the command timeout.
        restarted = time.monotonic()
        procs.append(planner(router_endpoint))
        assert wait_for(lambda: moving_since(restarted), 10.0), log.read_text()
        os.kill(procs[-1].pid, signal.SIGSTOP)
        hung = time.monotonic()
        assert wait_for(lambda: any(c[1].v == 0.0 for c in fake.commands() if c[0] > hung), 3.0)
        stopped = next(c[0] for c in fake.commands() if c[0] > hung and c[1].v == 0.0)
        assert 0.8 < stopped - hung < 1.0 + 0.2, f"stopped {stopped - hung:.3f} s after the planner hung"
        assert "commander_lost" in _stats(bridge, log)
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()
            proc.stdout.close()
        fake.close()
        if bridge.poll() is None:
            bridge.kill()
        bridge.wait(5)


def _stats(bridge: subprocess.Popen, log: Path) -> str:
    bridge.send_signal(signal.SIGTERM)
    bridge.wait(5)
    return log.read_text()
