"""The bus over real Zenoh: two OS processes on loopback, queryables, liveliness, bad payloads."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import textwrap
import threading
import time

import pytest

from common.contract import codec
from common.contract.clock import SimClock, WallClock
from common.contract.keys import Keys
from common.contract.messages import Heartbeat, Pose2D, Twist
from common.runtime import Core, Subscription
from common.runtime.node import ServiceLoop, wait_for
from common.runtime.pacing import FollowClock
from common.transport.bus import Bus

PEER = textwrap.dedent("""
    import sys, time, signal
    from common.contract.keys import Keys
    from common.contract.messages import Twist
    from common.transport.bus import Bus, BusConfig
    endpoint, mode = sys.argv[1], sys.argv[2]
    keys = Keys()
    bus = Bus(BusConfig(connect=[endpoint]), "peer", "p1", keys)
    if mode == "publish":
        for i in range(200):
            bus.publish(keys.robot_cmd_vel, Twist(stamp=float(i), v=0.1, w=0.0))
            time.sleep(0.01)
    elif mode == "serve":
        bus.publish(keys.robot_cmd_vel, Twist(stamp=7.0, v=0.5, w=0.0))
        bus.serve_latest(keys.robot_cmd_vel)
        bus.publish(keys.robot_cmd_vel, Twist(stamp=8.0, v=0.6, w=0.0))
        print("ready", flush=True)
        time.sleep(60)
    bus.close()
""")


@contextlib.contextmanager
def running_node(core: Core, bus_config, keys: Keys):
    """Run a core's service loop in a thread; yield (runner, client bus collecting Twists on cmd_vel)."""
    node_bus = Bus(bus_config, core.name, "r1", keys)
    runner = ServiceLoop(core, node_bus, keys, FollowClock(WallClock()))
    thread = threading.Thread(target=runner.run, daemon=True)
    thread.start()
    client = Bus(bus_config, "test", "client", keys)
    replies: list[Twist] = []
    client.subscribe_decoded(keys.robot_cmd_vel, Twist, lambda k, m: replies.append(m))
    try:
        time.sleep(0.3)
        yield runner, client, replies, thread
    finally:
        runner.stop.set()
        thread.join(timeout=5)
        node_bus.close()
        client.close()


