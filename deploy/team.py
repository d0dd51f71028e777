"""A launch plan for a team: ``srs launch --robots N --people P`` (or ``robots`` / ``people`` in ``[launch]``).

The launch file describes one robot and one person; `expand_team` turns it into the team's
processes. Which services run per agent and which are shared (docs/architecture.md, "Teams"):

| service | runs | why |
|---|---|---|
| tracker, explorer, planner, baseline, bridge | once per robot (``bus.robot_id`` r1, r2, ...) | each robot has its own laser, belief and plan; a robot's services die with it, not the team |
| sim | once, ``sim.robots = N``, ``sim.people = P`` | one world: robots must see and bump into each other and the people |
| participant, hmi | once per person (``bus.human_id`` h1, h2, ...; ``hmi.person``) | each person drives their own avatar and sees their own view |
| map, record and any other program | once | shared data, one recording |

Robot r1 and person h1 keep the launch file's names and arguments; the others are the same
entries named ``<name>-<id>`` with ``--set bus.robot_id=<id>`` (or ``bus.human_id`` and
``hmi.person=partner-<id>``, a seed of their own for a participant, any free port for a page)::

    plan = expand_team(read_launch_file("deploy/local.toml"), robots=2, people=2)
"""

from __future__ import annotations

import dataclasses

from common.contract.keys import human_ids, robot_ids

PER_ROBOT = ("tracker", "explorer", "planner", "baseline", "bridge")
PER_PERSON = ("participant", "hmi")
SEED_STEP = 7919  # participant k > 1 gets seed + SEED_STEP * (k - 1): people of a team choose differently


def subcommand(spec) -> str:
    """The `srs` subcommand of a service ('' for a program that is not one)."""
    return spec.argv[3] if spec.is_srs and len(spec.argv) > 3 else ""


def _with(spec, name: str, extra: list[str]):
    return dataclasses.replace(spec, name=name, argv=[*spec.argv, *extra])


def _seed(argv: list[str]) -> int:
    for i, arg in enumerate(argv[:-1]):
        if arg == "--seed":
            return int(argv[i + 1])
    return 0


def expand_team(plan, robots: int = 1, people: int = 1, first_robot: str = "r1", first_person: str = "h1"):
    """The plan with a process per robot and per person where the service is per agent (see the module docstring)."""
    if robots < 1 or people < 1:
        raise ValueError(f"a team needs at least one robot and one person, got {robots} and {people}")
    if robots == 1 and people == 1:
        return plan
    rids, hids = robot_ids(first_robot, robots), human_ids(first_person, people)
    services = []
    for spec in plan.services:
        command = subcommand(spec)
        if command == "sim":
            services.append(_with(spec, spec.name, ["--set", f"sim.robots={robots}", "--set", f"sim.people={people}"]))
            continue
        services.append(spec)
        if command in PER_ROBOT:
            services += [_with(spec, f"{spec.name}-{rid}", ["--set", f"bus.robot_id={rid}"]) for rid in rids[1:]]
        elif command in PER_PERSON:
            for k, hid in enumerate(hids[1:], 1):
                extra = ["--set", f"bus.human_id={hid}", "--set", f"hmi.person=partner-{hid}"]
                if command == "participant":
                    extra += ["--seed", str(_seed(spec.argv) + SEED_STEP * k)]
                else:
                    extra += ["--set", "hmi.port=0"]  # one page per person: any free port, printed at its start
                services.append(_with(spec, f"{spec.name}-{hid}", extra))
    return dataclasses.replace(plan, services=services)
