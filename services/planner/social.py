"""The collaborative-search source set (DESIGN.md §2.4-2.5), built from the [planner] parameters.

    search reward R        final, attractive, selection         grid_field, amplitude w_R
    travel                 the connection cost c_conn (metres)   (in the cost itself)
    obstacle proximity     cumulative, repulsive, both           obstacle_proximity (power decay of clearance)
    personal space         cumulative, repulsive, both           gaussian attached to every track
    an instruction         what its kind declares                common.contract.instructions (PlannerSource)

The person's instructions become sources through their kind's `PlannerSource`, declared in the
registry (go to: final, attractive, selection, power decay from the place, and a tree root; pass
through: consumable, attractive, both, uniform; avoid: cumulative, repulsive, both, uniform); a new
planner instruction is a new kind there, nothing here changes::

    book.put(obstacle_source(grid, p))
    book.put(reward_source(field, origin, cell, p))
    book.put(instruction_source(instruction, p))
"""

from __future__ import annotations

import numpy as np

from common.contract import instructions
from common.contract.messages import Instruction, Shape
from common.world.maps import OccupancyGrid
from services.planner.sources import Dynamics, Source, SourceError, make_model, rectangle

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


def _value(value: float | str, p: dict) -> float:
    """A PlannerSource number: given, or the [planner] parameter it names."""
    if isinstance(value, str):
        if value not in p:
            raise SourceError(f"an instruction kind names the planner parameter {value!r}, which does not exist")
        return float(p[value])
    return float(value)


def instruction_source(instruction: Instruction, p: dict) -> Source:
    """The source an instruction of a planner kind becomes: ``<kind>-<id>``, its place, static, its ttl."""
    spec = instructions.kind(instruction.kind).source
    if spec is None:
        raise SourceError(f"instruction kind {instruction.kind!r} is not the planner's (it declares no source)")
    model = make_model(spec.model, **{name: _value(v, p) for name, v in spec.model_params.items()})
    return Source(f"{instruction.kind}-{instruction.id}", model, spec.sign, spec.policy, spec.nature, _value(spec.amplitude, p),
                  instruction.shape, Dynamics("static", t0=instruction.stamp, ttl=instruction.ttl_s), origin=instruction.id)
