"""The planner as a real process over Zenoh: it gets the map from the queryable, answers a go-to,
drives towards it, refuses an unreachable one, stops for the e-stop until released, and serves its path to a late joiner."""

from __future__ import annotations

import math
import subprocess
import threading
import time

import numpy as np

from common.contract import codec
from common.contract.keys import Keys
from common.contract.messages import EStop, Instruction, InstructionStatus, LaserScan, Path as PathMsg, Pose2D, Shape, Twist
from common.runtime.node import wait_for
from common.transport.bus import Bus
from common.world.map_source import map_to_message
from common.world.maps import load_map
from tests.conftest import REPO, SRS, bus_overrides

KEYS = Keys()
START_TIMEOUT = 60.0  # a cold start loads the numba kernels from their cache
START = (6.0, 1.5, 0.0)


def scan(stamp):
    ranges = np.full(361, np.inf, dtype=np.float32)
    return LaserScan(stamp=stamp, angle_min=-math.pi, angle_max=math.pi, angle_increment=2 * math.pi / 360,
                     range_min=0.05, range_max=30.0, ranges=ranges)


def test_planner_node_drives_to_a_go_to_and_holds_the_estop(bus_config, router_endpoint, tmp_path):
    grid = load_map("plaza")
    bus = Bus(bus_config, "test", "planner-node", KEYS)
    map_payload = codec.encode(map_to_message(grid))
    bus.serve(KEYS.map, lambda payload: map_payload)  # what the simulator's map queryable answers
    lock = threading.Lock()
    cmds, statuses = [], []
    bus.subscribe_decoded(KEYS.robot_cmd_vel, Twist, lambda k, m: (lock.acquire(), cmds.append(m), lock.release()))
    bus.subscribe_decoded(KEYS.instruction_status, InstructionStatus,
                          lambda k, m: (lock.acquire(), statuses.append(m), lock.release()))
    stop = threading.Event()

    def feed():
        while not stop.is_set():
            now = time.time()
            bus.publish(KEYS.robot_pose, Pose2D(stamp=now, x=START[0], y=START[1], theta=START[2]))
            bus.publish(KEYS.robot_scan, scan(now))
            time.sleep(0.05)

    log = tmp_path / "planner.log"
    with open(log, "w") as stderr:
        proc = subprocess.Popen([*SRS, "planner", *bus_overrides(router_endpoint), "--set", "bus.use_sim_time=false",
                                 "--log-level", "WARNING"], cwd=REPO, stderr=stderr)
    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    try:
        assert wait_for(lambda: len(cmds) > 0, START_TIMEOUT), log.read_text()
        goal = Instruction("g1", "h1", "go_to", "add", Shape("circle", x=14.0, y=1.5, r=0.5), stamp=time.time())
        bus.publish(KEYS.hmi_instruction, goal)
        assert wait_for(lambda: any(s.instruction_id == "g1" and s.state == "accepted" for s in statuses), 10.0)
        assert wait_for(lambda: cmds[-1].v > 0.3, 10.0), log.read_text()
        # A go-to inside a block is refused on its status key, with the reason the HMI shows.
        bus.publish(KEYS.hmi_instruction, Instruction("g-wall", "h1", "go_to", "add", Shape("circle", x=7.0, y=6.0, r=0.5),
                                                      stamp=time.time()))
        assert wait_for(lambda: any(s.instruction_id == "g-wall" for s in statuses), 5.0)
        with lock:
            answer = [s for s in statuses if s.instruction_id == "g-wall"]
        assert [s.state for s in answer] == ["unreachable"] and answer[0].reason.startswith("unreachable: ")
        paths = bus.get(KEYS.planner_path, PathMsg)  # latched: a late joiner gets the current plan
        assert paths and paths[0].valid and np.linalg.norm(paths[0].points[-1] - (14.0, 1.5)) <= 0.5
        bus.publish(KEYS.planner_estop, EStop(stamp=time.time(), latched=True, source="test"))
        assert wait_for(lambda: cmds[-1].v == 0.0, 2.0)
        time.sleep(1.0)
        with lock:
            recent = cmds[-8:]
        assert all(c.v == 0.0 and c.w == 0.0 for c in recent)
        bus.publish(KEYS.planner_estop, EStop(stamp=time.time(), latched=False, source="test"))
        assert wait_for(lambda: cmds[-1].v > 0.0, 5.0)
        assert proc.poll() is None
    finally:
        stop.set()
        feeder.join(timeout=1.0)
        proc.terminate()
        proc.wait(timeout=10)
        bus.close()
    assert proc.returncode == 0, log.read_text()
