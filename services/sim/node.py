"""The simulator as a process on the bus (`srs sim`): the run's clock source, on `run_service`.

The core makes time instead of following it, so it runs with `common.runtime.pacing.SourcePacing`:
physics steps at ``speed`` x wall time (re-anchored when the speed changes, after a pause, or when the
loop falls behind), or, at speed 0 (lockstep), one step after another as fast as the machine allows;
while time stands still the Clock and EpisodeState are republished once a second for late joiners.
The map is the simulator's own (``--map`` or ``[sim] world``, with ``[sim] clutter``), and it answers the map
queryable::

    run(cfg, "plaza")                          # an episode from [sim] origin, until SIGINT/SIGTERM
    run(cfg, "plain.yaml", start_pose=(3.0, 2.0))   # from a pose (a map without named origins)
    run(cfg, autostart=False)                  # idle until a reset on the control queryable

Under a launcher (``SRS_LAUNCH_ID`` set, ``[sim] recover``) the node keeps a checkpoint of the
episode (`services.sim.recovery`: every ``checkpoint_period`` s of wall time while it runs, and at
each phase change). A simulator restarted by the same launch after a crash resumes from it before
it opens the bus, so it comes back with the same episode, time, world and truth instead of idle;
one that cannot resume it ends that episode explicitly (finished, aborted) instead of starting
another. A clean stop removes the checkpoint: nobody will resume that episode.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
import uuid

from common.runtime.node import Adapter
from common.runtime.pacing import SourcePacing
from common.runtime.service import ServiceSetup, StartError, run_service
from common.world.map_source import search_grid_for
from common.world.world import World, load_world
from services.sim.core import SimCore
from services.sim.recovery import CheckpointError, CheckpointStore, abort_from, capture, checkpoint_path, resume

log = logging.getLogger("srs.sim")

REJECTION_LOG_S = 1.0  # rejected commands are logged at most this often, with the count


def run(cfg: dict, map_spec: str | None = None, autostart: bool = True, start_pose: tuple[float, ...] | None = None,
        stop: threading.Event | None = None) -> int:
    """The first episode starts at ``[sim] origin``, or at start_pose (x, y[, theta]); none without autostart."""
    sim = cfg["sim"]

    def build(setup: ServiceSetup) -> SimCore:
        # The world's clutter ([sim] clutter): the map the simulator serves holds its mapped items.
        world = load_world(map_spec or sim["world"], sim["clutter"]) if sim["clutter"] != "none" else World.bare(setup.grid)
        search = setup.search if world.map is setup.grid else search_grid_for(world.map, cfg["search"])
        core = SimCore(world.map, search, sim, cfg["search"], setup.keys,
                       run_id=uuid.uuid4().hex[:8], world=world)
        core.warm_up()  # before the bus opens: nobody sees the simulator until its first reset is quick
        launch_id = os.environ.get("SRS_LAUNCH_ID", "")
        store = None
        if launch_id and sim["recover"]:
            store = CheckpointStore(checkpoint_path(sim["state_dir"], setup.keys.rid, launch_id))
            setup.attach(Checkpoints(core, store, launch_id, sim["checkpoint_period"]))
        if store is not None and recover(core, store, launch_id):
            pass  # the episode of before the crash, resumed or ended: not a new one
        elif autostart:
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


def recover(core: SimCore, store: CheckpointStore, launch_id: str) -> bool:
    """Resume the checkpoint's episode, or end it explicitly; False if there was none to speak of."""
    try:
        checkpoint = store.load()
    except CheckpointError as exc:
        log.error("%s: its episode is lost, starting without it", exc)
        return False
    if checkpoint is None:
        return False
    problem = resume(core, checkpoint, launch_id)
    if not problem:
        log.warning("resumed episode %s (%s) at t = %.2f s from %s", core.episode_id, core.phase, core.t, store.path)
        return True
    if abort_from(core, checkpoint, problem):
        log.error("cannot resume episode %s from %s (%s): it ends as aborted", core.episode_id, store.path, problem)
        return True
    log.error("cannot resume from %s: %s", store.path, problem)
    return False


class Checkpoints(Adapter):
    """Writes the core's checkpoint every ``period`` s of wall time while an episode runs, and at each phase change."""

    def __init__(self, sim: SimCore, store: CheckpointStore, launch_id: str, period: float):
        self.sim, self.store, self.launch_id, self.period = sim, store, launch_id, period
        self._phase = ""  # written at the first turn whatever the phase: a resumed episode is saved at once
        self._steps = -1
        self._written_at = -math.inf
        self.errors = 0

    def turn(self, now: float) -> None:
        sim, wall = self.sim, time.monotonic()
        if sim.phase == "idle" and self._phase in ("", "idle"):
            self._phase = sim.phase
            return
        due = sim.phase in ("running", "paused") and wall - self._written_at >= self.period and sim.steps != self._steps
        if sim.phase != self._phase or due:
            try:
                self.store.save(capture(sim, self.launch_id))
            except OSError as exc:
                self.errors += 1
                if self.errors in (1, 10, 100):
                    log.warning("cannot write the checkpoint %s (%d times): %s", self.store.path, self.errors, exc)
            self._phase, self._steps, self._written_at = sim.phase, sim.steps, wall

    def stop(self) -> None:
        self.store.remove()


class EpisodeLog(Adapter):
    """The simulator's log: each change of episode phase, the commander's death, and rejected commands
    (at most once a second)."""

    def __init__(self, sim: SimCore):
        self.sim = sim
        self._phase = sim.phase
        self._rejected_seen = 0
        self._rejected_logged_at = -math.inf
        self._commander_lost = 0

    def turn(self, now: float) -> None:
        sim = self.sim
        if sim.counters["commander_lost"] != self._commander_lost:
            self._commander_lost = sim.counters["commander_lost"]
            log.warning("%s is gone (its liveliness token vanished): the robot brakes at t = %.3f s", sim.cfg["commander"],
                        sim.t)
        rejected = sim.counters["bad_robot_commands"] + sim.counters["bad_human_commands"]
        if rejected > self._rejected_seen and time.monotonic() - self._rejected_logged_at >= REJECTION_LOG_S:
            log.warning("%s (%d rejected so far)", sim.last_refusal, rejected)
            self._rejected_seen, self._rejected_logged_at = rejected, time.monotonic()
        if sim.phase != self._phase:
            log.info("episode %s: %s (progress %.3f%s)", sim.episode_id, sim.phase, sim.progress,
                     f", found by {sim.found_by} at {sim.found_time:.1f} s" if sim.found else "")
            self._phase = sim.phase
