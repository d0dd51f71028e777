"""What the person sees: View = f(truth, robot topics, level) — pure, shared by the page and the participant.

The web page and the virtual participant both look at the world through `build_view`, and the
server sends the browser nothing but `to_frame(view)`, so what a communication level hides never
leaves the server (DESIGN.md §2.5, the paper's levels):

| level | the person sees |
|---|---|
| 1 | their avatar and detection circle, the true joint exploration and progress, the robot's location, the episode |
| 2 | + the robot's perceived exploration (its belief), its planned path, (theory of mind) how likely it thinks you searched each place, and whether it knows which track is you |
| 3 | + the instruction tools (every registered kind) and the active instructions with the robot's answers |

    view = build_view(level=2, search=search, truth=truth, robot_pose=pose, explorer_map=belief,
                      path=path, episode=state, instructions=manager.entries(), sources=sources)
    view.joint_explored        # bool [n_cells]: the true joint explored cells (compact SearchGrid ids)
    view.path                  # [k, 2] at level >= 2, None at level 1
    frame = to_frame(view)     # JSON-ready dict for the websocket; hidden parts are absent
    first = map_frame(grid, search)   # sent once per connection: the map PNG and the cell geometry
    kinds = kind_catalogue(120.0)     # the page's tools and legend: every instruction kind, from the registry

Explored cells are per compact `SearchGrid` cell and travel as packed bits (numpy ``packbits``,
most significant bit first), so a campus-size frame stays a few kilobytes.
"""

from __future__ import annotations

import base64
import io
import math
from dataclasses import dataclass, field

import numpy as np
from PIL import Image

from common.contract import instructions as instruction_kinds  # build_view's `instructions` are the person's
from services.hmi.partner import PartnerStatus
from common.world.maps import OccupancyGrid
from common.contract.messages import (
    EpisodeState,
    ExplorationMap,
    PROBABILITY_SCALE,
    Instruction,
    Path,
    Pose2D,
    Proposal,
    ProposalStatus,
    SourceSet,
    Truth,
)

LEVELS = (1, 2, 3)
# The level each collaborative setup means (the paper's L1-L3). A person alone has no robot to
# see or instruct: level 1. Robot only has nobody at the screen: the configured level applies.
SETUP_LEVELS = {"collab_l1": 1, "collab_l2": 2, "collab_l3": 3}
ALONE_LEVEL = {"person_only": 1}
# Level from which each layer is shown.
ROBOT_BELIEF_LEVEL = 2
ROBOT_PATH_LEVEL = 2
PARTNER_STATUS_LEVEL = 2  # what the robot perceives of the person belongs with its belief
# The robot's belief of the person's search travels to the page in four shades (two bits a cell).
PARTNER_SEARCHED_LEVELS = 4
INSTRUCTION_LEVEL = 3


def level_for(setup: str | None, configured: int, follow_setup: bool = True) -> int:
    """The communication level in force: the setup's (collab_lN) when followed, else the configured one."""
    if configured not in LEVELS:
        raise ValueError(f"communication level {configured!r}: expected one of {LEVELS}")
    if follow_setup and setup in SETUP_LEVELS:
        return SETUP_LEVELS[setup]
    if follow_setup and setup in ALONE_LEVEL:
        return ALONE_LEVEL[setup]
    return configured


@dataclass(frozen=True)
class AgentView:
    x: float
    y: float
    theta: float


@dataclass(frozen=True)
class InstructionView:
    """One instruction as the person sees it: what it is and what each consumer answered."""

    instruction: Instruction
    active: bool  # still in the HMI's active set (not cancelled, expired, completed or refused)
    statuses: dict[str, tuple[str, str]]  # consumer -> (state, reason)
    in_planner: bool = False  # the planner lists a source made from it


