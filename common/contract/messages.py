"""Every message that crosses the bus (DESIGN.md §3-4), one dataclass each.

SI units, map frame (REP-103/105: x forward, y left, theta counter-clockwise) unless a
``frame_id`` says otherwise. Each message carries ``stamp`` (seconds on the run's clock, see
`common.contract.clock`) and a schema version (`SCHEMA_VERSION`, set by ``@message``). Encode and decode
with `common.contract.codec`::

    from common.contract import codec
    from common.contract.messages import Twist
    data = codec.encode(Twist(stamp=1.0, v=0.3, w=0.0))
    cmd = codec.decode(data, Twist)

Per-cell arrays (exploration, reward, truth) are indexed by the shared `SearchGrid`'s compact
cell ids and carry the grid's hash, so every service counts the same cells.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from common.contract import instructions
from common.contract.codec import array, entries, items, message, nonfinite, one_of, text
from common.contract.geometry import MAX_POLYGON_POINTS, place_error, polygon_area, polygon_contains
from common.contract.keys import MAX_ID

# --- size limits ---------------------------------------------------------------------------------
# Every variable-size field declares one of these next to it; the codec refuses a payload that
# exceeds them before a service sees it (`codec.limits(cls)` lists them, for a fuzzer).

# MAX_ID (64, from common.contract.keys): ids that become key chunks (instruction, human ids) and short names
MAX_NAME = 128  # names: frame ids, worlds, source models, episode ids
MAX_TEXT = 512  # free text: reasons, statuses, messages
MAX_HASH = 64  # a search grid's hash (sha-256, hex)
MAX_BEAMS = 10_000  # [sim] laser_beams at most; real lasers have fewer
MAX_CELLS = 4_000_000  # search-grid cells: 1 km² at 0.5 m
MAX_MAP_SIDE = 10_000  # pixels: 1 km at 0.1 m
MAX_PEOPLE = 256  # tracks or people in a scene: [sim] walkers at most 200, the partner, spares
MAX_SOURCES = 1024  # social reward sources: people, instructions, the reward
MAX_ACTIVE_INSTRUCTIONS = 100  # [hmi] max_active at most
MAX_TREE_NODES = 200_001  # [planner] nodes at most, and the root: a path has no more points than its tree
MAX_ORIGINS = 64  # named start poses of a map
MAX_PARAMS = 32  # numbers of a source's model, or of a map's origin
# Instructions a consumer takes from one author: a sustained rate and a burst (more are refused).
INSTRUCTIONS_PER_S_PER_AUTHOR = 5.0
INSTRUCTION_BURST = 20

# --- enums -----------------------------------------------------------------------------------
# Instruction kinds are a registry (common.contract.instructions), checked at decode like an enum.

InstructionOp = Literal["add", "cancel"]
# "unreachable": refused because the robot cannot get there (the planner, with the reason).
InstructionState = Literal["accepted", "refused", "unreachable", "completed", "expired", "cancelled"]
TrackState = Literal["tentative", "confirmed", "coasting"]
Setup = Literal["robot_only", "person_only", "collab_l1", "collab_l2", "collab_l3"]
SETUPS: tuple[str, ...] = ("robot_only", "person_only", "collab_l1", "collab_l2", "collab_l3")
EpisodeMode = Literal["task", "coverage"]
EpisodePhase = Literal["idle", "running", "paused", "finished"]
Agent = Literal["", "robot", "human"]
ControlOp = Literal["reset", "pause", "resume", "step", "speed", "status"]
ShapeKind = Literal["circle", "polygon"]
# A proposal's life (services.planner.agreement): open until answered or expired; accepted / redrawn: in force.
ProposalState = Literal["open", "accepted", "redrawn", "rejected", "expired", "ended"]
ProposalAnswerKind = Literal["accept", "reject", "redraw"]
# What the planner said about one answer: taken, or refused with the reason (unknown id, no longer open, bad area).
AnswerState = Literal["taken", "refused"]


# --- time ------------------------------------------------------------------------------------

@message(1)
class Clock:
    """Simulated time, published by the simulator (like ROS /clock with use_sim_time)."""

    stamp: float
    speed: float = 1.0  # sim seconds per wall second; 0 while paused or in lockstep: do not extrapolate
    paused: bool = False


# --- robot sensing and actuation ---------------------------------------------------------------

@message(1)
class LaserScan:
    """A planar laser scan in the sensor_msgs/LaserScan sense (REP-117 for no-returns).

    Beam i points at ``angle_min + i * angle_increment`` in the laser frame. ranges: +inf = no
    return within range, -inf = too close, NaN = invalid; values outside [range_min, range_max]
    (0 included, as real drivers emit) are no-returns too.
    """

    stamp: float
    angle_min: float
    angle_max: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: np.ndarray = array("float32", (None,), max_shape=(MAX_BEAMS,), nonfinite=True)
    frame_id: str = text(MAX_NAME, "laser")
    time_increment: float = 0.0
    scan_time: float = 0.0
    # Mounting pose of the laser in the robot base frame (x, y, theta); zero for the simulator.
    mount_x: float = 0.0
    mount_y: float = 0.0
    mount_theta: float = 0.0

    def valid_returns(self) -> np.ndarray:
        """bool [beams]: the beams with a real return (REP-117): finite, inside [range_min, range_max], not 0."""
        r = np.asarray(self.ranges, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            return np.isfinite(r) & (r >= self.range_min) & (r <= self.range_max) & (r > 0)

    def beam_count_expected(self) -> int:
        """Beams implied by the angles: round((max - min) / increment) + 1."""
        return int(round((self.angle_max - self.angle_min) / self.angle_increment)) + 1

    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))

    def consistency_error(self) -> str:
        """Why the scan's ranges disagree with its angles ('' if they agree)."""
        if not self.angle_increment > 0 and not self.angle_increment < 0:
            return "angle_increment is zero"
        if not (0 <= self.range_min < self.range_max):
            return f"range_min {self.range_min} / range_max {self.range_max} are not 0 <= min < max"
        span = (self.angle_max - self.angle_min) / self.angle_increment
        if not abs(span) <= MAX_BEAMS:  # also inf and NaN (angles of ±1e308)
            return f"the angles imply {span:.6g} beams, at most {MAX_BEAMS} are allowed"
        expected = self.beam_count_expected()
        if abs(len(self.ranges) - expected) > 1:
            return f"{len(self.ranges)} beams, the angles imply {expected}"
        return ""


