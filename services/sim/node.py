"""The simulator as a process on the bus (`srs sim`): the run's clock source, on `run_service`.

The core makes time instead of following it, so it runs with `common.runtime.pacing.SourcePacing`:
physics steps at ``speed`` x wall time (re-anchored when the speed changes, after a pause, or when the
loop falls behind), or, at speed 0 (lockstep), one step after another as fast as the machine allows;
while time stands still the Clock and EpisodeState are republished once a second for late joiners.
The map is the simulator's own (``--map`` or ``[sim] world``), and it answers the map queryable::

    run(cfg, "plaza")                          # an episode from [sim] origin, until SIGINT/SIGTERM
    run(cfg, "plain.yaml", start_pose=(3.0, 2.0))   # from a pose (a map without named origins)
    run(cfg, autostart=False)                  # idle until a reset on the control queryable
"""

from __future__ import annotations

import logging
import math
import threading
import time
import uuid

from common.runtime.node import Adapter
from common.runtime.pacing import SourcePacing
from common.runtime.service import ServiceSetup, StartError, run_service
from services.sim.core import SimCore

log = logging.getLogger("srs.sim")

REJECTION_LOG_S = 1.0  # rejected commands are logged at most this often, with the count


def run(cfg: dict, map_spec: str | None = None, autostart: bool = True, start_pose: tuple[float, ...] | None = None,
        stop: threading.Event | None = None) -> int:
    """The first episode starts at ``[sim] origin``, or at start_pose (x, y[, theta]); none without autostart."""
    sim = cfg["sim"]

    def build(setup: ServiceSetup) -> SimCore:
        core = SimCore(setup.grid, setup.search, sim, cfg["search"], setup.keys, run_id=uuid.uuid4().hex[:8])
        core.warm_up()  # before the bus opens: nobody sees the simulator until its first reset is quick
        if autostart:
            where = ("", *start_pose, 0.0)[:4] if start_pose else (sim["origin"],)
            ok, message = core.reset(*where, seed=sim["seed"], setup=sim["setup"], mode=sim["mode"], timeout=sim["timeout"])
            if not ok:
                raise StartError(f"cannot start the episode: {message}")
        setup.pace(SourcePacing(core))
        setup.attach(EpisodeLog(core))
        log.info("world %s (%d x %d px, %d search cells), %s, speed %s", core.grid.name, core.grid.shape[1],
                 core.grid.shape[0], core.search.n_cells, f"episode {core.episode_id}" if autostart else "idle until a reset",
                 "lockstep" if sim["speed"] == 0 else f"x{sim['speed']:g}")
        return core

    return run_service("sim", build, cfg, map_spec=map_spec or sim["world"], stop=stop)


class EpisodeLog(Adapter):
    """The simulator's log: each change of episode phase, and rejected commands (at most once a second)."""

    def __init__(self, sim: SimCore):
        self.sim = sim
        self._phase = sim.phase
        self._rejected_seen = 0
        self._rejected_logged_at = -math.inf

    def turn(self, now: float) -> None:
        sim = self.sim
        rejected = sim.counters["bad_robot_commands"] + sim.counters["bad_human_commands"]
        if rejected > self._rejected_seen and time.monotonic() - self._rejected_logged_at >= REJECTION_LOG_S:
            log.warning("%s (%d rejected so far)", sim.last_refusal, rejected)
            self._rejected_seen, self._rejected_logged_at = rejected, time.monotonic()
        if sim.phase != self._phase:
            log.info("episode %s: %s (progress %.3f%s)", sim.episode_id, sim.phase, sim.progress,
                     f", found by {sim.found_by} at {sim.found_time:.1f} s" if sim.found else "")
            self._phase = sim.phase