@dataclass(frozen=True)
class View:
    stamp: float
    level: int
    person: AgentView | None
    detection_radius: float
    robot: AgentView | None
    joint_explored: np.ndarray | None  # bool [n_cells], None until the truth matches the grid
    progress: float
    episode: EpisodeState | None
    robot_explored: np.ndarray | None = None  # level >= 2
    robot_claimed: np.ndarray | None = None  # level >= 2: cells the robot treats as claimed by the person
    robot_progress: float | None = None  # level >= 2
    # level >= 2, with the explorer's theory of mind: how likely the robot thinks the person searched each cell,
    # in PARTNER_SEARCHED_LEVELS steps (0: not at all), uint8 [n_cells]
    robot_partner_searched: np.ndarray | None = None
    path: np.ndarray | None = None  # level >= 2, [k, 2]
    instructions: tuple[InstructionView, ...] = ()  # level 3
    tools: tuple[str, ...] = ()  # instruction kinds the person may place (level 3: every registered kind)
    partner: PartnerStatus | None = None  # level >= 2: does the robot know who you are (services.hmi.partner)
    proposal: Proposal | None = None  # level 3: the robot's latest proposed split (services.planner.agreement)
    proposal_in_planner: bool = False  # level 3: the planner lists a source made from it (the agreement is in force)
    proposal_answer: ProposalStatus | None = None  # level 3: the planner's verdict on the person's last answer
    notes: tuple[str, ...] = field(default=())  # why something is missing (e.g. a grid mismatch)


def build_view(*, level: int, search, truth: Truth | None, robot_pose: Pose2D | None = None,
               explorer_map: ExplorationMap | None = None, path: Path | None = None,
               episode: EpisodeState | None = None, instructions=(), sources: SourceSet | None = None,
               detection_radius: float = 5.0, now: float | None = None, partner_status: PartnerStatus | None = None,
               person_pid: str = "partner", proposal: Proposal | None = None,
               proposal_answer: ProposalStatus | None = None) -> View:
    """The person's view at ``level``; parts of a higher level are not even computed.

    ``person_pid``: which simulated person this is (the truth's pid): the robots' partner, or ``partner-<hid>``.
    """
    if level not in LEVELS:
        raise ValueError(f"communication level {level!r}: expected one of {LEVELS}")
    notes: list[str] = []
    person = None
    robot = None
    joint = None
    progress = 0.0
    if truth is not None:
        partner = next((p for p in truth.people if (p.is_partner if person_pid == "partner" else p.pid == person_pid)), None)
        # Someone outside the map is not somewhere the person can be or see (a hostile truth at 1e18 m).
        if partner is not None and bool(search.grid.in_bounds((partner.x, partner.y))):
            person = AgentView(partner.x, partner.y, partner.theta)
        elif partner is not None:
            notes.append("the simulator puts the person outside the map: not shown")
        if truth.robot is not None and bool(search.grid.in_bounds((truth.robot.x, truth.robot.y))):
            robot = AgentView(truth.robot.x, truth.robot.y, truth.robot.theta)
        if truth.grid_hash == search.hash and truth.explored.shape == (search.n_cells,):
            joint = truth.explored != 0
            progress = float(truth.progress)
        else:
            notes.append("the simulator's search grid differs from the HMI's: exploration not shown")
    if robot is None and robot_pose is not None:
        robot = AgentView(robot_pose.x, robot_pose.y, robot_pose.theta)
    stamp = now if now is not None else (truth.stamp if truth is not None else 0.0)
    view = dict(stamp=float(stamp), level=level, person=person, detection_radius=float(detection_radius), robot=robot,
                joint_explored=joint, progress=progress, episode=episode)
    if level >= ROBOT_BELIEF_LEVEL and explorer_map is not None:
        if explorer_map.grid_hash == search.hash and explorer_map.explored.shape == (search.n_cells,):
            view["robot_explored"] = explorer_map.explored != 0
            if explorer_map.claimed.shape == (search.n_cells,):
                view["robot_claimed"] = explorer_map.claimed != 0
            if explorer_map.partner_searched.shape == (search.n_cells,):
                view["robot_partner_searched"] = probability_levels(explorer_map.partner_searched)
            view["robot_progress"] = float(explorer_map.progress)
        else:
            notes.append("the explorer's search grid differs from the HMI's: the robot's belief is not shown")
    if level >= PARTNER_STATUS_LEVEL and partner_status is not None:
        view["partner"] = partner_status
    if level >= ROBOT_PATH_LEVEL and path is not None and path.valid:
        view["path"] = np.asarray(path.points, dtype=float).reshape(-1, 2)
    if level >= INSTRUCTION_LEVEL:
        planned = {s.origin for s in sources.sources} if sources is not None else set()
        view["instructions"] = tuple(
            InstructionView(e.instruction, e.active, dict(e.statuses), e.instruction.id in planned) for e in instructions)
        view["tools"] = instruction_kinds.names()
        if proposal is not None and (episode is None or proposal.episode_id in ("", episode.episode_id)):
            view["proposal"], view["proposal_in_planner"] = proposal, proposal.id in planned
        view["proposal_answer"] = proposal_answer
    return View(**view, notes=tuple(notes))


