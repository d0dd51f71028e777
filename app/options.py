"""What every `srs` subcommand shares: --config / --set / --log-level, the effective config, logging.

The command modules of each part (``services/*/cli.py``, ``experiments/cli.py``, ``deploy/``) import
these; `app.cli` gathers the command modules into one parser. This module imports no command module,
so nothing forms a cycle through it.
"""

from __future__ import annotations

import argparse
import logging
import sys


def add_config_options(parser: argparse.ArgumentParser) -> None:
    """--config FILE and --set section.key=value, shared by every command that reads config."""
    parser.add_argument("--config", metavar="FILE", help="TOML file with [section] tables overriding the defaults")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one parameter (repeatable), e.g. --set sim.robot_max_v=0.5")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def effective_config(args: argparse.Namespace) -> dict:
    """The config a command asks for with --config and --set: every service's sections and [experiment]."""
    from experiments.params import EXPERIMENT
    from services.params import load_config

    return load_config(args.config, args.overrides, extra=(EXPERIMENT,))


def setup_logging(level: str, name: str) -> None:
    logging.basicConfig(level=getattr(logging, level), format=f"%(asctime)s {name} %(levelname)s %(name)s: %(message)s",
                        datefmt="%H:%M:%S", stream=sys.stderr)


def numbers_arg(counts: tuple[int, ...], what: str):
    """An argparse ``type=``: comma-separated numbers (`common.contract.config.parse_numbers`), the reason kept."""
    from common.contract.config import parse_numbers

    def parse(text: str) -> tuple[float, ...]:
        try:
            return parse_numbers(text, counts, what)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return parse
