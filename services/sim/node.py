"""The simulator as a process on the bus: the run's clock source (``srs sim`` starts it).

It builds `SimCore` from the map (``--map`` or ``[sim] world``) and drives it with its own loop,
because the simulator *makes* time instead of following it: sim time advances at ``speed`` x wall
time (re-anchored when the speed changes, after a pause, or when the loop falls behind by more
than `MAX_LAG`: a slow machine runs slower, it never bursts), or, at speed 0 (lockstep), one
physics step after another as fast as the machine allows. The plumbing is
`common.runtime.node.NodeRunner`'s: Zenoh callbacks only enqueue, commands and queries are
handled in the loop, latched keys get latest-value queryables. While time stands still (idle,
paused, or finished in lockstep) the Clock and EpisodeState are republished once a second for
late joiners::

    core = build_core(cfg, "plaza")
    core.reset("A", seed=0)
    run_sim(core, bus, keys)          # until SIGINT/SIGTERM or stop.set()
"""

from __future__ import annotations

import logging
import math
import threading
import time
import uuid

from common.contract.clock import WallClock
from common.contract.keys import Keys
from common.runtime.node import NodeRunner, install_stop_signals
from common.transport.bus import Bus
from common.world.map_source import search_grid_for
from common.world.world import load_world
from services.sim.core import SimCore

log = logging.getLogger("srs.sim")

MAX_LAG = 0.25  # s of wall time behind schedule before the schedule is re-anchored
HEARTBEAT_PERIOD = 1.0  # s of wall time between Clock/EpisodeState republications while time stands still
IDLE_WAIT = 0.05  # s: loop period while time stands still
# Physics steps per loop turn at most: commands and queries are drained at least every ~10 steps
# (a few ms), however high the speed factor.
MAX_STEPS_PER_TURN = 10


def build_core(cfg: dict, map_spec: str | None = None) -> SimCore:
    """The simulator core for a config, on ``map_spec`` (default ``[sim] world``) with ``[sim] clutter``."""
    from common.transport.bus import keys_from_section

    world = load_world(map_spec or cfg["sim"]["world"], cfg["sim"]["clutter"])
    search = search_grid_for(world.map, cfg["search"])
    return SimCore(world.map, search, cfg["sim"], cfg["search"], keys_from_section(cfg["bus"]),
                   run_id=uuid.uuid4().hex[:8], world=world)


class SimNode(NodeRunner):
    """NodeRunner whose loop paces the core's physics instead of following a clock."""

    def __init__(self, core: SimCore, bus: Bus, keys: Keys, stop: threading.Event | None = None, cfg: dict | None = None):
        super().__init__(core, bus, WallClock(), keys, stop, log, cfg=cfg)
        self.sim = core
        self.lag_resets = 0
        self._rejected_seen = 0
        self._rejected_logged_at = -math.inf

    def _drain(self) -> None:
        self.deliver(self.sim.t)
        self._log_rejections()

    def _log_rejections(self) -> None:
        counters = self.sim.counters
        rejected = counters["bad_robot_commands"] + counters["bad_human_commands"]
        now = time.monotonic()
        if rejected > self._rejected_seen and now - self._rejected_logged_at >= 1.0:
            log.warning("%s (%d rejected so far)", self.sim.last_refusal, rejected)
            self._rejected_seen, self._rejected_logged_at = rejected, now

    def run(self) -> None:
        self._start_viz()
        self._setup()
        self._viz_map(self.sim.t)
        sim = self.sim
        anchor_wall, anchor_sim, anchor_speed = time.monotonic(), sim.t, None
        last_heartbeat = -math.inf
        last_phase = sim.phase
        while not self.stop.is_set():
            self._drain()
            if sim.phase != last_phase:
                log.info("episode %s: %s (progress %.3f%s)", sim.episode_id, sim.phase, sim.progress,
                         f", found by {sim.found_by} at {sim.found_time:.1f} s" if sim.found else "")
                last_phase = sim.phase
            now = time.monotonic()
            # A finished episode in lockstep holds still: spinning the world at full speed for nobody
            # would only take the CPU from the services that drive the next episode.
            holding = sim.phase == "finished" and sim.speed == 0
            if not sim.advancing or holding:
                self.publish(sim.flush())
                if now - last_heartbeat >= HEARTBEAT_PERIOD:
                    self.publish(sim.heartbeat())
                    last_heartbeat = now
                anchor_speed = None  # re-anchor when time runs again
                self.inbox.wake.wait(IDLE_WAIT)
                continue
            if sim.speed == 0:
                # One step per loop: commands and queries are drained between any two steps.
                self.publish(sim.advance(1))
                anchor_speed = None
                continue
            if anchor_speed != sim.speed:
                anchor_wall, anchor_sim, anchor_speed = now, sim.t, sim.speed
            behind = anchor_sim + (now - anchor_wall) * sim.speed - sim.t
            due = int(math.floor(behind / sim.dt + 1e-9))
            if behind > MAX_LAG * sim.speed:
                self.lag_resets += 1
                anchor_wall, anchor_sim = now, sim.t
                due = 1
            if due > 0:
                self.publish(sim.advance(min(due, MAX_STEPS_PER_TURN)))
            else:
                self.publish(sim.flush())  # e.g. what a control request queued
            next_wall = anchor_wall + (sim.t + sim.dt - anchor_sim) / sim.speed
            self.inbox.wake.wait(max(0.0, next_wall - time.monotonic()))

    def summary(self) -> dict:
        return {**self.sim.stats(), "published": self.published, "bad_messages": self.bus.bad.total,
                "lag_resets": self.lag_resets}


def run_sim(core: SimCore, bus: Bus, keys: Keys, stop: threading.Event | None = None, cfg: dict | None = None) -> SimNode:
    """Run the simulator node until stop is set (or a signal arrives); closes the bus at the end."""
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        install_stop_signals(stop)
    node = SimNode(core, bus, keys, stop, cfg=cfg)
    try:
        node.run()
    finally:
        log.info("stopping: %s", node.summary())
        node.close_viz()
        bus.close()
    return node
