"""The single registry of Zenoh key expressions (DESIGN.md §4).

Every key the system uses is declared once in `KEY_TABLE`, with its message type, who
publishes it and who listens; services build concrete keys from a `Keys` instance so the
namespace and the robot/human ids are configurable (multi-robot, several deployments on one
network)::

    keys = Keys(namespace="srs", rid="r1", hid="h1")
    keys.robot_scan            # 'srs/robot/r1/scan'
    keys.alive("planner", "r1")  # 'srs/@alive/planner/r1'

``srs keys`` prints the table (the README shows it).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

_ID = re.compile(r"^[a-z0-9][a-z0-9_\-]*$")
# Characters of an id that becomes a key chunk: a key built from a megabyte id aborts Zenoh itself.
MAX_ID = 64


@dataclass(frozen=True)
class KeyInfo:
    attr: str  # attribute on Keys
    pattern: str  # with {ns}, {rid}, {hid}
    message: str  # message class in common.contract.messages ('' for liveliness)
    kind: str  # "pub" (latest value also queryable when latched), "query", "liveliness"
    publisher: str
    subscribers: str
    latched: bool  # a late joiner can `get` the latest value
    description: str


KEY_TABLE: tuple[KeyInfo, ...] = (
    KeyInfo("sim_clock", "{ns}/sim/clock", "Clock", "pub", "sim", "all (sim time)", True, "simulated time"),
    KeyInfo("robot_scan", "{ns}/robot/{rid}/scan", "LaserScan", "pub", "sim or bridge", "tracker, planner, viz", False, "2D laser scan (REP-117)"),
    KeyInfo("robot_pose", "{ns}/robot/{rid}/pose", "Pose2D", "pub", "sim or bridge", "tracker, explorer, planner, hmi, participant", True, "robot pose in the map (localisation)"),
    KeyInfo("robot_odom", "{ns}/robot/{rid}/odom", "Odometry", "pub", "sim or bridge", "planner", False, "wheel odometry"),
    KeyInfo("robot_cmd_vel", "{ns}/robot/{rid}/cmd_vel", "Twist", "pub", "planner", "sim or bridge", False, "robot velocity command"),
    KeyInfo("human_cmd_vel", "{ns}/human/{hid}/cmd_vel", "HumanCommand", "pub", "hmi or participant", "sim", False, "person's velocity command, map frame"),
    KeyInfo("tracker_people", "{ns}/tracker/{rid}/people", "PeopleTracks", "pub", "tracker", "explorer, planner, hmi, bridge, viz", False, "tracked people, partner flagged"),
    KeyInfo("tracker_partner", "{ns}/tracker/{rid}/partner", "PartnerChoice", "pub", "hmi or any operator", "tracker", False, "names the partner's track"),
    KeyInfo("explorer_map", "{ns}/explorer/{rid}/map", "ExplorationMap", "pub", "explorer", "planner, hmi, participant", True, "robot's belief of the explored area"),
    KeyInfo("explorer_observed", "{ns}/explorer/{rid}/observed", "TeamObservations", "pub", "explorer", "explorer", True, "cells the robot itself has observed this episode (teams merge them)"),
    KeyInfo("explorer_reward", "{ns}/explorer/{rid}/reward", "RewardField", "pub", "explorer", "planner, viz", True, "search reward R with O and I"),
    KeyInfo("planner_path", "{ns}/planner/{rid}/path", "Path", "pub", "planner", "hmi, participant, bridge, viz", True, "selected path"),
    KeyInfo("planner_tree", "{ns}/planner/{rid}/tree", "PlannerTree", "pub", "planner", "viz", True, "S-RRT* tree (decimated)"),
    KeyInfo("planner_sources", "{ns}/planner/{rid}/sources", "SourceSet", "pub", "planner", "hmi, participant, viz", True, "active social reward sources"),
    KeyInfo("planner_stats", "{ns}/planner/{rid}/stats", "PlannerStats", "pub", "planner", "hmi, viz", True, "planning statistics"),
    KeyInfo("planner_estop", "{ns}/planner/{rid}/estop", "EStop", "pub", "hmi", "planner, bridge", True, "latched emergency stop"),
    KeyInfo("hmi_instruction", "{ns}/hmi/{hid}/instruction", "Instruction", "pub", "hmi or participant", "planner, explorer", False, "one instruction event (add / cancel)"),
    KeyInfo("hmi_instructions", "{ns}/hmi/{hid}/instructions", "InstructionSet", "pub", "hmi or participant", "planner, explorer", True, "the set of active instructions"),
    KeyInfo("instruction_status", "{ns}/hmi/{hid}/instruction_status/*", "InstructionStatus", "pub", "planner, explorer", "hmi, participant", False, "accepted / refused / completed, per instruction"),
    KeyInfo("planner_proposal", "{ns}/planner/{rid}/proposal", "Proposal", "pub", "planner", "hmi, participant, explorer", True, "the robot's proposed split of the area and its state (level 3)"),
    KeyInfo("proposal_answer", "{ns}/hmi/{hid}/proposal_answer", "ProposalAnswer", "pub", "hmi or participant", "planner", False, "the person's answer to a proposal (accept / reject / redraw)"),
    KeyInfo("proposal_status", "{ns}/planner/{rid}/proposal_status", "ProposalStatus", "pub", "planner", "hmi, participant", False, "the planner's verdict on each answer (taken / refused with why)"),
    KeyInfo("sim_truth", "{ns}/sim/truth", "Truth", "pub", "sim", "hmi, participant, experiments, viz", True, "ground truth: people, true explored area"),
    KeyInfo("episode_state", "{ns}/episode/state", "EpisodeState", "pub", "sim", "all", True, "episode phase, setup, result"),
    KeyInfo("map", "{ns}/map", "MapData", "query", "sim or map serve", "all", False, "the occupancy grid (queryable)"),
    KeyInfo("sim_control", "{ns}/sim/control", "ControlRequest", "query", "sim", "hmi, launcher, experiments", False, "reset / pause / resume / step / speed (queryable, replies ControlReply)"),
    # Teams (issue 19): every robot's key of a kind, for the other members of the team.
    KeyInfo("team_poses", "{ns}/robot/*/pose", "Pose2D", "pub", "sim or bridge", "tracker", True, "every robot's pose: a tracker masks the other robots"),
    KeyInfo("team_paths", "{ns}/planner/*/path", "Path", "pub", "planner", "planner", True, "every robot's path: the other robots' repel"),
    KeyInfo("team_observed", "{ns}/explorer/*/observed", "TeamObservations", "pub", "explorer", "explorer", True, "every robot's own observations: merged exactly"),
    KeyInfo("heartbeat", "{ns}/health/*/*", "Heartbeat", "pub", "every srs service", "launcher, srs status", True, "loop progress {ns}/health/<service>/<instance>, about 1 Hz"),
    KeyInfo("alive_all", "{ns}/@alive/**", "", "liveliness", "every service", "srs status, launcher, sim, bridge", False, "liveliness tokens {ns}/@alive/<service>/<instance>"),
    # Last: `Keys.info` returns the first entry that matches, and this one matches every key.
    KeyInfo("everything", "{ns}/**", "", "wildcard", "every service", "srs record, hmi --study", False, "every key of the namespace"),
)


def _check_id(name: str, value: str) -> str:
    if not isinstance(value, str) or len(value) > MAX_ID:
        shown = f"{value[:20]!r}... ({len(value)} characters)" if isinstance(value, str) else repr(value)
        raise ValueError(f"{name} {shown}: at most {MAX_ID} characters")
    if not _ID.match(value):
        raise ValueError(f"{name} {value!r}: use lowercase letters, digits, '_' or '-'")
    return value


class Keys:
    """Concrete key expressions for one namespace, robot id and human id."""

    def __init__(self, namespace: str = "srs", rid: str = "r1", hid: str = "h1"):
        self.namespace = "/".join(_check_id("namespace", part) for part in namespace.split("/"))
        self.rid = _check_id("robot id", rid)
        self.hid = _check_id("human id", hid)
        for info in KEY_TABLE:
            setattr(self, info.attr, self._fill(info.pattern))

    def _fill(self, pattern: str) -> str:
        return pattern.format(ns=self.namespace, rid=self.rid, hid=self.hid)

    def for_robot(self, rid: str) -> "Keys":
        """The same namespace and human id for another robot of the team."""
        return Keys(self.namespace, rid, self.hid)

    def for_human(self, hid: str) -> "Keys":
        """The same namespace and robot id for another person."""
        return Keys(self.namespace, self.rid, hid)

    def robot_of(self, key: str, attr: str) -> str | None:
        """The robot id in a concrete key of entry ``attr`` (e.g. 'r2' of 'srs/planner/r2/path'), None if it is not one."""
        info = next(i for i in KEY_TABLE if i.attr == attr)
        head, _, tail = info.pattern.partition("{rid}")
        head, tail = head.format(ns=self.namespace, hid=self.hid), tail.format(ns=self.namespace, hid=self.hid)
        if not (key.startswith(head) and key.endswith(tail)) or len(key) <= len(head) + len(tail):
            return None
        rid = key[len(head):len(key) - len(tail)]
        return rid if _ID.match(rid) and len(rid) <= MAX_ID else None

    def instruction_status_for(self, instruction_id: str) -> str:
        return f"{self.namespace}/hmi/{self.hid}/instruction_status/{_check_id('instruction id', instruction_id)}"

    def heartbeat_for(self, service: str, instance: str) -> str:
        return f"{self.namespace}/health/{_check_id('service', service)}/{_check_id('instance', instance)}"

    def alive(self, service: str, instance: str) -> str:
        return f"{self.namespace}/@alive/{_check_id('service', service)}/{_check_id('instance', instance)}"

    def info(self, key: str) -> KeyInfo | None:
        """The table entry whose pattern matches a concrete key."""
        for info in KEY_TABLE:
            if key_matches(self._fill(info.pattern), key):
                return info
        return None

    # These attributes are set from KEY_TABLE in __init__; declared for readers and type checkers.
    sim_clock: str
    robot_scan: str
    robot_pose: str
    robot_odom: str
    robot_cmd_vel: str
    human_cmd_vel: str
    tracker_people: str
    tracker_partner: str
    explorer_map: str
    explorer_observed: str
    explorer_reward: str
    planner_path: str
    planner_tree: str
    planner_sources: str
    planner_stats: str
    planner_estop: str
    hmi_instruction: str
    hmi_instructions: str
    instruction_status: str
    planner_proposal: str
    proposal_answer: str
    proposal_status: str
    sim_truth: str
    episode_state: str
    map: str
    sim_control: str
    team_poses: str
    team_paths: str
    team_observed: str
    heartbeat: str
    alive_all: str
    everything: str


def robot_ids(first: str, count: int, prefix: str = "r") -> list[str]:
    """The ids of a team of ``count`` robots: ``first``, then r2, r3, ... (skipping ``first``)."""
    ids = [_check_id("id", first)]
    n = 1
    while len(ids) < count:
        n += 1
        if f"{prefix}{n}" != first:
            ids.append(f"{prefix}{n}")
    return ids


def human_ids(first: str, count: int) -> list[str]:
    """The ids of ``count`` people: ``first``, then h2, h3, ..."""
    return robot_ids(first, count, "h")


def key_matches(pattern: str, key: str) -> bool:
    """Zenoh-style match of a concrete key against a pattern with '*' (one chunk) and '**' (any)."""
    return _match(pattern.split("/"), key.split("/"))


def _match(pat: list[str], key: list[str]) -> bool:
    if not pat:
        return not key
    head = pat[0]
    if head == "**":
        return any(_match(pat[1:], key[i:]) for i in range(len(key) + 1))
    if not key:
        return False
    if head == "*" or head == key[0]:
        return _match(pat[1:], key[1:])
    return False


def key_table_markdown(keys: Keys | None = None) -> str:
    """The key table as Markdown (for `srs keys` and the README)."""
    keys = keys or Keys()
    rows = ["| key | message | kind | published by | used by | description |", "|---|---|---|---|---|---|"]
    for info in KEY_TABLE:
        kind = info.kind + (" (latched)" if info.latched else "")
        rows.append(
            f"| `{keys._fill(info.pattern)}` | {info.message or '-'} | {kind} | {info.publisher} | {info.subscribers} | {info.description} |"
        )
    return "\n".join(rows)
