"""Indoor worlds by seed: rooms joined by doors, along corridors or in suites (planner studies, benchmarks).

Two styles, both with rooms of clear width and depth 3–6 m, doors of clear width 1.0–1.2 m (for a
0.6 m robot) and walls ``wall`` thick, everything reachable:

* ``corridors``: one or two long corridors (clear width 1.5–2 m) with a row of rooms along each
  side; between two corridors, one or two cross corridors cut the middle row; on either side of
  the building a second row of rooms may lie behind the first, reached through it. Every room
  has a door to a corridor or a neighbour, some have both, and a corridor may be split by a cross
  wall with a door in it (a fire door).
* ``suites``: a grid of rooms joined by doors only: a random spanning tree of doors (a maze, so
  a far room is many doors away) plus a few doors more (loops).

The same seed gives the same layout on any machine (numpy's PCG64); the seed also picks the
style unless it is given::

    from common.world.indoor import generate_indoor
    layout = generate_indoor(seed=3)                # or style="corridors" / "suites"
    grid = layout.grid()                            # OccupancyGrid (origins A-D in four far-apart rooms)
    layout.world                                    # the VectorWorld (walls as rects)
    layout.doors[0].opening(layout.spec.wall)       # the opening's box through its wall
    layout.doors_crossed(path_xy)                   # indices of the doors a path passes through
    text = world_toml(layout.world)                 # the project's vector world TOML

``srs map generate indoor --seed 3 --out DIR`` writes the TOML, a map_server map and the layout
(rooms, corridors, doors) as JSON. Pure: no bus, no clock.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from common.world.errors import MapError
from common.world.maps import OccupancyGrid, rasterise
from common.world.vector_world import RectObstacle, VectorWorld

# A door keeps this much wall between its opening and the walls meeting its own [m].
DOOR_CORNER_GAP = 0.3
# A fire door stays this far from a corridor's ends and junctions [m].
FIRE_DOOR_KEEP_OUT = 2.0
ROOM_DOOR_PROBABILITY = 0.85  # a room opens onto a corridor
SIDE_DOOR_PROBABILITY = 0.3  # two neighbouring rooms share a door
FIRE_DOOR_PROBABILITY = 0.5  # per corridor
SUITE_LOOP_PROBABILITY = 0.15  # a door between two rooms already joined otherwise
BACK_ROW_PROBABILITY = 0.5  # per side of the building: a second row of rooms behind the first
PARTITION_TRIES = 200


@dataclass(frozen=True)
class IndoorSpec:
    """Size ranges (clear widths, metres) of what a layout is made of."""

    room: tuple[float, float] = (3.0, 6.0)
    door: tuple[float, float] = (1.0, 1.2)
    corridor: tuple[float, float] = (1.5, 2.0)
    length: tuple[float, float] = (40.0, 64.0)  # the building along its corridors
    wall: float = 0.15
    resolution: float = 0.05

    def check(self) -> None:
        for name in ("room", "door", "corridor", "length"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
                raise MapError(f"indoor spec: {name} range must be 0 < low <= high, got {(lo, hi)}")
        if not 0 < self.wall < self.corridor[0]:
            raise MapError(f"indoor spec: wall thickness must be in (0, {self.corridor[0]}), got {self.wall}")
        if self.door[1] + 2 * DOOR_CORNER_GAP > self.corridor[0] + self.room[0]:
            raise MapError("indoor spec: doors do not fit the rooms and corridors")
        if self.length[0] < 3 * (self.room[1] + self.wall):
            raise MapError(f"indoor spec: the building must be at least three rooms long, got {self.length[0]} m")
        if not 0 < self.resolution <= self.door[0] / 10:
            raise MapError(f"indoor spec: resolution must be in (0, {self.door[0] / 10}] (ten pixels a door), "
                           f"got {self.resolution}")


@dataclass(frozen=True)
class Space:
    """A room or corridor: its clear box (inside the walls)."""

    name: str
    kind: str  # "room" or "corridor"
    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def centre(self) -> tuple[float, float]:
        return (self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2


@dataclass(frozen=True)
class Door:
    """An opening of clear ``width`` centred at (x, y) in a wall running along ``axis`` ("x" or "y")."""

    x: float
    y: float
    width: float
    axis: str
    joins: tuple[str, str]

    def opening(self, wall: float) -> tuple[float, float, float, float]:
        """The box of the opening through its wall (x0, y0, x1, y1)."""
        half_w, half_t = self.width / 2, wall / 2
        if self.axis == "x":
            return self.x - half_w, self.y - half_t, self.x + half_w, self.y + half_t
        return self.x - half_t, self.y - half_w, self.x + half_t, self.y + half_w


@dataclass(frozen=True)
class IndoorLayout:
    seed: int
    style: str
    spec: IndoorSpec
    world: VectorWorld
    rooms: tuple[Space, ...]
    corridors: tuple[Space, ...]
    doors: tuple[Door, ...]

    def grid(self) -> OccupancyGrid:
        return rasterise(self.world)

    def doors_crossed(self, path_xy, step: float = 0.05) -> list[int]:
        """Indices of the doors whose opening the polyline passes through, in the order met."""
        points = _densified(np.asarray(path_xy, dtype=float).reshape(-1, 2), step)
        first_hit = {}
        for k, door in enumerate(self.doors):
            x0, y0, x1, y1 = door.opening(self.spec.wall)
            inside = (points[:, 0] >= x0) & (points[:, 0] <= x1) & (points[:, 1] >= y0) & (points[:, 1] <= y1)
            if inside.any():
                first_hit[k] = int(np.argmax(inside))
        return sorted(first_hit, key=first_hit.get)

    def to_json(self) -> dict:
        return {"name": self.world.name, "seed": self.seed, "style": self.style, "spec": asdict(self.spec),
                "bounds": list(self.world.bounds), "origins": {k: list(v) for k, v in self.world.origins.items()},
                "rooms": [asdict(s) for s in self.rooms], "corridors": [asdict(s) for s in self.corridors],
                "doors": [asdict(d) for d in self.doors]}


def _densified(points: np.ndarray, step: float) -> np.ndarray:
    if len(points) < 2:
        return points
    out = [points[:1]]
    for a, b in zip(points[:-1], points[1:]):
        k = max(1, int(math.ceil(np.linalg.norm(b - a) / step)))
        out.append(a + (b - a) * np.linspace(0.0, 1.0, k + 1)[1:, None])
    return np.concatenate(out)


# ----- generation ------------------------------------------------------------------------------------

@dataclass
class _Wall:
    """A wall's centre line (along ``axis`` at ``at``, from ``lo`` to ``hi``) and its openings."""

    axis: str
    at: float
    lo: float
    hi: float
    openings: list[tuple[float, float]] = field(default_factory=list)


