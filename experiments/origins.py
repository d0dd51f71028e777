"""Where an experiment's episodes start: the map's named origins, or poses given with the origin's name.

``[experiment] origins`` (``srs experiment --origins``) names the starts of the episodes. A name
alone is one of the map's own origins (a vector world's ``[origins]``, a map_server map's sidecar
``NAME.origins.toml``); ``NAME=x,y[,theta]`` (metres, radians) gives the pose itself, so any map
can be used, a SLAM map of one's own building included. Entries are separated by ``;`` (or ``,``
between names only)::

    --origins A,B,C                          # the map's named origins
    --origins 'A=12,3;B=40,22,1.57'          # poses on a map without named origins
    --origins 'A;D=12,3'                     # both

    origins = parse_origins("A;D=12,3")      # {"A": None, "D": (12.0, 3.0, 0.0)}
    starts = check_origins(cfg, plan)        # {"A": (x, y, theta), "D": ...}, or ValueError naming every bad one

Every start is checked before any episode runs, by the simulator's own reset (`SimCore.reset`) for
each kind of team the plan has: outside the map, inside an obstacle, not connected to the searched
region, too close to a wall for the robot, no room for the partner are errors that name the origin.
Names are part of the episode ids (``<setup>__<origin>__s<seed>``), which are file names: letters,
digits, and single ``-`` / ``_`` between them.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from common.contract.config import parse_numbers

Pose = tuple[float, float, float]

ORIGIN_NAME = re.compile(r"^[A-Za-z0-9]+(?:[-_][A-Za-z0-9]+)*$")
MAX_NAME_LENGTH = 32


def parse_origins(text: str) -> dict[str, Pose | None]:
    """{name: pose, or None for the map's own origin of that name}, in the order given."""
    text = str(text).strip()
    entries = text.split(";") if ("=" in text or ";" in text) else text.split(",")
    origins: dict[str, Pose | None] = {}
    for entry in (e.strip() for e in entries):
        if not entry:
            continue
        name, has_pose, pose_text = (part.strip() for part in entry.partition("="))
        if not ORIGIN_NAME.match(name) or len(name) > MAX_NAME_LENGTH:
            raise ValueError(f"origin name {name!r}: use up to {MAX_NAME_LENGTH} letters and digits, with single '-' "
                             "or '_' between them (the name is part of the episode file names)")
        if name in origins:
            raise ValueError(f"origin {name!r} is given twice")
        origins[name] = _pose(name, pose_text) if has_pose else None
    if not origins:
        raise ValueError("give at least one origin: a name of the map (A,B,C) or NAME=x,y[,theta]")
    return origins


def _pose(name: str, text: str) -> Pose:
    values = parse_numbers(text, (2, 3), f"origin {name!r}: a pose is x,y or x,y,theta (metres, radians)")
    return (values[0], values[1], values[2] if len(values) == 3 else 0.0)


def check_origins(cfg: dict[str, Any], plan) -> dict[str, Pose]:
    """The start pose of every origin of the plan (`experiments.setups.ExperimentPlan`), each tried by the simulator
    for every team the plan has (``plan.teams``: the simulator setups of its setups).

    Raises ValueError listing every origin that cannot be used and why; nothing has run then.
    """
    from common.contract.keys import Keys
    from common.world.map_source import search_grid_for
    from common.world.maps import load_map, origins_sidecar
    from services.sim.core import SimCore

    grid = load_map(plan.world)
    map_server = Path(plan.world).suffix.lower() in (".yaml", ".yml")
    problems, starts = [], {}
    for name in plan.origins:
        pose = plan.poses.get(name)
        if pose is None and name not in grid.origins:
            known = ", ".join(sorted(grid.origins)) or "none"
            sidecar = f", or list it in {origins_sidecar(plan.world)}" if map_server else ""
            problems.append(f"origin {name!r} is not a named origin of map {grid.name!r} (it has {known}): "
                            f"give its pose, {name}=x,y[,theta]{sidecar}")
            continue
        starts[name] = pose if pose is not None else grid.origins[name]
    if starts:
        # The largest team must fit too.
        team = {**cfg["sim"], "robots": max(plan.robots, cfg["sim"]["robots"]), "people": max(plan.people, cfg["sim"]["people"])}
        sim = SimCore(grid, search_grid_for(grid, cfg["search"]), team, cfg["search"], Keys())
        for name, (x, y, theta) in starts.items():
            for team in plan.teams:
                ok, why = sim.reset("", x, y, theta, setup=team, mode="coverage")
                if not ok:
                    problems.append(f"origin {name!r}: {why} (for {team})")
                    break
    if problems:
        raise ValueError(f"map {plan.world}: " + "; ".join(problems))
    return starts
