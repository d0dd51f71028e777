"""Instruction kinds, declared once: what each of the person's instructions means to every part.

One `InstructionKind` per kind (DESIGN.md §2.5) says who acts on it — the planner turns it into a
social reward source (`PlannerSource`, built by `services.planner.social`), the explorer into a
belief effect (``claim`` or ``explored``) — which places it accepts (`ShapeRule`), its default
lifetime, how the page and the viewer show it (label, button, colour), what the virtual participant
says with it, and when the planner counts it as done (a named, pure completion rule of the
instruction and the robot's `Motion`). The planner, the explorer, the HMI page, the visualisation
and the participant read this registry; none of them names a kind::

    from common.contract import instructions
    instructions.names()                         # ('go_to', 'pass_through', 'avoid', 'going_to', 'been_here')
    instructions.kind("go_to").source.nature     # 'final'
    instructions.for_consumer("explorer")        # the kinds the explorer acts on
    instructions.for_participant("report_cleared").name   # 'been_here'

**Adding a kind** takes one module and one registration. The module defines ``KINDS``, a tuple of
`InstructionKind` (its completion rule, if any, beside it); the registration lists the module in
``[instructions] kinds``, which every service reads with its configuration, so the planner, the
explorer, the page and the viewer all know the kind (and `Instruction` messages of it decode)::

    srs launch deploy/local.toml --set 'instructions.kinds=["tests.kinds.inspect"]'

The module must be importable (on ``PYTHONPATH``); ``tests/kinds/inspect.py`` is a worked example.
Kind names are snake_case: the planner's source ids are ``<kind>-<instruction id>``.
"""

from __future__ import annotations

import importlib
import math
import re
from dataclasses import dataclass, field
from typing import Any, Callable, Literal, Mapping

import numpy as np

CONSUMERS = ("planner", "explorer")
# What the explorer does with the cells of an instruction it holds (common.contract.messages.ExplorationMap):
# claim: belief 0 while it lasts (claimed = 1); explored: the instruction bit of explored is set.
BELIEF_EFFECTS = ("claim", "explored")
# What the virtual participant (services.hmi.participant) says with a kind; at most one kind per use.
#   claim_target     about the place it heads for ("I'm going to")
#   keep_robot_away  about that place instead, with probability [hmi] participant_avoid_probability ("avoid")
#   report_cleared   about an area it cleared while the robot did not see it ("I've been here")
PARTICIPANT_USES = ("claim_target", "keep_robot_away", "report_cleared")
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


class KindError(ValueError):
    """An instruction kind is declared wrongly, twice, or not at all; the text says which and why."""


@dataclass(frozen=True)
class ShapeRule:
    """The places a kind accepts, on top of what any place must be (`Shape.error`) and the HMI's own limits."""

    circle: bool = True
    polygon: bool = True
    free_centre: bool = False  # the robot must be able to stand at the place's centre (checked on the map by the HMI)
    min_radius: float = 0.0  # m, circles; the HMI also applies [hmi] min_radius
    max_radius: float = math.inf  # m, circles; the HMI also applies [hmi] max_radius

    def error(self, shape: Any, kind_name: str) -> str:
        """'' when a structurally valid shape suits the rule, else why not (names the kind)."""
        what = kind_name.replace("_", " ")
        a = "an" if what[0] in "aeiou" else "a"
        if shape.kind == "circle" and not self.circle:
            return f"{a} {what} instruction is an area: give a polygon, not a circle"
        if shape.kind == "polygon" and not self.polygon:
            return f"{a} {what} instruction is a place: give a circle, not an area"
        if shape.kind == "circle" and shape.r < self.min_radius:
            return f"{a} {what} place needs a radius of at least {self.min_radius:g} m, got {shape.r:.2f} m"
        if shape.kind == "circle" and shape.r > self.max_radius:
            return f"{a} {what} place needs a radius of at most {self.max_radius:g} m, got {shape.r:.2f} m"
        return ""


