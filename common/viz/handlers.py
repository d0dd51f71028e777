"""One handler per bus message type, registered by the message class's name: what each message draws.

`VizLogger.log(key, msg, stamp)` (common.viz.logger) looks the message's class name up in
`HANDLERS` and calls ``handler(viz, key, msg, stamp)``; a type without a handler (Clock, Twist,
Odometry, ...) is counted as ``ignored``. Drawing a new message type is one function here::

    @handles("Path")
    def _log_path(viz, key, msg, stamp):
        viz.style(entity, lambda: ...)            # constant colours, radii, draw order: once, statically
        viz.emit(entity, stamp, rate_hz, lambda: viz.log_entity(entity, archetype), digest=...)

``viz`` is the process's `VizLogger`; a handler draws only through its methods (``emit``,
``style``, ``scalar``, ``event``, ``cell_image``, ``needs_grid``, ``log_entity``) with the rerun
module ``viz.rr``, reads ``viz.params`` ([viz]), ``viz.keys`` and ``viz.grid``, counts what it
skips in ``viz.counters``, keeps what it must remember between messages in ``viz.handler_state``,
and raises `VizError` for a message it cannot draw (the logger counts and reports it). Geometry is computed inside the ``emit`` closures,
so only when the entity is actually logged. The entities are those of `common.viz.frame`.
"""

from __future__ import annotations

import math
import zlib
from typing import Any, Callable

import numpy as np

from common.contract import instructions
from common.contract.messages import (EXPLORED_BY_INSTRUCTION, EXPLORED_BY_PARTNER, EXPLORED_BY_ROBOT, PROBABILITY_SCALE,
                                      SEEN_BY_PERSON, SEEN_BY_ROBOT)
from common.viz import VizError
from common.viz.frame import circle_outline, map_to_view, shape_outline
from common.viz.style import (DRAW_ORDER, HEADING_ARROW_M, LASER_COLOR, LINE_RADIUS, OBJECT_COLOR,
                              PARTNER_COLOR, PARTNER_SEARCHED_LEVELS, PATH_COLOR, PERSON_RADIUS, POINT_RADIUS, ROBOT_COLOR, SOURCE_COLORS, TRACK_COLOR,
                              TREE_COLOR, TREE_RADIUS, TRUTH_PARTNER_COLOR, TRUTH_PERSON_COLOR, heat_classes, rgba32)

# handler(viz, key, msg, stamp), viz being the calling common.viz.logger.VizLogger
Handler = Callable[[Any, str, Any, float], None]
HANDLERS: dict[str, Handler] = {}


def handles(message_name: str) -> Callable[[Handler], Handler]:
    """Register a handler ``fn(viz, key, msg, stamp)`` for a message class (by its name)."""
    def register(fn: Handler) -> Handler:
        HANDLERS[message_name] = fn
        return fn
    return register


# Source models defined over the whole map: their shape is the map's outline, which says nothing
# (the search reward is drawn as world/reward, obstacle proximity is the map itself).
MAP_WIDE_MODELS = ("grid_field", "obstacle_proximity")


def _digest(*arrays: np.ndarray) -> int:
    crc = 0
    for array in arrays:
        crc = zlib.crc32(np.ascontiguousarray(array).view(np.uint8), crc)
    return crc


# --- the robot -----------------------------------------------------------------------------------
# Styles (colours, radii, draw order) are logged once, statically; frames carry only geometry,
# which is 3-8x cheaper per call than full archetypes (bench/bench_viz.py).

