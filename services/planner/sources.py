"""Social Reward Sources (DESIGN.md §2.1): every influence on the robot is a scalar field.

A `Source` is a registered *model* (how its value falls off) placed by a *shape* that moves
with its *dynamics*, plus three labels: sign (attractive = reward, repulsive = cost), policy
(``gen``: used to grow the tree, ``sel``: used to pick the path, ``both``) and nature
(``cumulative`` density integrated along the path, ``consumable`` collected once, ``final`` at the
end node only). Values are evaluated vectorised over many points::

    from common.contract.messages import Shape
    from services.planner.sources import Source, make_model, Dynamics
    avoid = Source("avoid-1", make_model("uniform"), "repulsive", "both", "cumulative", 5.0,
                   Shape("circle", x=10, y=5, r=1.5))
    avoid.value(points, now=0.0)            # +5 inside the circle, 0 outside
    person = Source("person-3", make_model("gaussian", sigma=0.8), "repulsive", "both", "cumulative",
                    3.0, Shape("circle", x=0, y=0, r=0), Dynamics("attached", track_id=3))

Models and motions register by name (`register_model`, `MOTIONS`); a new kind of source is a new
class with ``name``, ``params`` (each with default and range) and ``magnitude`` — nothing else in
the planner changes. `SourceBook` is the planner's set of active sources; ``to_message`` gives
the `SourceSet` published on ``keys.planner_sources``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, ClassVar

import numpy as np

from common.contract.messages import PeopleTracks, Shape, SourceInfo, SourceSet

SIGNS = ("attractive", "repulsive")
POLICIES = ("gen", "sel", "both")
NATURES = ("cumulative", "consumable", "final")


class SourceError(ValueError):
    """A source or model was given a value outside what it declares."""


@dataclass(frozen=True)
class ModelParam:
    """One declared model parameter: name, default, inclusive range, meaning."""

    name: str
    default: float
    low: float
    high: float
    description: str


# ----- geometry -----------------------------------------------------------------------------

def shape_distance(shape: Shape, xy: np.ndarray) -> np.ndarray:
    """Distance from each point [..., 2] to the shape (0 inside); a circle of radius 0 is a point."""
    xy = np.asarray(xy, dtype=np.float64)
    if shape.kind == "circle":
        return np.maximum(np.hypot(xy[..., 0] - shape.x, xy[..., 1] - shape.y) - shape.r, 0.0)
    a = shape.points
    b = np.roll(a, -1, axis=0)
    ab = b - a
    rel = xy[..., None, :] - a  # [..., edges, 2]
    t = np.clip(np.einsum("...ek,ek->...e", rel, ab) / np.maximum(np.einsum("ek,ek->e", ab, ab), 1e-300), 0.0, 1.0)
    nearest = a + t[..., None] * ab
    dist = np.min(np.linalg.norm(xy[..., None, :] - nearest, axis=-1), axis=-1)
    return np.where(shape.contains(xy), 0.0, dist)


def shape_bbox(shape: Shape) -> tuple[float, float, float, float]:
    if shape.kind == "circle":
        return shape.x - shape.r, shape.y - shape.r, shape.x + shape.r, shape.y + shape.r
    lo, hi = shape.points.min(axis=0), shape.points.max(axis=0)
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def translated(shape: Shape, dx: float, dy: float) -> Shape:
    if shape.kind == "circle":
        return Shape("circle", x=shape.x + dx, y=shape.y + dy, r=shape.r)
    return Shape("polygon", points=shape.points + np.array([dx, dy]))


def rectangle(bounds: tuple[float, float, float, float]) -> Shape:
    x0, y0, x1, y1 = bounds
    return Shape("polygon", points=np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float))


# ----- models -----------------------------------------------------------------------------------

MODELS: dict[str, type["SourceModel"]] = {}


def register_model(cls: type["SourceModel"]) -> type["SourceModel"]:
    """Class decorator: make a model available by its ``name``."""
    if cls.name in MODELS:
        raise SourceError(f"source model {cls.name!r} registered twice")
    MODELS[cls.name] = cls
    return cls


def make_model(name: str, **values) -> "SourceModel":
    try:
        cls = MODELS[name]
    except KeyError:
        raise SourceError(f"unknown source model {name!r}; registered: {', '.join(sorted(MODELS))}") from None
    return cls(**values)


class SourceModel:
    """How a source's magnitude falls off around its shape; subclasses register with a name."""

    name: ClassVar[str] = ""
    params: ClassVar[tuple[ModelParam, ...]] = ()

    def __init__(self, **values: float):
        declared = {p.name: p for p in self.params}
        unknown = set(values) - set(declared)
        if unknown:
            raise SourceError(f"model {self.name!r}: unknown parameter(s) {', '.join(sorted(unknown))}; "
                              f"declared: {', '.join(declared) or 'none'}")
        self.values: dict[str, float] = {}
        for p in self.params:
            value = float(values.get(p.name, p.default))
            if not (math.isfinite(value) and p.low <= value <= p.high):
                raise SourceError(f"model {self.name!r}: {p.name}={value!r} outside [{p.low}, {p.high}] ({p.description})")
            self.values[p.name] = value

    def magnitude(self, shape: Shape, xy: np.ndarray) -> np.ndarray:
        """Unit-amplitude magnitude in [0, 1] at each point [..., 2]."""
        raise NotImplementedError

    def reach(self) -> float:
        """How far outside the shape the magnitude is non-zero (inf: everywhere)."""
        return 0.0

    def magnitude_on_pixels(self, shape: Shape, grid, rows: slice, cols: slice) -> np.ndarray:
        """Magnitude at the centres of a window of map pixels (models with a cached raster override this)."""
        iy, ix = np.mgrid[rows, cols]
        return self.magnitude(shape, grid.pixel_center(iy, ix))