def _widths(rng: np.random.Generator, total: float, lo: float, hi: float) -> list[float]:
    """Split ``total`` into pieces within [lo, hi] (line-to-line widths), as evenly random as it comes."""
    for _ in range(PARTITION_TRIES):
        n = int(rng.integers(math.ceil(total / hi), math.floor(total / lo) + 1)) if total >= lo else 0
        if n == 0:
            break
        share = rng.dirichlet(np.full(n, 3.0))
        pieces = lo + (total - n * lo) * share
        if np.all(pieces <= hi):
            return [float(p) for p in pieces]
    raise MapError(f"indoor: cannot split {total:.2f} m into pieces of {lo}-{hi} m")


def _units(rng: np.random.Generator, spec: IndoorSpec, length: float, cross: int) -> list[tuple[str, float]]:
    """A row along x: rooms, with ``cross`` cross corridors between them: [(kind, width between lines)]."""
    t = spec.wall
    corridor = [float(rng.uniform(*spec.corridor)) + t for _ in range(cross)]
    rooms = _widths(rng, length - sum(corridor), spec.room[0] + t, spec.room[1] + t)
    if cross == 0:
        return [("room", w) for w in rooms]
    # Cross corridors between rooms, never at the ends and never side by side.
    slots = sorted(rng.choice(np.arange(1, len(rooms)), size=cross, replace=False).tolist())
    while any(b - a < 2 for a, b in zip(slots, slots[1:])):
        slots = sorted(rng.choice(np.arange(1, len(rooms)), size=cross, replace=False).tolist())
    units, c = [], 0
    for i, w in enumerate(rooms):
        if c < cross and i == slots[c]:
            units.append(("corridor", corridor[c]))
            c += 1
        units.append(("room", w))
    return units