@handles("Pose2D")
def _log_pose(viz, key: str, msg, stamp: float) -> None:
    if key != viz.keys.robot_pose:
        viz.counters["ignored"] += 1
        return
    viz.handler_state["robot_pose"] = msg  # places the scans
    rr, rate = viz.rr, viz.params["light_max_hz"]
    viz.style("world/robot/pose", lambda: rr.Arrows2D.from_fields(colors=rgba32([ROBOT_COLOR]), radii=LINE_RADIUS,
                                                                  draw_order=DRAW_ORDER["robot"]))
    viz.style("world/robot/footprint", lambda: rr.LineStrips2D.from_fields(colors=rgba32([ROBOT_COLOR]), radii=LINE_RADIUS,
                                                                           draw_order=DRAW_ORDER["robot"]))
    viz.emit("world/robot/pose", stamp, rate, lambda: viz.log_entity("world/robot/pose", rr.Arrows2D.from_fields(
        origins=map_to_view([[msg.x, msg.y]]),
        vectors=map_to_view(HEADING_ARROW_M * np.array([[math.cos(msg.theta), math.sin(msg.theta)]])))))
    viz.emit("world/robot/footprint", stamp, rate, lambda: viz.log_entity("world/robot/footprint", rr.LineStrips2D.from_fields(
        strips=[map_to_view(circle_outline(msg.x, msg.y, viz.params["footprint_radius"]))])))


@handles("LaserScan")
def _log_scan(viz, key: str, msg, stamp: float) -> None:
    pose = viz.handler_state.get("robot_pose")
    if pose is None:
        viz.counters["scan_without_pose"] += 1
        return
    rr = viz.rr
    viz.style("world/robot/laser", lambda: rr.Points2D.from_fields(colors=rgba32([LASER_COLOR]), radii=POINT_RADIUS,
                                                                   draw_order=DRAW_ORDER["laser"]))

    def draw() -> None:
        step = viz.params["scan_decimation"]
        ranges = np.asarray(msg.ranges[::step], dtype=np.float64)
        angles = msg.angles()[::step]
        hit = msg.valid_returns()[::step]
        ranges, angles = ranges[hit], angles[hit]
        # laser frame -> base frame (mount pose) -> map frame (the robot pose when the scan arrived)
        lx = msg.mount_x + ranges * np.cos(angles + msg.mount_theta)
        ly = msg.mount_y + ranges * np.sin(angles + msg.mount_theta)
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        points = map_to_view(np.stack([pose.x + c * lx - s * ly, pose.y + s * lx + c * ly], axis=-1))
        viz.log_entity("world/robot/laser", rr.Points2D.from_fields(positions=points))
    viz.emit("world/robot/laser", stamp, viz.params["light_max_hz"], draw)


# --- people ----------------------------------------------------------------------------------------

@handles("PeopleTracks")
def _log_tracks(viz, key: str, msg, stamp: float) -> None:
    if msg.frame_id != "map":
        viz.counters["tracks_not_in_map_frame"] += 1
        return
    rr = viz.rr
    viz.style("world/tracks", lambda: rr.Points2D.from_fields(draw_order=DRAW_ORDER["people"]))
    viz.style("world/tracks/velocity", lambda: rr.Arrows2D.from_fields(radii=LINE_RADIUS, draw_order=DRAW_ORDER["people"]))

    def draw() -> None:
        tracks = msg.tracks
        xy = map_to_view(np.array([[t.x, t.y] for t in tracks], dtype=np.float64).reshape(-1, 2))
        velocity = map_to_view(np.array([[t.vx, t.vy] for t in tracks], dtype=np.float64).reshape(-1, 2))
        partner = np.array([t.partner or t.track_id == msg.partner_id for t in tracks], dtype=bool)
        colors = np.where(partner, rgba32([PARTNER_COLOR])[0], rgba32([TRACK_COLOR])[0]).astype(np.uint32)
        labels = [f"{'partner ' if p else ''}#{t.track_id}{'' if t.state == 'confirmed' else ' ' + t.state}"
                  for t, p in zip(tracks, partner)]
        radii = np.where(partner, PERSON_RADIUS * 1.3, PERSON_RADIUS).astype(np.float32)
        viz.log_entity("world/tracks", rr.Points2D.from_fields(positions=xy, colors=colors, radii=radii, labels=labels))
        viz.log_entity("world/tracks/velocity", rr.Arrows2D.from_fields(origins=xy, vectors=velocity, colors=colors))
    viz.emit("world/tracks", stamp, viz.params["light_max_hz"], draw)


# --- the simulator's truth and the episode -------------------------------------------------------------

