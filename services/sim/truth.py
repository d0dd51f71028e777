"""What the simulator measures, as evaluators read it: the per-agent explored bits and two dataclasses.

`SimCore.truth_snapshot()` is the truth at one instant (poses, explored bits), cheap enough to
sample at 10 Hz; `SimCore.metrics()` is what the episode measured so far (per-cell first-seen
times and agents, collisions, contacts, the closest robot–person approach). The same snapshot
comes from a `Truth` message on the bus (`TruthSnapshot.of_message`), so an experiment records an
in-process episode and a live one the same way::

    snapshot = sim.truth_snapshot()        # or TruthSnapshot.of_message(truth, t_start) over the bus
    snapshot.fraction(SEEN_BY_ROBOT), snapshot.partner_pose
    m = sim.metrics()
    m.first_seen_time[cell], m.first_seen_by[cell] & SEEN_BY_PERSON, m.collisions
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

Pose = tuple[float, float, float]  # x, y, theta in the map frame


@dataclass(frozen=True)
class TruthSnapshot:
    """The ground truth at one instant of an episode."""

    elapsed: float  # s since the episode started
    robot_pose: Pose | None  # None: no robot in this setup
    partner_pose: Pose | None  # the partner's position and heading; None: no partner in this setup
    # uint8 [n_cells]: SEEN_BY_ROBOT | SEEN_BY_PERSON (common.contract.messages) of the agents that have seen each cell (a copy, or a decoded
    # message's read-only array: never the simulator's live one)
    explored: np.ndarray

    def fraction(self, bit: int) -> float:
        """The fraction of search cells whose explored bits include ``bit`` (one agent's own coverage)."""
        return float(np.count_nonzero(self.explored & bit)) / max(1, self.explored.size)

    @classmethod
    def of_message(cls, truth, episode_start: float) -> "TruthSnapshot":
        """The snapshot a `Truth` message carries, for an episode that started at sim time ``episode_start``."""
        robot = (truth.robot.x, truth.robot.y, truth.robot.theta) if truth.robot is not None else None
        partner = next(((p.x, p.y, p.theta) for p in truth.people if p.is_partner), None)
        return cls(max(0.0, truth.stamp - episode_start), robot, partner, truth.explored)


@dataclass(frozen=True)
class EpisodeMetrics:
    """What the simulator measured of an episode, from its start until now."""

    first_seen_time: np.ndarray  # float64 [n_cells]: s from the start when first seen (+inf: never; 0: at the start)
    first_seen_by: np.ndarray  # uint8 [n_cells]: SEEN_BY_ROBOT | SEEN_BY_PERSON (common.contract.messages) of the agents that saw it first
    collisions: int = 0  # times the robot's motion was blocked by an obstacle or a person (each contact once)
    person_contacts: int = 0  # person steps the robot's body blocked
    min_robot_person_distance: float = math.inf  # m, centre to centre, over every person (+inf: never both present)
    agents: tuple[str, ...] = ()  # who could see: the robot ids, then the partner's human id (SimCore.agents)
    first_seen_agents: np.ndarray | None = None  # uint32 [n_cells]: bit i set if agents[i] saw the cell first
