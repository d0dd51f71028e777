"""What an experiment runs: the setups (who takes part, which ablation), episode specs, the plan, each episode's config.

A setup (`SETUPS`, registered by name) says which simulator setup it is, what drives the robot
(the S-RRT* planner, a baseline of `experiments.baselines`, or nothing), the participant's
level, and config overrides: an ablation is configuration (``explorer.w_i=0.0``,
``explorer.partner_inference=false``), so it runs the same in process and through the real
services::

    plan = ExperimentPlan.from_config(cfg["experiment"])      # setups × origins × episodes, seeded
    check_origins(cfg, plan)                                  # experiments.origins: every start usable, or ValueError
    cfg = episode_config(None, [], plan.episodes[0])          # the effective config of one episode
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from experiments.params import EXPERIMENT
from services.params import load_config


@dataclass(frozen=True)
class Setup:
    """What takes part in an episode of this setup."""

    name: str
    sim_setup: str  # the simulator's setup: who is in the world
    robot: str | None  # "srrt" (the SRS planner), a `experiments.baselines.BASELINES` name, or None
    level: int | None  # the virtual participant's communication level; None: no person
    overrides: tuple[str, ...] = ()  # config overrides (section.key=value): the ablations
    description: str = ""
    robots: int = 1  # robots of the team (each its own tracker, explorer and planner; issue 19)
    people: int = 1  # virtual participants when level is set (the first is the robots' partner)


NO_INFERENCE = ("explorer.partner_inference=false",)
NO_ISOLATION = ("explorer.w_i=0.0",)
DIRECTOR = ("hmi.participant_policy=director",)
PROPOSALS = (*DIRECTOR, "planner.proposals=true")
CHOOSY = ("hmi.participant_proposal_accept=0.4", "hmi.participant_proposal_redraw=0.3")  # rejects 30 %, redraws 30 %
TOM, NO_TOM = ("explorer.theory_of_mind=true",), ("explorer.theory_of_mind=false",)
NO_TEAMWORK = ("explorer.team=false", "planner.team_paths=false")

SETUPS: dict[str, Setup] = {s.name: s for s in (
    Setup("robot_only", "robot_only", "srrt", None, description="the SRS robot alone (paper)"),
    Setup("person_only", "person_only", None, 1, description="the virtual participant alone (paper)"),
    Setup("collab_l1", "collab_l1", "srrt", 1, description="together, person sees progress + robot location (paper L1)"),
    Setup("collab_l2", "collab_l2", "srrt", 2, description="together, + robot belief and path (paper L2)"),
    Setup("collab_l3", "collab_l3", "srrt", 3, description="together, + the five instructions (paper L3)"),
    Setup("frontier", "robot_only", "frontier", None, description="baseline: robot alone, nearest frontier (explore_lite-style)"),
    Setup("nbv", "robot_only", "nbv", None, description="baseline: robot alone, greedy next-best-view"),
    Setup("robot_only_wi0", "robot_only", "srrt", None, NO_ISOLATION,
          description="ablation: the SRS robot alone without the isolation term (w_i = 0)"),
    Setup("collab_l3_wi0", "collab_l3", "srrt", 3, NO_ISOLATION,
          description="ablation: L3 without the isolation term (w_i = 0)"),
    Setup("collab_l1_no_inference", "collab_l1", "srrt", 1, NO_INFERENCE,
          description="ablation: L1, the explorer infers nothing from the partner's track"),
    Setup("collab_l1_tom", "collab_l1", "srrt", 1, TOM,
          description="L1 with the belief of the person's search while out of sight (theory of mind)"),
    Setup("collab_l1_no_tom", "collab_l1", "srrt", 1, NO_TOM,
          description="L1 with the paper's seen-only belief of the person's search"),
    Setup("collab_l3_director", "collab_l3", "srrt", 3, DIRECTOR,
          description="L3, the participant instructs like the paper's (orders where it is not going, informs sparingly)"),
    Setup("collab_l3_proposals", "collab_l3", "srrt", 3, PROPOSALS,
          description="L3 director + the robot proposes a split of the area, the participant accepts"),
    Setup("collab_l3_proposals_choosy", "collab_l3", "srrt", 3, PROPOSALS + CHOOSY,
          description="L3 proposals, the participant accepts 40 %, redraws 30 %, rejects 30 %"),
    Setup("collab_l3_no_inference", "collab_l3", "srrt", 3, NO_INFERENCE,
          description="ablation: L3, the explorer infers nothing from the partner's track"),
    Setup("robots2", "robot_only", "srrt", None, robots=2,
          description="team: 2 SRS robots alone, sharing observations, the other's path repulsive (issue 19)"),
    Setup("robots2_person", "collab_l2", "srrt", 2, robots=2,
          description="team: 2 SRS robots + the virtual participant at L2 (robot r1's belief and path)"),
    Setup("robot_people2", "collab_l2", "srrt", 2, people=2,
          description="team: 1 SRS robot + 2 virtual participants at L2 (the first is its partner)"),
    Setup("robots2_no_teamwork", "robot_only", "srrt", None, NO_TEAMWORK, robots=2,
          description="ablation: 2 robots that neither share observations nor see each other's paths"),
)}


@dataclass(frozen=True)
class EpisodeSpec:
    world: str
    setup: str
    origin: str  # the origin's name (part of the episode id)
    seed: int
    timeout: float
    pose: tuple[float, float, float] | None = None  # the start (x, y, theta); None: the map's origin of that name

    @property
    def episode_id(self) -> str:
        return f"{self.setup}__{self.origin}__s{self.seed}"

    def start(self) -> dict[str, Any]:
        """The start arguments of `SimCore.reset` (and of a live reset request): a named origin or a pose."""
        if self.pose is None:
            return {"origin": self.origin}
        x, y, theta = self.pose
        return {"origin": "", "x": x, "y": y, "theta": theta}


@dataclass
class ExperimentPlan:
    world: str
    setups: list[str]
    origins: list[str]
    episodes: list[EpisodeSpec] = field(default_factory=list)
    poses: dict[str, tuple[float, float, float] | None] = field(default_factory=dict)  # by origin; None: the map's

    @classmethod
    def from_config(cls, exp: dict[str, Any]) -> "ExperimentPlan":
        from experiments.origins import parse_origins

        setups = [s.strip() for s in str(exp["setups"]).split(",") if s.strip()]
        poses = parse_origins(exp["origins"])
        unknown = [s for s in setups if s not in SETUPS]
        if unknown:
            raise ValueError(f"unknown setup(s) {', '.join(unknown)}; known: {', '.join(SETUPS)}")
        if not setups:
            raise ValueError("give at least one setup")
        episodes = [EpisodeSpec(exp["world"], s, o, int(exp["seed"]) + k, float(exp["timeout"]), poses[o])
                    for s in setups for o in poses for k in range(int(exp["episodes"]))]
        return cls(exp["world"], setups, list(poses), episodes, poses)

    @property
    def robots(self) -> int:
        """The largest team of robots among the plan's setups."""
        return max(SETUPS[s].robots for s in self.setups)

    @property
    def people(self) -> int:
        """The most people among the plan's setups."""
        return max(SETUPS[s].people for s in self.setups)

    @property
    def teams(self) -> list[str]:
        """The simulator setups (who is in the world) of the plan's setups."""
        return sorted({SETUPS[s].sim_setup for s in self.setups})


def episode_overrides(spec: EpisodeSpec) -> list[str]:
    """What an episode adds to the run's config, in process and live alike: the setup's ablation, no state file, its seeds."""
    robots = SETUPS[spec.setup].robots
    people = SETUPS[spec.setup].people
    team = [f"sim.robots={robots}"] if robots > 1 else []
    team += [f"sim.people={people}"] if people > 1 else []
    return [*SETUPS[spec.setup].overrides, *team, "explorer.persist=false", f"planner.seed={spec.seed}", f"sim.world={spec.world}"]


def experiment_config(path: str | None = None, overrides: list[str] | tuple[str, ...] = ()) -> dict:
    """The effective config of an experiment run: every service's sections and [experiment]."""
    return load_config(path, overrides, extra=(EXPERIMENT,))


def episode_config(base_config: str | None, base_overrides: list[str], spec: EpisodeSpec) -> dict:
    """The effective config of an episode: the run's config, then `episode_overrides`."""
    return experiment_config(base_config, [*base_overrides, *episode_overrides(spec)])
