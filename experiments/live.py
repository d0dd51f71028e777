"""`srs experiment --live`: the same episodes through the real services over Zenoh.

For each episode the launcher (`deploy.launch.Launcher`) hosts a router and starts the setup's
services as processes — sim (idle until reset), tracker, explorer, planner (or a baseline),
and the virtual participant at the setup's level — with the run's config file and overrides plus
the episode's seeds. The
episode is started with a reset on the simulator's control queryable (coverage mode) and
recorded from the bus: the Truth stream (``[sim] truth_hz``, 10 Hz by default) gives the poses,
each agent's explored bits and, by difference between consecutive messages, every cell's
first-seen time (to one Truth period) and who saw it; the instructions come from
``keys.hmi_instruction``. The episode ends when the EpisodeState says finished; then the
services are stopped and the same result row and series as in process are written::

    run_live_episodes([EpisodeSpec("plaza", "collab_l3", "A", 0, 60.0)], cfg, Path("results/live"))

Every setup runs live: ablations are configuration (`experiments.setups.episode_overrides`), and
a baseline runs as its own service (`srs baseline`, `experiments.baseline_node`) in place of the
planner.
"""

from __future__ import annotations

import logging
import math
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from common.contract.messages import SEEN_BY_PERSON, SEEN_BY_ROBOT
from experiments.episode import SeriesRecorder, summarise
from experiments.records import REPO, write_episode
from experiments.setups import SETUPS, EpisodeSpec, episode_config, episode_overrides
from services.sim.truth import EpisodeMetrics, TruthSnapshot

log = logging.getLogger("srs.experiment")

STATE_POLL = 0.05  # s of wall time between checks of the episode's phase
RESET_TIMEOUT = 10.0  # s to wait for the simulator's answer to the reset


def live_plan(spec: EpisodeSpec, endpoint: str, base_config: str | None = None):
    """The episode's launch plan: one host, the setup's services, each its own process (reading the run's --config)."""
    from deploy.launch import HostSpec, LaunchPlan, ServiceSpec, srs_argv
    from deploy.team import expand_team

    setup = SETUPS[spec.setup]
    config = ["--config", str(Path(base_config).resolve())] if base_config else []

    def srs(*argv: str) -> list[str]:
        return srs_argv(*argv, *config)

    services = [ServiceSpec("sim", "local", srs("sim", "--no-autostart"), True)]
    if setup.robot is not None:
        services += [ServiceSpec(name, "local", srs(name), True) for name in ("tracker", "explorer")]
        # The SRS planner, or a baseline (experiments.baseline_node) in its place.
        services.append(ServiceSpec("planner", "local", srs("planner"), True) if setup.robot == "srrt" else
                        ServiceSpec("baseline", "local", srs("baseline", "--kind", setup.robot), True))
    if setup.level is not None:
        services.append(ServiceSpec("participant", "local",
                                    srs("participant", "--level", str(setup.level), "--seed", str(spec.seed)), True))
    plan = LaunchPlan(f"experiment-{spec.episode_id}", {"local": HostSpec("local", [endpoint])}, services,
                      REPO / "experiments" / "live.py")
    return expand_team(plan, setup.robots, setup.people)  # a team setup: its services per robot and per person


class BusRecorder:
    """Turns the Truth stream of one episode into first-seen times, the 10 Hz series and the instructions."""

    def __init__(self, search, record_hz: float):
        self.search = search
        self.lock = threading.Lock()
        self.episode_id = ""
        self.t_start = math.nan
        self.first_seen_time = np.full(search.n_cells, np.inf)
        self.first_seen_by = np.zeros(search.n_cells, dtype=np.uint8)
        self.seen = np.zeros(search.n_cells, dtype=bool)
        self.recorder = SeriesRecorder(1.0 / record_hz)
        self.instructions: list[dict[str, Any]] = []
        self.active_instructions: dict[str, bool] = {}
        self.last_truth = None
        self.state = None
        self.end_stamp = math.inf  # the sim time the episode finished (the world stays live after it)
        self.bad_truths = 0

    def on_state(self, key: str, msg) -> None:
        with self.lock:
            self.state = msg
            if msg.episode_id == self.episode_id and msg.phase == "finished":
                self.end_stamp = min(self.end_stamp, self.t_start + msg.elapsed)

    def on_instruction(self, key: str, msg) -> None:
        with self.lock:
            if not math.isfinite(self.t_start):
                return
            self.recorder.pending_instructions.append(f"{msg.kind}:{msg.op}")
            if msg.op == "add":
                self.active_instructions[msg.id] = True
            else:
                self.active_instructions.pop(msg.id, None)
            s = msg.shape
            self.instructions.append({"t": msg.stamp - self.t_start, "id": msg.id, "kind": msg.kind, "op": msg.op,
                                      "shape": s.kind, "x": s.x, "y": s.y, "r": s.r, "ttl_s": msg.ttl_s})

    def on_people(self, key: str, msg) -> None:
        with self.lock:
            self.recorder.on_people(msg)

    def on_truth(self, key: str, msg) -> None:
        with self.lock:
            if not math.isfinite(self.t_start) or not self.t_start - 1e-9 <= msg.stamp <= self.end_stamp + 1e-9:
                return
            if msg.grid_hash != self.search.hash or msg.explored.shape != (self.search.n_cells,):
                self.bad_truths += 1
                return
            snapshot = TruthSnapshot.of_message(msg, self.t_start)
            explored = snapshot.explored
            new = (explored != 0) & ~self.seen
            self.first_seen_time[new] = snapshot.elapsed
            self.first_seen_by[new] = explored[new] & (SEEN_BY_ROBOT | SEEN_BY_PERSON)
            self.seen |= new
            self.last_truth = msg
            if self.recorder.due(snapshot.elapsed):
                self.recorder.sample(snapshot, len(self.active_instructions))

    def metrics(self) -> EpisodeMetrics:
        """The episode's metrics as far as the Truth stream tells them (person contacts are not in it)."""
        last = self.last_truth
        return EpisodeMetrics(self.first_seen_time.copy(), self.first_seen_by.copy(),
                              int(last.collisions) if last is not None else 0, 0,
                              float(last.min_robot_person_distance) if last is not None else math.inf)


