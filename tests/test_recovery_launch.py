"""Kill -9 each service mid-episode, and send single hostile messages, through `srs launch` at 5x real time.

One plaza episode of the whole system (sim, tracker, explorer, planner, participant), each a real
process supervised with restart on, on a loopback router. In order, the cases share that episode:
hostile but well-formed messages (a Clock at 1e12 and one back at 0, a scan stamped 1e9, an
episode state of another run) and oversized ones (a 1 MB instruction id, a 100,000-point polygon)
silence or restart nobody and change no state; then each service is killed with SIGKILL: the
robot stands still within 0.5 s of a dead planner and until the restarted one commands it, a
restarted simulator resumes the same episode from its last checkpoint (at most 0.25 s of wall
time old) with its truth, a restarted explorer keeps its belief, and the search finishes.

The robot's stop is measured twice: in sim time from the moment the planner's death can be known
(its liveliness token vanished, as the test's own session sees it), and in wall time from the
kill itself. (In sim time from the kill it would count the kernel tearing the dead process down,
20-50 ms on a loaded 2-core machine, five times over at 5x.)
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import threading
import time
from dataclasses import replace
from pathlib import Path

import msgpack
import numpy as np
import pytest

from common.contract import codec
from common.contract.keys import Keys
from common.contract.messages import (EXPLORED_BY_INSTRUCTION, Clock, ControlReply, ControlRequest, EpisodeState,
                                      ExplorationMap, HumanCommand, Instruction, LaserScan, Odometry, PeopleTracks,
                                      Shape, Truth, Twist)
from common.runtime.node import wait_for
from common.transport.bus import Bus, BusConfig
from tests.conftest import REPO, SRS, free_port

pytestmark = pytest.mark.slow
KEYS = Keys()
SERVICES = ("sim", "tracker", "explorer", "planner", "participant")
SPEED = 5.0
STOP_WITHIN = 0.5  # s of sim time from the planner's death to a robot at rest


class Heard:
    """Every message of the keys the test listens to, with the wall time it arrived."""

    def __init__(self, bus: Bus):
        self.lock = threading.Lock()
        self.got: dict[str, list[tuple[float, object]]] = {}
        self.alive: dict[str, bool] = {}
        self.changes: list[tuple[float, str, bool, float]] = []  # (wall time, service, up, sim time then)
        for key, cls in ((KEYS.sim_clock, Clock), (KEYS.robot_odom, Odometry), (KEYS.robot_scan, LaserScan),
                         (KEYS.episode_state, EpisodeState), (KEYS.explorer_map, ExplorationMap), (KEYS.sim_truth, Truth),
                         (KEYS.tracker_people, PeopleTracks), (KEYS.robot_cmd_vel, Twist),
                         (KEYS.human_cmd_vel, HumanCommand)):
            bus.subscribe_decoded(key, cls, self._on)
        bus.watch_alive(self._on_alive)

    def _on(self, key: str, msg) -> None:
        with self.lock:
            self.got.setdefault(key, []).append((time.monotonic(), msg))

    def _on_alive(self, key: str, up: bool) -> None:
        with self.lock:
            clock = self.got.get(KEYS.sim_clock)
            self.alive[key.split("/")[-2]] = up
            self.changes.append((time.monotonic(), key.split("/")[-2], up, clock[-1][1].stamp if clock else 0.0))

    def changed(self, name: str, up: bool, after: float, sim: bool = False) -> float | None:
        """When (wall time, or the sim time the test knew then) the service's token last appeared (up) or
        vanished after ``after``; None if it did not."""
        with self.lock:
            times = [(at, t) for at, who, state, t in self.changes if who == name and state == up and at > after]
        return (times[-1][1] if sim else times[-1][0]) if times else None

    def arrivals(self, key: str, t: float) -> list[tuple[float, object]]:
        with self.lock:
            return [(at, m) for at, m in self.got.get(key, []) if at > t]

    def since(self, key: str, t: float) -> list:
        with self.lock:
            return [m for at, m in self.got.get(key, []) if at > t]

    def last(self, key: str):
        with self.lock:
            items = self.got.get(key)
            return items[-1][1] if items else None

    def up(self, name: str) -> bool:
        with self.lock:
            return self.alive.get(name, False)


class System:
    """`srs launch` of a plaza launch file, its output, the pids of its services and a bus of the test's."""

    def __init__(self, tmp: Path):
        port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{port}"
        launch = tmp / "recovery.toml"
        services = "".join(f'\n[[services]]\nname = "{name}"\ncommand = {args}\n' for name, args in (
            ("sim", '["sim", "--no-autostart"]'), ("tracker", '["tracker"]'), ("explorer", '["explorer"]'),
            ("planner", '["planner"]'), ("participant", '["participant", "--level", "3", "--seed", "1"]')))
        launch.write_text(f'[launch]\nname = "recovery"\n[hosts.local]\nlisten = ["{self.endpoint}"]\n{services}')
        env = dict(os.environ, SRS_STATE_DIR=str(tmp / "state"))
        self.proc = subprocess.Popen(
            [*SRS, "launch", str(launch), "--viewer", "none", "--set", "sim.world=plaza", "--set", f"sim.speed={SPEED}"],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, start_new_session=True)
        self.lines: list[str] = []
        self._pump = threading.Thread(target=self._read, daemon=True)
        self._pump.start()
        self.bus: Bus | None = None
        try:
            self.bus = Bus(BusConfig(connect=[self.endpoint], listen=["tcp/127.0.0.1:0"], query_timeout=5.0), "test", "t1",
                           KEYS)
            self.heard = Heard(self.bus)
        except BaseException:
            self.close()
            raise
        self.episode = ""

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def output(self, last: int = 80) -> str:
        return "\n".join(self.lines[-last:])

    def pid(self, name: str) -> int:
        started = [int(m.group(1)) for line in list(self.lines) if (m := re.search(rf"started {name} \(pid (\d+)\)", line))]
        return started[-1]

    def starts(self, name: str) -> int:
        return sum(1 for line in list(self.lines) if re.search(rf"started {name} \(pid \d+\)", line))

    def kill(self, name: str) -> tuple[float, float]:
        """SIGKILL the service's process; the wall times of the kill and of its liveliness token vanishing."""
        before = self.starts(name)
        killed = time.monotonic()
        os.kill(self.pid(name), signal.SIGKILL)
        assert wait_for(lambda: self.heard.changed(name, False, killed) is not None, 5.0), f"{name}'s token stays"
        assert wait_for(lambda: self.starts(name) == before + 1, 15.0), f"{name} was not restarted\n{self.output()}"
        return killed, self.heard.changed(name, False, killed)

    def back(self, name: str, key: str, gone: float, timeout: float = 30.0) -> object:
        """Wait until the restarted service is alive again and has published on key; its first such message."""
        def published():
            up = self.heard.changed(name, True, gone)
            return up is not None and self.heard.since(key, up)
        assert wait_for(published, timeout, interval=0.05), f"{name} not back on {key}\n{self.output()}"
        return self.heard.since(key, self.heard.changed(name, True, gone))[0]

    def sim_time(self) -> float:
        return self.heard.last(KEYS.sim_clock).stamp

    def state(self) -> EpisodeState:
        return self.heard.last(KEYS.episode_state)

    def close(self) -> None:
        if self.bus is not None:
            self.bus.close()
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        self._pump.join(5)
        self.proc.stdout.close()


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    system = System(tmp_path_factory.mktemp("recovery"))
    try:
        assert wait_for(lambda: all(system.heard.up(s) for s in SERVICES), 120.0, interval=0.2), system.output()
        reset = ControlRequest(op="reset", origin="A", seed=1, setup="collab_l3", mode="coverage", timeout=300.0)
        replies: list = []
        assert wait_for(lambda: replies.extend(system.bus.get(KEYS.sim_control, ControlReply, reset, timeout=5.0))
                        or replies, 20.0)
        assert replies[0].ok, replies[0].message
        system.episode = replies[0].state.episode_id
        assert wait_for(lambda: (system.heard.last(KEYS.robot_odom) or Odometry(0, 0, 0, 0, 0, 0)).v > 0.2, 30.0), \
            "the robot drives\n" + system.output()
        yield system
    finally:
        system.close()