def _peer(endpoint: str, mode: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", PEER, endpoint, mode], stdout=subprocess.PIPE, text=True)


def test_publish_subscribe_across_processes(bus_config, router_endpoint):
    keys = Keys()
    bus = Bus(bus_config, "test", "sub", keys)
    got: list[Twist] = []
    bus.subscribe_decoded(keys.robot_cmd_vel, Twist, lambda k, m: got.append(m))
    proc = _peer(router_endpoint, "publish")
    try:
        assert wait_for(lambda: len(got) >= 20, timeout=10), "no messages from the other process"
        assert all(m.v == pytest.approx(0.1) for m in got)
        stamps = [m.stamp for m in got]
        assert stamps == sorted(stamps)
    finally:
        proc.wait(timeout=10)
        proc.stdout.close()
        bus.close()


def test_latest_value_queryable_and_liveliness_across_processes(bus_config, router_endpoint):
    keys = Keys()
    bus = Bus(bus_config, "test", "getter", keys)
    events: list[tuple[str, bool]] = []
    bus.watch_alive(lambda k, alive: events.append((k, alive)))
    proc = _peer(router_endpoint, "serve")
    try:
        assert proc.stdout.readline().strip() == "ready"
        # The peer's queryable reaches this session through the router a moment after "ready": ask until it answers.
        replies: list = []
        assert wait_for(lambda: replies.extend(bus.get(keys.robot_cmd_vel, Twist)) or replies, timeout=5)
        assert [r.stamp for r in replies] == [8.0], "a late joiner gets the latest value only"
        assert wait_for(lambda: keys.alive("peer", "p1") in bus.alive(), timeout=5)
        proc.kill()  # liveliness must vanish when the process dies
        proc.wait()
        assert wait_for(lambda: (keys.alive("peer", "p1"), False) in events, timeout=5)
        # A query may still be answered from a table that learns of the death only when the dead peer's
        # link lease runs out (Zenoh's default: 10 s), although the token's subscriber heard it at once.
        assert wait_for(lambda: keys.alive("peer", "p1") not in bus.alive(), timeout=12)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        bus.close()


def test_bad_payloads_are_counted_and_the_node_keeps_running(bus_config):
    keys = Keys()

    class Echo(Core):
        name = "echo"
        tick_hz = 0.0

        def __init__(self):
            self.subscriptions = [Subscription(keys.robot_pose, Pose2D, latest_only=False)]
            self.seen: list[Pose2D] = []

        def on_message(self, key, msg, now):
            self.seen.append(msg)
            return [(keys.robot_cmd_vel, Twist(stamp=msg.stamp, v=msg.x, w=0.0))]

    core = Echo()
    with running_node(core, bus_config, keys) as (runner, client, replies, thread):
        client.publish_bytes(keys.robot_pose, b"\x00garbage")
        client.publish_bytes(keys.robot_pose, codec.encode(Twist(stamp=0.0, v=0.0, w=0.0)))  # wrong type
        client.publish(keys.robot_pose, Pose2D(stamp=1.0, x=0.25, y=0.0, theta=0.0))
        assert wait_for(lambda: len(replies) == 1, timeout=5)
        assert replies[0].v == pytest.approx(0.25)
        assert runner.bus.bad.counts == {keys.robot_pose: 2}
        assert thread.is_alive()


def test_srs_status_lists_who_is_alive(bus_config, router_endpoint):
    keys = Keys()
    bus = Bus(bus_config, "planner", "r1", keys)
    try:
        out = subprocess.run([sys.executable, "-m", "app.cli", "status", "--json", "--set",
                              f'bus.connect=["{router_endpoint}"]'], capture_output=True, text=True, timeout=30)
        assert out.returncode == 0, out.stderr
        rows = json.loads(out.stdout)
        assert {"service": "planner", "instance": "r1", "alive": True, "state": "no heartbeat", "heartbeat_age": None,
                "turns": None} in rows
    finally:
        bus.close()


def test_a_core_that_raises_does_not_take_the_node_down(bus_config):
    keys = Keys()

    class Fragile(Core):
        name = "fragile"
        tick_hz = 0.0

        def __init__(self):
            self.subscriptions = [Subscription(keys.robot_pose, Pose2D, latest_only=False)]

        def on_message(self, key, msg, now):
            if msg.x < 0:
                raise RuntimeError("negative x is a bug in this core")
            return [(keys.robot_cmd_vel, Twist(stamp=msg.stamp, v=msg.x, w=0.0))]

    with running_node(Fragile(), bus_config, keys) as (runner, client, replies, thread):
        client.publish(keys.robot_pose, Pose2D(stamp=1.0, x=-1.0, y=0.0, theta=0.0))
        client.publish(keys.robot_pose, Pose2D(stamp=2.0, x=0.5, y=0.0, theta=0.0))
        assert wait_for(lambda: len(replies) == 1, timeout=5)
        assert runner.core_errors == 1 and thread.is_alive()


def test_a_stopping_node_publishes_the_core_s_last_words(bus_config):
    keys = Keys()

    class Driver(Core):
        name = "driver"
        tick_hz = 20.0

        def tick(self, now):
            return [(keys.robot_cmd_vel, Twist(stamp=now, v=0.3, w=0.0))]

        def on_stop(self, now):
            return [(keys.robot_cmd_vel, Twist(stamp=now, v=0.0, w=0.0))]

    with running_node(Driver(), bus_config, keys) as (runner, client, replies, thread):
        assert wait_for(lambda: len(replies) >= 3, timeout=5)
        runner.stop.set()
        thread.join(timeout=5)
        assert wait_for(lambda: replies[-1].v == 0.0, timeout=2), "the last command is a stop"


def test_the_loop_publishes_its_heartbeat_and_a_follower_waiting_for_its_clock_does_not_spin(bus_config):
    """About once a second, the loop's progress; before the simulator's first Clock a follower sleeps between turns."""
    keys = Keys()

    class Waiting(Core):
        name = "waiting"
        tick_hz = 10.0

        def __init__(self):
            self.subscriptions = [Subscription(keys.robot_pose, Pose2D)]

    node_bus = Bus(bus_config, "waiting", "r1", keys)
    loop = ServiceLoop(Waiting(), node_bus, keys, FollowClock(SimClock()))
    client = Bus(bus_config, "test", "client", keys)
    beats: list[Heartbeat] = []
    client.subscribe_decoded(keys.heartbeat, Heartbeat, lambda k, m: beats.append(m))
    thread = threading.Thread(target=loop.run, daemon=True)
    thread.start()
    try:
        assert wait_for(lambda: len(beats) >= 2, timeout=5)
        client.publish(keys.robot_pose, Pose2D(stamp=1.0, x=0.5, y=0.0, theta=0.0))
        assert wait_for(lambda: beats[-1].handled == 1, timeout=3)
        last = beats[-1]
        assert (last.service, last.instance, last.pid, last.core_errors) == ("waiting", "r1", os.getpid(), 0)
        assert last.launch == os.environ.get("SRS_LAUNCH_ID", "")
        assert beats[-1].turns > beats[0].turns
        assert abs(last.stamp - time.time()) < 2.0, "stamped on the wall clock"
        # Latched: a late joiner (srs status) asks for it.
        assert [b.service for b in client.get(keys.heartbeat_for("waiting", "r1"), Heartbeat)] == ["waiting"]
        turns, t0 = loop.turns, time.monotonic()
        time.sleep(1.0)
        rate = (loop.turns - turns) / (time.monotonic() - t0)
        assert rate < 300, f"{rate:.0f} turns/s with no clock yet: the loop spins"
    finally:
        loop.stop.set()
        thread.join(timeout=5)
        node_bus.close()
        client.close()


def test_a_core_that_hangs_stops_the_heartbeat_and_srs_status_says_stalled(bus_config, router_endpoint):
    """The heartbeat comes from the loop's own thread: a core stuck in on_message silences it (a timer thread
    would not), while the process and its Zenoh threads live on. `HeartbeatWatch` sees no progress, and
    `srs status` (answered by the hung service's own latest-value queryable) reports it stalled."""
    from deploy.supervision import HeartbeatWatch

    keys = Keys()
    release = threading.Event()

    class Hanging(Core):
        name = "hanging"
        tick_hz = 10.0

        def __init__(self):
            self.subscriptions = [Subscription(keys.robot_pose, Pose2D)]

        def on_message(self, key, msg, now):
            release.wait(30)  # hangs until the test lets it go
            return []

    node_bus = Bus(bus_config, "hanging", "r1", keys)
    loop = ServiceLoop(Hanging(), node_bus, keys, FollowClock(WallClock()))
    watcher = Bus(bus_config, "launch", "test", keys)
    watch = HeartbeatWatch(watcher, os.environ.get("SRS_LAUNCH_ID", ""))
    thread = threading.Thread(target=loop.run, daemon=True)
    thread.start()
    try:
        assert wait_for(lambda: watch.last(os.getpid()) is not None, timeout=5)
        assert watch.stalled_for(os.getpid(), time.monotonic()) < 1.5
        watcher.publish(keys.robot_pose, Pose2D(stamp=1.0, x=0.5, y=0.0, theta=0.0))
        assert wait_for(lambda: watch.stalled_for(os.getpid(), time.monotonic()) > 2.5, timeout=6), "the heartbeat goes on"
        out = subprocess.run([sys.executable, "-m", "app.cli", "status", "--json", "--timeout", "0.5", "--stall-timeout", "2",
                              "--set", f'bus.connect=["{router_endpoint}"]'], capture_output=True, text=True, timeout=30)
        assert out.returncode == 0, out.stderr
        row = next(r for r in json.loads(out.stdout) if r["service"] == "hanging")
        assert row["state"] == "stalled" and row["heartbeat_age"] > 2 and row["alive"], row
        release.set()
        assert wait_for(lambda: watch.stalled_for(os.getpid(), time.monotonic()) < 1.5, timeout=5), "it beats again"
    finally:
        release.set()
        loop.stop.set()
        thread.join(timeout=5)
        node_bus.close()
        watcher.close()