def live_overrides(spec: EpisodeSpec, exp: dict, base_overrides: list[str]) -> list[str]:
    """The overrides every service of a live episode gets: the run's, the episode's (ablation, seeds), the sim's speed."""
    # [experiment] is the runner's own section: the services do not read it.
    service_overrides = [o for o in base_overrides if not o.strip().startswith("experiment.")]
    return [*service_overrides, *episode_overrides(spec), f"sim.speed={exp['live_speed']}"]


def run_live_episode(spec: EpisodeSpec, cfg_run: dict, base_config: str | None, base_overrides: list[str]
                     ) -> tuple[dict, dict, dict]:
    from common.contract.episodes import episode_lost
    from common.contract.keys import Keys
    from common.contract.messages import ControlReply, ControlRequest, EpisodeState, Instruction, PeopleTracks, Truth
    from common.transport.bus import Bus, BusConfig
    from common.transport.net import free_tcp_port
    from common.world.map_source import search_grid_for
    from common.world.world import load_world
    from deploy.launch import Launcher

    cfg = episode_config(base_config, base_overrides, spec)
    exp = cfg["experiment"]
    setup = SETUPS[spec.setup]
    grid = load_world(spec.world, cfg["sim"]["clutter"]).map  # the map the simulator serves
    search = search_grid_for(grid, cfg["search"])
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    launcher = Launcher(live_plan(spec, endpoint, base_config), overrides=live_overrides(spec, exp, base_overrides),
                        out=sys.stderr)
    keys = Keys()
    wanted = {s.name for s in launcher.plan.services}
    launcher.start()
    bus = None
    try:
        bus = Bus(BusConfig(connect=[endpoint]), "experiment", "live", keys)
        deadline = time.monotonic() + exp["live_startup_timeout"]
        prefix = keys.alive_all[:-2]
        while True:
            launcher.supervise_once()
            alive = {k[len(prefix):].split("/", 1)[0] for k in bus.alive(timeout=0.5)}
            if wanted <= alive:
                break
            if time.monotonic() > deadline:
                raise RuntimeError(f"services not up after {exp['live_startup_timeout']:.0f} s: "
                                   f"{', '.join(sorted(wanted - alive))}")
            time.sleep(0.2)
        rec = BusRecorder(search, exp["record_hz"])
        bus.subscribe_decoded(keys.episode_state, EpisodeState, rec.on_state)
        bus.subscribe_decoded(keys.sim_truth, Truth, rec.on_truth)
        bus.subscribe_decoded(keys.hmi_instruction, Instruction, rec.on_instruction)
        bus.subscribe_decoded(keys.tracker_people, PeopleTracks, rec.on_people)
        # Its queryables follow the liveliness token: ask for the status until it answers, then reset once.
        while not bus.get(keys.sim_control, ControlReply, request=ControlRequest(op="status")):
            if time.monotonic() > deadline:
                raise RuntimeError("the simulator does not answer on its control queryable")
        request = ControlRequest(op="reset", **spec.start(), seed=spec.seed, setup=setup.sim_setup, mode="coverage",
                                 timeout=spec.timeout)
        replies = bus.get(keys.sim_control, ControlReply, request=request, timeout=RESET_TIMEOUT)
        if not replies or not replies[0].ok:
            raise RuntimeError(f"the simulator refused the reset: {replies[0].message if replies else 'no answer'}")
        with rec.lock:
            rec.episode_id = replies[0].state.episode_id
            rec.t_start = replies[0].state.stamp - replies[0].state.elapsed
        started = time.perf_counter()
        # Wall-time guard: the sim runs at live_speed, so the episode needs timeout / speed plus slack.
        limit = spec.timeout / exp["live_speed"] * 3 + 30.0
        seen = False
        while True:
            launcher.supervise_once()
            state = rec.state
            seen = seen or (state is not None and state.episode_id == rec.episode_id)
            lost = episode_lost(state, rec.episode_id) if seen else ""
            if lost:  # a crashed simulator that could not resume it: no result to record
                raise RuntimeError(f"episode {spec.episode_id} cannot finish: {lost}")
            if state is not None and state.episode_id == rec.episode_id and state.phase == "finished":
                time.sleep(2.0 / cfg["sim"]["truth_hz"])  # the last Truth of the episode
                break
            if time.perf_counter() - started > limit:
                raise RuntimeError(f"episode {spec.episode_id} not finished after {limit:.0f} s of wall time")
            time.sleep(STATE_POLL)
        wall = time.perf_counter() - started
        with rec.lock:
            series = rec.recorder.arrays()
            truth = rec.metrics()
            instructions = list(rec.instructions)
        row = summarise(spec, cfg, truth, series, search, instructions, wall, live=True)
        return row, series, {"instructions": instructions, "stats": {"bad_truths": rec.bad_truths}}
    finally:
        if bus is not None:
            bus.close()
        launcher.shutdown()


def run_live_episodes(specs: list[EpisodeSpec], cfg: dict, out: Path, base_config: str | None = None,
                      base_overrides: list[str] | None = None) -> None:
    for spec in specs:
        row, series, extras = run_live_episode(spec, cfg, base_config, list(base_overrides or []))
        write_episode(out, spec, row, series, extras)