def _keeps_publishing(system: System, keys: tuple[str, ...], within: float = 3.0) -> None:
    start = time.monotonic()
    for key in keys:
        assert wait_for(lambda: len(system.heard.since(key, start)) >= 2, within), f"nothing on {key}\n{system.output()}"


def test_single_messages_silence_nobody_and_wipe_nothing(system):
    belief = system.heard.last(KEYS.explorer_map)
    real = system.heard.last(KEYS.robot_scan)
    pids = {name: system.pid(name) for name in SERVICES}
    before = system.sim_time()  # before our own Clock messages reach the test's subscription too
    sent = time.monotonic()
    system.bus.publish(KEYS.sim_clock, Clock(stamp=1e12, speed=1.0))
    system.bus.publish(KEYS.sim_clock, Clock(stamp=0.0, speed=1.0))
    system.bus.publish(KEYS.robot_scan, replace(real, stamp=1e9))
    system.bus.publish(KEYS.episode_state, EpisodeState(stamp=before, episode_id="intruder-ep9", phase="running",
                                                        run_id="intruder", number=9))
    _keeps_publishing(system, (KEYS.robot_cmd_vel, KEYS.human_cmd_vel, KEYS.tracker_people, KEYS.explorer_map))
    time.sleep(1.0)
    now = system.sim_time()
    assert now < 1e6
    for key in (KEYS.robot_cmd_vel, KEYS.human_cmd_vel, KEYS.tracker_people, KEYS.explorer_map):
        stamps = [m.stamp for m in system.heard.since(key, sent + 0.5)]
        assert stamps and max(stamps) < now + 1.0 and min(stamps) > now - 5.0, (key, stamps[:3], now)
    after = system.heard.last(KEYS.explorer_map)
    assert after.episode_id == belief.episode_id == system.episode
    lost = belief.explored & ~after.explored & ~np.uint8(EXPLORED_BY_INSTRUCTION)
    assert not lost.any() and after.progress >= belief.progress
    assert {name: system.pid(name) for name in SERVICES} == pids, "nobody was restarted"


