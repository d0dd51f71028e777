"""OMPL's RRTstar on one of our maps, for side-by-side numbers (optional: ``pip install ompl``).

The same clearance raster decides validity (a state is valid where the robot fits: clearance >=
r_safe), motions are checked every map pixel like our sphere tracing, the objective is path
length, and the planner grows until it holds ``nodes`` vertices (polled every 10 ms: RRTstar keeps
its tree between ``solve`` calls)::

    from bench.ompl_peer import ompl_available, rrtstar
    if ompl_available():
        run = rrtstar(grid, r_safe=0.4, start=(1, 1), goal=(40, 12), nodes=2000, range_m=2.0)
        run.time_s, run.vertices, run.length_m   # length_m None without an exact solution
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from common.world.maps import OccupancyGrid

POLL_S = 0.01
GIVE_UP_S = 30.0


@dataclass
class OmplRun:
    time_s: float
    vertices: int
    length_m: float | None  # None: no exact solution (the goal was not reached)


def ompl_available() -> bool:
    try:
        import ompl  # noqa: F401
    except ImportError:
        return False
    return True


_seeded = False


def rrtstar(grid: OccupancyGrid, r_safe: float, start, goal, nodes: int, range_m: float, seed: int = 1) -> OmplRun:
    """One RRTstar plan; ``seed`` seeds OMPL's generator at the first call of the process (OMPL allows one seed)."""
    global _seeded
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    clear = grid.clearance
    ox, oy = grid.origin
    res = grid.resolution
    h, w = clear.shape

    def valid(state) -> bool:
        ix, iy = int((state[0] - ox) / res), int((state[1] - oy) / res)
        return bool(0 <= ix < w and 0 <= iy < h and clear[iy, ix] >= r_safe)  # a numpy bool is a bad_cast in C++

    ou.setLogLevel(ou.LOG_WARN)
    if not _seeded:
        ou.RNG.setSeed(max(int(seed), 1))  # OMPL refuses seed 0
        _seeded = True
    space = ob.RealVectorStateSpace(2)
    bounds = ob.RealVectorBounds(2)
    x0, y0, x1, y1 = grid.bounds
    bounds.setLow(0, x0); bounds.setHigh(0, x1); bounds.setLow(1, y0); bounds.setHigh(1, y1)  # noqa: E702
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    # Motion checks every map pixel (the fraction is of the space's extent), like our sphere tracing.
    si.setStateValidityCheckingResolution(res / max(x1 - x0, y1 - y0))
    s, g = space.allocState(), space.allocState()
    s[0], s[1] = float(start[0]), float(start[1])
    g[0], g[1] = float(goal[0]), float(goal[1])
    ss.setStartAndGoalStates(s, g)
    planner = og.RRTstar(si)
    planner.setRange(range_m)
    ss.setPlanner(planner)
    ss.setup()
    t0 = time.perf_counter()
    while True:
        ss.solve(POLL_S)
        data = ob.PlannerData(si)
        planner.getPlannerData(data)
        if data.numVertices() >= nodes or time.perf_counter() - t0 > GIVE_UP_S:
            break
    elapsed = time.perf_counter() - t0
    length = ss.getSolutionPath().length() if ss.haveExactSolutionPath() else None
    return OmplRun(time_s=elapsed, vertices=int(data.numVertices()), length_m=length)