@message(1)
class Pose2D:
    """The robot's pose in the map frame, as a localiser publishes it."""

    stamp: float
    x: float
    y: float
    theta: float
    frame_id: str = text(MAX_NAME, "map")
    covariance: np.ndarray = array("float64", (3, 3), default=lambda: np.zeros((3, 3)))


@message(1)
class Odometry:
    """Wheel odometry: pose in the odom frame and body velocities."""

    stamp: float
    x: float
    y: float
    theta: float
    v: float
    w: float
    frame_id: str = text(MAX_NAME, "odom")


@message(1)
class Twist:
    """Robot velocity command (cmd_vel): forward speed v [m/s], turn rate w [rad/s]."""

    stamp: float
    v: float
    w: float


@message(1)
class HumanCommand:
    """The person's command in the map frame [m/s]; the avatar's heading follows its velocity."""

    stamp: float
    vx: float
    vy: float


@message(1)
class EStop:
    """Emergency stop: latched until an explicit release (latched=False)."""

    stamp: float
    latched: bool
    source: str = text(MAX_NAME, "")
    reason: str = text(MAX_TEXT, "")


# --- people ---------------------------------------------------------------------------------

@message(1)
class PersonTrack:
    """One tracked person in the map frame (or the laser/odom frame offline)."""

    track_id: int
    x: float
    y: float
    vx: float
    vy: float
    covariance: np.ndarray = array("float64", (4, 4), default=lambda: np.eye(4))  # x, y, vx, vy
    confidence: float = 0.0
    state: TrackState = "tentative"
    last_detection: float = nonfinite(-math.inf)  # stamp of the last detection that updated it
    partner: bool = False


@message(1)
class PeopleTracks:
    stamp: float
    tracks: list[PersonTrack] = items(MAX_PEOPLE)
    frame_id: str = text(MAX_NAME, "map")
    partner_id: int = -1  # -1: no partner track
    partner_seen: bool = False  # the partner's track was updated by a detection in this scan
    # How sure the tracker is that partner_id is the partner, in [0, 1] (0: no partner; 1: followed
    # since the start or named; after a re-identification, that candidate's share of the likelihood).
    # Payloads from before this field decode with 0.
    partner_confidence: float = 0.0


@message(1)
class PartnerChoice:
    """An operator names which track is the partner (the tracker adopts it if the track exists)."""

    stamp: float
    track_id: int
    source: str = text(MAX_NAME, "")


