"""The local runner steps cores in a fixed order on sim time; keys and clocks behave."""

from __future__ import annotations

import math

import pytest

from common.contract.clock import SimClock
from common.contract.keys import KEY_TABLE, Keys, key_matches, key_table_markdown
from common.contract.messages import Clock, Pose2D, Twist
from common.runtime import Core, LocalRunner, Subscription


class Counter(Core):
    """Publishes a pose with an incrementing x at 10 Hz."""

    name = "counter"
    tick_hz = 10.0

    def __init__(self, keys: Keys):
        self.keys = keys
        self.count = 0

    def tick(self, now):
        self.count += 1
        return [(self.keys.robot_pose, Pose2D(stamp=now, x=float(self.count), y=0.0, theta=0.0))]


class Follower(Core):
    """Answers each pose with a Twist, recording what it saw and when."""

    name = "follower"
    tick_hz = 0.0

    def __init__(self, keys: Keys):
        self.keys = keys
        self.subscriptions = [Subscription(keys.robot_pose, Pose2D, latest_only=False)]
        self.seen: list[tuple[float, float]] = []

    def on_message(self, key, msg, now):
        self.seen.append((now, msg.x))
        return [(self.keys.robot_cmd_vel, Twist(stamp=now, v=msg.x, w=0.0))]


def test_local_runner_order_rates_and_routing():
    keys = Keys()
    counter, follower = Counter(keys), Follower(keys)
    runner = LocalRunner([counter, follower], encode=True)
    runner.run(until=1.0, dt=0.05)
    assert counter.count == 10, "a 10 Hz core ticks 10 times per simulated second at any dt"
    # The follower comes after the counter: it sees each pose in the same step.
    assert [x for _, x in follower.seen] == [float(i) for i in range(1, 11)]
    assert all(abs(t - (x - 1) * 0.1 - 0.05) < 1e-9 for t, x in follower.seen)
    assert runner.latest[keys.robot_cmd_vel].v == follower.seen[-1][1]


def test_local_runner_reverse_order_delivers_next_step_and_latest_only():
    keys = Keys()
    counter = Counter(keys)

    class Latest(Follower):
        def __init__(self, keys):
            super().__init__(keys)
            self.subscriptions = [Subscription(keys.robot_pose, Pose2D, latest_only=True)]

    follower = Latest(keys)
    runner = LocalRunner([follower, counter])
    runner.run(until=0.25, dt=0.05)
    first_time, first_x = follower.seen[0]
    assert first_x == 1.0 and first_time == pytest.approx(0.10), "published at 0.05, delivered the next step"
    runner.publish(keys.robot_pose, Pose2D(stamp=0.0, x=100.0, y=0.0, theta=0.0))
    runner.publish(keys.robot_pose, Pose2D(stamp=0.0, x=200.0, y=0.0, theta=0.0))
    runner.step(0.3)
    assert follower.seen[-1][1] == 200.0 and 100.0 not in [x for _, x in follower.seen], "latest only"


def test_local_runner_routes_each_key_to_every_matching_core_once_and_times_them():
    keys = Keys()

    class Listener(Core):
        def __init__(self, name, patterns):
            self.name = name
            self.subscriptions = [Subscription(p, object, latest_only=False) for p in patterns]
            self.got: list[str] = []

        def on_message(self, key, msg, now):
            self.got.append(key)
            return []

    # Overlapping patterns deliver once per core (its first matching subscription); keys nobody wants go nowhere.
    everything = Listener("everything", ["srs/**", keys.robot_pose])
    robot = Listener("robot", ["srs/robot/*/*"])
    pose = Listener("pose", [keys.robot_pose])
    ticks = iter(range(1000))
    runner = LocalRunner([everything, robot, pose], timer=lambda: float(next(ticks)))
    sent = [keys.robot_pose, keys.robot_scan, keys.sim_clock, keys.robot_pose, "elsewhere/x"]
    for key in sent:
        runner.publish(key, Pose2D(stamp=0.0, x=0.0, y=0.0, theta=0.0))
    runner.step(0.1)
    assert everything.got == sent[:4]
    assert robot.got == [keys.robot_pose, keys.robot_scan, keys.robot_pose]
    assert pose.got == [keys.robot_pose, keys.robot_pose]
    assert runner.costs == {"everything": 4.0, "robot": 3.0, "pose": 2.0, "routing": 9.0}  # one tick per timer read


