"""One experiment episode in process: fresh cores stepped on sim time, sampled, summarised into a result row.

Each episode builds fresh cores for its setup (`experiments.setups`) and steps them with
`LocalRunner` on sim time, deterministically (same seed, same result). What it measures comes
from the simulator's documented interface (`SimCore.truth_snapshot()` sampled at ``record_hz``,
`SimCore.metrics()` at the end; `services.sim.truth`) and the participant's
`active_instruction_count()`; a live episode (`experiments.live`) records the same snapshots from
the bus and is summarised by the same `summarise`::

    row, series, extras = run_episode(EpisodeSpec("plaza", "collab_l3", "A", 0, 60.0))
    row, series, extras, metrics = simulate_episode(spec)     # + the per-cell truth it came from
    simulate_episode(spec, timer=time.process_time)[2]["costs"]  # CPU s per core and for routing (bench)
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable

import numpy as np

from common.contract.messages import SEEN_BY_PERSON, SEEN_BY_ROBOT
from experiments import metrics
from experiments.belief_score import FIELDS as BELIEF_FIELDS, BeliefScore
from experiments.interaction import InteractionLog
from experiments.setups import SETUPS, EpisodeSpec, episode_config
from services.hmi.participant_styles import mean_speed, resolve_style
from services.sim.truth import EpisodeMetrics, TruthSnapshot

FINDERS = {0: "", SEEN_BY_ROBOT: "robot", SEEN_BY_PERSON: "person", SEEN_BY_ROBOT | SEEN_BY_PERSON: "both"}  # by first-seen bits


def build_cores(spec: EpisodeSpec, cfg: dict, grid, search, keys, world=None) -> dict[str, Any]:
    """Fresh cores for the episode's setup, by role (sim first: it is the clock; the person last).

    grid is the served map; world (`common.world.world.World`, grid = world.map) adds its clutter to the simulator.
    A team (``[sim] robots`` > 1) has one tracker, explorer and planner per robot: robot 1's are
    "tracker", "explorer", "robot", robot r2's "tracker:r2", "explorer:r2", "robot:r2", ...
    """
    from services.sim.core import SimCore

    setup = SETUPS[spec.setup]
    sim = SimCore(grid, search, cfg["sim"], cfg["search"], keys, world=world)
    cores: dict[str, Any] = {"sim": sim}
    if setup.robot is not None:
        from services.explorer.core import ExplorerCore
        from services.tracker.core import TrackerCore

        for rid in sim.team.ids:
            rkeys, suffix = sim.team.keys[rid], "" if rid == keys.rid else f":{rid}"
            cores["tracker" + suffix] = TrackerCore(cfg["tracker"], rkeys, grid=grid)
            cores["explorer" + suffix] = ExplorerCore(search, rkeys, cfg["explorer"], cfg["search"])
            if setup.robot == "srrt":
                from services.planner.core import PlannerCore

                cores["robot" + suffix] = PlannerCore(grid, search, rkeys, cfg["planner"])
            else:
                from experiments.baselines import BASELINES

                cores["robot" + suffix] = BASELINES[setup.robot](grid, search, rkeys, cfg["planner"], cfg["search"])
    if setup.level is not None:
        from services.hmi.participant import ParticipantCore

        cores["person"] = ParticipantCore(grid, search, keys, cfg["hmi"], level=setup.level, seed=spec.seed,
                                          detection_radius=cfg["search"]["human_detection_radius"],
                                          robot_radius=cfg["search"]["robot_detection_radius"])
        for j, hid in enumerate(sim.team.humans[1:], 1):  # the other participants: their own keys, person, seed
            cores[f"person:{hid}"] = ParticipantCore(grid, search, sim.team.human_keys[hid], cfg["hmi"], level=setup.level,
                                                     seed=spec.seed + 7919 * j, person=f"partner-{hid}",
                                                     detection_radius=cfg["search"]["human_detection_radius"],
                                                     robot_radius=cfg["search"]["robot_detection_radius"])
    return cores


def object_cell(first_seen_time: np.ndarray, seed: int) -> int:
    """The object cell task mode would hide for this seed: uniform over the cells not seen at t = 0 (as `SimCore.reset`)."""
    hidden = np.flatnonzero(first_seen_time > 0.0)
    if hidden.size == 0:
        return -1
    return int(np.random.default_rng([seed, 0]).choice(hidden))


class SeriesRecorder:
    """Samples truth snapshots at a fixed rate; contributions and progress are filled in exactly at the end."""

    def __init__(self, period: float):
        self.period = period
        self.next_t = 0.0
        self.rows: dict[str, list] = {k: [] for k in ("t", "robot_explored", "person_explored", "robot", "person",
                                                      "partner_track", "instructions_active", "instructions")}
        self.pending_instructions: list[str] = []
        self.partner_track = (math.nan, math.nan, 0.0)  # the tracker's partner: x, y, confidence (NaN: none)

    def on_people(self, msg) -> None:
        """The tracker's latest PeopleTracks: where it believes the partner is (the report's identification share)."""
        track = next((t for t in msg.tracks if t.track_id == msg.partner_id), None) if msg.partner_id >= 0 else None
        self.partner_track = (track.x, track.y, msg.partner_confidence) if track is not None else (math.nan, math.nan, 0.0)

    def due(self, elapsed: float) -> bool:
        return elapsed >= self.next_t - 1e-9

    def sample(self, snapshot: TruthSnapshot, active_instructions: int) -> None:
        """One sample: each agent's own explored fraction and pose (NaN when absent), the instructions in force."""
        r = self.rows
        r["t"].append(snapshot.elapsed)
        r["robot_explored"].append(snapshot.fraction(SEEN_BY_ROBOT))
        r["person_explored"].append(snapshot.fraction(SEEN_BY_PERSON))
        r["robot"].append(tuple(snapshot.robot_pose) if snapshot.robot_pose is not None else (math.nan,) * 3)
        r["person"].append(tuple(snapshot.partner_pose) if snapshot.partner_pose is not None else (math.nan,) * 3)
        r["partner_track"].append(self.partner_track)
        r["instructions_active"].append(active_instructions)
        r["instructions"].append(";".join(self.pending_instructions))
        self.pending_instructions = []
        self.next_t += self.period

    def arrays(self) -> dict[str, np.ndarray]:
        r = self.rows
        robot = np.asarray(r["robot"], dtype=np.float64).reshape(-1, 3)
        person = np.asarray(r["person"], dtype=np.float64).reshape(-1, 3)
        tracked = np.asarray(r["partner_track"], dtype=np.float64).reshape(-1, 3)
        return {"partner_track_x": tracked[:, 0], "partner_track_y": tracked[:, 1], "partner_confidence": tracked[:, 2],
                "t": np.asarray(r["t"]), "robot_explored": np.asarray(r["robot_explored"]),
                "person_explored": np.asarray(r["person_explored"]), "robot_x": robot[:, 0], "robot_y": robot[:, 1],
                "robot_theta": robot[:, 2], "person_x": person[:, 0], "person_y": person[:, 1],
                "person_theta": person[:, 2], "instructions_active": np.asarray(r["instructions_active"]),
                "instructions": np.asarray(r["instructions"], dtype=object)}


