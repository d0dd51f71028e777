"""Where things are drawn in a run's Rerun recording: the map frame in Rerun's 2D view, the entity tree, the timeline.

**The frame.** The map frame is REP-103 (x right/forward, y up, metres). Rerun's 2D views draw
with y down, like an image. Everything is logged in metres through one function,
`map_to_view`: ``(x, y) -> (x, -y)``; nothing else in the project converts. Images (the occupancy
grid, per-cell layers) are stored top row first (row 0 = highest y, so ``np.flipud`` of our
row-0-is-lowest-y arrays) and placed with a ``Transform3D`` from `image_transform`: translation
= the view position of the image's top-left corner, ``(x0, -(y0 + rows * pixel))``, scale = the
pixel size in metres. So a point at map ``(x, y)`` is drawn at ``(x, -y)`` whether it is a point,
a line or a pixel of an image, and layers from different services line up.

**The entity tree** (all spatial entities under ``world``, which the default blueprint shows in
one Spatial2DView; everything is on the ``sim_time`` timeline, seconds from the message stamp;
the last column is the message whose handler in `common.viz.handlers` draws it):

    world/map                 occupancy grid (class-id image, static)            set_map / MapData
    world/robot/pose          heading arrow                                  Pose2D on robot_pose
    world/robot/footprint     footprint circle                               Pose2D on robot_pose
    world/robot/laser         scan end points in the map frame               LaserScan (+ latest pose, mount pose)
    world/tracks              tracked people, ids as labels, partner highlighted   PeopleTracks
    world/tracks/velocity     velocity arrows                                PeopleTracks
    world/truth/people        true people (separate layer; partner labelled) Truth
    world/truth/robot         true robot pose                                Truth
    world/truth/object        the hidden object (task mode)                  Truth
    world/truth/explored      truly explored cells (heavy)                   Truth
    world/belief/explored     robot's belief: robot / partner / instruction (heavy)   ExplorationMap
    world/belief/claimed      cells claimed by the person (heavy)            ExplorationMap
    world/belief/partner_searched  probability the person searched a cell (theory of mind; heavy)   ExplorationMap
    world/reward              reward R heat map (heavy)                      RewardField
    world/planner/tree        S-RRT* tree edges (heavy)                      PlannerTree
    world/planner/path        selected path                                  Path
    world/planner/sources     source shapes coloured by sign and nature      SourceSet
    world/instructions        active instructions in their kinds' colours    InstructionSet
    plots/progress/{truth,belief,robot,human}                                Truth, ExplorationMap
    plots/planner/{plan_time_ms,nodes}                                       PlannerStats
    events                    text log: episode start/end, found, instructions, e-stops   EpisodeState, Instruction, ...
"""

from __future__ import annotations

import math

import numpy as np

APP_ID = "srs-search"  # every process of a run logs under it, with the run's recording id
TIMELINE = "sim_time"
# The documented entity tree (module docstring), for tests and docs.
ENTITY_PATHS = (
    "world/map", "world/robot/pose", "world/robot/footprint", "world/robot/laser", "world/tracks", "world/tracks/velocity",
    "world/truth/people", "world/truth/robot", "world/truth/object", "world/truth/explored", "world/belief/explored",
    "world/belief/claimed", "world/belief/partner_searched", "world/reward", "world/planner/tree", "world/planner/path", "world/planner/sources",
    "world/instructions", "plots/progress/truth", "plots/progress/belief", "plots/progress/robot", "plots/progress/human",
    "plots/planner/plan_time_ms", "plots/planner/nodes", "events",
)

# The y axis flips between the map frame (y up) and Rerun's 2D view (y down); see the docstring.
_VIEW_FROM_MAP = np.array([1.0, -1.0])


def map_to_view(xy) -> np.ndarray:
    """Map-frame points [..., 2] (metres, y up) to Rerun 2D view coordinates (metres, y down)."""
    return (np.asarray(xy, dtype=np.float64) * _VIEW_FROM_MAP).astype(np.float32)


def image_transform(corner_xy: tuple[float, float], rows: int, pixel: float) -> tuple[list[float], list[float]]:
    """(translation, scale) of the Transform3D placing a top-row-first image whose lower-left corner is at
    map ``corner_xy``, with ``rows`` rows of ``pixel`` metres, so that its pixels cover their map area."""
    x0, y0 = corner_xy
    return [float(x0), float(-(y0 + rows * pixel)), 0.0], [float(pixel), float(pixel), 1.0]


CIRCLE_SEGMENTS = 48  # a circle outline of 48 segments looks round at any zoom a user needs
_CIRCLE_ANGLES = np.linspace(0.0, 2 * math.pi, CIRCLE_SEGMENTS + 1)
_CIRCLE = np.stack([np.cos(_CIRCLE_ANGLES), np.sin(_CIRCLE_ANGLES)], axis=-1)  # closed unit circle


def circle_outline(x: float, y: float, r: float) -> np.ndarray:
    """A closed polyline [CIRCLE_SEGMENTS + 1, 2] (map frame) around the circle of radius r at (x, y)."""
    return _CIRCLE * r + [x, y]


def shape_outline(shape) -> np.ndarray:
    """A closed polyline [k, 2] (map frame) around a `Shape` (circle or polygon)."""
    if shape.kind == "circle":
        return circle_outline(shape.x, shape.y, shape.r)
    points = np.asarray(shape.points, dtype=np.float64).reshape(-1, 2)
    return np.concatenate([points, points[:1]], axis=0) if len(points) else points