@handles("Truth")
def _log_truth(viz, key: str, msg, stamp: float) -> None:
    rr, rate = viz.rr, viz.params["light_max_hz"]
    viz.style("world/truth/people", lambda: rr.Points2D.from_fields(radii=PERSON_RADIUS * 0.6, draw_order=DRAW_ORDER["people"]))

    def draw_people() -> None:
        people = msg.people
        viz.log_entity("world/truth/people", rr.Points2D.from_fields(
            positions=map_to_view(np.array([[p.x, p.y] for p in people], dtype=np.float64).reshape(-1, 2)),
            colors=rgba32([TRUTH_PARTNER_COLOR if p.is_partner else TRUTH_PERSON_COLOR for p in people]),
            labels=[f"true {p.pid}" for p in people]))
    viz.emit("world/truth/people", stamp, rate, draw_people)
    if msg.robot is not None:
        robot = msg.robot
        viz.style("world/truth/robot", lambda: rr.Arrows2D.from_fields(colors=rgba32([TRUTH_PERSON_COLOR]),
                                                                       radii=LINE_RADIUS / 2, draw_order=DRAW_ORDER["robot"]))
        viz.emit("world/truth/robot", stamp, rate, lambda: viz.log_entity("world/truth/robot", rr.Arrows2D.from_fields(
            origins=map_to_view([[robot.x, robot.y]]),
            vectors=map_to_view(HEADING_ARROW_M * np.array([[math.cos(robot.theta), math.sin(robot.theta)]])))))
    if msg.object_xy.size == 2:
        obj = map_to_view(msg.object_xy.reshape(1, 2))
        viz.emit("world/truth/object", stamp, rate, lambda: viz.log_entity("world/truth/object", rr.Points2D(
            obj, colors=rgba32([OBJECT_COLOR]), radii=0.4, labels=["object"], draw_order=DRAW_ORDER["robot"])),
            digest=_digest(obj))
    for name, value in (("truth", msg.progress), ("robot", msg.robot_fraction), ("human", msg.human_fraction)):
        viz.scalar(f"plots/progress/{name}", stamp, value)
    explored = np.asarray(msg.explored)
    if viz.needs_grid("Truth", key, msg, stamp, msg.grid_hash, explored):
        return
    ids = (explored & (SEEN_BY_ROBOT | SEEN_BY_PERSON)).astype(np.uint8)
    viz.emit("world/truth/explored", stamp, viz.params["heavy_max_hz"],
             lambda: viz.cell_image("world/truth/explored", ids, DRAW_ORDER["truth_explored"]), digest=_digest(explored))


@handles("EpisodeState")
def _log_episode(viz, key: str, msg, stamp: float) -> None:
    state = (msg.episode_id, msg.phase, msg.found)
    previous = viz.handler_state.get("episode", ())
    if state == previous:
        return
    viz.handler_state["episode"] = state
    if not previous or previous[:2] != state[:2]:
        viz.event(stamp, f"episode {msg.episode_id} {msg.phase}: {msg.setup}, {msg.mode} mode, world {msg.world}, "
                         f"origin {msg.origin}, seed {msg.seed}")
    if msg.found and (not previous or not previous[2]):
        viz.event(stamp, f"object found by {msg.found_by or '?'} at t = {msg.found_time:.1f} s "
                         f"(progress {100 * msg.progress:.1f} %)", level="WARN")


# --- exploration -----------------------------------------------------------------------------------

