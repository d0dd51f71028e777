"""The README is the front door: its key table and the commands it shows must stay true."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

from app.cli import build_parser, parse_args
from common.contract.keys import key_table_markdown

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def test_key_table_matches_the_registry():
    table = README.split("<!-- keys:begin -->\n", 1)[1].split("<!-- keys:end -->", 1)[0].strip()
    assert table == key_table_markdown(), "README key table is stale: paste the output of `srs keys`"


def _shown_srs_commands() -> list[list[str]]:
    commands = []
    for line in README.splitlines():
        m = re.match(r"^\s{4}(?:\S+=\S+\s+)*srs (.+?)(?:\s+#.*)?$", line)
        if m:
            commands.append(shlex.split(m.group(1)))
    return commands


def test_every_srs_command_shown_parses():
    parser = build_parser()
    commands = _shown_srs_commands()
    assert len(commands) >= 5
    for argv in commands:
        if argv == ["--help"]:
            continue
        args = parse_args(parser, argv)  # as srs reads it; SystemExit (test failure) on an unknown command or option
        assert hasattr(args, "func"), f"`srs {' '.join(argv)}` does not name a runnable command"


def _all_subparsers(parser, prefix=()):
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield (*prefix, name), sub
                yield from _all_subparsers(sub, (*prefix, name))


def test_every_subcommand_explains_itself():
    parser = build_parser()
    subs = list(_all_subparsers(parser))
    assert {path[0] for path, _ in subs} >= {"launch", "router", "status", "keys", "config", "map", "demo"}
    for path, sub in subs:
        text = sub.format_help()
        assert sub.description and len(sub.description) > 20, f"`srs {' '.join(path)}` needs a description"
        assert "usage:" in text
