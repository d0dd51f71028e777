"""Search styles of the virtual participant: different people search differently (issue 14).

The belief of the person's search (`services.explorer.partner_belief`) must be measured against
behaviour it was not built from, so the participant (`services.hmi.participant`) has styles:

* ``greedy`` (the default, the participant's original behaviour): the nearest unexplored ground,
  quick(c) = gain(c)/(d(c) + D0) away from the robot (the participant's module docstring);
* ``sweeper``: a systematic person who clears the map in lanes 2r wide, boustrophedon: the target
  is the choosable cell of least sweep key, key(c) = lane·W + (x if the lane is even else W − x),
  lane = ⌊(y − y0)/2r⌋, W the map's width, among the cells showing at least ``SWEEP_MIN_GAIN``
  unexplored cells — walking distance does not matter to them;
* ``wanderer``: walks to a random walkable cell drawn ∝ gain(c) + revisit·mean gain, so also to
  ground already seen (people revisit), keeping it until reached;
* ``plan_follower``: greedy, and from level 2 (the robot's plan shown) it keeps clear of the
  robot and its planned path as much as it can (cooperative = 1 within twice the sight radius):
  the person follows the robot's plan by searching where the plan does not go.

``by_seed`` picks one of the four from the episode's seed (seed mod 4, in the order above).

Speeds: ``constant`` walks at ``participant_speed``; ``paper`` draws a speed for every new target
from N(0.83, 0.12) m/s clipped to [0.5, 1.0] (the paper's participants: mean 0.83 m/s, top 1.0).

    style = resolve_style(cfg["hmi"]["participant_style"], seed)      # "greedy", ...
    target = sweep_target(search, choosable, radius)                    # a compact cell id, or -1
"""

from __future__ import annotations

import math

import numpy as np

STYLES = ("greedy", "sweeper", "wanderer", "plan_follower")
SPEED_MODELS = ("constant", "paper")
PAPER_SPEED_MEAN = 0.83  # m/s, the paper's participants
PAPER_SPEED_SD = 0.12  # m/s: their mean and top speed leave about this spread
PAPER_SPEED_RANGE = (0.5, 1.0)  # m/s: the top is the gamepad's limit
# Cells (~2.5 m² at 0.5 m) a sweeper's target must show: with 1 it chased stray cells behind corners
# across the map in lane order (campus: 2-19 % of the area first seen by the person, idle 45-70 %).
SWEEP_MIN_GAIN = 10
WANDER_REVISIT = 0.5  # of the mean gain, added to every walkable cell's draw weight: seen ground is drawn too
FOLLOWER_COOPERATIVE = 1.0  # the plan follower's wish to stay clear of the robot and its path (the param's top)
FOLLOWER_REACH = 2.0  # the plan follower's clearance, in sight radii


def resolve_style(style: str, seed: int) -> str:
    """The style a participant with this seed searches in (``by_seed``: seed mod 4); unknown: ValueError."""
    if style == "by_seed":
        return STYLES[seed % len(STYLES)]
    if style not in STYLES:
        raise ValueError(f"participant style {style!r}: expected one of {', '.join(STYLES + ('by_seed',))}")
    return style


def mean_speed(speed_model: str, constant: float) -> float:
    """The participant's mean walking speed under ``speed_model`` (for the physical limit)."""
    return PAPER_SPEED_MEAN if speed_model == "paper" else constant


def draw_speed(speed_model: str, constant: float, rng: np.random.Generator) -> float:
    """A walking speed for the next target."""
    if speed_model == "constant":
        return constant
    if speed_model != "paper":
        raise ValueError(f"participant speed model {speed_model!r}: expected one of {', '.join(SPEED_MODELS)}")
    return float(np.clip(rng.normal(PAPER_SPEED_MEAN, PAPER_SPEED_SD), *PAPER_SPEED_RANGE))


def sweep_target(search, choosable: np.ndarray, radius: float) -> int:
    """The sweeper's target: the choosable cell (bool [n_cells]) of least sweep key; -1 if none."""
    cells = np.flatnonzero(choosable)
    if cells.size == 0:
        return -1
    x0, y0, x1, _ = search.grid.bounds
    width = x1 - x0
    x, y = search.centers[cells, 0] - x0, search.centers[cells, 1] - y0
    lane = np.floor(y / (2.0 * radius))
    key = lane * width + np.where(lane % 2 == 0, x, width - x)
    return int(cells[np.argmin(key)])


def wander_target(choosable_walk: np.ndarray, gain: np.ndarray, rng: np.random.Generator) -> int:
    """The wanderer's target: a reachable walkable cell (bool [n_cells]) drawn ∝ gain + revisit·mean gain."""
    cells = np.flatnonzero(choosable_walk)
    if cells.size == 0:
        return -1
    weights = gain[cells] + WANDER_REVISIT * max(float(gain[cells].mean()), 1.0)
    if not math.isfinite(float(weights.sum())) or weights.sum() <= 0:
        return int(rng.choice(cells))
    return int(rng.choice(cells, p=weights / weights.sum()))