@handles("ExplorationMap")
def _log_exploration(viz, key: str, msg, stamp: float) -> None:
    viz.scalar("plots/progress/belief", stamp, msg.progress)
    explored, claimed = np.asarray(msg.explored), np.asarray(msg.claimed)
    if viz.needs_grid("ExplorationMap", key, msg, stamp, msg.grid_hash, explored):
        return
    ids = (explored & (EXPLORED_BY_ROBOT | EXPLORED_BY_PARTNER | EXPLORED_BY_INSTRUCTION)).astype(np.uint8)
    heavy = viz.params["heavy_max_hz"]
    viz.emit("world/belief/explored", stamp, heavy,
             lambda: viz.cell_image("world/belief/explored", ids, DRAW_ORDER["belief_explored"]), digest=_digest(explored))
    if claimed.size == explored.size:
        claimed_ids = (claimed != 0).astype(np.uint8)
        viz.emit("world/belief/claimed", stamp, heavy,
                 lambda: viz.cell_image("world/belief/claimed", claimed_ids, DRAW_ORDER["claimed"]), digest=_digest(claimed))
    searched = np.asarray(msg.partner_searched)
    if searched.size == explored.size:  # theory of mind: q_h in tenths, 0 (transparent) where it is 0
        searched_ids = heat_classes(searched / PROBABILITY_SCALE, 1.0, PARTNER_SEARCHED_LEVELS)
        viz.emit("world/belief/partner_searched", stamp, heavy,
                 lambda: viz.cell_image("world/belief/partner_searched", searched_ids, DRAW_ORDER["partner_searched"]),
                 digest=_digest(searched_ids))


@handles("RewardField")
def _log_reward(viz, key: str, msg, stamp: float) -> None:
    reward = np.asarray(msg.reward)
    if viz.needs_grid("RewardField", key, msg, stamp, msg.grid_hash, reward):
        return
    ids = heat_classes(reward, math.log(2.0))  # R is in [0, log 2] (DESIGN.md §2.4)
    viz.emit("world/reward", stamp, viz.params["heavy_max_hz"],
             lambda: viz.cell_image("world/reward", ids, DRAW_ORDER["reward"]), digest=_digest(ids))


# --- planning --------------------------------------------------------------------------------------

@handles("PlannerTree")
def _log_tree(viz, key: str, msg, stamp: float) -> None:
    nodes = np.asarray(msg.nodes, dtype=np.float64).reshape(-1, 2)
    parents = np.asarray(msg.parents)
    if parents.shape != (len(nodes),):
        raise VizError(f"{key}: {len(nodes)} nodes but {parents.size} parent indices")
    rr = viz.rr
    viz.style("world/planner/tree", lambda: rr.LineStrips2D.from_fields(colors=rgba32([TREE_COLOR]), radii=TREE_RADIUS,
                                                                        draw_order=DRAW_ORDER["tree"]))

    def draw() -> None:
        child = np.flatnonzero((parents >= 0) & (parents < len(nodes)))
        limit = viz.params["tree_max_edges"]
        if child.size > limit:
            child = child[np.linspace(0, child.size - 1, limit).astype(np.int64)]
        segments = map_to_view(np.stack([nodes[child], nodes[parents[child]]], axis=1))  # [edges, 2 points, xy]
        viz.log_entity("world/planner/tree", rr.LineStrips2D.from_fields(strips=segments))
    viz.emit("world/planner/tree", stamp, viz.params["heavy_max_hz"], draw, digest=_digest(msg.nodes, parents))


@handles("Path")
def _log_path(viz, key: str, msg, stamp: float) -> None:
    points = map_to_view(np.asarray(msg.points, dtype=np.float64).reshape(-1, 2))
    label = f"{msg.goal_kind or 'path'} {msg.length_m:.1f} m" + ("" if msg.valid else " (invalid)")
    rr = viz.rr
    viz.style("world/planner/path", lambda: rr.LineStrips2D.from_fields(colors=rgba32([PATH_COLOR]), radii=LINE_RADIUS * 1.5,
                                                                        draw_order=DRAW_ORDER["path"]))
    viz.emit("world/planner/path", stamp, viz.params["light_max_hz"],
             lambda: viz.log_entity("world/planner/path", rr.LineStrips2D.from_fields(strips=[points], labels=[label])),
             digest=_digest(points, np.frombuffer(label.encode(), np.uint8)))


def _shapes_digest(items) -> int:
    return zlib.crc32(repr(items).encode())