def _door_along(rng: np.random.Generator, spec: IndoorSpec, lo: float, hi: float) -> tuple[float, float]:
    """(centre, width) of a door on a wall stretch between lines lo and hi."""
    width = float(rng.uniform(*spec.door))
    margin = spec.wall / 2 + DOOR_CORNER_GAP + width / 2
    return float(rng.uniform(lo + margin, hi - margin)), width


STYLES = ("corridors", "suites")


def generate_indoor(seed: int, spec: IndoorSpec | None = None, style: str | None = None,
                    name: str | None = None) -> IndoorLayout:
    """The layout for ``seed`` (see the module docstring); ``style`` None lets the seed choose."""
    spec = spec or IndoorSpec()
    spec.check()
    rng = np.random.default_rng(seed)
    chosen = STYLES[int(rng.integers(len(STYLES)))]
    style = style or chosen
    if style not in STYLES:
        raise MapError(f"indoor: style must be one of {', '.join(STYLES)}, got {style!r}")
    plan = _corridor_building(rng, spec) if style == "corridors" else _suite_building(rng, spec)
    t = spec.wall
    obstacles = tuple(r for wall in plan.walls for r in _wall_rects(wall, t))
    world = VectorWorld(name or f"indoor_{seed}", spec.resolution, (-t / 2, -t / 2, plan.length + t / 2, plan.depth + t / 2),
                        obstacles, {k: (round(x, 4), round(y, 4), 0.0) for k, (x, y) in plan.origins.items()})
    return IndoorLayout(seed, style, spec, world, tuple(plan.rooms), tuple(plan.corridors), tuple(plan.doors))


@dataclass
class _Plan:
    """A building before its walls become rectangles."""

    length: float
    depth: float
    walls: list[_Wall]
    rooms: list[Space]
    corridors: list[Space]
    doors: list[Door]
    origins: dict[str, tuple[float, float]]


class _Connectivity:
    """Union-find over the spaces' names, with the door-making that joins them."""

    def __init__(self, rng: np.random.Generator, spec: IndoorSpec, names, doors: list[Door]):
        self.rng, self.spec, self.doors = rng, spec, doors
        self.parent = {name: name for name in names}

    def find(self, a: str) -> str:
        while self.parent[a] != a:
            self.parent[a] = self.parent[self.parent[a]]
            a = self.parent[a]
        return a

    def join(self, a: str, b: str) -> None:
        self.parent[self.find(a)] = self.find(b)

    def add_door(self, wall: _Wall, lo: float, hi: float, a: Space, b: Space) -> None:
        """A door through ``wall`` somewhere on its stretch [lo, hi] between the lines meeting it."""
        centre, width = _door_along(self.rng, self.spec, lo, hi)
        wall.openings.append((centre - width / 2, centre + width / 2))
        x, y = (centre, wall.at) if wall.axis == "x" else (wall.at, centre)
        self.doors.append(Door(round(x, 4), round(y, 4), round(width, 4), wall.axis, (a.name, b.name)))
        self.join(a.name, b.name)