# --- exploration -------------------------------------------------------------------------------

# The bits of ExplorationMap.explored: who the robot's belief says explored a cell.
EXPLORED_BY_ROBOT, EXPLORED_BY_PARTNER, EXPLORED_BY_INSTRUCTION = 1, 2, 4
EXPLORED_BY_TEAM = 8  # observed by another robot of the team (its TeamObservations, merged exactly)
# The bits of Truth.explored (and of the simulator's first-seen record): who really saw a cell.
SEEN_BY_ROBOT, SEEN_BY_PERSON = 1, 2
# ExplorationMap.partner_searched holds a probability p as round(PROBABILITY_SCALE·p).
PROBABILITY_SCALE = 255


@message(1)
class ExplorationMap:
    """The robot's belief of what has been searched, per search-grid cell (compact ids)."""

    stamp: float
    grid_hash: str = text(MAX_HASH)
    # EXPLORED_BY_ROBOT | EXPLORED_BY_PARTNER (inferred) | EXPLORED_BY_INSTRUCTION
    explored: np.ndarray = array("uint8", (None,), max_shape=(MAX_CELLS,))
    claimed: np.ndarray = array("uint8", (None,), max_shape=(MAX_CELLS,))  # 1 while claimed by the person ("I'm going to")
    progress: float = 0.0  # explored fraction of the explorable area
    contributions: dict[str, float] = entries(8, MAX_ID)  # explored fraction per source (robot, partner, instruction)
    episode_id: str = text(MAX_NAME, "")
    # With theory of mind: q_h, the probability that the person has searched each cell, as round(PROBABILITY_SCALE·q_h);
    # empty without it (and in payloads from before this field).
    partner_searched: np.ndarray = array("uint8", (None,), max_shape=(MAX_CELLS,))