@handles("SourceSet")
def _log_sources(viz, key: str, msg, stamp: float) -> None:
    drawn = [s for s in msg.sources if s.model not in MAP_WIDE_MODELS and (s.shape.kind == "polygon" or s.shape.r > 0)]
    outlines = [shape_outline(s.shape) for s in drawn]
    strips = [map_to_view(o) for o in outlines]
    colors = rgba32([SOURCE_COLORS.get((s.sign, s.nature), (200, 200, 200, 255)) for s in drawn])
    labels = [f"{s.sid} ({s.model}, {s.nature})" for s in drawn]
    rr = viz.rr
    viz.style("world/planner/sources", lambda: rr.LineStrips2D.from_fields(radii=LINE_RADIUS, draw_order=DRAW_ORDER["shapes"]))
    viz.emit("world/planner/sources", stamp, viz.params["light_max_hz"], lambda: viz.log_entity(
        "world/planner/sources", rr.LineStrips2D.from_fields(strips=strips, colors=colors, labels=labels)),
        digest=_shapes_digest([(label, o.round(3).tolist()) for label, o in zip(labels, outlines)]))


@handles("PlannerStats")
def _log_planner_stats(viz, key: str, msg, stamp: float) -> None:
    viz.scalar("plots/planner/plan_time_ms", stamp, 1e3 * msg.plan_time_s)
    viz.scalar("plots/planner/nodes", stamp, float(msg.nodes))
    if msg.status != viz.handler_state.get("planner_status", ""):
        viz.handler_state["planner_status"] = msg.status
        viz.event(stamp, f"planner: {msg.status or 'no status'}", level="INFO" if msg.status == "ok" else "WARN")


# --- instructions and safety ----------------------------------------------------------------------

@handles("InstructionSet")
def _log_instructions(viz, key: str, msg, stamp: float) -> None:
    active = msg.instructions
    outlines = [shape_outline(i.shape) for i in active]
    strips = [map_to_view(o) for o in outlines]
    kinds = [instructions.kind(i.kind) for i in active]  # each kind's colour and label (common.contract.instructions)
    colors = rgba32([(*k.colour, 255) for k in kinds])
    labels = [f"{k.label} ({i.id}, {_lifetime(i, stamp)})" for k, i in zip(kinds, active)]
    rr = viz.rr
    viz.style("world/instructions", lambda: rr.LineStrips2D.from_fields(radii=LINE_RADIUS * 1.5, draw_order=DRAW_ORDER["shapes"]))
    viz.emit("world/instructions", stamp, viz.params["light_max_hz"], lambda: viz.log_entity(
        "world/instructions", rr.LineStrips2D.from_fields(strips=strips, colors=colors, labels=labels)),
        digest=_shapes_digest([(label, o.round(3).tolist()) for label, o in zip(labels, outlines)]))


def _lifetime(instruction, now: float) -> str:
    """What is left of an instruction's life, as the page says it."""
    if instruction.ttl_s <= 0:
        return "until done or cancelled"
    return f"{max(instruction.stamp + instruction.ttl_s - now, 0.0):.0f} s left"


@handles("Instruction")
def _log_instruction(viz, key: str, msg, stamp: float) -> None:
    x, y = msg.shape.centroid()
    viz.event(stamp, f"instruction {msg.op} {msg.kind} {msg.id} at ({x:.1f}, {y:.1f}) from {msg.hid}")


@handles("InstructionStatus")
def _log_instruction_status(viz, key: str, msg, stamp: float) -> None:
    reason = f": {msg.reason}" if msg.reason else ""
    viz.event(stamp, f"{msg.consumer} {msg.state} instruction {msg.instruction_id}{reason}",
              level="WARN" if msg.state in ("refused", "unreachable") else "INFO")


@handles("EStop")
def _log_estop(viz, key: str, msg, stamp: float) -> None:
    what = "E-STOP latched" if msg.latched else "e-stop released"
    viz.event(stamp, f"{what} by {msg.source or '?'}{': ' + msg.reason if msg.reason else ''}",
              level="ERROR" if msg.latched else "INFO")


@handles("MapData")
def _log_map_data(viz, key: str, msg, stamp: float) -> None:
    from common.world.map_source import map_from_message

    if viz.grid is None:
        viz.set_map(map_from_message(msg))
