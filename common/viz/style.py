"""How things look in the recording: colours (RGBA), per-cell layer classes, draw order, line widths.

**Per-cell layers** (explored, claimed, the person's predicted search, reward) are class-id images, one byte a search cell, with
an ``AnnotationContext`` per entity giving each id its colour and alpha (`LAYER_CLASSES`; id 0 is
transparent), so toggling layers in the viewer shows belief and truth separately over the map.
Constant styles are logged once per entity, statically (`common.viz.logger.VizLogger.style`).
"""

from __future__ import annotations

import numpy as np

# Sources by (sign, nature): attractive green shades, repulsive red shades.
SOURCE_COLORS: dict[tuple[str, str], tuple[int, int, int, int]] = {
    ("attractive", "final"): (0, 200, 0, 255),
    ("attractive", "consumable"): (90, 220, 140, 255),
    ("attractive", "cumulative"): (170, 230, 60, 255),
    ("repulsive", "cumulative"): (230, 40, 40, 255),
    ("repulsive", "consumable"): (200, 60, 120, 255),
    ("repulsive", "final"): (150, 20, 20, 255),
}
ROBOT_COLOR = (40, 110, 255, 255)
LASER_COLOR = (255, 60, 60, 255)
TRACK_COLOR = (0, 190, 220, 255)
PARTNER_COLOR = (255, 140, 0, 255)
TRUTH_PERSON_COLOR = (170, 0, 200, 255)
TRUTH_PARTNER_COLOR = (255, 0, 170, 255)
OBJECT_COLOR = (255, 215, 0, 255)
PATH_COLOR = (255, 200, 0, 255)
TREE_COLOR = (120, 120, 160, 110)
# Per-cell layers (module docstring): belief ids are ExplorationMap.explored's bits
# (EXPLORED_BY_ROBOT, _PARTNER, _INSTRUCTION in common.contract.messages), coloured by the highest bit set.
_BELIEF_BITS = (("robot", (60, 120, 255, 130)), ("partner", (255, 150, 40, 130)), ("instruction", (140, 140, 140, 130)))
# Truth ids are Truth.explored's bits: SEEN_BY_ROBOT, SEEN_BY_PERSON (common.contract.messages).
_TRUTH_BITS = (("robot", (0, 190, 90, 120)), ("person", (190, 0, 190, 120)))
TRANSPARENT = (0, 0, 0, 0)
# A perceptually ordered heat ramp (dark purple -> red -> yellow) for the reward.
_HEAT_ANCHORS = np.array([[40, 10, 90], [140, 30, 110], [220, 60, 60], [250, 150, 30], [250, 240, 120]], dtype=np.float64)
HEAT_LEVELS = 64  # reward classes 1..64; finer steps are invisible on a heat map
HEAT_ALPHA = 110  # the map's walls and the belief layers stay readable through it


# The belief of the person's search (theory of mind): the partner's orange, more opaque the likelier.
PARTNER_SEARCHED_LEVELS = 10
PARTNER_SEARCHED_RGB = (255, 150, 40)
PARTNER_SEARCHED_MAX_ALPHA = 170


def _bit_classes(bits) -> list[tuple[int, str, tuple]]:
    classes = [(0, "unexplored", TRANSPARENT)]
    for code in range(1, 2 ** len(bits)):
        names = [name for bit, (name, _) in enumerate(bits) if code >> bit & 1]
        top = max(bit for bit in range(len(bits)) if code >> bit & 1)
        classes.append((code, "+".join(names), bits[top][1]))
    return classes


def heat_palette(levels: int = HEAT_LEVELS) -> np.ndarray:
    """RGBA uint8 [levels, 4] from low to high."""
    position = np.linspace(0.0, len(_HEAT_ANCHORS) - 1, levels)
    low = np.minimum(np.floor(position).astype(int), len(_HEAT_ANCHORS) - 2)
    frac = (position - low)[:, None]
    rgb = _HEAT_ANCHORS[low] * (1 - frac) + _HEAT_ANCHORS[low + 1] * frac
    return np.concatenate([rgb, np.full((levels, 1), HEAT_ALPHA)], axis=1).astype(np.uint8)


def heat_classes(values: np.ndarray, vmax: float, levels: int = HEAT_LEVELS) -> np.ndarray:
    """Class ids uint8: 0 for NaN or values <= 0 (transparent), else 1..levels for (0, vmax]."""
    values = np.nan_to_num(np.asarray(values, dtype=np.float64), nan=0.0)
    ids = np.ceil(np.clip(values / vmax, 0.0, 1.0) * levels).astype(np.uint8)
    return np.where(values > 0, np.maximum(ids, 1), 0).astype(np.uint8)


# entity -> its classes (id, label, rgba), logged once as the entity's AnnotationContext.
LAYER_CLASSES: dict[str, list[tuple[int, str, tuple]]] = {
    "world/map": [(0, "blocked", (70, 70, 70, 255)), (1, "free", (235, 235, 235, 255))],
    "world/belief/explored": _bit_classes(_BELIEF_BITS),
    "world/truth/explored": _bit_classes(_TRUTH_BITS),
    "world/belief/claimed": [(0, "free", TRANSPARENT), (1, "claimed by the person", (230, 159, 0, 150))],
    "world/belief/partner_searched": [(0, "the person probably has not searched here", TRANSPARENT)] + [
        (i, f"searched by the person with p ≤ {i / PARTNER_SEARCHED_LEVELS:.1f}",
         (*PARTNER_SEARCHED_RGB, round(PARTNER_SEARCHED_MAX_ALPHA * i / PARTNER_SEARCHED_LEVELS)))
        for i in range(1, PARTNER_SEARCHED_LEVELS + 1)],
    "world/reward": [(0, "no reward", TRANSPARENT)] + [(i + 1, f"R {i + 1}/{HEAT_LEVELS} of log 2", tuple(int(c) for c in rgba))
                                                      for i, rgba in enumerate(heat_palette())],
}
# Draw order, back to front (Rerun draws higher values on top).
DRAW_ORDER = {"map": -30.0, "reward": -25.0, "truth_explored": -22.0, "belief_explored": -21.0, "partner_searched": -20.5,
              "claimed": -20.0,
              "tree": 5.0, "shapes": 10.0, "path": 15.0, "laser": 20.0, "people": 25.0, "robot": 30.0}
# Line widths and point radii in metres.
LINE_RADIUS, TREE_RADIUS, POINT_RADIUS, PERSON_RADIUS = 0.06, 0.025, 0.05, 0.3
HEADING_ARROW_M = 0.6


def rgba32(colors) -> np.ndarray:
    """Colours (r, g, b, a) as Rerun's packed 0xRRGGBBAA uint32 (its cheapest colour input)."""
    c = np.asarray(colors, dtype=np.uint32).reshape(-1, 4)
    return (c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | c[:, 3]