@message(1)
class TeamObservations:
    """Every cell one robot has itself observed this episode, as packed bits (np.packbits of the cell mask).

    Published by that robot's explorer (latched: a robot joining late, or back from a dropout, gets
    the whole set at once); the other explorers of the team OR it into their belief.
    """

    stamp: float
    rid: str = text(MAX_ID)
    grid_hash: str = text(MAX_HASH)
    n_cells: int = 0
    observed: np.ndarray = array("uint8", (None,), max_shape=((MAX_CELLS + 7) // 8,))  # np.packbits, n_cells bits
    episode_id: str = text(MAX_NAME, "")


@message(1)
class RewardField:
    """The search reward R and its parts O (observability) and I (isolation), per cell."""

    stamp: float
    grid_hash: str = text(MAX_HASH)
    reward: np.ndarray = array("float32", (None,), max_shape=(MAX_CELLS,))
    observability: np.ndarray = array("float32", (None,), max_shape=(MAX_CELLS,))
    isolation: np.ndarray = array("float32", (None,), max_shape=(MAX_CELLS,))
    episode_id: str = text(MAX_NAME, "")


# --- planning ------------------------------------------------------------------------------------



@message(1)
class Shape:
    """A place: circle (x, y, r) or polygon (points, metres, map frame)."""

    kind: ShapeKind
    x: float = 0.0
    y: float = 0.0
    r: float = 0.0
    points: np.ndarray = array("float64", (None, 2), max_shape=(MAX_POLYGON_POINTS, 2))

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Vectorised point-in-shape test for points [..., 2]."""
        xy = np.asarray(xy, dtype=float)
        if self.kind == "circle":
            return np.hypot(xy[..., 0] - self.x, xy[..., 1] - self.y) <= self.r
        return polygon_contains(self.points, xy)

    def centroid(self) -> tuple[float, float]:
        if self.kind == "circle":
            return self.x, self.y
        c = self.points.mean(axis=0)
        return float(c[0]), float(c[1])

    def area(self) -> float:
        """Enclosed area [m²] (shoelace formula for a polygon)."""
        if self.kind == "circle":
            return math.pi * self.r**2
        return polygon_area(self.points)

    def error(self) -> str:
        """'' when this is a place at all, else why not: the check every receiver makes (`geometry.place_error`)."""
        return place_error(self.kind, self.x, self.y, self.r, self.points)


@message(1)
class Path:
    """The selected plan: points from the robot to the chosen end node."""

    stamp: float
    points: np.ndarray = array("float64", (None, 2), max_shape=(MAX_TREE_NODES, 2))
    cost: float = 0.0
    length_m: float = 0.0
    goal_kind: str = text(MAX_NAME, "")  # what the end node is for: "search", "go_to", ...
    valid: bool = True


@message(1)
class PlannerTree:
    """The S-RRT* tree for viewing (decimated): node positions and parent indices (-1 = root)."""

    stamp: float
    nodes: np.ndarray = array("float32", (None, 2), max_shape=(MAX_TREE_NODES, 2))
    parents: np.ndarray = array("int32", (None,), max_shape=(MAX_TREE_NODES,))


@message(1)
class SourceInfo:
    """One active social reward source, as the planner sees it."""

    sid: str = text(MAX_NAME)
    model: str = text(MAX_NAME)  # registered model name: gaussian, power_decay, uniform, grid_field, ...
    sign: Literal["attractive", "repulsive"]
    policy: Literal["gen", "sel", "both"]
    nature: Literal["cumulative", "consumable", "final"]
    amplitude: float
    shape: Shape
    origin: str = text(MAX_ID, "system")  # "system", or the instruction id it comes from
    params: dict[str, float] = entries(MAX_PARAMS, MAX_NAME)


@message(1)
class SourceSet:
    stamp: float
    sources: list[SourceInfo] = items(MAX_SOURCES)


@message(1)
class PlannerStats:
    stamp: float
    nodes: int
    plan_time_s: float
    best_cost: float = nonfinite(math.inf)
    status: str = text(MAX_TEXT, "")  # "ok", "no_plan", "stopped: <why>", ...
    estop: bool = False


# --- instructions (DESIGN.md §2.5) ---------------------------------------------------------------

@message(1)
class Instruction:
    """A person's instruction: an action on a place; ttl_s = 0 means until cancelled."""

    id: str = text(MAX_ID)  # becomes a key chunk (its status key): `common.contract.keys` checks the characters
    hid: str = text(MAX_ID)  # the author
    kind: str = one_of(instructions.names, MAX_NAME)  # a registered kind (common.contract.instructions)
    op: InstructionOp
    shape: Shape
    ttl_s: float = 0.0
    stamp: float = 0.0
    robot: str = text(MAX_ID, "")  # the robot it addresses ('' = every robot of the team; issue 19)

    def expired(self, now: float) -> bool:
        return self.ttl_s > 0 and now >= self.stamp + self.ttl_s


@message(1)
class InstructionSet:
    """The HMI's set of active instructions, republished as a latest value."""

    stamp: float
    hid: str = text(MAX_ID)
    instructions: list[Instruction] = items(MAX_ACTIVE_INSTRUCTIONS)


@message(1)
class InstructionStatus:
    """A consumer's answer about one instruction."""

    stamp: float
    instruction_id: str = text(MAX_ID)
    consumer: str = text(MAX_ID)  # "planner" or "explorer"
    state: InstructionState
    reason: str = text(MAX_TEXT, "")


# --- proposals and agreement (level 3, beyond the paper: DESIGN.md §2.5b) -------------------------

@message(1)
class Proposal:
    """The robot's proposed division of the remaining area: it searches ``robot_part``, the person ``person_part``.

    Published latched by the planner (`services.planner.agreement`) whenever its state changes:
    ``open`` (awaiting the person's answer until ``stamp + ttl_s``), then ``accepted`` or ``redrawn``
    (the agreement in force: ``person_part`` is then the part agreed, the person's own drawing after
    a redraw), ``rejected``, ``expired`` or ``ended``. The split: the line n·p = offset, robot's side n·p > offset.
    """

    stamp: float
    id: str = text(MAX_ID)
    rid: str = text(MAX_ID)
    state: ProposalState
    robot_part: Shape
    person_part: Shape
    nx: float = 1.0
    ny: float = 0.0
    offset: float = 0.0
    says: str = text(MAX_TEXT, "")  # what the robot says: "I'll take the east, you take the west"
    ttl_s: float = 0.0  # an open proposal expires after this long
    robot_cells: int = 0  # unexplored reachable cells (the robot's belief) in each part when proposed
    person_cells: int = 0
    episode_id: str = text(MAX_NAME, "")


@message(1)
class ProposalAnswer:
    """The person's answer to an open proposal; a redraw gives the person's part as a polygon."""

    stamp: float
    proposal_id: str = text(MAX_ID)
    hid: str = text(MAX_ID)
    answer: ProposalAnswerKind
    shape: Shape | None = None  # redraw: the part the person takes


@message(1)
class ProposalStatus:
    """The planner's verdict on one answer (a refusal says why: the page shows it)."""

    stamp: float
    proposal_id: str = text(MAX_ID)
    hid: str = text(MAX_ID)
    answer: ProposalAnswerKind
    state: AnswerState
    reason: str = text(MAX_TEXT, "")


# --- the simulator: truth, episodes, control -------------------------------------------------------

@message(1)
class PersonTruth:
    pid: str = text(MAX_ID)  # "partner" or "walker<N>"
    x: float
    y: float
    theta: float
    vx: float
    vy: float
    is_partner: bool = False


@message(1)
class Truth:
    """The simulator's ground truth. Only the HMI (for what a person sees) and evaluators read it."""

    stamp: float
    robot: Pose2D | None
    people: list[PersonTruth] = items(MAX_PEOPLE)
    grid_hash: str = text(MAX_HASH)
    explored: np.ndarray = array("uint8", (None,), max_shape=(MAX_CELLS,))  # SEEN_BY_ROBOT | SEEN_BY_PERSON
    progress: float = 0.0
    robot_fraction: float = 0.0
    human_fraction: float = 0.0
    collisions: int = 0
    min_robot_person_distance: float = nonfinite(math.inf)
    object_xy: np.ndarray = array("float64", (None,), max_shape=(2,))  # [x, y] in task mode, empty otherwise


@message(1)
class EpisodeState:
    """The simulator's episode: published on every change and at [sim] episode_state_hz.

    ``run_id`` names the simulator's run (random per run, kept by a simulator that resumes after a
    crash) and ``number`` the episode within it, so a service can tell a new episode of the same
    run (a reset), a late message of an earlier one and another run's (`common.contract.episodes`).
    """

    stamp: float
    episode_id: str = text(MAX_NAME)  # "<run>-ep<number>-<setup>-<origin>-s<seed>"
    phase: EpisodePhase
    mode: EpisodeMode = "task"
    setup: Setup = "collab_l3"
    origin: str = text(MAX_ID, "A")
    seed: int = 0
    found: bool = False
    found_by: Agent = ""
    found_time: float = nonfinite(math.nan)
    progress: float = 0.0
    elapsed: float = 0.0
    timeout: float = 600.0
    world: str = text(MAX_NAME, "")
    run_id: str = text(MAX_ID, "")
    number: int = 0
    ended: str = text(MAX_TEXT, "")  # why it finished: found, coverage, timeout, or "aborted: <why>"


@message(1)
class ControlRequest:
    """A request to the simulator's control queryable."""

    op: ControlOp
    origin: str = text(MAX_ID, "")  # "A", "B", "C" or "" with x, y, theta
    x: float = nonfinite()
    y: float = nonfinite()
    theta: float = 0.0
    seed: int = 0
    setup: Setup = "collab_l3"
    mode: EpisodeMode = "task"
    speed: float = 1.0
    steps: int = 1
    timeout: float = 600.0


@message(1)
class ControlReply:
    ok: bool
    message: str = text(MAX_TEXT, "")
    state: EpisodeState | None = None


@message(1)
class MapData:
    """An occupancy grid served on the map queryable (row 0 = lowest y; 1 = free)."""

    stamp: float
    name: str = text(MAX_NAME)
    resolution: float
    origin_x: float
    origin_y: float
    free: np.ndarray = array("uint8", (None, None), max_shape=(MAX_MAP_SIDE, MAX_MAP_SIDE))
    origins: dict[str, list[float]] = entries(MAX_ORIGINS, MAX_ID, item_len=MAX_PARAMS)


# --- supervision -----------------------------------------------------------------------------

@message(1)
class Heartbeat:
    """A service loop's progress, published by the loop itself about once a second (`common.runtime.node`).

    The loop publishes it between turns, so a loop that hangs (a core stuck in a tick, a frozen
    process) stops it: the launcher restarts a service whose turns stopped growing, `srs status`
    shows it stalled. ``stamp`` is wall-clock time (seconds since the epoch), not the run's clock:
    a paused simulation is not a hang.
    """

    stamp: float
    service: str = text(MAX_ID)
    instance: str = text(MAX_ID)
    pid: int = 0  # the process, so that a launcher knows which of its children this is
    launch: str = text(MAX_ID, "")  # the launch that started it (SRS_LAUNCH_ID; '' outside one): pids repeat across hosts
    turns: int = 0  # turns of the loop since it started
    handled: int = 0  # samples handed to the core
    core_errors: int = 0  # core steps that raised