@dataclass(frozen=True)
class PlannerSource:
    """The social reward source a planner kind becomes (DESIGN.md §2.1), as data.

    ``amplitude`` and each value of ``model_params`` are a number or the name of a ``[planner]``
    parameter (``"go_to_amplitude"``). `services.planner.social.instruction_source` builds the
    `Source`: id ``<kind>-<instruction id>``, the instruction's shape, static, its ttl.
    """

    sign: Literal["attractive", "repulsive"]
    policy: Literal["gen", "sel", "both"]
    nature: Literal["cumulative", "consumable", "final"]
    model: str  # a registered source model (services.planner.sources.MODELS)
    amplitude: float | str
    model_params: Mapping[str, float | str] = field(default_factory=dict)
    tree_root: bool = False  # the place is also a root of S-RRT* (a place the robot should reach)


@dataclass(frozen=True)
class Motion:
    """What a completion rule sees of the robot at one check (the planner's tick)."""

    now: float
    x: float
    y: float
    theta: float
    driven: np.ndarray  # [k, 2]: points along the straight drive since the previous check, the last one ~(x, y)
    inside_since: float  # since when the robot has been inside the place (NaN: it was outside at the previous check)
    params: Mapping[str, Any]  # the planner's parameters ([planner] go_to_dwell, ...)


# (instruction, motion) -> '' while not done, else the reason it is done (shown to the person).
CompletionRule = Callable[[Any, Motion], str]


@dataclass(frozen=True)
class InstructionKind:
    """Everything an instruction kind means, for every part that handles it (see the module docstring)."""

    name: str  # the wire name (Instruction.kind), snake_case
    label: str  # short name: the page's list and legend, the viewer's labels ("Go to")
    button: str  # the page's tool ("Go to this place")
    colour: tuple[int, int, int]  # RGB, on the page and in the viewer
    shapes: ShapeRule = ShapeRule()
    # Lifetime when the person gives none (0: until done or cancelled); None: [hmi] default_ttl, which the page lets
    # the person change per instruction.
    default_ttl_s: float | None = None
    source: PlannerSource | None = None  # set: the planner acts on it with this source
    completion: CompletionRule | None = None  # planner kinds: when it is done (None: only cancel or expiry end it)
    belief: Literal["claim", "explored"] | None = None  # set: the explorer acts on it with this effect
    participant: Literal["", "claim_target", "keep_robot_away", "report_cleared"] = ""

    def __post_init__(self) -> None:
        where = f"instruction kind {self.name!r}"
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise KindError(f"{where}: the name must be snake_case ([a-z][a-z0-9_]*)")
        if len(self.colour) != 3 or not all(isinstance(c, int) and 0 <= c <= 255 for c in self.colour):
            raise KindError(f"{where}: colour {self.colour!r} must be three integers in [0, 255]")
        if self.source is None and self.belief is None:
            raise KindError(f"{where}: nobody acts on it; give a planner source, a belief effect, or both")
        if self.belief is not None and self.belief not in BELIEF_EFFECTS:
            raise KindError(f"{where}: belief {self.belief!r} is not one of {', '.join(BELIEF_EFFECTS)}")
        if self.completion is not None and self.source is None:
            raise KindError(f"{where}: a completion rule is checked by the planner, which needs a source for it")
        if self.participant and self.participant not in PARTICIPANT_USES:
            raise KindError(f"{where}: participant use {self.participant!r} is not one of {', '.join(PARTICIPANT_USES)}")
        if self.default_ttl_s is not None and not (math.isfinite(self.default_ttl_s) and self.default_ttl_s >= 0):
            raise KindError(f"{where}: default_ttl_s {self.default_ttl_s!r} must be a number of seconds >= 0")
        if not (self.shapes.circle or self.shapes.polygon):
            raise KindError(f"{where}: its shape rule accepts neither circles nor polygons")

    @property
    def consumers(self) -> tuple[str, ...]:
        """Who acts on it: "planner", "explorer" or both (each answers its status)."""
        return tuple(c for c, used in zip(CONSUMERS, (self.source is not None, self.belief is not None)) if used)

    def place_error(self, shape: Any) -> str:
        """'' when the shape is a valid place for this kind (structure and the kind's rule), else why not."""
        return shape.error() or self.shapes.error(shape, self.name)


# --- completion rules of the built-in kinds -------------------------------------------------------

def stayed_inside(instruction: Any, motion: Motion) -> str:
    """go_to: done once the robot has stayed inside the place for [planner] go_to_dwell seconds."""
    inside = bool(instruction.shape.contains(np.array([motion.x, motion.y])))
    if inside and not math.isnan(motion.inside_since) and motion.now - motion.inside_since >= motion.params["go_to_dwell"]:
        return "the robot reached the place"
    return ""


