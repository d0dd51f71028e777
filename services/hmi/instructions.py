"""The person's instructions: validation, the active set, expiry and the consumers' answers (DESIGN.md §2.5).

The HMI owns the set of active instructions. `InstructionManager` is the pure core of that job,
used by the web server and by the virtual participant alike:

    manager = InstructionManager(grid, keys, limits=InstructionLimits.from_section(cfg["hmi"]), id_prefix="h1-s1")
    result = manager.add("avoid", Shape("circle", x=12.0, y=8.0, r=2.0), now=t, level=3)
    result.ok, result.error          # False and a sentence the page shows when it is not valid
    result.outputs                   # [(keys.hmi_instruction, Instruction), (keys.hmi_instructions, InstructionSet)]
    manager.cancel(result.instruction.id, now=t)
    manager.on_status(status)        # InstructionStatus from keys.instruction_status (wildcard)
    manager.tick(now)                # expiry + the periodic, latched republication of the set

Nothing invalid reaches the bus: every check runs before an id is given out — what any place must
be (`Shape.error`), the kind's own rule (`common.contract.instructions`: circle or polygon,
radius, a centre the robot can stand on) and the HMI's limits. An instruction without a ttl gets
its kind's default lifetime, else ``default_ttl``. It leaves the active set when it is cancelled,
expires (``ttl_s``), is completed, or is refused by a consumer of its kind (the planner for kinds
with a source, the explorer for kinds with a belief effect); it then stays on the page, with its
last answer, among the recent ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from common.contract import instructions
from common.contract.keys import Keys
from common.world.maps import OccupancyGrid
from common.contract.messages import EStop, Instruction, InstructionSet, InstructionStatus, Shape
from common.runtime import Output

# Only level 3 gives the person the instruction tools (the paper's L3).
INSTRUCTION_LEVEL = 3


@dataclass(frozen=True)
class InstructionLimits:
    min_radius: float = 0.5
    max_radius: float = 10.0
    max_area_m2: float = 400.0
    default_ttl: float = 120.0
    max_ttl: float = 3600.0
    max_active: int = 16
    republish_period: float = 1.0
    history: int = 20

    @classmethod
    def from_section(cls, hmi: dict) -> "InstructionLimits":
        return cls(min_radius=hmi["min_radius"], max_radius=hmi["max_radius"], max_area_m2=hmi["max_area_m2"],
                   default_ttl=hmi["default_ttl"], max_ttl=hmi["max_ttl"], max_active=hmi["max_active"],
                   republish_period=hmi["republish_period"], history=hmi["history"])


@dataclass
class Entry:
    """An instruction the person gave, with what each consumer said about it."""

    instruction: Instruction
    active: bool = True
    statuses: dict[str, tuple[str, str]] = field(default_factory=dict)  # consumer -> (state, reason)
    ended: float = math.nan


@dataclass(frozen=True)
class Result:
    ok: bool
    error: str = ""
    instruction: Instruction | None = None
    outputs: Output = ()


class InstructionManager:
    """Validates, numbers, publishes and retires the person's instructions (see the module docstring)."""

    def __init__(self, grid: OccupancyGrid, keys: Keys, limits: InstructionLimits | None = None, id_prefix: str | None = None):
        self.grid = grid
        self.keys = keys
        self.limits = limits or InstructionLimits()
        if self.limits.min_radius > self.limits.max_radius:
            raise ValueError(f"instruction radius bounds [{self.limits.min_radius}, {self.limits.max_radius}] are empty")
        self.id_prefix = id_prefix or keys.hid
        keys.instruction_status_for(f"{self.id_prefix}-0")  # fails now, not at the first instruction, on a bad prefix
        self.entries_by_id: dict[str, Entry] = {}
        self._order: list[str] = []
        self._counter = 0
        self._next_republish = -math.inf
        self.counters = {"added": 0, "rejected": 0, "cancelled": 0, "expired": 0, "statuses": 0, "unknown_status": 0}

    # --- what the page and the participant do ------------------------------------------------

    def validate(self, kind: str, shape: Shape, ttl_s: float, level: int) -> str:
        """'' when the instruction may be given, else a sentence saying what is wrong."""
        if level < INSTRUCTION_LEVEL:
            return f"instructions are not available at communication level {level} (only at level {INSTRUCTION_LEVEL})"
        spec = instructions.get(kind)
        if spec is None:
            return f"unknown instruction {kind!r}; known: {', '.join(instructions.names())}"
        if not (isinstance(ttl_s, (int, float)) and math.isfinite(ttl_s) and ttl_s >= 0):
            return f"the lifetime {ttl_s!r} must be a number of seconds >= 0 (0: until done or cancelled)"
        if ttl_s > self.limits.max_ttl:
            return f"the lifetime {ttl_s:g} s is longer than {self.limits.max_ttl:g} s (0: until done or cancelled)"
        if len(self.active()) >= self.limits.max_active:
            return f"already {self.limits.max_active} active instructions: cancel one first"
        why = spec.place_error(shape)
        if why:
            return why
        x0, y0, x1, y1 = self.grid.bounds
        if shape.kind == "circle":
            lo, hi = self.limits.min_radius, self.limits.max_radius
            if not lo <= shape.r <= hi:
                return f"radius {shape.r:.2f} m is outside [{lo:g}, {hi:g}] m"
            if not bool(self.grid.in_bounds([[shape.x, shape.y]])[0]):
                return f"the place ({shape.x:.1f}, {shape.y:.1f}) is outside the map [{x0:g}, {x1:g}] x [{y0:g}, {y1:g}] m"
        else:
            if not np.all(self.grid.in_bounds(shape.points)):
                return "the area reaches outside the map"
            area = shape.area()
            if area < self.limits.min_radius**2:
                return f"the area is degenerate ({area:.2f} m²)"
            if area > self.limits.max_area_m2:
                return f"the area is {area:.0f} m², more than {self.limits.max_area_m2:g} m²"
        cx, cy = shape.centroid()
        if spec.shapes.free_centre and not bool(self.grid.is_free([[cx, cy]])[0]):
            return f"the robot cannot stand at ({cx:.1f}, {cy:.1f}): the place is inside an obstacle"
        return ""

    def add(self, kind: str, shape: Shape, now: float, level: int, ttl_s: float | None = None, robot: str = "") -> Result:
        """Give an instruction; without ttl_s it lasts its kind's default lifetime, else [hmi] default_ttl.

        ``robot``: the robot of a team it addresses ('' = every robot).
        """
        ttl = ttl_s
        if ttl is None:
            spec = instructions.get(kind)
            ttl = spec.default_ttl_s if spec is not None and spec.default_ttl_s is not None else self.limits.default_ttl
        error = self.validate(kind, shape, ttl, level)
        if robot and not error:
            try:
                self.keys.for_robot(robot)
            except ValueError as exc:
                error = str(exc)
        if error:
            self.counters["rejected"] += 1
            return Result(False, error)
        self._counter += 1
        instruction = Instruction(id=f"{self.id_prefix}-{self._counter}", hid=self.keys.hid, kind=kind, op="add",
                                  shape=shape, ttl_s=float(ttl), stamp=float(now), robot=robot)
        self.entries_by_id[instruction.id] = Entry(instruction)
        self._order.append(instruction.id)
        self.counters["added"] += 1
        self._trim_history()
        return Result(True, "", instruction, [(self.keys.hmi_instruction, instruction), self._set_output(now)])

    def cancel(self, instruction_id: str, now: float) -> Result:
        entry = self.entries_by_id.get(instruction_id)
        if entry is None or not entry.active:
            return Result(False, f"no active instruction {instruction_id!r}")
        self.counters["cancelled"] += 1
        return Result(True, "", entry.instruction, self._retire(entry, "cancelled", now))

    def on_status(self, status: InstructionStatus, now: float) -> Output:
        """Record a consumer's answer; a refusal by a consumer of its kind or a completion ends the instruction."""
        entry = self.entries_by_id.get(status.instruction_id)
        if entry is None:
            self.counters["unknown_status"] += 1  # another HMI's, or one we have forgotten
            return []
        self.counters["statuses"] += 1
        entry.statuses[status.consumer] = (status.state, status.reason)
        consumers = instructions.kind(entry.instruction.kind).consumers
        ends = status.state == "completed" or (status.state in ("refused", "unreachable") and status.consumer in consumers)
        if entry.active and ends:
            entry.active = False
            entry.ended = now
            return [self._set_output(now)]
        return []

    def tick(self, now: float) -> Output:
        """Expire instructions whose time is up and republish the set every republish_period (once any was given)."""
        outputs: Output = []
        for entry in self.active():
            if entry.instruction.expired(now):
                self.counters["expired"] += 1
                outputs += self._retire(entry, "expired", now, republish=False)
        # Only a manager that has given instructions speaks for the person: a spectator page (or a
        # participant that never instructs) must not overwrite another client's set with an empty one.
        if outputs or (self._counter > 0 and now >= self._next_republish):
            outputs.append(self._set_output(now))
        return outputs

    def restart_timers(self, now: float) -> Output:
        """The clock jumped: the set is republished at the next tick, on the new clock."""
        self._next_republish = -math.inf
        return []

    def estop(self, latched: bool, now: float, reason: str = "") -> Output:
        """The e-stop button: latch the planner's stop, or release it."""
        return [(self.keys.planner_estop, EStop(stamp=float(now), latched=latched, source=f"hmi/{self.keys.hid}",
                                                reason=reason or ("e-stop button" if latched else "released from the HMI")))]

    def clear(self, now: float) -> Output:
        """Cancel everything (a new episode starts with no instructions)."""
        outputs: Output = []
        for entry in self.active():
            outputs += self._retire(entry, "cancelled", now, republish=False)
        return outputs + [self._set_output(now)] if self._counter > 0 else outputs

    # --- what the view shows -------------------------------------------------------------------

    def active(self) -> list[Entry]:
        return [self.entries_by_id[i] for i in self._order if self.entries_by_id[i].active]

    def entries(self) -> list[Entry]:
        """Active instructions first, then the recent finished ones, each in the order given."""
        entries = [self.entries_by_id[i] for i in self._order]
        return [e for e in entries if e.active] + [e for e in entries if not e.active]

    def instruction_set(self, now: float) -> InstructionSet:
        return InstructionSet(stamp=float(now), hid=self.keys.hid, instructions=[e.instruction for e in self.active()])

    def stats(self) -> dict:
        return dict(self.counters, active=len(self.active()))

    # --- internals --------------------------------------------------------------------------------

    def _set_output(self, now: float) -> tuple[str, InstructionSet]:
        self._next_republish = now + self.limits.republish_period
        return (self.keys.hmi_instructions, self.instruction_set(now))

    def _retire(self, entry: Entry, state: str, now: float, republish: bool = True) -> Output:
        entry.active = False
        entry.ended = now
        entry.statuses["hmi"] = (state, "")
        original = entry.instruction
        event = Instruction(id=original.id, hid=original.hid, kind=original.kind, op="cancel", shape=original.shape,
                            ttl_s=original.ttl_s, stamp=float(now), robot=original.robot)
        outputs: Output = [(self.keys.hmi_instruction, event)]
        if republish:
            outputs.append(self._set_output(now))
        self._trim_history()
        return outputs

    def _trim_history(self) -> None:
        finished = [i for i in self._order if not self.entries_by_id[i].active]
        for old in finished[: max(0, len(finished) - self.limits.history)]:
            self._order.remove(old)
            del self.entries_by_id[old]