@register_model
class Gaussian(SourceModel):
    """exp(-d² / 2σ²), d = distance to the shape (a point shape gives the classic Gaussian)."""

    name = "gaussian"
    params = (ModelParam("sigma", 1.0, 1e-3, 1e4, "width [m]"),
              ModelParam("cutoff_sigmas", 4.0, 1.0, 20.0, "zero beyond this many sigmas (exp(-8) ~ 3e-4 at 4)"))

    def magnitude(self, shape, xy):
        d = shape_distance(shape, xy)
        value = np.exp(-0.5 * (d / self.values["sigma"]) ** 2)
        return np.where(d <= self.reach(), value, 0.0)

    def reach(self):
        return self.values["sigma"] * self.values["cutoff_sigmas"]


@register_model
class PowerDecay(SourceModel):
    """(1 + d / r0)^-k, d = distance to the shape, zero beyond ``reach``."""

    name = "power_decay"
    params = (ModelParam("r0", 1.0, 1e-3, 1e4, "decay length [m]"),
              ModelParam("k", 2.0, 0.01, 20.0, "exponent"),
              ModelParam("reach", 20.0, 0.0, 1e5, "zero beyond this distance from the shape [m]"))

    def magnitude(self, shape, xy):
        d = shape_distance(shape, xy)
        value = (1.0 + d / self.values["r0"]) ** (-self.values["k"])
        return np.where(d <= self.values["reach"], value, 0.0)

    def reach(self):
        return self.values["reach"]


@register_model
class Uniform(SourceModel):
    """1 inside the shape, 0 outside."""

    name = "uniform"

    def magnitude(self, shape, xy):
        return shape.contains(xy).astype(np.float64)


@register_model
class GridField(SourceModel):
    """Values given on a regular grid (the explorer's search reward R); nearest-cell lookup.

    ``field`` [ny, nx] with row 0 the lowest y, ``origin`` the centre of cell (0, 0), ``cell`` its
    size (the layout of `SearchGrid.to_image` and of ``fields.npz``). NaN and outside count as 0.
    """

    name = "grid_field"
    params = (ModelParam("scale", 1.0, 0.0, 1e6, "multiplies the field values before the amplitude"),)

    def __init__(self, field: np.ndarray | None = None, origin=(0.0, 0.0), cell: float = 1.0, **values):
        super().__init__(**values)
        self.set_field(np.zeros((1, 1)) if field is None else field, origin, cell)

    def set_field(self, field: np.ndarray, origin, cell: float) -> None:
        field = np.asarray(field, dtype=np.float64)
        if field.ndim != 2 or not cell > 0:
            raise SourceError(f"grid_field: need a 2-D field and cell > 0, got shape {field.shape}, cell {cell}")
        self.field = np.nan_to_num(field, nan=0.0, posinf=0.0, neginf=0.0)
        self.origin = (float(origin[0]), float(origin[1]))
        self.cell = float(cell)

    def magnitude(self, shape, xy):
        xy = np.asarray(xy, dtype=np.float64)
        ix = np.floor((xy[..., 0] - self.origin[0]) / self.cell + 0.5).astype(np.int64)
        iy = np.floor((xy[..., 1] - self.origin[1]) / self.cell + 0.5).astype(np.int64)
        ny, nx = self.field.shape
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        values = self.field[np.clip(iy, 0, ny - 1), np.clip(ix, 0, nx - 1)] * self.values["scale"]
        return np.where(inside, values, 0.0)

    def reach(self):
        return math.inf