def driven_through(instruction: Any, motion: Motion) -> str:
    """pass_through: done once the robot's driven trajectory has entered the place (a small place is not skipped)."""
    inside = bool(instruction.shape.contains(np.array([motion.x, motion.y])))
    if inside or bool(instruction.shape.contains(motion.driven).any()):
        return "the robot passed through"
    return ""


# --- the five kinds of the paper (Fig. 4c), in the Okabe–Ito palette: told apart also with a colour-blind eye ---

BUILT_IN = (
    InstructionKind("go_to", "Go to", "Go to this place", (0, 158, 115),
                    ShapeRule(polygon=False, free_centre=True), default_ttl_s=0.0,  # an order: until done
                    source=PlannerSource("attractive", "sel", "final", "power_decay", "go_to_amplitude",
                                         {"r0": "go_to_r0", "k": 1.0, "reach": 1e5}, tree_root=True),
                    completion=stayed_inside),
    InstructionKind("pass_through", "Pass through", "Pass through this place", (0, 114, 178),
                    ShapeRule(polygon=False, free_centre=True), default_ttl_s=0.0,
                    source=PlannerSource("attractive", "both", "consumable", "uniform", "pass_through_amplitude"),
                    completion=driven_through),
    InstructionKind("avoid", "Avoid", "Avoid this place", (213, 94, 0),
                    source=PlannerSource("repulsive", "both", "cumulative", "uniform", "avoid_amplitude"),
                    participant="keep_robot_away"),
    InstructionKind("going_to", "I'm going to", "I'm going to this place", (230, 159, 0),
                    belief="claim", participant="claim_target"),
    # What the person searched stays searched: the episode long, unless cancelled.
    InstructionKind("been_here", "I've been here", "I've already been here", (86, 180, 233), default_ttl_s=0.0,
                    belief="explored", participant="report_cleared"),
)


# --- the registry ----------------------------------------------------------------------------------

_KINDS: dict[str, InstructionKind] = {}


def register(new: InstructionKind) -> InstructionKind:
    """Make a kind known everywhere in this process; registering the same definition again is a no-op."""
    if not isinstance(new, InstructionKind):
        raise KindError(f"{new!r} is not an InstructionKind")
    known = _KINDS.get(new.name)
    if known is not None:
        if known == new:
            return known
        raise KindError(f"instruction kind {new.name!r} is declared twice, differently")
    if new.participant:
        taken = for_participant(new.participant)
        if taken is not None:
            raise KindError(f"instruction kind {new.name!r}: the participant's {new.participant!r} is already {taken.name!r}")
    _KINDS[new.name] = new
    return new


def get(name: str) -> InstructionKind | None:
    return _KINDS.get(name)


def kind(name: str) -> InstructionKind:
    """The registered kind; KindError naming the known ones if there is none."""
    found = _KINDS.get(name)
    if found is None:
        raise KindError(f"unknown instruction kind {name!r}; known: {', '.join(_KINDS)}")
    return found


def names() -> tuple[str, ...]:
    """Every registered kind, in registration order (the built-in five first)."""
    return tuple(_KINDS)


def all_kinds() -> tuple[InstructionKind, ...]:
    return tuple(_KINDS.values())


def for_consumer(consumer: str) -> tuple[InstructionKind, ...]:
    return tuple(k for k in _KINDS.values() if consumer in k.consumers)


def for_participant(use: str) -> InstructionKind | None:
    """The kind the virtual participant uses for ``use`` (see PARTICIPANT_USES), None if no kind has it."""
    return next((k for k in _KINDS.values() if k.participant == use), None)


def load_kind_modules(modules: list) -> None:
    """Import each module and register its ``KINDS`` (the ``[instructions] kinds`` parameter's check)."""
    for name in modules:
        if not isinstance(name, str) or not name:
            raise KindError(f"{name!r} is not a module name")
        try:
            module = importlib.import_module(name)
        except ImportError as exc:
            raise KindError(f"cannot import instruction-kind module {name!r} ({exc}); is it on PYTHONPATH?") from None
        declared = getattr(module, "KINDS", None)
        if not isinstance(declared, tuple) or not declared:
            raise KindError(f"module {name!r} defines no KINDS (a tuple of InstructionKind)")
        for declared_kind in declared:
            register(declared_kind)


for _built_in in BUILT_IN:
    register(_built_in)