def test_runner_is_deterministic():
    def run():
        keys = Keys()
        f = Follower(keys)
        LocalRunner([Counter(keys), f]).run(until=2.0, dt=0.025)
        return f.seen

    assert run() == run()


def test_keys_registry():
    keys = Keys("lab/srs", "r2", "h3")
    assert keys.robot_scan == "lab/srs/robot/r2/scan"
    assert keys.human_cmd_vel == "lab/srs/human/h3/cmd_vel"
    assert keys.instruction_status_for("i7") == "lab/srs/hmi/h3/instruction_status/i7"
    assert key_matches(keys.instruction_status, keys.instruction_status_for("i7"))
    assert key_matches(keys.alive_all, keys.alive("planner", "r2"))
    assert not key_matches(keys.robot_scan, keys.robot_pose)
    assert keys.info(keys.explorer_map).message == "ExplorationMap"
    assert len({k.pattern for k in KEY_TABLE}) == len(KEY_TABLE), "one subject per key"
    table = key_table_markdown(keys)
    assert "`lab/srs/robot/r2/cmd_vel`" in table
    with pytest.raises(ValueError, match="robot id"):
        Keys(rid="R 1")


def test_sim_clock_follows_and_never_runs_backwards():
    clock = SimClock()
    assert not clock.ready()
    clock.update(Clock(stamp=10.0, speed=1.0))
    a = clock.now()
    b = clock.now()
    assert 10.0 <= a <= b <= 10.2
    clock.update(Clock(stamp=10.0, speed=0.0, paused=True))
    assert clock.now() >= b, "pausing does not move time back"
    assert not clock.update(Clock(stamp=1.0, speed=1.0)), "one message back is refused"
    assert clock.now() >= b
    assert not clock.update(Clock(stamp=1.025, speed=1.0))
    assert clock.update(Clock(stamp=1.05, speed=1.0)), "three that agree are a new run: followed"
    assert clock.now() == pytest.approx(1.05, abs=0.2)
    assert (clock.refused, clock.jumps) == (2, 1)


def test_sim_clock_refuses_a_leap_and_recovers_at_the_next_message():
    clock = SimClock()
    clock.update(Clock(stamp=100.0, speed=0.0))
    assert not clock.update(Clock(stamp=1e12, speed=0.0))
    assert clock.now() == 100.0
    assert clock.update(Clock(stamp=100.025, speed=0.0)), "the real clock goes on"
    assert not clock.update(Clock(stamp=1e12, speed=0.0)) and not clock.update(Clock(stamp=2e12, speed=0.0))
    assert clock.update(Clock(stamp=100.05, speed=0.0)), "leaps that do not agree with each other are never believed"
    assert clock.jumps == 0 and clock.refused == 3
    assert not clock.update(Clock(stamp=math.nan, speed=0.0))


def test_a_state_file_is_replaced_whole_or_not_at_all(tmp_path, monkeypatch):
    import numpy as np

    from common.runtime.state_files import state_folder, write_npz_atomically

    path = tmp_path / "state" / "r1.npz"
    write_npz_atomically(path, explored=np.arange(3))

    class Broken:
        def __array__(self, *args, **kwargs):
            raise RuntimeError("the disk filled up")

    with pytest.raises(RuntimeError, match="disk filled up"):
        write_npz_atomically(path, explored=Broken())
    with np.load(path) as kept:
        assert kept["explored"].tolist() == [0, 1, 2]  # the old file, whole
    assert [p.name for p in path.parent.iterdir()] == ["r1.npz"]  # and no temporary one left
    monkeypatch.setenv("SRS_STATE_DIR", str(tmp_path / "all"))
    assert state_folder("", "sim") == tmp_path / "all" / "sim" and state_folder(str(tmp_path), "sim") == tmp_path
