"""The simulator's checkpoint: everything a restarted simulator needs to resume the running episode.

A checkpoint holds the episode (ids, run, setup, seed, timeout, phase, result), the time and step
count, the robot (pose, speed, collisions), every person (positions, velocities, headings, gait,
walkers' routes), the explored truth and first-seen times and bits, the commands in force and the
state of both random generators, so that a simulator resumed from it continues exactly as the
one that wrote it would have, given the same commands (`tests/test_sim_recovery.py` checks this
bit for bit). It is one ``.npz`` written to a temporary file and renamed over the old one, so a
crash mid-write leaves the previous checkpoint::

    store = CheckpointStore(checkpoint_path(state_dir, "r1", launch_id))
    store.save(capture(core, launch_id))
    checkpoint = store.load()              # Checkpoint or None (missing: None; unreadable: CheckpointError)
    problem = resume(core, checkpoint)     # '' when resumed, else why not (then see `abort_from`)

A checkpoint that cannot be resumed (another map, another [sim] configuration, a layout this build
does not read) still names its episode: `abort_from` makes the core end that episode explicitly
(finished, ``ended = "aborted: ..."``), so whoever waits for it gets a clear outcome.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common.runtime.state_files import state_folder, write_npz_atomically
from services.sim.people import People
from services.sim.robot import Robot

CHECKPOINT_FORMAT = 1
# [sim] parameters that do not change what a resumed world is (how fast it runs, where files go).
NOT_IN_FINGERPRINT = ("speed", "state_dir", "checkpoint_period", "recover", "world")


class CheckpointError(ValueError):
    """A checkpoint file that cannot be read at all."""


@dataclass
class Checkpoint:
    header: dict[str, Any]  # scalars, generator states, the episode's identity (JSON in the file)
    arrays: dict[str, np.ndarray]


def checkpoint_path(state_dir: str, robot_id: str, launch_id: str) -> Path:
    """``state_dir`` or ``$SRS_STATE_DIR/sim`` or ``~/.cache/srs-search/sim``, then ``<robot id>-<launch id>.npz``."""
    base = state_folder(state_dir, "sim")
    return base / f"{robot_id}-{launch_id}.npz"


def fingerprint(sim_cfg: dict[str, Any]) -> str:
    """What of [sim] the world depends on: a checkpoint resumes only under the same."""
    kept = {k: v for k, v in sorted(sim_cfg.items()) if k not in NOT_IN_FINGERPRINT}
    return hashlib.sha256(json.dumps(kept, sort_keys=True, default=str).encode()).hexdigest()[:16]


class CheckpointStore:
    """Atomic save and load of a `Checkpoint` at one path."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.writes = 0

    def save(self, checkpoint: Checkpoint) -> None:
        write_npz_atomically(self.path, header=np.array(json.dumps(checkpoint.header, default=_plain)), **checkpoint.arrays)
        self.writes += 1

    def load(self) -> Checkpoint | None:
        if not self.path.exists():
            return None
        try:
            with open(self.path, "rb") as handle, np.load(handle, allow_pickle=False) as archive:
                header = json.loads(str(archive["header"]))
                arrays = {name: np.array(archive[name]) for name in archive.files if name != "header"}
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise CheckpointError(f"checkpoint {self.path} is unreadable ({exc})") from None
        if not isinstance(header, dict):
            raise CheckpointError(f"checkpoint {self.path} has no header")
        return Checkpoint(header, arrays)

    def remove(self) -> None:
        """The episode will not be resumed (the simulator stopped cleanly): nothing to leave behind."""
        self.path.unlink(missing_ok=True)


def _plain(value: Any) -> Any:
    """numpy scalars (a counter, a collision count) as the Python numbers JSON knows."""
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"a checkpoint cannot hold {type(value).__name__}")


# --- the core <-> a checkpoint -------------------------------------------------------------------

EPISODE_FIELDS = ("run_id", "episode_number", "episode_id", "phase", "mode", "setup", "origin_label", "seed", "timeout",
                  "t_start", "found", "found_by", "found_time", "ended", "object_cell", "progress_at_start",
                  "min_robot_person_distance", "t", "steps", "speed", "_seen_count")