def _suite_building(rng: np.random.Generator, spec: IndoorSpec) -> _Plan:
    """A grid of rooms joined by doors only: a random spanning tree of doors (a maze) plus a few loops."""
    t = spec.wall
    length = float(rng.uniform(*spec.length))
    columns = _widths(rng, length, spec.room[0] + t, spec.room[1] + t)
    rows = _widths(rng, float(rng.uniform(3.0, 5.0)) * (spec.room[0] + spec.room[1]) / 2 + t, spec.room[0] + t, spec.room[1] + t)
    xs = [0.0] + np.cumsum(columns).tolist()
    ys = [0.0] + np.cumsum(rows).tolist()
    walls = [_Wall("x", 0.0, 0.0, xs[-1]), _Wall("x", ys[-1], 0.0, xs[-1]), _Wall("y", 0.0, 0.0, ys[-1]),
             _Wall("y", xs[-1], 0.0, ys[-1])]
    rooms = {}
    for j in range(len(rows)):
        for i in range(len(columns)):
            rooms[j, i] = Space(f"room{len(rooms) + 1}", "room", xs[i] + t / 2, ys[j] + t / 2, xs[i + 1] - t / 2, ys[j + 1] - t / 2)
    # Every wall between two rooms is its own stretch: (room, room, wall, lo, hi).
    shared = []
    for (j, i), room in rooms.items():
        if i + 1 < len(columns):
            shared.append((room, rooms[j, i + 1], _Wall("y", xs[i + 1], ys[j], ys[j + 1]), ys[j], ys[j + 1]))
        if j + 1 < len(rows):
            shared.append((room, rooms[j + 1, i], _Wall("x", ys[j + 1], xs[i], xs[i + 1]), xs[i], xs[i + 1]))
    walls += [wall for _, _, wall, _, _ in shared]
    doors: list[Door] = []
    links = _Connectivity(rng, spec, [r.name for r in rooms.values()], doors)
    for k in rng.permutation(len(shared)):  # random Kruskal: a door wherever it joins two unjoined parts
        a, b, wall, lo, hi = shared[k]
        if links.find(a.name) != links.find(b.name) or rng.random() < SUITE_LOOP_PROBABILITY:
            links.add_door(wall, lo, hi, a, b)
    last_row, last_col = len(rows) - 1, len(columns) - 1
    origins = {"A": rooms[0, 0].centre, "B": rooms[last_row, last_col].centre, "C": rooms[last_row, 0].centre,
               "D": rooms[0, last_col].centre}
    return _Plan(xs[-1], ys[-1], walls, list(rooms.values()), [], doors, origins)


