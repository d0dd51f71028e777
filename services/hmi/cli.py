"""``srs hmi`` (the person's web page) and ``srs participant`` (the virtual participant).

    srs hmi                                  # prints http://127.0.0.1:8080/?token=..., map from the srs/map queryable
    srs hmi --map plaza --level 1 --port 0   # a fixed level (ignores the episode's setup), any free port
    srs hmi --study study/                   # study mode: participant id, counterbalanced setups, questions
    srs participant --level 3 --seed 7       # a simulated person at level 3 (instead of the page)
"""

from __future__ import annotations

import argparse

from app.options import add_config_options, effective_config, setup_logging


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "hmi", help="the person's web page: map, teleop, instructions, episode control",
        description="Serve the HMI page (aiohttp + websocket, every asset local): the map, the person's avatar and "
                    "detection circle, the joint progress and the robot's location (level 1), the robot's belief and "
                    "planned path (level 2), the five instructions (level 3), episode control and an e-stop. "
                    "Teleop with WASD / arrows or a gamepad's left stick.")
    p.add_argument("--map", metavar="NAME|FILE", help="built-in world or map file (default: [hmi] world, else the srs/map queryable)")
    p.add_argument("--level", type=int, choices=(1, 2, 3), help="fix the communication level (default: follow the "
                   "episode's setup, else [hmi] level)")
    p.add_argument("--host", help="address to serve on (default: [hmi] host)")
    p.add_argument("--port", type=int, help="port (default: [hmi] port; 0 = any free port)")
    p.add_argument("--study", metavar="FOLDER", nargs="?", const="", help="study mode, records in FOLDER "
                   "(default: [hmi] study_folder)")
    add_config_options(p)
    p.set_defaults(func=_cmd_hmi)

    q = subparsers.add_parser(
        "participant", help="a virtual participant that searches with the robot",
        description="Run a simulated person who sees only what the page shows at its level, walks toward unexplored "
                    "regions away from the robot, and at level 3 gives instructions as a participant would. "
                    "Deterministic with a seed.")
    q.add_argument("--level", type=int, choices=(1, 2, 3), required=True, help="communication level it sees and uses")
    q.add_argument("--seed", type=int, help="seed of its choices (default: [hmi] participant_seed)")
    q.add_argument("--map", metavar="NAME|FILE", help="built-in world or map file (default: the srs/map queryable)")
    add_config_options(q)
    q.set_defaults(func=_cmd_participant)


def _with(args: argparse.Namespace, **extra: object) -> dict:
    for key, value in extra.items():
        if value is not None:
            args.overrides.append(f"hmi.{key}={value!r}" if isinstance(value, str) else f"hmi.{key}={value}")
    return effective_config(args)


def _cmd_hmi(args: argparse.Namespace) -> int:
    from services.hmi import node

    cfg = _with(args, host=args.host, port=args.port, level=args.level)
    if args.level is not None:
        cfg["hmi"]["level_from_setup"] = False
    setup_logging(args.log_level, "hmi")
    study = None if args.study is None else (args.study or cfg["hmi"]["study_folder"])
    return node.run(cfg, args.map, study)


def _cmd_participant(args: argparse.Namespace) -> int:
    from services.hmi import node

    cfg = effective_config(args)
    setup_logging(args.log_level, "participant")
    seed = cfg["hmi"]["participant_seed"] if args.seed is None else args.seed
    return node.run_participant(cfg, args.level, seed, args.map)
