"""The collaborative-search source set (DESIGN.md §2.4-2.5), built from the [planner] parameters.

    search reward R        final, attractive, selection         grid_field, amplitude w_R
    travel                 the connection cost c_conn (metres)   (in the cost itself)
    obstacle proximity     cumulative, repulsive, both           obstacle_proximity (power decay of clearance)
    personal space         cumulative, repulsive, both           gaussian attached to every track
    go to                  final, attractive, selection          power decay, 1/(1 + d/r0) from the place (+ a tree origin)
    pass through           consumable, attractive, both          uniform in the place
    avoid                  cumulative, repulsive, both           uniform in the place

Instruction kinds map to sources through ``INSTRUCTION_SOURCES`` (a new planner instruction is
one more entry)::

    book.put(obstacle_source(grid, p))
    book.put(reward_source(field, origin, cell, p))
    book.put(INSTRUCTION_SOURCES["avoid"](instruction, p))
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from common.contract.messages import Instruction, Shape
from common.world.maps import OccupancyGrid
from services.planner.sources import Dynamics, Source, make_model, rectangle

REWARD_SID = "search-reward"
OBSTACLE_SID = "obstacles"


def obstacle_source(grid: OccupancyGrid, p: dict) -> Source:
    model = make_model("obstacle_proximity", grid=grid, r0=p["obstacle_r0"], k=p["obstacle_k"],
                       reach=p["obstacle_reach"], offset=p["robot_radius"] + p["clearance_margin"])
    return Source(OBSTACLE_SID, model, "repulsive", "both", "cumulative", p["obstacle_amplitude"], rectangle(grid.bounds))


def reward_source(field: np.ndarray, origin, cell: float, p: dict, bounds=None) -> Source:
    """The explorer's search reward R ([ny, nx], row 0 lowest y, origin = centre of cell (0, 0))."""
    model = make_model("grid_field", field=field, origin=origin, cell=cell)
    ny, nx = np.shape(field)
    if bounds is None:
        bounds = (origin[0] - cell / 2, origin[1] - cell / 2, origin[0] + (nx - 0.5) * cell, origin[1] + (ny - 0.5) * cell)
    return Source(REWARD_SID, model, "attractive", "sel", "final", p["w_R"], rectangle(bounds))


def person_source(track_id: int, p: dict) -> Source:
    return Source(f"person-{track_id}", make_model("gaussian", sigma=p["personal_space_sigma"]), "repulsive", "both",
                  "cumulative", p["personal_space_amplitude"], Shape("circle", x=0.0, y=0.0, r=0.0),
                  Dynamics("attached", track_id=track_id))


def _ttl(instruction: Instruction) -> Dynamics:
    return Dynamics("static", t0=instruction.stamp, ttl=instruction.ttl_s)


def go_to_source(instruction: Instruction, p: dict) -> Source:
    return Source(f"go_to-{instruction.id}", make_model("power_decay", r0=p["go_to_r0"], k=1.0, reach=1e5), "attractive", "sel", "final",
                  p["go_to_amplitude"], instruction.shape, _ttl(instruction), origin=instruction.id)


def pass_through_source(instruction: Instruction, p: dict) -> Source:
    return Source(f"pass_through-{instruction.id}", make_model("uniform"), "attractive", "both", "consumable",
                  p["pass_through_amplitude"], instruction.shape, _ttl(instruction), origin=instruction.id)


def avoid_source(instruction: Instruction, p: dict) -> Source:
    return Source(f"avoid-{instruction.id}", make_model("uniform"), "repulsive", "both", "cumulative",
                  p["avoid_amplitude"], instruction.shape, _ttl(instruction), origin=instruction.id)


# The planner's instructions (common.contract.messages.PLANNER_INSTRUCTIONS) and the source each becomes.
INSTRUCTION_SOURCES: dict[str, Callable[[Instruction, dict], Source]] = {
    "go_to": go_to_source,
    "pass_through": pass_through_source,
    "avoid": avoid_source,
}

# Instruction kinds whose place is also a tree origin (a place the robot should reach).
TREE_ORIGIN_KINDS = ("go_to",)