def run_episode(spec: EpisodeSpec, base_config: str | None = None, base_overrides: list[str] | None = None,
                ) -> tuple[dict[str, Any], dict[str, np.ndarray], dict[str, Any]]:
    """Run one episode in process: (result row, time series, extras: instructions and core stats)."""
    row, series, extras, _ = simulate_episode(spec, base_config, base_overrides)
    return row, series, extras


def simulate_episode(spec: EpisodeSpec, base_config: str | None = None, base_overrides: list[str] | None = None,
                     timer: Callable[[], float] | None = None, *, cfg: dict | None = None, grid=None,
                     drop_robot: tuple[str, float] | None = None,
                     ) -> tuple[dict[str, Any], dict[str, np.ndarray], dict[str, Any], EpisodeMetrics]:
    """`run_episode`, plus the simulator's metrics it was summarised from (per-cell first-seen times and agents).

    With a ``timer``, extras["costs"] has the seconds each core and the runner's routing took (`LocalRunner`).
    ``cfg`` (the episode's effective config) and ``grid`` (its map) replace reading them from the
    config file and ``spec.world``: a cluster worker gets both with the task (`experiments.cluster`);
    such a grid has no clutter, so it is refused with ``[sim] clutter`` on.
    ``drop_robot`` (robot id, elapsed s): that robot of a team is killed then: its cores stop and
    the simulator removes it from the world (extras["dropped"] says when).
    """
    from common.contract.keys import Keys
    from common.contract.messages import Instruction
    from common.runtime import LocalRunner
    from common.world.map_source import search_grid_for
    from common.world.world import World, load_world

    cfg = episode_config(base_config, base_overrides or [], spec) if cfg is None else cfg
    exp = cfg["experiment"]
    keys = Keys()
    if grid is None:
        world = load_world(spec.world, cfg["sim"]["clutter"])
    elif cfg["sim"]["clutter"] == "none":
        world = World.bare(grid)
    else:
        raise ValueError(f"episode {spec.episode_id}: a map given as a grid has no clutter (sim.clutter = "
                         f"{cfg['sim']['clutter']!r}): give its world instead")
    grid = world.map
    search = search_grid_for(grid, cfg["search"])
    cores = build_cores(spec, cfg, grid, search, keys, world=world)
    sim = cores["sim"]
    ok, why = sim.reset(**spec.start(), seed=spec.seed, setup=SETUPS[spec.setup].sim_setup, mode="coverage",
                        timeout=spec.timeout)
    if not ok:
        raise ValueError(f"episode {spec.episode_id}: the simulator refused the reset: {why}")
    runner = LocalRunner(list(cores.values()), timer=timer)
    recorder = SeriesRecorder(1.0 / exp["record_hz"])
    instructions: list[dict[str, Any]] = []

    def tap(key: str, msg: Any, now: float) -> None:
        if key == keys.tracker_people:
            recorder.on_people(msg)
        if key == keys.hmi_instruction and isinstance(msg, Instruction):
            recorder.pending_instructions.append(f"{msg.kind}:{msg.op}")
            shape = msg.shape
            instructions.append({"t": sim.elapsed, "id": msg.id, "kind": msg.kind, "op": msg.op, "shape": shape.kind,
                                 "x": shape.x, "y": shape.y, "r": shape.r, "ttl_s": msg.ttl_s})

    runner.taps.append(tap)
    talk = InteractionLog(keys, lambda: sim.elapsed)
    runner.taps.append(talk.tap)
    score = BeliefScore(cores, cfg, search, keys)
    runner.taps.append(score.tap)
    person = cores.get("person")

    def active_instructions() -> int:
        return person.active_instruction_count() if person is not None else 0

    dt = 1.0 / cfg["sim"]["physics_hz"]
    started, cpu_started = time.perf_counter(), time.process_time()
    recorder.sample(sim.truth_snapshot(), active_instructions())
    dropped = None
    while sim.phase == "running":
        if drop_robot is not None and dropped is None and sim.elapsed >= drop_robot[1]:
            dropped = _drop_robot(runner, cores, sim, drop_robot[0])
        runner.step(runner.now + dt)
        if recorder.due(sim.elapsed) or sim.phase != "running":
            recorder.sample(sim.truth_snapshot(), active_instructions())
        if score.due(sim.elapsed):
            score.sample(sim.truth_snapshot())
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu_started
    series = recorder.arrays()
    truth = sim.metrics()
    row = summarise(spec, cfg, truth, series, search, instructions, wall, cpu=cpu, belief=score.row())
    row.update(talk.row())
    stats = {name: core.stats() for name, core in cores.items()}
    extras = {"instructions": instructions, "proposals": talk.events, "stats": stats, "dropped": dropped}
    if timer is not None:
        extras["costs"] = dict(runner.costs)
    return row, series, extras, truth


