"""Division of labour without a central planner (issue 19): the other robots' current paths repel.

Every planner publishes its selected path (latched) on ``keys.planner_path``; a robot of a team
subscribes to ``{ns}/planner/*/path`` and turns each other robot b's latest path P_b (points from
b to its target g_b) into two sources of the paper's kind (DESIGN.md §2.1), both *final*,
*repulsive*, *selection* — they change which end node is chosen, not how the tree grows:

    team-<b>-goal   A_g · exp(-|n - g_b|² / 2σ_g²)               gaussian at b's target
    team-<b>-path   A_p · exp(-d(n, P_b)² / 2σ_p²)               path_proximity: d = distance to the polyline

so C_sel(n) gains Σ_b [s_goal,b(n) + s_path,b(n)] at the end node n: a robot does not pick a
target where another is heading or on its way, and the search reward elsewhere wins (A_p = 10 m, σ_p = 4 m; A_g = 20 m
against w_R · log 2 ≈ 35 m at full reward; σ_g ≈ the detection radius, where two views overlap).
Sources with a path are refreshed in place (the book's version does not change, so another robot's
replanning does not make this one replan) and live ``team_path_ttl`` after the path's stamp: a
robot that drops off stops repelling. An invalid or empty path removes them. Parameters:
``[planner] team_paths, team_goal_amplitude, team_goal_sigma, team_path_amplitude, team_path_sigma,
team_path_ttl``. A path is decimated to ``MAX_PATH_POINTS`` points and only the end nodes within
reach of its box are measured: one other robot costs ~1-2 ms per selection of 5,000 nodes.

    team = TeamPaths(keys, p)
    team.on_path(key, msg, book)     # True if the source set changed (a robot appeared or left)
"""

from __future__ import annotations

import numpy as np

from common.contract.keys import Keys
from common.contract.messages import Path, Shape
from services.planner.sources import Dynamics, ModelParam, Source, SourceModel, make_model, register_model, rectangle


@register_model
class PathProximity(SourceModel):
    """exp(-d² / 2σ²), d = distance to a polyline ``points`` [k, 2] (the shape is only its bounding box)."""

    name = "path_proximity"
    params = (ModelParam("sigma", 2.5, 1e-3, 1e4, "width [m]"),
              ModelParam("cutoff_sigmas", 3.0, 1.0, 20.0, "zero beyond this many sigmas"))

    def __init__(self, points: np.ndarray | None = None, **values):
        super().__init__(**values)
        self.points = np.zeros((1, 2)) if points is None else np.asarray(points, dtype=np.float64).reshape(-1, 2)

    def magnitude(self, shape, xy):
        xy = np.asarray(xy, dtype=np.float64)
        reach = self.reach()
        lo, hi = self.points.min(axis=0) - reach, self.points.max(axis=0) + reach
        near = np.all((xy >= lo) & (xy <= hi), axis=-1)  # only points within reach of the path's box are measured
        out = np.zeros(xy.shape[:-1])
        d = polyline_distance(self.points, xy[near])
        out[near] = np.where(d <= reach, np.exp(-0.5 * (d / self.values["sigma"]) ** 2), 0.0)
        return out

    def reach(self):
        return self.values["sigma"] * self.values["cutoff_sigmas"]


def polyline_distance(points: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Distance from each point [..., 2] to the polyline through ``points`` [k, 2] (k = 1: a point)."""
    a = points[:-1] if len(points) > 1 else points
    b = points[1:] if len(points) > 1 else points
    ab = b - a
    rel = xy[..., None, :] - a
    t = np.clip(np.einsum("...ek,ek->...e", rel, ab) / np.maximum(np.einsum("ek,ek->e", ab, ab), 1e-300), 0.0, 1.0)
    nearest = a + t[..., None] * ab
    return np.min(np.linalg.norm(xy[..., None, :] - nearest, axis=-1), axis=-1)


def _bbox(points: np.ndarray) -> Shape:
    lo, hi = points.min(axis=0), points.max(axis=0)
    return rectangle((float(lo[0]), float(lo[1]), float(hi[0]) + 1e-6, float(hi[1]) + 1e-6))


MAX_PATH_POINTS = 24  # another robot's path is decimated to this many points (its corridor: 23 segments)


class TeamPaths:
    """The other robots' path sources in the planner's `SourceBook` (see the module docstring)."""

    def __init__(self, keys: Keys, p: dict):
        self.keys = keys
        self.p = p
        self.pattern = keys.team_paths
        self.robots: set[str] = set()

    def on_path(self, key: str, msg: Path, book) -> bool:
        rid = self.keys.robot_of(key, "planner_path")
        if rid is None or rid == self.keys.rid:
            return False
        points = np.asarray(msg.points, dtype=np.float64).reshape(-1, 2)
        if not msg.valid or not len(points) or not np.all(np.isfinite(points)):
            return self.drop(rid, book)
        if len(points) > MAX_PATH_POINTS:  # every k-th point and the end: the corridor's cost stays bounded
            keep = np.unique(np.r_[np.linspace(0, len(points) - 1, MAX_PATH_POINTS).round().astype(int), len(points) - 1])
            points = points[keep]
        goal_sid, path_sid = f"team-{rid}-goal", f"team-{rid}-path"
        goal, path = book.get(goal_sid), book.get(path_sid)
        end = Shape("circle", x=float(points[-1, 0]), y=float(points[-1, 1]), r=0.0)
        if goal is None or path is None:
            p = self.p
            book.put(Source(goal_sid, make_model("gaussian", sigma=p["team_goal_sigma"]), "repulsive", "sel", "final",
                            p["team_goal_amplitude"], end, Dynamics("static", t0=msg.stamp, ttl=p["team_path_ttl"]), origin=rid))
            book.put(Source(path_sid, make_model("path_proximity", points=points, sigma=p["team_path_sigma"]), "repulsive",
                            "sel", "final", p["team_path_amplitude"], _bbox(points),
                            Dynamics("static", t0=msg.stamp, ttl=p["team_path_ttl"]), origin=rid))
            self.robots.add(rid)
            return True
        # Refreshed in place: another robot's replanning must not make this one replan.
        goal.shape, goal.dynamics.t0 = end, msg.stamp
        path.model.points, path.shape, path.dynamics.t0 = points, _bbox(points), msg.stamp
        return False

    def drop(self, rid: str, book) -> bool:
        gone = [book.remove(f"team-{rid}-{part}") for part in ("goal", "path")]
        self.robots.discard(rid)
        return any(s is not None for s in gone)
