"""`run_service` over a real router: the map it cannot have, liveliness, calls into the loop, the goodbye."""

from __future__ import annotations

import threading

import pytest

from common.contract.keys import Keys
from common.contract.messages import Pose2D, Twist
from common.runtime import Core, Subscription
from common.runtime.node import Adapter, ServiceStopped, wait_for
from common.runtime.service import ServiceSetup, run_service
from common.transport.bus import Bus
from services.params import load_config

KEYS = Keys()


def _cfg(endpoint: str) -> dict:
    return load_config(None, [f'bus.connect=["{endpoint}"]', "bus.use_sim_time=false"])


class Probe(Core):
    """Answers each pose with a Twist; says goodbye with a zero Twist."""

    name = "probe"

    def __init__(self, events: list):
        self.subscriptions = [Subscription(KEYS.robot_pose, Pose2D, latest_only=False)]
        self.seen: list[float] = []
        self.events = events

    def on_message(self, key, msg, now):
        self.seen.append(msg.x)
        return [(KEYS.robot_cmd_vel, Twist(stamp=now, v=msg.x, w=0.0))]

    def on_stop(self, now):
        self.events.append("goodbye")
        return [(KEYS.robot_cmd_vel, Twist(stamp=now, v=0.0, w=0.0))]


class Watcher(Adapter):
    def __init__(self, events: list):
        self.events = events
        self.loop = None

    def start(self, loop):
        self.loop = loop

    def stop(self):
        self.events.append("adapter stopped")


def test_a_map_that_does_not_load_is_refused_with_the_reason(router_endpoint, capsys):
    built = []
    code = run_service("probe", built.append, _cfg(router_endpoint), map_spec="/nonexistent/lab.yaml")
    assert code == 2 and built == []
    err = capsys.readouterr().err
    assert err.startswith("srs probe: error: ") and "/nonexistent/lab.yaml" in err


def test_nobody_serving_the_map_ends_the_service_with_exit_code_1(router_endpoint, capsys):
    built = []
    assert run_service("probe", built.append, _cfg(router_endpoint), map_timeout=1.0) == 1 and built == []
    assert "srs probe: error: no map on srs/map after 1 s" in capsys.readouterr().err


def test_the_loop_owns_the_core_calls_see_earlier_samples_and_the_goodbye_precedes_the_adapters(router_endpoint,
                                                                                                bus_config):
    events: list[str] = []
    watcher, stop, result = Watcher(events), threading.Event(), {}
    cores: list[Probe] = []

    def build(setup: ServiceSetup) -> Probe:
        setup.attach(watcher)
        cores.append(Probe(events))
        return cores[0]

    def serve() -> None:
        result["thread"] = threading.get_ident()
        result["code"] = run_service("probe", build, _cfg(router_endpoint), needs_map=False, stop=stop)

    client = Bus(bus_config, "test", "client", KEYS)
    replies: list[Twist] = []
    client.subscribe_decoded(KEYS.robot_cmd_vel, Twist, lambda k, m: replies.append(m))
    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        assert wait_for(lambda: KEYS.alive("probe", "r1") in client.alive(timeout=0.5), 10.0), "no liveliness token"
        assert wait_for(lambda: watcher.loop is not None, 5.0)

        def answered() -> bool:  # Zenoh routes by interest: repeat until the probe's subscription is known
            client.publish(KEYS.robot_pose, Pose2D(stamp=0.0, x=0.5, y=0.0, theta=0.0))
            return bool(replies)

        assert wait_for(answered, 10.0, interval=0.1)
        ident, seen = watcher.loop.call(lambda now: (threading.get_ident(), list(cores[0].seen))).result(5.0)
        assert ident == result["thread"] and 0.5 in seen
        stop.set()
        thread.join(10.0)
        assert not thread.is_alive() and result["code"] == 0
        assert events == ["goodbye", "adapter stopped"]
        assert wait_for(lambda: replies[-1].v == 0.0, 2.0), "the goodbye went out before the bus closed"
        with pytest.raises(ServiceStopped):
            watcher.loop.call(lambda now: None).result(1.0)
    finally:
        stop.set()
        client.close()