def _drop_robot(runner, cores: dict[str, Any], sim, rid: str) -> float:
    """Kill robot ``rid`` of the team now: its tracker, explorer and planner stop, the robot leaves the world."""
    suffix = "" if rid == sim.team.ids[0] else f":{rid}"
    for role in ("tracker", "explorer", "robot"):
        core = cores.get(role + suffix)
        if core is not None:
            runner.remove(core)
    if not sim.remove_robot(rid):
        raise ValueError(f"robot {rid!r} is not in the world (team: {', '.join(sim.team.ids)})")
    return sim.elapsed


def agent_contributions(truth: EpisodeMetrics) -> dict[str, float]:
    """The fraction of cells each agent saw first (ties count for each), by agent id (robots, then the partner)."""
    bits = truth.first_seen_agents
    if bits is None or not truth.agents:
        return {}
    n = max(bits.size, 1)
    return {agent: float(np.count_nonzero(bits & np.uint32(1 << i))) / n for i, agent in enumerate(truth.agents)}


def _contributions_text(truth: EpisodeMetrics, has_robot: bool, has_person: bool, people: int) -> str:
    """'r1=0.4123;r2=0.3987;h1=0.2010': each present agent's first-seen share (the robots, then the partner)."""
    shares = list(agent_contributions(truth).items())
    robots = [a for a, _ in shares if a in truth.agents[:len(truth.agents) - people]] if shares else []
    present = [(a, v) for a, v in shares if (a in robots and has_robot) or (a not in robots and has_person)]
    return ";".join(f"{agent}={share:.4f}" for agent, share in present)