@register_model
class ObstacleProximity(SourceModel):
    """Power decay over the map's clearance: (1 + d / r0)^-k with d = clearance - ``offset``.

    Needs the map (``grid``: an `OccupancyGrid`); 1 at the clearance limit, zero beyond ``reach``.
    """

    name = "obstacle_proximity"
    params = (ModelParam("r0", 0.5, 1e-3, 1e3, "decay length [m]"),
              ModelParam("k", 2.0, 0.01, 20.0, "exponent"),
              ModelParam("reach", 3.0, 0.0, 1e3, "zero this far past the clearance limit [m]"),
              ModelParam("offset", 0.4, 0.0, 10.0, "clearance limit: robot radius + margin [m]"))

    def __init__(self, grid=None, **values):
        super().__init__(**values)
        self.grid = grid
        self._raster: np.ndarray | None = None

    def magnitude(self, shape, xy):
        if self.grid is None:
            raise SourceError("obstacle_proximity needs the map (grid=...)")
        d = np.maximum(self.grid.clearance_at(xy) - self.values["offset"], 0.0)
        value = (1.0 + d / self.values["r0"]) ** (-self.values["k"])
        return np.where(d <= self.values["reach"], value, 0.0)

    def magnitude_on_pixels(self, shape, grid, rows, cols):
        # Static: the whole map's raster is computed once per model and sliced.
        if self._raster is None:
            d = np.maximum(grid.clearance.astype(np.float64) - self.values["offset"], 0.0)
            value = (1.0 + d / self.values["r0"]) ** (-self.values["k"])
            self._raster = np.where(d <= self.values["reach"], value, 0.0).astype(np.float32)
        return self._raster[rows, cols]

    def reach(self):
        return math.inf


# ----- dynamics -----------------------------------------------------------------------------------

# How a shape moves, by name: f(dynamics, shape, now) -> shape at time now.
MOTIONS: dict[str, Callable[["Dynamics", Shape, float], Shape]] = {
    "static": lambda dyn, shape, now: shape,
    "constant_velocity": lambda dyn, shape, now: translated(shape, dyn.vx * (now - dyn.t0), dyn.vy * (now - dyn.t0)),
    # Attached to a track: the shape is centred on the track's latest position (set by SourceBook).
    "attached": lambda dyn, shape, now: translated(shape, dyn.anchor[0] - shape.centroid()[0], dyn.anchor[1] - shape.centroid()[1]),
}


@dataclass
class Dynamics:
    """Motion (``MOTIONS`` name) plus time decay exp(-(t - t0)/tau) (tau 0: none) and a time to live (0: forever)."""

    motion: str = "static"
    vx: float = 0.0
    vy: float = 0.0
    track_id: int = -1
    t0: float = 0.0
    tau: float = 0.0
    ttl: float = 0.0
    anchor: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        if self.motion not in MOTIONS:
            raise SourceError(f"unknown motion {self.motion!r}; registered: {', '.join(MOTIONS)}")
        if self.tau < 0 or self.ttl < 0:
            raise SourceError(f"tau ({self.tau}) and ttl ({self.ttl}) must be >= 0")

    def alive(self, now: float) -> bool:
        return self.ttl == 0 or now < self.t0 + self.ttl

    def decay(self, now: float) -> float:
        return 1.0 if self.tau == 0 else math.exp(-max(now - self.t0, 0.0) / self.tau)


# ----- sources ---------------------------------------------------------------------------------------