def test_an_instruction_with_a_megabyte_id_and_a_huge_polygon_are_refused(system):
    pids = {name: system.pid(name) for name in SERVICES}
    huge_id = msgpack.unpackb(codec.encode(Instruction(id="x", hid="h1", kind="avoid", op="add",
                                                       shape=Shape(kind="circle", x=5.0, y=5.0, r=1.0))))
    huge_id["id"] = "a" * 1_000_000
    system.bus.publish_bytes(KEYS.hmi_instruction, msgpack.packb(huge_id))
    polygon = Instruction(id="poly1", hid="h1", kind="been_here", op="add",
                          shape=Shape(kind="polygon", points=np.random.default_rng(0).uniform(0, 20, (100_000, 2))))
    system.bus.publish(KEYS.hmi_instruction, polygon)
    _keeps_publishing(system, (KEYS.robot_cmd_vel, KEYS.explorer_map, KEYS.tracker_people), within=2.0)
    assert {name: system.pid(name) for name in SERVICES} == pids, "nobody crashed"
    for name in ("planner", "explorer"):
        assert wait_for(lambda: any(f"[{name}]" in line and "bad message on srs/hmi/h1/instruction" in line
                                    and "payload of" in line for line in list(system.lines)), 3.0), system.output()


def test_a_killed_planner_leaves_the_robot_at_rest_within_half_a_second(system):
    def moving():
        odom = system.heard.last(KEYS.robot_odom)
        return odom is not None and odom.v > 0.3
    assert wait_for(moving, 30.0), "the robot drives fast enough to show its stop\n" + system.output()
    killed, gone = system.kill("planner")
    dead_at = system.heard.changed("planner", False, killed, sim=True)

    def at_rest():
        return next(((at, o) for at, o in system.heard.arrivals(KEYS.robot_odom, killed) if o.v == 0.0 and o.w == 0.0), None)
    assert wait_for(lambda: at_rest() is not None, 5.0), system.output()
    rest_wall, rest = at_rest()
    trace = [(round(o.stamp - dead_at, 3), round(o.v, 2), round(o.w, 2)) for _, o in system.heard.arrivals(KEYS.robot_odom, killed)
             if dead_at - 0.1 < o.stamp <= rest.stamp]
    assert rest.stamp - dead_at <= STOP_WITHIN + 1e-9, f"at rest {rest.stamp - dead_at:.3f} s (sim) after the token went {trace}"
    assert rest_wall - killed <= STOP_WITHIN, f"at rest {rest_wall - killed:.3f} s (wall) after kill -9"
    assert any("[sim]" in line and "planner is gone" in line and "the robot brakes" in line for line in list(system.lines)), \
        system.output()
    first_command = system.back("planner", KEYS.robot_cmd_vel, gone)
    resumed = next(at for at, m in system.heard.arrivals(KEYS.robot_cmd_vel, gone) if m is first_command)
    still = [(o.v, o.w) for at, o in system.heard.arrivals(KEYS.robot_odom, rest_wall) if at < resumed]
    assert still and all(vw == (0.0, 0.0) for vw in still), f"the robot stays at rest until the planner is back {still}"
    assert wait_for(moving, 30.0), "the restarted planner drives on\n" + system.output()