def _corridor_building(rng: np.random.Generator, spec: IndoorSpec) -> _Plan:
    """Rows of rooms along one or two corridors (see the module docstring)."""
    t = spec.wall
    length = float(rng.uniform(*spec.length))
    n_corridors = int(rng.integers(1, 3))
    # Bands from the south, line-to-line depths: [back row] front row, corridor, [middle row,
    # corridor,] front row [back row]. A back row's rooms are reached through the front row's.
    kinds = ["front"] + ["corridor", "middle"] * (n_corridors - 1) + ["corridor", "front"]
    if rng.random() < BACK_ROW_PROBABILITY:
        kinds.insert(0, "back")
    if rng.random() < BACK_ROW_PROBABILITY:
        kinds.append("back")
    depths = [float(rng.uniform(*(spec.corridor if k == "corridor" else spec.room))) + t for k in kinds]
    y_lines = [0.0] + np.cumsum(depths).tolist()
    depth = y_lines[-1]
    rooms: list[Space] = []
    corridors: list[Space] = []
    doors: list[Door] = []
    walls = [_Wall("x", 0.0, 0.0, length), _Wall("x", depth, 0.0, length), _Wall("y", 0.0, 0.0, depth),
             _Wall("y", length, 0.0, depth)]
    horizontal = {y: _Wall("x", y, 0.0, length) for y in y_lines[1:-1]}
    walls += horizontal.values()
    side_walls: dict[tuple[float, float], _Wall] = {}  # (x, band's y0) -> the wall between two units

    def clear_box(x0, y0, x1, y1):
        return x0 + t / 2, y0 + t / 2, x1 - t / 2, y1 - t / 2

    band_corridor = {}
    for k, kind in enumerate(kinds):
        if kind == "corridor":
            band_corridor[k] = Space(f"corridor{len(corridors) + 1}", "corridor", *clear_box(0.0, y_lines[k], length, y_lines[k + 1]))
            corridors.append(band_corridor[k])
    rows: dict[int, list[tuple[Space, float, float]]] = {}  # band -> [(space, x0, x1)] west to east
    for k, kind in enumerate(kinds):
        if kind == "corridor":
            continue
        y0, y1 = y_lines[k], y_lines[k + 1]
        if kind == "back":  # behind the front row, room for room
            front = k + 1 if k == 0 else k - 1
            units = [("room", x1 - x0) for _, x0, x1 in rows.get(front) or []] or None
        else:
            units = _units(rng, spec, length, int(rng.integers(1, 3)) if kind == "middle" else 0)
        if units is None:  # the south back row waits for its front row
            continue
        rows[k] = _place_row(units, y0, y1, t, rooms, corridors, walls, side_walls, horizontal, clear_box)
    if kinds[0] == "back":
        units = [("room", x1 - x0) for _, x0, x1 in rows[1]]
        rows[0] = _place_row(units, y_lines[0], y_lines[1], t, rooms, corridors, walls, side_walls, horizontal, clear_box)

    links = _Connectivity(rng, spec, [s.name for s in rooms + corridors], doors)
    for c in corridors[1:]:
        links.join(c.name, corridors[0].name)  # corridors meet at open junctions
    add_door = links.add_door

    # Per room, the doors it could have: (wall, stretch lo, stretch hi, the space beyond).
    exits: dict[str, list[tuple[_Wall, float, float, Space]]] = {}
    behind: dict[str, bool] = {}  # a back-row room
    for k, row in rows.items():
        y0, y1 = y_lines[k], y_lines[k + 1]
        for i, (space, x0, x1) in enumerate(row):
            if space.kind != "room":
                continue
            options = []
            if kinds[k] == "back":
                front = k + 1 if k == 0 else k - 1
                beyond = next(s for s, a, b in rows[front] if a == x0 and b == x1)
                options.append((horizontal[y1 if k == 0 else y0], x0, x1, beyond))
            else:
                for j, y in ((k - 1, y0), (k + 1, y1)):
                    if j in band_corridor:
                        options.append((horizontal[y], x0, x1, band_corridor[j]))
                for j, x in ((i - 1, x0), (i + 1, x1)):
                    if 0 <= j < len(row) and row[j][0].kind == "corridor":
                        options.append((side_walls[(x, y0)], y0, y1, row[j][0]))
            exits[space.name] = options
            behind[space.name] = kinds[k] == "back"
            if behind[space.name] or rng.random() < ROOM_DOOR_PROBABILITY:
                _open(add_door, rng, options, space)
        for i in range(len(row) - 1):
            (a, _, xa1), (b, _, _) = row[i], row[i + 1]
            if a.kind == "room" and b.kind == "room" and rng.random() < SIDE_DOOR_PROBABILITY:
                add_door(side_walls[(xa1, y0)], y0, y1, a, b)
    # What is not reachable yet gets a door out (front rooms first: back rooms go through them).
    for room in sorted(rooms, key=lambda r: behind[r.name]):
        if links.find(room.name) != links.find(corridors[0].name):
            _open(add_door, rng, exits[room.name], room)

    for k, corridor in band_corridor.items():
        if rng.random() >= FIRE_DOOR_PROBABILITY:
            continue
        lo, hi = y_lines[k], y_lines[k + 1]
        x = _fire_door_x(rng, length, horizontal[lo].openings + horizontal[hi].openings, spec.door[1])
        if x is None:
            continue
        width = min(float(rng.uniform(*spec.door)), corridor.y1 - corridor.y0 - 0.2)
        centre = float(rng.uniform(corridor.y0 + 0.1 + width / 2, corridor.y1 - 0.1 - width / 2))
        walls.append(_Wall("y", x, lo, hi, [(centre - width / 2, centre + width / 2)]))
        doors.append(Door(round(x, 4), round(centre, 4), round(width, 4), "y", (corridor.name, corridor.name)))

    south, north = rows[0], rows[len(kinds) - 1]
    origins = {"A": south[0][0].centre, "B": north[-1][0].centre, "C": north[0][0].centre, "D": south[-1][0].centre}
    return _Plan(length, depth, walls, rooms, corridors, doors, origins)


