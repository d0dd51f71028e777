"""The planner core: owns the social reward sources, replans S-RRT*, follows the plan safely.

Pure (no bus, no wall clock, no threads; DESIGN.md §3). Inputs: pose, scan, odometry, people
tracks, the explorer's reward field, the HMI's instructions (the latest set and single events),
the e-stop and the episode state. At the control rate (its tick) it

0. on arrival, refuses a go-to or pass-through the robot cannot reach ('unreachable: <why>',
   `services.planner.reach`: outside the map, no room for the robot, not connected to its free space);
1. drops expired instructions and completes those whose kind's completion rule says so (a go-to
   the robot has stayed inside for ``go_to_dwell``, a pass-through its driven trajectory has
   entered; `common.contract.instructions`), each answered on its status key. Instructions of the
   kinds that declare a planner source become that source (`social.instruction_source`); the
   bookkeeping is `common.contract.instruction_book.InstructionBook`, shared with the explorer;
2. replans when ``1 / replan_hz`` has passed, the source set changed, or the robot is about to
   reach its target (so it picks the next one without stopping): roots = the robot and the place
   of every instruction whose kind is a tree root, e.g. go-to (DESIGN.md §2.3 reading), C_gen to
   grow, C_sel with hysteresis to select;
3. publishes cmd_vel: zero while the e-stop is latched (only ``EStop(latched=False)`` clears it),
   while the pose or scan is older than ``stale_limit``, when there is no valid plan, or when the
   episode is not running; no forward motion while the laser shows an obstacle within
   ``safety_distance`` of the front (turning on the spot towards the path stays allowed, so a
   robot that stopped facing a wall can face its next path); otherwise pure pursuit
   (`services.planner.follower`). With ``laser_obstacles`` the plans also keep clear of what the
   laser sees and the map does not (`services.planner.obstacles`), and an obstacle appearing on
   the current path replans at once.

In a team, the other robots' latest paths are repulsive selection sources (``team_paths``,
`services.planner.team`), so the robots spread out without a central planner.

A scan with an obstacle ahead and an e-stop answer at once (``on_message``), not at the next tick.
The wall-time budget needs a timer the node injects (``timer=time.perf_counter``); with one, a
plan also grows in slices of ``plan_slice`` (`busy` / `work`: the node loop handles messages
between slices) while the robot follows the previous path. Without one (lockstep runs) each plan
is made at once in the tick, only the node budget counts and ``plan_time_s`` is 0. A robot that
makes no progress recovers (`services.planner.recovery`)::

    core = PlannerCore(grid, search, keys, cfg["planner"])
    runner = LocalRunner([sim, explorer, core]); runner.run(until=60.0, dt=0.025)
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import Counter
from typing import Any, Callable

import numpy as np

from common.contract import instructions
from common.contract.episodes import EpisodeWatch
from common.contract.instruction_book import Held, InstructionBook
from common.contract.instructions import Motion
from common.contract.keys import Keys, key_matches
from common.world.maps import OccupancyGrid
from common.contract.messages import (EpisodeState, EStop, ExplorationMap, Instruction, InstructionSet, LaserScan, Odometry,
                                      Path, PeopleTracks, PlannerStats, PlannerTree, Pose2D, ProposalAnswer, RewardField,
                                      Shape, Twist)
from common.runtime.core import Core, Output, Subscription
from services.planner import social
from services.planner.agreement import AgreementDesk
from services.planner.follower import Follower, free_distance_along, path_remaining, scan_xy
from services.planner.obstacles import LaserObstacles
from services.planner.reach import Reach
from services.planner.recovery import Recovery, room_around
from services.planner.sources import SourceBook
from services.planner.srrt import PlanJob, PlanResult, SRRTStar, plan_and_select
from services.planner.team import TeamPaths

log = logging.getLogger("srs.planner")

CONSUMER = "planner"
OBSTACLE_AHEAD = "stopped: obstacle ahead"  # the status (and stop reason) while the laser blocks the front
# Replanning early (the robot is about to reach its target) at most this often [s]: bounds the
# planning load when every new end is close.
EARLY_REPLAN_MIN_INTERVAL = 0.25
# The driven trajectory between two ticks is sampled this finely for completion rules [m] (a small place is not skipped).
TRAJECTORY_STEP = 0.05
# A laser obstacle this much beyond the footprint from the current path blocks it (new plans keep r_safe).
BLOCKED_PATH_MARGIN = 0.05


class PlannerCore(Core):
    name = "planner"

    def __init__(self, grid: OccupancyGrid, search, keys: Keys, params: dict[str, Any],
                 timer: Callable[[], float] | None = None):
        self.grid = grid
        self.search = search
        self.keys = keys
        self.p = dict(params)
        self.timer = timer
        self.tick_hz = float(params["control_hz"])
        self.planner = SRRTStar(grid, self.p)
        self.reach = Reach(grid, self.planner.r_safe, float(self.p["steer_step"]))
        self.follower = Follower(self.p)
        self.obstacles = LaserObstacles(grid, self.p) if self.p["laser_obstacles"] else None
        self.recovery = Recovery(self.p)
        self.book = SourceBook()
        self.book.put(social.obstacle_source(grid, self.p))
        self.counters: Counter = Counter()
        # Accepted instructions; each one's payload is the id of the source it became.
        self._reach: dict[str, tuple[np.ndarray | None, bool]] = {}  # reach kinds: (tree root, connection checked)
        self.instruction_book = InstructionBook(CONSUMER, keys, accept=self._accept,
                                                release=lambda held: self.book.remove(held.payload), counters=self.counters)
        # Each planner kind's source is built once now: a kind naming a parameter or a model value that
        # does not exist stops the planner at its start, not at the person's first instruction of it.
        for spec in instructions.for_consumer(CONSUMER):
            social.instruction_source(Instruction("check", "", spec.name, "add", Shape("circle", x=0.0, y=0.0, r=1.0)), self.p)
        self.subscriptions = [
            Subscription(keys.robot_pose, Pose2D, latest_only=True, fetch_latest=True),
            Subscription(keys.robot_scan, LaserScan, latest_only=True),
            Subscription(keys.robot_odom, Odometry, latest_only=True),
            Subscription(keys.tracker_people, PeopleTracks, latest_only=True),
            Subscription(keys.explorer_reward, RewardField, latest_only=True, fetch_latest=True),
            Subscription(keys.hmi_instructions, InstructionSet, latest_only=True, fetch_latest=True),
            Subscription(keys.hmi_instruction, Instruction, latest_only=False),
            Subscription(keys.planner_estop, EStop, latest_only=True, fetch_latest=True),
            Subscription(keys.episode_state, EpisodeState, latest_only=True, fetch_latest=True),
        ]
        self.team = TeamPaths(keys, self.p) if self.p["team_paths"] else None
        if self.team is not None:
            self.subscriptions.append(Subscription(self.team.pattern, Path, latest_only=True, fetch_latest=True))
        # Proposals (level 3, off by default): the desk needs the explorer's belief and hears the person's answers.
        self.agreement = AgreementDesk(grid, search, keys, self.p, self.book, self.p["proposal_person_speed"]) \
            if self.p["proposals"] else None
        if self.agreement is not None:
            self.subscriptions += [Subscription(keys.explorer_map, ExplorationMap, latest_only=True, fetch_latest=True),
                                   Subscription(keys.proposal_answer, ProposalAnswer, latest_only=False)]
        self.pose: Pose2D | None = None
        self.scan: LaserScan | None = None
        self.gap = math.inf  # free corridor straight ahead [m]: the e-stop's
        self.returns = None  # the latest scan's returns in the robot frame: the follower's arcs
        self.people: list[tuple[float, float]] = []
        self.estop: EStop | None = None
        self.episode: EpisodeState | None = None
        self.episode_watch = EpisodeWatch()
        self.path: np.ndarray | None = None
        self.target: np.ndarray | None = None
        self.goal_kind = ""
        self.last_plan = -math.inf
        self.planned_version = -1
        self.plans = 0
        self.path_version = 0  # plans finished: a new path restarts the recovery's progress comparison
        self.job: PlanJob | None = None  # the plan growing in slices (node runs)
        self.last_cmd_time = -math.inf
        self._last_xy: np.ndarray | None = None
        self.last_status = "starting"
        self.last_stats: PlannerStats | None = None

    def warm_up(self) -> None:
        """Load the compiled kernels and build the static obstacle layer and the route guide before the first real plan."""
        if self.planner.sample_pool.size:
            start, other = self.planner.sample(np.random.default_rng(0), 2)
            plan_and_select(self.planner, self.book, [start, other], start, 0.0, nodes=20, seed=0)

    # ----- inputs -----------------------------------------------------------------------------------
    def on_message(self, key: str, msg: Any, now: float) -> Output:
        if self.team is not None and key_matches(self.team.pattern, key):
            if self.team.on_path(key, msg, self.book):
                self.counters["team_robots_changed"] += 1
            return []
        handler = self._handlers().get(key)
        if handler is None:
            return []
        return handler(msg, now)

    def _handlers(self) -> dict[str, Callable[[Any, float], Output]]:
        k = self.keys
        agreement = {} if self.agreement is None else {k.explorer_map: self._on_map, k.proposal_answer: self._on_answer}
        return {**agreement, k.robot_pose: self._on_pose, k.robot_scan: self._on_scan, k.robot_odom: self._on_odom,
                k.tracker_people: self._on_people, k.explorer_reward: self._on_reward,
                k.hmi_instructions: self._on_instruction_set, k.hmi_instruction: self._on_instruction,
                k.planner_estop: self._on_estop, k.episode_state: self._on_episode}

    def _bad(self, what: str, why: str) -> Output:
        self.counters[f"bad_{what}"] += 1
        log.warning("planner: rejected %s: %s", what, why)
        return []

    def _on_pose(self, msg: Pose2D, now: float) -> Output:
        if not all(math.isfinite(v) for v in (msg.x, msg.y, msg.theta, msg.stamp)):
            return self._bad("pose", "non-finite pose")
        self.pose = msg
        self.counters["poses"] += 1
        return []

    def _on_scan(self, msg: LaserScan, now: float) -> Output:
        why = msg.consistency_error()
        if why:
            return self._bad("scan", why)
        self.scan = msg
        self.returns = scan_xy(msg)
        self.gap = free_distance_along(self.returns, self.p["robot_radius"], 0.0)
        self.counters["scans"] += 1
        if self.obstacles is not None and self.pose is not None:
            self.obstacles.add_scan(msg, self.pose, now)
        if self.gap <= self.p["safety_distance"] and self.follower.v > 0.0:
            # Do not wait for the next tick: stop now.
            return self._publish_stop(now, OBSTACLE_AHEAD)
        return []

    def _on_odom(self, msg: Odometry, now: float) -> Output:
        self.counters["odom"] += 1
        return []

    def _on_people(self, msg: PeopleTracks, now: float) -> Output:
        good = [t for t in msg.tracks if math.isfinite(t.x) and math.isfinite(t.y)]
        if len(good) != len(msg.tracks):
            self._bad("tracks", "non-finite track position")
        # A copy: in one process the same message object reaches the other cores too.
        tracks = PeopleTracks(stamp=msg.stamp, tracks=good, frame_id=msg.frame_id, partner_id=msg.partner_id,
                              partner_seen=msg.partner_seen, partner_confidence=msg.partner_confidence)
        self.people = [(t.x, t.y) for t in good]
        if self.agreement is not None:
            self.agreement.on_people(tracks)
        self.book.update_tracks(tracks, lambda tid: social.person_source(tid, self.p))
        return []

    def _on_reward(self, msg: RewardField, now: float) -> Output:
        if msg.grid_hash != self.search.hash:
            return self._bad("reward", f"grid hash {msg.grid_hash[:12]} is not this map's search grid {self.search.hash[:12]}")
        if msg.reward.shape != (self.search.n_cells,) or not np.all(np.isfinite(msg.reward)):
            return self._bad("reward", f"{msg.reward.shape} values, expected {self.search.n_cells} finite ones")
        image = self.search.to_image(msg.reward, fill=0.0)
        source = self.book.get(social.REWARD_SID)
        if source is None:
            self.book.put(social.reward_source(image, self.search.origin, self.search.cell, self.p, self.grid.bounds))
        else:
            # R changes with every observation; it is evaluated at each plan, no need to force one.
            source.model.set_field(image, self.search.origin, self.search.cell)
        self.counters["rewards"] += 1
        return []

    def _on_map(self, msg: ExplorationMap, now: float) -> Output:
        self.agreement.on_map(msg)
        return []

    def _on_answer(self, msg: ProposalAnswer, now: float) -> Output:
        return self._with_sources(self.agreement.on_answer(msg, now), now)

    def _with_sources(self, out: Output, now: float) -> Output:
        """An agreement made or ended changes the sources: the set goes out now, not at the next plan."""
        if any(key == self.keys.planner_proposal and msg.state != "open" for key, msg in out):
            out = list(out) + [(self.keys.planner_sources, self.book.to_message(now))]
        return out

    def _on_estop(self, msg: EStop, now: float) -> Output:
        self.estop = msg
        if msg.latched:
            log.warning("planner: e-stop latched by %s (%s)", msg.source or "?", msg.reason or "no reason")
            return self._publish_stop(now, "stopped: e-stop")
        log.info("planner: e-stop released by %s", msg.source or "?")
        return []

    def _on_episode(self, msg: EpisodeState, now: float) -> Output:
        verdict = self.episode_watch.update(msg)
        if verdict == "ignored":  # an idle simulator, a late message, another run's: not ours
            self.counters["episode_states_ignored"] += 1
            return []
        out: Output = []
        if verdict == "new" and self.agreement is not None:
            out = self._with_sources(self.agreement.end_episode(now), now)
            self.agreement.reset(msg.episode_id)
        if verdict == "new" and self.episode is not None:
            self.path = self.target = None
            self.job = None
            self.follower.reset()
            self.recovery.reset()
            self.last_plan = -math.inf
            if self.obstacles is not None:
                self.obstacles.reset()
        self.episode = msg
        return out

    # ----- instructions ---------------------------------------------------------------------------
    def _accept(self, instr: Instruction, now: float) -> tuple[str | None, str]:
        """The source an instruction becomes (its id), or why its place cannot be one.

        A place the robot must reach (a kind with a completion rule, or a tree root) is checked once,
        now (`Reach`): outside the map, no room for the robot, not connected to its free space
        ('unreachable: ...'); before the first pose, the connection waits for it (`_check_reach`).
        """
        spec = instructions.kind(instr.kind)
        if spec.completion is not None or spec.source.tree_root:
            root, why = self.reach.check(instr.shape, self._robot_xy())
            if why:
                self.counters["instructions_unreachable"] += 1
                log.info("planner: refused %s %s: %s", instr.kind, instr.id, why)
                return None, why, "unreachable"
            self._reach[instr.id] = (root, self.pose is not None)
        elif not bool(self.grid.in_bounds(np.array(instr.shape.centroid()))):
            return None, "the place is outside the map"
        source = social.instruction_source(instr, self.p)
        self.book.put(source)
        return source.sid, ""

    def _robot_xy(self) -> tuple[float, float] | None:
        return None if self.pose is None else (self.pose.x, self.pose.y)

    def _check_reach(self, now: float) -> Output:
        """Places accepted before the first pose: their connection to the robot is checked once, at the first tick with one."""
        out: Output = []
        for iid in [i for i in self._reach if i not in self.instruction_book.held]:
            del self._reach[iid]  # ended: completed, cancelled, expired
        if self.pose is None:
            return out
        for iid, (root, connected) in list(self._reach.items()):
            if connected:
                continue
            held = self.instruction_book.held[iid]
            root, why = self.reach.check(held.instruction.shape, self._robot_xy())
            if why:
                self.counters["instructions_unreachable"] += 1
                log.info("planner: refused %s %s: %s", held.instruction.kind, iid, why)
                out += self.instruction_book.end(iid, "unreachable", why, now)
            else:
                self._reach[iid] = (root, True)
        return out

    def _on_instruction(self, msg: Instruction, now: float) -> Output:
        return self.instruction_book.on_instruction(msg, now)

    def _on_instruction_set(self, msg: InstructionSet, now: float) -> Output:
        return self.instruction_book.on_set(msg, now)

    def _driven_since_last_tick(self, here: np.ndarray) -> np.ndarray:
        """Points along the straight drive from the previous tick's pose."""
        last = self._last_xy if self._last_xy is not None else here
        steps = max(1, int(np.ceil(np.linalg.norm(here - last) / TRAJECTORY_STEP)))
        return last + (here - last) * np.linspace(0.0, 1.0, steps + 1)[:, None]

    def _instruction_upkeep(self, now: float) -> Output:
        """Expiry, then each instruction's completion rule on the robot's motion since the last tick."""
        pose = self.pose
        here = None if pose is None else np.array([pose.x, pose.y])
        driven: list[np.ndarray] = []  # computed once a tick, when a rule needs it

        def completed(held: Held) -> str:
            if here is None:
                return ""
            instr = held.instruction
            rule = instructions.kind(instr.kind).completion
            reason = ""
            if rule is not None:
                if not driven:
                    driven.append(self._driven_since_last_tick(here))
                reason = rule(instr, Motion(now, pose.x, pose.y, pose.theta, driven[0], held.inside_since, self.p))
            if not bool(instr.shape.contains(here)):
                held.inside_since = math.nan
            elif math.isnan(held.inside_since):
                held.inside_since = now
            return reason

        out = self.instruction_book.upkeep(now, completed)
        if here is not None:
            self._last_xy = here
        return out

    # ----- planning and control -------------------------------------------------------------------
    def _episode_running(self) -> bool:
        return self.episode is None or self.episode.phase == "running"

    def _roots(self) -> list:
        roots = [(self.pose.x, self.pose.y)]
        for iid, held in self.instruction_book.held.items():
            root = self._reach.get(iid, (None, False))[0]
            if instructions.kind(held.instruction.kind).source.tree_root and root is not None:
                roots.append(tuple(root))
        return roots

    def _replan(self, now: float) -> Output:
        self.book.prune(now)
        seed = self.p["seed"] + self.plans
        self.plans += 1
        robot = (self.pose.x, self.pose.y)
        if self.obstacles is not None:
            self.planner.set_obstacles(self.obstacles.points(now))
        exclude = (lambda pts: self.recovery.near_blocked(pts, now)) if len(self.recovery.blocked(now)) else None
        job = PlanJob(self.planner, self.book, self._roots(), robot, now, nodes=self.p["nodes"], seed=seed,
                      previous_target=self.target, timer=self.timer,
                      time_budget=self.p["time_budget"] if self.timer is not None else None, exclude=exclude)
        self.last_plan = now
        self.planned_version = self.book.version
        if self.timer is None or self.p["plan_slice"] <= 0.0:
            return self._plan_done(job.result(), now)
        self.job = job  # set up and grown in slices by `work`, between message handling
        return []

    def busy(self) -> bool:
        return self.job is not None

    def work(self, now: float) -> Output:
        """Grow the plan in progress for ``plan_slice`` of wall time; publish it once it is done."""
        job = self.job
        try:
            if not job.step(self.timer() + self.p["plan_slice"]):
                return []
            result = job.result()
        except Exception:
            self.job = None  # a failing plan is dropped (the node logs it), not retried at every slice
            raise
        self.job = None
        return self._plan_done(result, now)

    def _plan_done(self, result: PlanResult, now: float) -> Output:
        self.path_version += 1
        sel = result.selection
        if sel is None:
            self.path = self.target = None
            self.goal_kind = ""
            path_msg = Path(stamp=now, points=np.zeros((0, 2)), valid=False)
            best = math.inf
        else:
            self.path = sel.path
            self.target = sel.path[-1]
            self.goal_kind = self._goal_kind(self.target, now)
            path_msg = Path(stamp=now, points=sel.path, cost=sel.cost, length_m=sel.length_m, goal_kind=self.goal_kind)
            best = sel.cost
        nodes, parents = result.tree.decimated(self.p["tree_view_nodes"])
        self.counters["plans"] += 1
        stats = PlannerStats(stamp=now, nodes=int(result.tree.n), plan_time_s=float(result.time_s), best_cost=float(best),
                             status=self._plan_status(now, sel is not None), estop=self._estopped())
        self.last_stats = stats
        return [(self.keys.planner_path, path_msg), (self.keys.planner_tree, PlannerTree(stamp=now, nodes=nodes, parents=parents)),
                (self.keys.planner_sources, self.book.to_message(now)), (self.keys.planner_stats, stats)]

    def _plan_status(self, now: float, have_plan: bool) -> str:
        """'ok', 'no_plan', or why the robot stands still although there is a plan ('stopped: ...')."""
        if not have_plan:
            return "no_plan"
        why = self.stop_reason(now)
        return why or "ok"

    def _goal_kind(self, point: np.ndarray, now: float) -> str:
        """What the end node is for: the final source that rewards it most ('go_to', 'search'; '' if none)."""
        best, kind = 0.0, ""
        for source in self.book.select("sel", "final"):
            value = float(source.value(np.asarray(point, dtype=float).reshape(1, 2), now)[0])
            if value < best:
                best, kind = value, ("search" if source.sid == social.REWARD_SID else source.sid.split("-", 1)[0])
        return kind

    def _estopped(self) -> bool:
        return self.estop is not None and self.estop.latched

    def _fresh(self, msg: Pose2D | LaserScan | None, now: float) -> bool:
        """Stamped within stale_limit of now, either way: a stamp from the future is no fresher than an old one."""
        return msg is not None and abs(now - msg.stamp) <= self.p["stale_limit"]

    def stop_reason(self, now: float) -> str:
        """Why the robot must stand still now ('' if it may move)."""
        if self._estopped():
            return "stopped: e-stop"
        if not self._fresh(self.pose, now):
            return "stopped: stale pose"
        if not self._fresh(self.scan, now):
            return "stopped: stale scan"
        if not self._episode_running():
            return f"stopped: episode {self.episode.phase}"
        if self.path is None:
            return "stopped: no plan"
        if self.gap <= self.p["safety_distance"]:
            return OBSTACLE_AHEAD
        return ""

    def _publish_stop(self, now: float, why: str) -> Output:
        self.follower.stop()
        self.last_status = why
        self.counters["stops"] += 1
        self.last_cmd_time = now
        return [(self.keys.robot_cmd_vel, Twist(stamp=now, v=0.0, w=0.0))]

    def on_stop(self, now: float) -> Output:
        """A stopping planner leaves the robot standing, not coasting until a watchdog notices."""
        return self._publish_stop(now, "stopped: planner shut down")

    def _recovering(self, now: float, dt: float) -> Output:
        """The recovery manoeuvre's command (`services.planner.recovery`)."""
        v, w = self.recovery.command(dt, room_around(self.scan, self.p["robot_radius"])[0])
        self.last_status = f"recovering: {self.recovery.mode}"
        self.last_cmd_time = now
        return [(self.keys.robot_cmd_vel, Twist(stamp=now, v=v, w=w))]

    def _start_recovery(self, now: float, dt: float) -> Output:
        """No progress for stuck_time: mark the target, announce it (stats status, an event in the log), back off or turn."""
        back, side = room_around(self.scan, self.p["robot_radius"])
        target = self.target
        mode = self.recovery.start(now, target, back, side)
        self.job = None  # a plan still growing from before: the recovery replans afterwards
        self.counters["recoveries"] += 1
        self.follower.stop()
        status = (f"recovering: no progress for {self.p['stuck_time']:g} s, {mode}; target ({target[0]:.1f}, {target[1]:.1f}) "
                  f"avoided for {self.p['unreachable_time']:g} s")
        log.warning("planner: %s", status)
        stats = dataclasses.replace(self.last_stats, stamp=now, status=status, estop=self._estopped())
        return [(self.keys.planner_stats, stats)] + self._recovering(now, dt)

    def on_clock_jump(self, now: float) -> Output:
        """A new clock: replan at once (a plan growing on the old clock is dropped), time dwelling inside places
        and the robot's progress again from now."""
        self.last_plan = self.last_cmd_time = -math.inf
        self.job = None
        self.recovery.reset()
        for held in self.instruction_book.held.values():
            held.inside_since = math.nan
        return []

    def tick(self, now: float) -> Output:
        out = self._check_reach(now) + self._instruction_upkeep(now)
        if self.agreement is not None and self._episode_running():
            elapsed = self.episode.elapsed + max(now - self.episode.stamp, 0.0) if self.episode is not None else now
            out += self._with_sources(self.agreement.tick(now, self._robot_xy(), elapsed), now)
        if self.recovery.mode and not self.recovery.active(now):
            # The manoeuvre is over: replan at once from where the robot is now, without the target it got stuck on.
            self.recovery.finish()
            self.follower.stop()
            self.last_plan, self.target = -math.inf, None
        recovering = self.recovery.active(now)
        fresh_pose = self._fresh(self.pose, now)
        since = now - self.last_plan
        due = since >= 1.0 / self.p["replan_hz"] - 1e-9 or (
            self.book.version != self.planned_version and since >= self.p["min_replan_interval"] - 1e-9)
        if self.target is not None and fresh_pose and now - self.last_plan >= EARLY_REPLAN_MIN_INTERVAL:
            # Nearly there: the end is about to become unselectable, pick the next one before braking.
            near_end = math.hypot(self.target[0] - self.pose.x, self.target[1] - self.pose.y)
            due |= near_end <= self.p["selection_min_distance"] + self.p["lookahead"]
        if self.obstacles is not None and since >= self.p["min_replan_interval"] - 1e-9:
            # Something the map does not show stands on the path: do not wait for the next plan.
            due |= self.obstacles.blocks(self.path, self.p["robot_radius"] + BLOCKED_PATH_MARGIN, now)
        if fresh_pose and self._episode_running() and due and not recovering and self.job is None:
            out += self._replan(now)
        why = self.stop_reason(now)
        dt = min(max(now - self.last_cmd_time, 0.0), 1.0 / self.tick_hz) if math.isfinite(self.last_cmd_time) else 1.0 / self.tick_hz
        if why and why != OBSTACLE_AHEAD:
            self.recovery.idle()
            if recovering:
                self.recovery.finish()
            return out + self._publish_stop(now, why)
        if recovering:
            return out + self._recovering(now, dt)
        (v, w), status = self.follower.command((self.pose.x, self.pose.y, self.pose.theta), self.path, self.returns,
                                               self.people, dt)
        if status == "arrived":
            self.recovery.idle()
        elif self.recovery.watch(now, self.path_version, path_remaining(self.path, (self.pose.x, self.pose.y))):
            return out + self._start_recovery(now, dt)
        if why == OBSTACLE_AHEAD:
            # No forward motion, but turning on the spot stays allowed: a round base sweeps nothing
            # when it turns, and a robot that stopped facing a wall must be able to face its new path.
            if status != "turning":
                return out + self._publish_stop(now, why)
            self.follower.v, v, status = 0.0, 0.0, why
        self.last_status = status
        self.last_cmd_time = now
        return out + [(self.keys.robot_cmd_vel, Twist(stamp=now, v=v, w=w))]

    def stats(self) -> dict[str, Any]:
        agreement = {} if self.agreement is None else {f"proposals_{k}": v for k, v in self.agreement.counters.items()}
        return {"status": self.last_status, "plans": self.plans, "sources": len(self.book), "owned": len(self.instruction_book),
                **dict(self.counters), **agreement}
