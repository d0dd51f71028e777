"""Every configuration section the services read, registered in one place: the effective config without a command line.

Each service declares its own section in its ``params.py``; the shared ones are the bus's
(`common.transport.bus`), the search grid's (`common.contract.params`) and the visualisation's
(`common.viz.params`). This module imports them all, so a library user — an experiment, a test,
a notebook — gets exactly what a service started from the command line would read::

    from services.params import load_config
    cfg = load_config("my.toml", ["planner.nodes=5000"])       # {section: {key: value}}
    cfg["planner"]["nodes"], cfg["search"]["cell"]

Layers above the services add their own sections with ``extra`` (the experiment runner passes
``experiments.params.EXPERIMENT``); `app.cli` reads the same way for every subcommand.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Sequence

from common.contract import config
from common.contract.config import Section
from common.contract.params import SEARCH
from common.transport.bus import BUS
from common.viz.params import VIZ
from services.bridge.params import BRIDGE
from services.explorer.params import EXPLORER
from services.hmi.params import HMI
from services.planner.params import PLANNER
from services.sim.params import SIM
from services.tracker.params import TRACKER

# In the order `srs config --show` prints them.
SECTIONS: tuple[Section, ...] = (BUS, SEARCH, SIM, TRACKER, EXPLORER, PLANNER, HMI, BRIDGE, VIZ)


def load_config(path: str | Path | None = None, overrides: Iterable[str] = (),
                extra: Sequence[Section] = ()) -> dict[str, dict[str, Any]]:
    """The effective config: every service section (and ``extra``) from its defaults, then the TOML file, then overrides.

    A bad file, key or value raises `common.contract.config.ConfigError` naming it.
    """
    names = [s.name for s in (*SECTIONS, *extra)]
    return config.load_config(path, list(overrides), sections=names)
