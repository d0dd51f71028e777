"""Fuzz every subscriber: each service core gets generated hostile payloads on each of its subscriptions.

In-process and without a bus, as a node's loop does it (`common.runtime.node.ServiceLoop.deliver`):
the payload goes through the codec, and what decodes goes to the core's ``on_message``, followed by
its ``tick`` (and one ``work`` slice when busy). The cores are those of a plaza episode already
running (simulator, tracker, explorer, planner, virtual participant, run 3 s in a `LocalRunner`),
and the HMI's and the ROS bridge's cores fed with that episode's messages. The payloads
(tests/fuzz_payloads.py) are well-typed but hostile messages, many of them real ones with a few
fields replaced, and garbage bytes. For every payload:

* nothing but `DecodeError` escapes (the codec refuses, or the core copes);
* no call takes more than 100 ms (timed again once when it did, to tell a loaded machine from a stall);
* everything the core publishes in answer decodes again (a core never forwards what its consumers
  would refuse);

and afterwards each core still works: real messages give outputs that decode, its counters are
finite and non-negative, and the whole episode runs on (time advances, the planner commands the robot).
The simulator's queryables (control, map) get the same treatment.
"""

from __future__ import annotations

import argparse
import math
import time

import pytest
from hypothesis import HealthCheck, given, settings

from common.contract import codec
from common.contract.keys import Keys, key_matches
from common.runtime import LocalRunner
from tests.fuzz_payloads import payloads
from tests.test_codec import sample_messages

KEYS = Keys()
EXAMPLES = 200  # payloads per subscription: about 20 s for the file
SLOW_S = 0.1
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True, print_blob=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much])
EPISODE = ("sim", "tracker", "explorer", "planner", "participant")


class System:
    """The cores, the episode's runner and the real messages heard on each key."""

    def __init__(self):
        from app.cli import effective_config
        from common.world.map_source import search_grid_for
        from common.world.maps import load_map
        from services.bridge.core import BridgeCore
        from services.explorer.core import ExplorerCore
        from services.hmi.core import HmiCore
        from services.hmi.participant import ParticipantCore
        from services.planner.core import PlannerCore
        from services.sim.core import SimCore
        from services.tracker.core import TrackerCore

        cfg = effective_config(argparse.Namespace(config=None, overrides=["explorer.persist=false", "sim.world=plaza"]))
        grid = load_map("plaza")
        search = search_grid_for(grid, cfg["search"])
        radius = cfg["search"]["human_detection_radius"]
        self.cores = {
            "sim": SimCore(grid, search, cfg["sim"], cfg["search"], KEYS),
            "tracker": TrackerCore(cfg["tracker"], KEYS, grid=grid),
            "explorer": ExplorerCore(search, KEYS, cfg["explorer"], cfg["search"]),
            "planner": PlannerCore(grid, search, KEYS, cfg["planner"]),
            "participant": ParticipantCore(grid, search, KEYS, cfg["hmi"], level=3, seed=1, detection_radius=radius),
            "hmi": HmiCore(grid, search, KEYS, cfg["hmi"], detection_radius=radius, id_prefix="h1-fuzz"),
            "bridge": BridgeCore(cfg["bridge"], KEYS),
        }
        self.dt = 1.0 / cfg["sim"]["physics_hz"]
        ok, why = self.cores["sim"].reset(origin="A", seed=1, setup="collab_l3", mode="task", timeout=600)
        assert ok, why
        self.heard: dict[str, list] = {}
        self.runner = LocalRunner([self.cores[name] for name in EPISODE])
        self.runner.taps.append(self._hear)
        self.runner.run(until=3.0, dt=self.dt)
        self.now = self.runner.now
        # The HMI and the bridge: fed the episode's real messages, as they would be on the bus.
        for name in ("hmi", "bridge"):
            core = self.cores[name]
            for sub in core.subscriptions:
                for key, msg in self.real(sub.key, sub.msg_type)[-1:]:
                    core.on_message(key, msg, self.now)
            core.tick(self.now)
        self.stats_before = {name: _numbers(core.stats()) for name, core in self.cores.items()}

    def _hear(self, key: str, msg, now: float) -> None:
        kept = self.heard.setdefault(key, [])
        kept.append(msg)
        del kept[:-3]

    def real(self, pattern: str, cls: type) -> list[tuple[str, object]]:
        """(key, message) of real messages on pattern: heard in the episode, else the codec tests' sample."""
        found = [(key, msg) for key, msgs in self.heard.items() if key_matches(pattern, key) for msg in msgs
                 if type(msg) is cls]
        if not found:
            key = pattern.replace("*", "g1")
            found = [(key, m) for m in sample_messages() if type(m) is cls]
        return found


@pytest.fixture(scope="module")
def system() -> System:
    return System()


def _timed(call, *args):
    """(result, seconds) of call(*args): timed again once when it was slow (a loaded machine, or a real stall)."""
    started = time.perf_counter()
    out = call(*args)
    spent = time.perf_counter() - started
    if spent > SLOW_S:
        started = time.perf_counter()
        out = call(*args)
        spent = time.perf_counter() - started
    return out, spent


