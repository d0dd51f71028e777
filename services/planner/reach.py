"""Whether the robot can reach a place at all: checked once, when a go-to or pass-through arrives.

A place the robot cannot reach would otherwise be accepted and chased for its whole lifetime (a
go-to's reward beats everything else), so the planner refuses it on its status key instead, with
the reason (`PlannerCore`; the HMI shows it). Three cheap checks on the map, no planning:

* the place's centre is outside the map;
* no pixel of the place has the robot's clearance (``robot_radius + clearance_margin``): it lies
  inside an obstacle or in a gap the robot does not fit through;
* none of those pixels is connected to the robot's free space: the 4-connected components of the
  pixels with that clearance (built once per map), the robot's being those within a steer step of
  it (its tree's first edge may start closer to a wall than the clearance).

::

    reach = Reach(grid, r_safe=0.4, robot_window=2.0)
    point, why = reach.check(shape, robot_xy)   # where the place's tree grows from, or None and why
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
from scipy import ndimage

from common.contract.messages import Shape
from common.world.maps import OccupancyGrid

OUTSIDE = "unreachable: the place is outside the map"
NO_ROOM = "unreachable: no free space the robot fits in inside the place (an obstacle or too narrow)"
NOT_CONNECTED = "unreachable: the place is not connected to the robot's free space"
FOUR_CONNECTED = ndimage.generate_binary_structure(2, 1)


class Reach:
    """The map's free space the robot fits in, split into the parts it can drive between."""

    def __init__(self, grid: OccupancyGrid, r_safe: float, robot_window: float):
        self.grid = grid
        self.r_safe = float(r_safe)
        self.robot_window = float(robot_window)

    @cached_property
    def labels(self) -> np.ndarray:
        """Component id per pixel (0: the robot does not fit there)."""
        labels, _ = ndimage.label(np.asarray(self.grid.clearance) >= self.r_safe, structure=FOUR_CONNECTED)
        return labels

    def fitting_points(self, shape: Shape) -> np.ndarray:
        """Where in the place the robot fits: its centre first if it fits there, then its pixel centres, most clearance first."""
        centre = np.array(shape.centroid())
        x0, y0, x1, y1 = (shape.x - shape.r, shape.y - shape.r, shape.x + shape.r, shape.y + shape.r) \
            if shape.kind == "circle" else (*shape.points.min(axis=0), *shape.points.max(axis=0))
        # Only the map's pixels can hold the robot: a place of 5 km around a wall would be 10^10 points.
        bx0, by0, bx1, by1 = self.grid.bounds
        x0, y0, x1, y1 = max(x0, bx0), max(y0, by0), min(x1, bx1), min(y1, by1)
        xs = np.arange(x0, x1 + 1e-9, self.grid.resolution)
        ys = np.arange(y0, y1 + 1e-9, self.grid.resolution)
        pts = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
        pts = pts[shape.contains(pts)] if len(pts) else pts
        clear = self.grid.clearance_at(pts)
        keep = clear >= self.r_safe
        pts = pts[keep][np.argsort(-clear[keep], kind="stable")]
        if self.grid.clearance_at(centre) >= self.r_safe:
            pts = np.vstack([centre, pts])
        return pts

    def robot_labels(self, robot_xy) -> np.ndarray:
        """The components within ``robot_window`` of the robot."""
        g = self.grid
        (iy, ix) = (int(v) for v in g.world_to_pixel(np.asarray(robot_xy, dtype=float)))
        k = int(np.ceil(self.robot_window / g.resolution))
        y0, x0 = max(iy - k, 0), max(ix - k, 0)
        window = self.labels[y0:max(iy + k + 1, 0), x0:max(ix + k + 1, 0)]
        if window.size == 0:
            return np.zeros(0, dtype=self.labels.dtype)
        wy, wx = np.mgrid[y0:y0 + window.shape[0], x0:x0 + window.shape[1]]
        near = (wy - iy) ** 2 + (wx - ix) ** 2 <= k * k
        found = np.unique(window[near])
        return found[found > 0]

    def check(self, shape: Shape, robot_xy=None) -> tuple[np.ndarray | None, str]:
        """(the place's point with the most clearance the robot can reach, '') or (None, why not).

        Without the robot's position only the map is checked (outside, no room).
        """
        if not bool(self.grid.in_bounds(np.array(shape.centroid()))):
            return None, OUTSIDE
        points = self.fitting_points(shape)
        if len(points) == 0:
            return None, NO_ROOM
        if robot_xy is None:
            return points[0], ""
        iy, ix = self.grid.world_to_pixel(points)
        connected = np.isin(self.labels[iy, ix], self.robot_labels(robot_xy))
        if not connected.any():
            return None, NOT_CONNECTED
        return points[int(np.argmax(connected))], ""