def summarise(spec: EpisodeSpec, cfg: dict, truth: EpisodeMetrics, series: dict[str, np.ndarray], search, instructions: list,
              wall: float, live: bool = False, cpu: float = math.nan, belief: dict[str, float] | None = None,
              ) -> dict[str, Any]:
    """The result row from the per-cell first-seen times and the sampled series (adds the exact curves to series).

    ``belief``: the Brier scores of the robot's belief of the person's search (`experiments.belief_score`; NaN without).
    """

    exp = cfg["experiment"]
    setup = SETUPS[spec.setup]
    first, by = truth.first_seen_time, truth.first_seen_by
    t = series["t"]
    duration = float(t[-1]) if t.size else 0.0
    series["progress"] = metrics.progress_at(first, t)
    series["robot_contribution"] = metrics.progress_at(first, t, (by & SEEN_BY_ROBOT) != 0)
    series["person_contribution"] = metrics.progress_at(first, t, (by & SEEN_BY_PERSON) != 0)
    has_robot, has_person = setup.robot is not None, setup.level is not None
    window = exp["activity_window"]
    robot_active = metrics.activity(t, series["robot_contribution"], window) if has_robot else None
    person_active = metrics.activity(t, series["person_contribution"], window) if has_person else None
    series["robot_active"] = robot_active.astype(int) if has_robot else np.zeros(t.size, dtype=int)
    series["person_active"] = person_active.astype(int) if has_person else np.zeros(t.size, dtype=int)
    flu = metrics.fluency(robot_active, person_active)
    p0 = float(np.mean(first <= 0.0)) if first.size else 1.0
    p_end = float(np.mean(np.isfinite(first))) if first.size else 1.0
    cell = object_cell(first, spec.seed)
    found_time = float(first[cell]) if cell >= 0 and math.isfinite(first[cell]) else math.nan
    found_by = FINDERS[int(by[cell])] if cell >= 0 else ""
    robots = setup.robots if has_robot else 0
    agents = [("robot", cfg["planner"]["max_v"], cfg["search"]["robot_detection_radius"])] * robots + \
        [("person", mean_speed(cfg["hmi"]["participant_speed_model"], cfg["hmi"]["participant_speed"]),
          cfg["search"]["human_detection_radius"])] * (setup.people if has_person else 0)
    limit = metrics.physical_limit(search.area_m2, p0 * search.area_m2, [r for _, _, r in agents], [v for _, v, _ in agents])
    speed = {}
    for agent in ("robot", "person"):
        present = any(name == agent for name, _, _ in agents)
        xy = np.stack([series[f"{agent}_x"], series[f"{agent}_y"]], 1)
        speed[agent] = metrics.speeds(t, xy, exp["moving_speed"]) if present else (math.nan, math.nan)
    coverage_end = p_end >= cfg["sim"]["coverage_target"] - 1e-12
    return {
        "episode": spec.episode_id, "world": spec.world, "setup": spec.setup, "origin": spec.origin, "seed": spec.seed,
        "participant_style": resolve_style(cfg["hmi"]["participant_style"], spec.seed) if has_person else "",
        "theory_of_mind": bool(cfg["explorer"]["theory_of_mind"]) and has_robot,
        **{name: (belief or {}).get(name, math.nan) for name in BELIEF_FIELDS},
        "mode": "coverage", "end": "coverage" if coverage_end else "timeout", "duration": duration,
        "timeout": spec.timeout, "p0": p0, "p_end": p_end, "unexplored_end": 1.0 - p_end,
        "expected_time": metrics.expected_time_exact(first, duration), "physical_limit": limit,
        "time_to_50": metrics.time_to(t, series["progress"], 0.5),
        "time_to_90": metrics.time_to(t, series["progress"], 0.9),
        "object_cell": cell, "found_time": found_time, "found_by": found_by,
        "robot_contribution": float(np.mean((by & SEEN_BY_ROBOT) != 0)),
        "person_contribution": float(np.mean((by & SEEN_BY_PERSON) != 0)),
        "collisions": truth.collisions, "person_contacts": truth.person_contacts,
        "min_robot_person_distance": truth.min_robot_person_distance if has_robot and has_person else math.nan,
        **flu, "robot_speed": speed["robot"][0], "robot_speed_moving": speed["robot"][1],
        "person_speed": speed["person"][0], "person_speed_moving": speed["person"][1],
        "instructions_given": sum(1 for i in instructions if i["op"] == "add"),
        "robots": robots, "agent_contributions": _contributions_text(truth, has_robot, has_person, cfg["sim"]["people"]),
        "wall_s": wall, "real_time_factor": duration / wall if wall > 0 else math.nan,
        # Per CPU second of this process: what the machine can do when the episode has a core to itself.
        "cpu_s": cpu, "real_time_factor_cpu": duration / cpu if cpu > 0 else math.nan, "live": live,
    }
