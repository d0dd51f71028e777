"""The planner's laser obstacles: what the map does not explain is kept a while and planned round."""

from __future__ import annotations

import math

import numpy as np

from common.contract.config import load_config
from common.contract.messages import LaserScan, Pose2D
from services.planner import social
import services.planner.params  # noqa: F401
from services.planner.obstacles import LaserObstacles
from services.planner.srrt import OBSTACLE_REACH_M, SRRTStar, plan_and_select
from tests.test_planner import densified, goal_book, open_grid

P = load_config(None, ["planner.laser_obstacles=true"])["planner"]


def scan_with(ranges) -> LaserScan:
    ranges = np.asarray(ranges, dtype=np.float32)
    inc = math.radians(1.0)
    return LaserScan(stamp=0.0, angle_min=-math.pi / 2, angle_max=-math.pi / 2 + inc * (len(ranges) - 1),
                     angle_increment=inc, range_min=0.1, range_max=30.0, ranges=ranges)


def test_returns_the_map_explains_are_not_obstacles_and_old_ones_are_forgotten():
    grid = open_grid(20.0, 10.0)  # the outside of the map is the wall
    seen = LaserObstacles(grid, P)
    pose = Pose2D(stamp=0.0, x=5.0, y=5.0, theta=0.0)
    ranges = np.full(181, np.inf)
    ranges[90] = 3.0  # straight ahead: a chair at (8, 5), not on the map
    ranges[0] = 4.99  # to the right: the wall at y = 0 (within the tolerance)
    ranges[100] = 9.0  # beyond laser_obstacle_range
    seen.add_scan(scan_with(ranges), pose, 0.0)
    np.testing.assert_allclose(seen.points(0.0), [[8.0, 5.0]], atol=1e-9)
    assert seen.blocks(np.array([[5.0, 5.0], [12.0, 5.0]]), 0.35, 0.0)
    assert not seen.blocks(np.array([[5.0, 6.0], [12.0, 6.0]]), 0.35, 0.0)
    assert len(seen.points(P["laser_obstacle_memory"] + 0.1)) == 0


def test_the_raster_never_exceeds_the_true_distance_and_is_exact_near_obstacles():
    grid = open_grid(20.0, 10.0, walls=[(9.0, 0.0, 10.0, 4.0)])
    planner = SRRTStar(grid, P)
    points = np.array([[5.05, 5.05], [14.3, 7.7], [14.35, 7.75]])
    planner.set_obstacles(points)
    iy, ix = np.mgrid[0:grid.shape[0], 0:grid.shape[1]]
    centres = grid.pixel_center(iy, ix)
    pix = grid.pixel_center(*grid.world_to_pixel(points))  # obstacles count at their pixel's centre
    d_obs = np.hypot(centres[..., None, 0] - pix[:, 0], centres[..., None, 1] - pix[:, 1]).min(axis=-1)
    truth = np.minimum(grid.clearance, d_obs)
    assert np.all(planner.clear <= truth + 1e-6)  # sphere tracing stays safe
    near = d_obs <= OBSTACLE_REACH_M
    np.testing.assert_allclose(planner.clear[near], np.minimum(truth[near], OBSTACLE_REACH_M), atol=1e-5)
    planner.set_obstacles(np.zeros((0, 2)))
    assert planner.clear is planner.map_clear


def test_a_plan_goes_round_an_obstacle_the_map_does_not_have():
    grid = open_grid(20.0, 10.0)
    planner = SRRTStar(grid, P)
    book = goal_book(17.0, 5.0)
    book.put(social.obstacle_source(grid, P))
    # A row of chair legs across the straight way, 5 m long (2.5 m free at either end).
    wall = np.column_stack([np.full(51, 10.0), np.linspace(2.5, 7.5, 51)])
    planner.set_obstacles(wall)
    result = plan_and_select(planner, book, [(3.0, 5.0)], (3.0, 5.0), 0.0, nodes=3000, seed=1)
    path = result.selection.path
    assert np.linalg.norm(path[-1] - [17.0, 5.0]) < 1.0
    dense = densified(path)
    gap = np.hypot(dense[:, None, 0] - wall[None, :, 0], dense[:, None, 1] - wall[None, :, 1]).min()
    assert gap >= planner.r_safe - grid.resolution
    assert np.max(np.abs(dense[:, 1] - 5.0)) > 2.5 + planner.r_safe - 0.2  # it went round an end of the row