# --- the wire form for the browser ---------------------------------------------------------------

def pack_bits(mask: np.ndarray) -> str:
    """A bool array as base64 of numpy packbits (MSB first); the page unpacks it per cell."""
    return base64.b64encode(np.packbits(np.asarray(mask, dtype=bool)).tobytes()).decode("ascii")


def probability_levels(scaled: np.ndarray) -> np.ndarray:
    """ExplorationMap.partner_searched (round(PROBABILITY_SCALE·p)) as levels 0..PARTNER_SEARCHED_LEVELS − 1:
    0 only for p = 0, then equal steps; the page shades them, a finer scale would not be seen."""
    top = PARTNER_SEARCHED_LEVELS - 1
    levels = np.ceil(np.asarray(scaled, dtype=np.float64) / PROBABILITY_SCALE * top)
    return np.clip(levels, 0, top).astype(np.uint8)


def pack_levels(levels: np.ndarray) -> str:
    """Levels 0..3 as base64, four cells a byte (cell 4j in the top two bits); the page unpacks them per cell."""
    levels = np.asarray(levels, dtype=np.uint8)
    padded = np.zeros(-(-len(levels) // 4) * 4, dtype=np.uint8)
    padded[:len(levels)] = levels
    quads = padded.reshape(-1, 4)
    packed = (quads[:, 0] << 6) | (quads[:, 1] << 4) | (quads[:, 2] << 2) | quads[:, 3]
    return base64.b64encode(packed.astype(np.uint8).tobytes()).decode("ascii")


def unpack_levels(text: str, n: int) -> np.ndarray:
    packed = np.frombuffer(base64.b64decode(text), dtype=np.uint8)
    quads = np.stack([(packed >> shift) & 3 for shift in (6, 4, 2, 0)], axis=1)
    return quads.ravel()[:n].astype(np.uint8)


def unpack_bits(text: str, n: int) -> np.ndarray:
    return np.unpackbits(np.frombuffer(base64.b64decode(text), dtype=np.uint8), count=n).astype(bool)


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _shape_json(shape) -> dict:
    if shape.kind == "circle":
        return {"kind": "circle", "x": shape.x, "y": shape.y, "r": shape.r}
    return {"kind": "polygon", "points": np.asarray(shape.points, dtype=float).tolist()}


def _elapsed(episode: EpisodeState, now: float) -> float:
    """Episode time now: the state is published about once a second, so a running clock is carried forward."""
    if episode.phase != "running":
        return float(episode.elapsed)
    return float(min(max(episode.elapsed, episode.elapsed + now - episode.stamp), episode.timeout))


def to_frame(view: View) -> dict:
    """The JSON-ready frame the page draws; keys of hidden layers are absent, not empty."""
    frame: dict = {"type": "view", "stamp": view.stamp, "level": view.level, "progress": view.progress,
                   "detection_radius": view.detection_radius, "notes": list(view.notes), "tools": list(view.tools)}
    if view.person is not None:
        frame["person"] = {"x": view.person.x, "y": view.person.y, "theta": view.person.theta}
    if view.robot is not None:
        frame["robot"] = {"x": view.robot.x, "y": view.robot.y, "theta": view.robot.theta}
    if view.joint_explored is not None:
        frame["explored"] = pack_bits(view.joint_explored)
    if view.episode is not None:
        e = view.episode
        frame["episode"] = {"id": e.episode_id, "phase": e.phase, "mode": e.mode, "setup": e.setup, "origin": e.origin,
                            "found": e.found, "found_by": e.found_by, "found_time": _finite(e.found_time),
                            "elapsed": _elapsed(e, view.stamp), "timeout": e.timeout, "world": e.world, "seed": e.seed}
    if view.robot_explored is not None:
        frame["robot_explored"] = pack_bits(view.robot_explored)
        frame["robot_progress"] = view.robot_progress
    if view.robot_claimed is not None:
        frame["robot_claimed"] = pack_bits(view.robot_claimed)
    if view.robot_partner_searched is not None:
        frame["robot_partner_searched"] = pack_levels(view.robot_partner_searched)
    if view.path is not None:
        frame["path"] = view.path.tolist()
    if view.partner is not None:
        p = view.partner
        frame["partner"] = {"identified": p.identified, "confidence": p.confidence, "lost": p.lost,
                            "lost_for_s": _finite(p.lost_for_s),
                            "tracks": [{"id": t.track_id, "x": t.x, "y": t.y} for t in p.tracks]}
    if view.level >= INSTRUCTION_LEVEL:
        frame["instructions"] = [
            {"id": iv.instruction.id, "kind": iv.instruction.kind, "shape": _shape_json(iv.instruction.shape),
             "ttl_s": iv.instruction.ttl_s, "stamp": iv.instruction.stamp, "active": iv.active,
             "expires_in_s": (max(iv.instruction.stamp + iv.instruction.ttl_s - view.stamp, 0.0)
                              if iv.instruction.ttl_s > 0 else None),
             "statuses": {c: {"state": s, "reason": r} for c, (s, r) in iv.statuses.items()}, "in_planner": iv.in_planner}
            for iv in view.instructions]
    if view.proposal is not None:
        p = view.proposal
        frame["proposal"] = {"id": p.id, "state": p.state, "says": p.says, "robot_part": _shape_json(p.robot_part),
                             "person_part": _shape_json(p.person_part), "in_planner": view.proposal_in_planner,
                             "expires_in_s": max(p.stamp + p.ttl_s - view.stamp, 0.0) if p.state == "open" else None}
    if view.proposal_answer is not None:
        a = view.proposal_answer
        frame["proposal_answer"] = {"id": a.proposal_id, "answer": a.answer, "state": a.state, "reason": a.reason}
    return frame


def kind_catalogue(default_ttl: float) -> list[dict]:
    """How the page shows each instruction kind (its tool button, its legend entry, its colour, the lifetime it
    starts from: the kind's own, else ``default_ttl``), in registry order."""
    return [{"kind": k.name, "label": k.label, "button": k.button, "colour": "#{:02x}{:02x}{:02x}".format(*k.colour),
             "circle": k.shapes.circle, "polygon": k.shapes.polygon, "min_radius": k.shapes.min_radius,
             "max_radius": k.shapes.max_radius if math.isfinite(k.shapes.max_radius) else None,
             "default_ttl_s": k.default_ttl_s if k.default_ttl_s is not None else default_ttl,
             "until_done": k.completion is not None}
            for k in instruction_kinds.all_kinds()]


def map_png(grid: OccupancyGrid) -> bytes:
    """The map as a PNG, image row 0 at the top (free white, blocked dark grey)."""
    image = np.where(grid.free[::-1], 255, 60).astype(np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(image, mode="L").save(buffer, format="PNG", optimize=True)
    return buffer.getvalue()


def map_frame(grid: OccupancyGrid, search) -> dict:
    """Sent once per connection: the map image and the search-cell geometry the frames refer to."""
    height, width = grid.shape
    return {"type": "map", "name": grid.name, "resolution": grid.resolution, "origin": list(map(float, grid.origin)),
            "width_px": width, "height_px": height, "png": base64.b64encode(map_png(grid)).decode("ascii"),
            "origins": {k: list(map(float, v)) for k, v in grid.origins.items()},
            "cells": {"origin": list(map(float, search.origin)), "cell": search.cell, "shape": list(search.shape),
                      "n": search.n_cells, "explorable": pack_bits(search.explorable.ravel()), "hash": search.hash}}