def _check_outputs(name: str, what: str, out) -> None:
    for key, msg in out or []:
        if not isinstance(key, str):
            continue  # for another middleware (the bridge's ROS topics), in its own encoding
        try:
            codec.decode(codec.encode(msg), type(msg))
        except (codec.DecodeError, TypeError, ValueError, OverflowError) as exc:
            raise AssertionError(f"{name} {what} published on {key} what no one can decode: {exc}") from None


def _step(system: System, name: str, what: str) -> None:
    """The core's tick (and one work slice when busy), as the loop runs them after the samples."""
    core = system.cores[name]
    system.now += 0.05
    out, spent = _timed(core.tick, system.now)
    assert spent < SLOW_S, f"{name} tick after {what} took {spent * 1000:.0f} ms"
    _check_outputs(name, f"tick after {what}", out)
    if core.busy():
        out, spent = _timed(core.work, system.now)
        assert spent < SLOW_S, f"{name} work after {what} took {spent * 1000:.0f} ms"
        _check_outputs(name, f"work after {what}", out)


def _fuzz_subscription(system: System, name: str, sub) -> None:
    core = system.cores[name]
    real = system.real(sub.key, sub.msg_type)
    key = real[0][0]
    bases = [msg for _, msg in real]

    @FUZZ
    @given(payload=payloads(sub.msg_type, bases))
    def feed(payload: bytes) -> None:
        try:
            msg = codec.decode(payload, sub.msg_type)
        except codec.DecodeError:
            return
        out, spent = _timed(core.on_message, key, msg, system.now)
        assert spent < SLOW_S, f"{name} took {spent * 1000:.0f} ms on a {sub.msg_type.__name__} on {key}"
        _check_outputs(name, f"on a {sub.msg_type.__name__}", out)
        _step(system, name, f"a {sub.msg_type.__name__}")

    feed()


def _still_works(system: System, name: str) -> None:
    core = system.cores[name]
    for sub in core.subscriptions:
        for key, msg in system.real(sub.key, sub.msg_type)[-1:]:
            _check_outputs(name, "on a real message after the fuzz", core.on_message(key, msg, system.now))
    _step(system, name, "the fuzz")
    for counter, value in _numbers(core.stats()).items():
        assert math.isfinite(value), f"{name} stats {counter} = {value} after the fuzz"
        assert value >= 0 or system.stats_before[name].get(counter, 0) < 0, f"{name} stats {counter} = {value} after the fuzz"


def _numbers(stats: dict) -> dict[str, float]:
    return {k: v for k, v in stats.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


@pytest.mark.parametrize("name", ["sim", "tracker", "explorer", "planner", "participant", "hmi", "bridge"])
def test_hostile_payloads_on_every_subscription(system, name):
    for sub in system.cores[name].subscriptions:
        _fuzz_subscription(system, name, sub)
    _still_works(system, name)


def test_hostile_requests_on_every_queryable(system):
    """The simulator's control and map queryables, as a node answers them (`ServiceLoop._answer`)."""
    for name, core in system.cores.items():
        for q in core.queryables:
            if q.request_type is not None:
                _fuzz_queryable(system, name, q)
    _still_works(system, "sim")


def _fuzz_queryable(system: System, name: str, q) -> None:
    bases = [m for m in sample_messages() if type(m) is q.request_type]

    @FUZZ
    @given(payload=payloads(q.request_type, bases))
    def ask(payload: bytes) -> None:
        try:
            request = codec.decode(payload, q.request_type)
        except codec.DecodeError:
            return
        reply, spent = _timed(q.handler, request, system.now)
        assert spent < SLOW_S, f"{name} took {spent * 1000:.0f} ms to answer {request} on {q.key}"
        _check_outputs(name, f"answering on {q.key}", [(q.key, reply)] if reply is not None else [])

    ask()


def test_the_episode_runs_on_after_the_fuzz(system):
    """Back to real traffic: the simulator's time advances and the planner commands the robot."""
    from common.contract.messages import EStop

    runner = system.runner
    runner.now = system.now  # the fuzz moved the cores' time on
    runner.publish(KEYS.planner_estop, EStop(stamp=system.now, latched=False))  # the fuzz may have latched it
    sim = system.cores["sim"]
    if sim.stats()["phase"] != "running":  # a fuzzed control request may have paused, stepped or ended it
        assert sim.reset(origin="A", seed=2, setup="collab_l3", mode="task", timeout=600)[0]
    commands = []
    runner.taps.append(lambda key, msg, now: commands.append(msg) if key == KEYS.robot_cmd_vel else None)
    sim_t = sim.t
    runner.run(until=runner.now + 2.0, dt=system.dt)
    assert sim.t >= sim_t + 1.9, f"the simulator's time stood still: {sim.stats()}"
    assert len(commands) >= 10, "the planner no longer commands the robot"