def _open(add_door, rng: np.random.Generator, options, room: Space) -> None:
    """A door from the room through one of its possible walls, chosen at random."""
    wall, lo, hi, beyond = options[int(rng.integers(len(options)))]
    add_door(wall, lo, hi, room, beyond)


def _place_row(units, y0, y1, t, rooms, corridors, walls, side_walls, horizontal, clear_box):
    """Rooms and cross corridors of one band, west to east, with the walls between them."""
    x, row = 0.0, []
    for i, (kind, w) in enumerate(units):
        x0, x1 = x, x + w
        x = x1
        if i < len(units) - 1:
            side_walls[(x1, y0)] = _Wall("y", x1, y0, y1)
            walls.append(side_walls[(x1, y0)])
        if kind == "corridor":
            space = Space(f"corridor{len(corridors) + 1}", "corridor", *clear_box(x0, y0, x1, y1))
            corridors.append(space)
            for y in (y0, y1):  # open junctions with the corridors south and north
                horizontal[y].openings.append((x0 + t / 2, x1 - t / 2))
        else:
            space = Space(f"room{len(rooms) + 1}", "room", *clear_box(x0, y0, x1, y1))
            rooms.append(space)
        row.append((space, x0, x1))
    return row


def _fire_door_x(rng: np.random.Generator, length: float, openings, widest_door: float) -> float | None:
    """Where a cross wall can split a corridor: away from its ends, cross corridors and room doors."""
    for _ in range(PARTITION_TRIES):
        x = float(rng.uniform(FIRE_DOOR_KEEP_OUT, length - FIRE_DOOR_KEEP_OUT))
        keep = lambda a, b: FIRE_DOOR_KEEP_OUT if b - a > widest_door + 0.01 else DOOR_CORNER_GAP  # noqa: E731
        if all(x < a - keep(a, b) or x > b + keep(a, b) for a, b in openings):
            return x
    return None


def _wall_rects(wall: _Wall, t: float) -> list[RectObstacle]:
    """The wall's solid stretches (extended by t/2 at both ends, so corners close) between its openings."""
    pieces, start = [], wall.lo - t / 2
    for a, b in sorted(wall.openings):
        if a > start:
            pieces.append((start, a))
        start = max(start, b)
    if wall.hi + t / 2 > start:
        pieces.append((start, wall.hi + t / 2))
    rects = []
    for a, b in pieces:
        if wall.axis == "x":
            rects.append(RectObstacle(round(a, 4), round(wall.at - t / 2, 4), round(b, 4), round(wall.at + t / 2, 4)))
        else:
            rects.append(RectObstacle(round(wall.at - t / 2, 4), round(a, 4), round(wall.at + t / 2, 4), round(b, 4)))
    return rects


def world_toml(world: VectorWorld) -> str:
    """The vector world as the project's TOML (read back by ``common.world.maps.read_vector_world``)."""
    lines = [f"# Generated by `srs map generate indoor` ({world.name}).", f'name = "{world.name}"',
             f"resolution = {world.resolution!r}", f"bounds = [{', '.join(repr(float(v)) for v in world.bounds)}]", "",
             "[origins]"]
    lines += [f"{label} = [{', '.join(repr(float(v)) for v in pose)}]" for label, pose in world.origins.items()]
    for obstacle in world.obstacles:
        if not isinstance(obstacle, RectObstacle):
            raise MapError(f"world_toml writes rect obstacles only, got {type(obstacle).__name__}")
        lines += ["", "[[obstacles]]", 'kind = "rect"', f"x0 = {obstacle.x0!r}", f"y0 = {obstacle.y0!r}",
                  f"x1 = {obstacle.x1!r}", f"y1 = {obstacle.y1!r}"]
    return "\n".join(lines) + "\n"