def capture(core, launch_id: str) -> Checkpoint:
    """Everything of ``core`` (a `services.sim.core.SimCore`) a resumed simulator needs."""
    header: dict[str, Any] = {"format": CHECKPOINT_FORMAT, "launch_id": launch_id, "grid_hash": core.search.hash,
                              "config": fingerprint(core.cfg), "world": core.grid.name}
    header.update({name: getattr(core, name) for name in EPISODE_FIELDS})
    header.update(robot_cmd=list(core._robot_cmd), human_cmd=list(core._human_cmd), counters=dict(core.counters),
                  driven_until=core._driven_until, noise_rng=core._noise_rng.bit_generator.state,
                  obs_memo={agent: [list(square), cell, list(xy)] for agent, (square, cell, xy) in core._obs_memo.items()})
    arrays = {"explored": core.explored, "first_seen_time": core.first_seen_time, "first_seen_by": core.first_seen_by}
    robot = core.robot
    header["robot"] = None if robot is None else {
        "pose": [robot.x, robot.y, robot.theta], "v": robot.v, "w": robot.w, "in_contact": robot.in_contact,
        "collisions": robot.collisions}
    people = core.people
    header["people"] = None if people is None else {
        "pids": list(people.pids), "has_partner": people.has_partner, "route_index": list(people.route_index),
        "rng": people.rng.bit_generator.state}
    if people is not None:
        arrays.update(people_pos=people.pos, people_vel=people.vel, people_heading=people.heading,
                      people_phase=people.phase, walker_preferred=people.preferred,
                      walker_since_progress=people.since_progress,
                      route_lengths=np.array([len(r) for r in people.routes], dtype=np.int64),
                      routes=np.concatenate(people.routes) if people.routes else np.zeros((0, 2)))
    return Checkpoint(header, arrays)


def why_not(core, checkpoint: Checkpoint, launch_id: str) -> str:
    """'' if ``checkpoint`` can be resumed by ``core``, else why not."""
    h = checkpoint.header
    if h.get("format") != CHECKPOINT_FORMAT:
        return f"checkpoint format {h.get('format')!r}, this build reads {CHECKPOINT_FORMAT}"
    if h.get("launch_id") != launch_id:
        return "it was written by another launch"
    if h.get("grid_hash") != core.search.hash:
        return f"it is for another map ({h.get('world')!r})"
    if h.get("config") != fingerprint(core.cfg):
        return "the [sim] configuration changed since it was written"
    return ""


def resume(core, checkpoint: Checkpoint, launch_id: str) -> str:
    """Put ``core`` back where the checkpoint left it; '' when done, else why not (the core is unchanged)."""
    problem = why_not(core, checkpoint, launch_id)
    if problem:
        return problem
    h, a = checkpoint.header, checkpoint.arrays
    try:
        robot = None
        if h["robot"] is not None:
            r = h["robot"]
            robot = Robot(core.grid, core.clearance_px, core.limits, r["pose"])
            robot.v, robot.w, robot.in_contact, robot.collisions = r["v"], r["w"], r["in_contact"], r["collisions"]
        people = None
        if h["people"] is not None:
            p = h["people"]
            rng = np.random.default_rng()
            rng.bit_generator.state = p["rng"]
            people = People(core.grid, core.clearance_px, core.cfg, rng)
            people.pos, people.vel = a["people_pos"].copy(), a["people_vel"].copy()
            people.heading, people.phase = a["people_heading"].copy(), a["people_phase"].copy()
            people.pids, people.has_partner, people.route_index = list(p["pids"]), p["has_partner"], list(p["route_index"])
            people.preferred, people.since_progress = a["walker_preferred"].copy(), a["walker_since_progress"].copy()
            ends = np.cumsum(a["route_lengths"])
            people.routes = [a["routes"][end - n:end].copy() for n, end in zip(a["route_lengths"], ends)]
        noise = np.random.default_rng()
        noise.bit_generator.state = h["noise_rng"]
        explored, first_time, first_by = (a[k].copy() for k in ("explored", "first_seen_time", "first_seen_by"))
        if explored.shape != core.explored.shape:
            return "its explored truth has another number of cells"
    except (KeyError, TypeError, ValueError) as exc:
        return f"it is incomplete ({type(exc).__name__}: {exc})"
    for name in EPISODE_FIELDS:
        setattr(core, name, h[name])
    core.robot, core.people, core._noise_rng = robot, people, noise
    core.explored, core.first_seen_time, core.first_seen_by = explored, first_time, first_by
    core._robot_cmd, core._human_cmd = tuple(h["robot_cmd"]), tuple(h["human_cmd"])
    core.counters.update(h["counters"])
    core._driven_until = h["driven_until"]
    core._obs_memo = {agent: (tuple(square), cell, tuple(xy)) for agent, (square, cell, xy) in h["obs_memo"].items()}
    core._pending.clear()
    core._state_changed = True
    return ""


def abort_from(core, checkpoint: Checkpoint, why: str) -> bool:
    """End the checkpoint's episode explicitly (finished, aborted: why) when its identity can be read."""
    h = checkpoint.header
    try:
        identity = {name: h[name] for name in ("run_id", "episode_number", "episode_id", "mode", "setup", "origin_label",
                                                "seed", "timeout", "t", "t_start", "phase")}
    except KeyError:
        return False
    if identity["phase"] not in ("running", "paused") or not isinstance(identity["episode_id"], str):
        return False
    for name, value in identity.items():
        setattr(core, name, value)
    core.abort(f"the simulator restarted and could not resume it: {why}")
    return True