@dataclass
class Source:
    """One social reward source (see the module docstring)."""

    sid: str
    model: SourceModel
    sign: str
    policy: str
    nature: str
    amplitude: float
    shape: Shape
    dynamics: Dynamics = field(default_factory=Dynamics)
    origin: str = "system"

    def __post_init__(self):
        for label, value, allowed in (("sign", self.sign, SIGNS), ("policy", self.policy, POLICIES), ("nature", self.nature, NATURES)):
            if value not in allowed:
                raise SourceError(f"source {self.sid!r}: {label} {value!r} not one of {', '.join(allowed)}")
        if not (math.isfinite(self.amplitude) and self.amplitude >= 0):
            raise SourceError(f"source {self.sid!r}: amplitude {self.amplitude!r} must be finite and >= 0 (the sign says reward or cost)")

    @property
    def signum(self) -> float:
        """+1 for a cost, -1 for a reward."""
        return 1.0 if self.sign == "repulsive" else -1.0

    def used_for(self, policy: str) -> bool:
        return self.policy == "both" or self.policy == policy

    def placed(self, now: float) -> Shape:
        return MOTIONS[self.dynamics.motion](self.dynamics, self.shape, now)

    def strength(self, now: float) -> float:
        return self.amplitude * self.dynamics.decay(now) if self.dynamics.alive(now) else 0.0

    def magnitude(self, xy, now: float) -> np.ndarray:
        """Amplitude-scaled magnitude (>= 0) at each point [..., 2]."""
        strength = self.strength(now)
        xy = np.asarray(xy, dtype=np.float64)
        if strength == 0.0:
            return np.zeros(xy.shape[:-1])
        return strength * self.model.magnitude(self.placed(now), xy)

    def value(self, xy, now: float) -> np.ndarray:
        """Signed value: positive = cost, negative = reward."""
        return self.signum * self.magnitude(xy, now)

    def support(self, now: float) -> tuple[float, float, float, float] | None:
        """Bounding box outside of which the value is 0 (None: everywhere)."""
        reach = self.model.reach()
        if not math.isfinite(reach):
            return None
        x0, y0, x1, y1 = shape_bbox(self.placed(now))
        return x0 - reach, y0 - reach, x1 + reach, y1 + reach

    def to_info(self, now: float) -> SourceInfo:
        params = dict(self.model.values)
        params.update({"tau": self.dynamics.tau, "ttl": self.dynamics.ttl, "vx": self.dynamics.vx, "vy": self.dynamics.vy,
                       "track_id": float(self.dynamics.track_id), "strength": self.strength(now)})
        return SourceInfo(sid=self.sid, model=self.model.name, sign=self.sign, policy=self.policy, nature=self.nature,
                          amplitude=float(self.amplitude), shape=self.placed(now), origin=self.origin, params=params)


class SourceBook:
    """The planner's active sources by id, with a version that changes whenever the set does."""

    def __init__(self) -> None:
        self.sources: dict[str, Source] = {}
        self.version = 0

    def __iter__(self):
        return iter(list(self.sources.values()))

    def __len__(self) -> int:
        return len(self.sources)

    def __contains__(self, sid: str) -> bool:
        return sid in self.sources

    def get(self, sid: str) -> Source | None:
        return self.sources.get(sid)

    def put(self, source: Source) -> None:
        self.sources[source.sid] = source
        self.version += 1

    def remove(self, sid: str) -> Source | None:
        source = self.sources.pop(sid, None)
        if source is not None:
            self.version += 1
        return source

    def prune(self, now: float) -> list[Source]:
        """Drop sources whose time to live is over; returns them."""
        gone = [s for s in self.sources.values() if not s.dynamics.alive(now)]
        for source in gone:
            self.remove(source.sid)
        return gone

    def update_tracks(self, tracks: PeopleTracks, make_person: Callable[[int], Source]) -> None:
        """One personal-space source per track; attached sources follow their track and go with it.

        Moving an attached source does not bump the version: people move all the time and the
        planner replans at its rate anyway; a person appearing or leaving does.
        """
        positions = {track.track_id: (float(track.x), float(track.y)) for track in tracks.tracks}
        for track_id in positions:
            if f"person-{track_id}" not in self.sources:
                self.put(make_person(track_id))
        for source in list(self.sources.values()):
            if source.dynamics.motion != "attached":
                continue
            anchor = positions.get(source.dynamics.track_id)
            if anchor is None:
                self.remove(source.sid)
            else:
                source.dynamics.anchor = anchor

    def select(self, policy: str, nature: str) -> list[Source]:
        return [s for s in self.sources.values() if s.used_for(policy) and s.nature == nature]

    def to_message(self, now: float) -> SourceSet:
        return SourceSet(stamp=now, sources=[s.to_info(now) for s in self.sources.values()])
