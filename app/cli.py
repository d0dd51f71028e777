"""The `srs` command: one entry point whose subcommands start and inspect every part.

    srs --help                 every subcommand, one line each
    srs router                 host a Zenoh router (what `srs launch` does for you)
    srs status                 who is alive on the bus, running or stalled, and each one's last heartbeat
    srs keys                   the key-expression table
    srs config --show          the effective configuration with units, ranges and descriptions

Each module in `COMMAND_MODULES` adds its subcommands with ``register(subparsers)``; each
subcommand sets ``func(args) -> exit code``. Modules import their heavy dependencies inside the
command, so ``srs --help`` stays fast. Values may start with a minus sign as people type them
(``srs sim scan MAP --pose -3.2,5,0``): `join_negative_values` hands them to argparse joined.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import os
import re
import sys
import threading
import time

from app.options import add_config_options, effective_config, setup_logging
from common.contract.config import ConfigError, to_toml
from deploy.params import LAUNCH

# Modules that add subcommands, in the order `srs --help` lists them.
COMMAND_MODULES = [
    "deploy.launch",
    "deploy.demo",
    "deploy.secure",
    "services.sim.cli",
    "services.tracker.cli",
    "services.explorer.cli",
    "services.planner.cli",
    "services.hmi.cli",
    "services.bridge.cli",
    "experiments.cli",
    "app.map_cli",
    "app.screenshot_cli",
]


def _cmd_keys(args: argparse.Namespace) -> int:
    from common.contract.keys import Keys, key_table_markdown

    print(key_table_markdown(Keys(args.namespace, args.robot_id, args.human_id)))
    return 0


def _cmd_config(args: argparse.Namespace) -> int:
    cfg = effective_config(args)
    if args.section:
        if args.section not in cfg:
            raise ConfigError(f"unknown section [{args.section}]; known: {', '.join(sorted(cfg))}")
        cfg = {args.section: cfg[args.section]}
    print(to_toml(cfg))
    return 0


def _cmd_router(args: argparse.Namespace) -> int:
    from common.transport.bus import open_router

    setup_logging(args.log_level, "router")
    session = open_router(args.listen, args.zenoh_config or "", args.connect)
    logging.getLogger("srs.router").info("Zenoh router listening on %s", ", ".join(args.listen))
    stop = threading.Event()
    from common.runtime.node import install_stop_signals

    install_stop_signals(stop)
    stop.wait()
    session.close()
    return 0


def _cmd_status(args: argparse.Namespace) -> int:
    from common.contract.messages import Heartbeat
    from common.transport.bus import Bus, BusConfig, keys_from_section
    from deploy.supervision import heartbeat_states, state

    cfg = effective_config(args)
    keys = keys_from_section(cfg["bus"])
    bus = Bus(BusConfig.from_section(cfg["bus"]), "status", "cli", keys)
    # A liveliness subscriber with history hears every token once the session has joined the
    # router; a single `get` right after opening can run before that and see nobody. Heartbeats:
    # those heard meanwhile, and the latest ones the services (and a launcher, for a frozen one) keep.
    seen: dict[str, bool] = {}
    beats: list[Heartbeat] = []
    try:
        bus.watch_alive(lambda key, alive: seen.__setitem__(key, alive))
        bus.subscribe_decoded(keys.heartbeat, Heartbeat, lambda key, beat: beats.append(beat))
        time.sleep(args.timeout)
        alive = sorted(set(k for k, up in seen.items() if up) | set(bus.alive(timeout=args.timeout)))
        alive = [k for k in alive if not k.endswith("/status/cli")]
        beats += bus.get(keys.heartbeat, Heartbeat, timeout=args.timeout)
    finally:
        bus.close()
    prefix = keys.alive_all[:-2]
    tokens = [tuple(k[len(prefix):].split("/", 1)) for k in alive]
    health = heartbeat_states(beats, time.time())
    # A frozen service's token may be gone while its launcher still holds its last heartbeat.
    rows = []
    for service, instance in tokens + sorted(set(health) - set(tokens)):
        beat, age = health.get((service, instance), (None, None))
        rows.append({"service": service, "instance": instance, "alive": (service, instance) in tokens,
                     "state": state(age, args.stall_timeout), "heartbeat_age": None if age is None else round(age, 2),
                     "turns": None if beat is None else beat.turns})
    if args.json:
        print(json.dumps(rows))
    else:
        print(f"{len(rows)} on {keys.namespace}:" if rows else f"nobody alive on {keys.namespace}")
        for row in rows:
            age = "-" if row["heartbeat_age"] is None else f"{row['heartbeat_age']:.1f} s ago"
            token = "" if row["alive"] else "  (liveliness token gone)"
            print(f"  {row['service']:12s} {row['instance']:8s} {row['state']:12s} heartbeat {age}{token}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="srs", description="Human-robot collaborative search with Social Reward Sources "
                                     "(S-RRT*), as Zenoh services with Rerun visualisation.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("keys", help="print the key-expression table", description="Print every Zenoh key the system uses.")
    p.add_argument("--namespace", default="srs")
    p.add_argument("--robot-id", default="r1")
    p.add_argument("--human-id", default="h1")
    p.set_defaults(func=_cmd_keys)

    p = sub.add_parser("config", help="print the effective configuration",
                       description="Print the effective configuration (defaults, then --config, then --set) as TOML, "
                                   "each parameter with its unit, allowed values and description.")
    p.add_argument("--show", action="store_true", help="print it (the default action)")
    p.add_argument("--section", help="only this [section]")
    add_config_options(p)
    p.set_defaults(func=_cmd_config)

    p = sub.add_parser("router", help="host a Zenoh router in this process",
                       description="Host a Zenoh router (no zenohd binary needed). Services connect to it.")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable; default tcp/127.0.0.1:7447)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="another router to connect to")
    p.add_argument("--zenoh-config", metavar="JSON5", help="Zenoh config file (TLS, auth, access control)")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    p.set_defaults(func=_cmd_router)

    p = sub.add_parser("status", help="list the services alive on the bus, running or stalled",
                       description="List the liveliness tokens srs/@alive/<service>/<instance> currently declared, with "
                                   "each service's state (running, stalled: no loop progress for --stall-timeout, or no "
                                   "heartbeat) and the age of its last heartbeat.")
    p.add_argument("--timeout", type=float, default=1.0, help="seconds to wait for answers")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--stall-timeout", type=float, default=LAUNCH.params["stall_timeout"].default, metavar="S",
                   help="call a service stalled when its last heartbeat is older than this (default: the launcher's)")
    add_config_options(p)
    p.set_defaults(func=_cmd_status)

    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


# A value that argparse would take for an option: a minus sign, then a digit or a decimal point (-3.2,5,0 or -.5).
NEGATIVE_VALUE = re.compile(r"-[0-9.]")


def _value_options(parser: argparse.ArgumentParser) -> tuple[set[str], set[str]]:
    """Option strings that take exactly one value, and those that take none, in the parser and all its subcommands."""
    single, flags = set(), set()
    for action in parser._actions:  # argparse keeps the parsed actions here (stable since Python 3.2)
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                sub_single, sub_flags = _value_options(sub)
                single, flags = single | sub_single, flags | sub_flags
        elif action.option_strings:
            (single if action.nargs in (None, "?") else flags).update(action.option_strings)
    return single, flags


def join_negative_values(parser: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """``--pose -3.2,5,0`` as ``--pose=-3.2,5,0``: argparse reads a value starting with '-' as an option and fails.

    Only options that take one value in every subcommand that has them are joined, so a flag followed
    by a negative positional is left alone; everything after ``--`` is untouched.
    """
    single, flags = _value_options(parser)
    joinable = single - flags
    out: list[str] = []
    i = 0
    while i < len(argv):
        token = argv[i]
        if token == "--":
            out += argv[i:]
            break
        if token in joinable and i + 1 < len(argv) and NEGATIVE_VALUE.match(argv[i + 1]):
            out.append(f"{token}={argv[i + 1]}")
            i += 2
            continue
        out.append(token)
        i += 1
    return out
# Two-word commands whose first word is also a command with a positional argument (``srs track BAG``):
# argparse cannot tell ``srs track train`` from a bag named "train", so the pair names its own parser.
TWO_WORD_COMMANDS = {("track", "train"): "track-train"}


def parse_args(parser: argparse.ArgumentParser, argv: list[str]) -> argparse.Namespace:
    """argv as people type it: two-word commands named, negative values joined to their options."""
    argv = list(argv)
    if tuple(argv[:2]) in TWO_WORD_COMMANDS:
        argv[:2] = [TWO_WORD_COMMANDS[tuple(argv[:2])]]
    return parser.parse_args(join_negative_values(parser, argv))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parse_args(parser, sys.argv[1:] if argv is None else argv)
    if getattr(args, "command", None) == "router" and not args.listen:
        args.listen = ["tcp/127.0.0.1:7447"]
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    if os.environ.get("SRS_RERUN_URL"):
        # A service launched with a Rerun server logs into it: import rerun before the bus opens,
        # so the import does not stall the service's loop once it is answering queries.
        from common.viz.logger import preload

        preload()
    try:
        code = int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"srs: config error: {exc}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt:
        code = 130
    if os.environ.get("SRS_RERUN_URL"):
        # The Rerun SDK's native threads can hold a finished process after atexit for seconds
        # (the launcher then has to kill it); our loggers are flushed and closed by now.
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


if __name__ == "__main__":
    sys.exit(main())