def test_a_killed_simulator_resumes_the_episode_with_its_truth(system):
    time.sleep(1.0)  # the planner's restart above is surely in a checkpoint
    at_kill = system.sim_time()
    kill_wall, killed = system.kill("sim")
    state = system.back("sim", KEYS.episode_state, killed)
    assert state.episode_id == system.episode and state.phase == "running", state
    truth = system.back("sim", KEYS.sim_truth, killed)
    # The checkpoint is at most a checkpoint period (0.25 s wall, 1.25 s sim) old: time and truth
    # resume from there, so they hold everything the crashed simulator had published by then.
    assert at_kill - 2.0 * SPEED * 0.25 <= truth.stamp <= at_kill + SPEED * 0.25, (at_kill, truth.stamp)
    before = [m for at, m in system.heard.arrivals(KEYS.sim_truth, 0.0) if at < kill_wall and m.stamp <= truth.stamp]
    assert before, "a truth of the crashed simulator older than the checkpoint"
    assert not (before[-1].explored & ~truth.explored).any(), "the true explored area survived"
    # Everyone follows the new simulator's clock (back by up to a checkpoint period) and publishes on it.
    _keeps_publishing(system, (KEYS.robot_cmd_vel, KEYS.human_cmd_vel, KEYS.tracker_people, KEYS.explorer_map), within=10.0)
    time.sleep(1.0)
    for key in (KEYS.robot_cmd_vel, KEYS.human_cmd_vel, KEYS.tracker_people):
        assert abs(system.heard.last(key).stamp - system.sim_time()) < 1.0, key


def test_a_killed_explorer_comes_back_with_its_belief(system):
    belief = system.heard.last(KEYS.explorer_map)
    _, killed = system.kill("explorer")
    again = system.back("explorer", KEYS.explorer_map, killed)
    assert again.episode_id == belief.episode_id == system.episode
    lost = belief.explored & ~again.explored & ~np.uint8(EXPLORED_BY_INSTRUCTION)
    assert not lost.any(), f"{np.count_nonzero(lost)} cells of the belief lost"


def test_a_killed_tracker_and_participant_come_back(system):
    for name, key in (("tracker", KEYS.tracker_people), ("participant", KEYS.human_cmd_vel)):
        _, killed = system.kill(name)
        system.back(name, key, killed)


def test_the_search_finishes(system):
    assert wait_for(lambda: system.state().episode_id == system.episode and system.state().phase == "finished",
                    100.0, interval=0.2), f"{system.state()}\n{system.output()}"
    state = system.state()
    assert state.ended in ("coverage", "timeout"), state.ended
    assert state.progress > 0.5
    assert all(system.starts(name) == 2 for name in SERVICES), "each service was restarted once, after its kill"
    assert "Traceback" not in "\n".join(system.lines)
