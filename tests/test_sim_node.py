"""The simulator node over real Zenoh: `srs sim` as a subprocess against the test router."""

from __future__ import annotations

import math
import os
import subprocess
import threading
import time

import pytest

from common.contract.keys import Keys
from common.contract.messages import Clock, ControlReply, ControlRequest, LaserScan, MapData, Twist
from common.runtime.node import wait_for
from common.transport.bus import Bus
from tests.conftest import REPO, SRS, bus_overrides

KEYS = Keys()


@pytest.fixture
def sim_process(router_endpoint):
    proc = subprocess.Popen([*SRS, "sim", "--map", "plaza", "--seed", "1", *bus_overrides(router_endpoint)],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    yield proc
    proc.terminate()
    try:
        proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()


def test_node_publishes_scans_in_real_time_and_serves_map_and_control(sim_process, bus_config):
    bus = Bus(bus_config, "test", "sim-node", KEYS)
    stamps: list[tuple[float, float]] = []  # (wall, sim stamp)
    lock = threading.Lock()

    def on_scan(key: str, scan: LaserScan) -> None:
        with lock:
            stamps.append((time.monotonic(), scan.stamp))

    bus.subscribe_decoded(KEYS.robot_scan, LaserScan, on_scan)
    bus.subscribe_decoded(KEYS.sim_clock, Clock, lambda key, clock: None)  # decode errors land in bus.bad
    try:
        assert wait_for(lambda: len(stamps) > 5 or sim_process.poll() is not None, timeout=30.0)
        assert sim_process.poll() is None, sim_process.communicate()[1]
        with lock:
            stamps.clear()
        time.sleep(2.0)
        with lock:
            window = list(stamps)
        rate = (len(window) - 1) / (window[-1][0] - window[0][0])
        assert 40 * 0.85 <= rate <= 40 * 1.15, rate
        sim_rate = (window[-1][1] - window[0][1]) / (window[-1][0] - window[0][0])
        assert sim_rate == pytest.approx(1.0, rel=0.15)  # real time

        maps = bus.get(KEYS.map, MapData)
        assert maps and maps[0].name == "plaza" and maps[0].free.shape == (240, 300)
        clocks = bus.get(KEYS.sim_clock, Clock)  # latched: latest-value queryable
        assert clocks and clocks[0].speed == 1.0

        reply = bus.get(KEYS.sim_control, ControlReply, ControlRequest(op="reset", origin="Z"))
        assert reply and not reply[0].ok and "unknown origin" in reply[0].message
        reply = bus.get(KEYS.sim_control, ControlReply, ControlRequest(op="pause"))
        assert reply and reply[0].ok and reply[0].state.phase == "paused"
        reply = bus.get(KEYS.sim_control, ControlReply, ControlRequest(op="status"))
        assert reply[0].state.phase == "paused" and reply[0].state.world == "plaza"
        paused_clock = lambda: [c for c in bus.get(KEYS.sim_clock, Clock) if c.paused and c.speed == 0.0]  # noqa: E731
        assert wait_for(lambda: bool(paused_clock()), timeout=3.0)
        # A command while paused is taken; a NaN can't even be encoded on the wire, so send an absurd one.
        bus.publish(KEYS.robot_cmd_vel, Twist(stamp=0.0, v=1e6, w=0.0))
        reply = bus.get(KEYS.sim_control, ControlReply, ControlRequest(op="resume"))
        assert reply[0].ok and reply[0].state.phase == "running"
        assert math.isfinite(reply[0].state.elapsed)

        def sim_rate_at(speed: float) -> float:
            assert bus.get(KEYS.sim_control, ControlReply, ControlRequest(op="speed", speed=speed))[0].ok
            time.sleep(0.2)
            with lock:
                stamps.clear()
            time.sleep(1.0)
            with lock:
                window = list(stamps)
            return (window[-1][1] - window[0][1]) / (window[-1][0] - window[0][0])

        assert sim_rate_at(3.0) == pytest.approx(3.0, rel=0.15)
        assert sim_rate_at(0.0) > 4.0  # lockstep runs as fast as it can
        clocks = bus.get(KEYS.sim_clock, Clock)
        assert clocks and clocks[0].speed == 0.0 and not clocks[0].paused
        assert bus.bad.total == 0  # every message the simulator sent decoded
    finally:
        bus.close()
    assert sim_process.poll() is None  # still running after everything above
    sim_process.terminate()
    _, stderr = sim_process.communicate(timeout=10)
    assert "rejected" in stderr and "stopping" in stderr


def test_on_a_clean_machine_the_simulator_appears_only_once_its_first_reset_is_quick(router_endpoint, bus_config,
                                                                                     tmp_path):
    """Empty numba and observability caches: the kernels compile before the node joins the bus, not inside its loop.

    Compiling inside the loop kept queries waiting past the bus's query timeout: the map and the reset
    timed out ("query on srs/map timed out in the core loop") and a retried reset started a second episode.
    """
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"), SRS_CACHE_DIR=str(tmp_path / "obs"))
    proc = subprocess.Popen([*SRS, "sim", "--map", "plaza", "--no-autostart", *bus_overrides(router_endpoint)],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    bus = Bus(bus_config, "test", "sim-clean", KEYS)
    try:
        alive = lambda: any("/@alive/sim/" in k for k in bus.alive(timeout=0.2))  # noqa: E731
        assert wait_for(lambda: alive() or proc.poll() is not None, timeout=120.0), "the simulator never appeared"
        assert proc.poll() is None, proc.communicate()[1]
        # Its queryables come with the liveliness token: ask (status) until the first answer, as the demo does.
        assert wait_for(lambda: bool(bus.get(KEYS.sim_control, ControlReply, ControlRequest(op="status"))), 10.0)
        maps = bus.get(KEYS.map, MapData)
        started = time.monotonic()
        reply = bus.get(KEYS.sim_control, ControlReply, ControlRequest(op="reset", origin="A", seed=2), timeout=10.0)
        answered_in = time.monotonic() - started
        assert maps and reply and reply[0].ok, reply
        assert answered_in < bus_config.query_timeout / 2, f"the first reset took {answered_in:.2f} s"
        assert reply[0].state.episode_id.endswith("ep1-collab_l3-A-s2")
    finally:
        bus.close()
        proc.terminate()
        _, stderr = proc.communicate(timeout=10)
    assert "WARNING" not in stderr, stderr
