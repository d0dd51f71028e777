"""The behaviour reference of issue 15's restructuring: three 120 s lockstep episodes on plaza.

The house was rebuilt (one node layer, a layered ``common/``, instruction kinds declared once) as one
series of commits that must not change what the system does. This module runs three in-process
episodes that exercise every core (simulator, tracker, explorer, planner, participant at levels 1–3,
passers-by) and compares their result rows and per-cell first-seen times with a reference recorded
on the commit before the series; the reference file names that commit and is never re-recorded
inside the series::

    python -m tests.behaviour_reference --record     # only on the commit the file names
    pytest tests/test_behaviour_reference.py         # compares
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
from pathlib import Path

import numpy as np

REFERENCE = Path(__file__).with_name("data") / "behaviour_reference_plaza.json"
EPISODE_SECONDS = 120.0
# (setup, origin, seed, config overrides): levels 1-3, origins A/B/C, one with passers-by for the tracker.
EPISODES = (
    ("collab_l3", "A", 1, ("sim.walkers=4",)),
    ("collab_l2", "B", 2, ()),
    ("collab_l1", "C", 3, ()),
)
# Result-row fields that measure the machine, not the behaviour.
MACHINE_FIELDS = ("wall_s", "real_time_factor", "cpu_s", "real_time_factor_cpu")


def _jsonable(value):
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    return value


def run_reference_episode(setup: str, origin: str, seed: int, overrides: tuple[str, ...]) -> dict:
    """One episode's behaviour: its result row (machine fields dropped) and per-cell first-seen truth."""
    from experiments.episode import simulate_episode
    from experiments.setups import EpisodeSpec

    spec = EpisodeSpec("plaza", setup, origin, seed, EPISODE_SECONDS)
    row, _, _, truth = simulate_episode(spec, None, list(overrides))  # truth: services.sim.truth.EpisodeMetrics
    return {
        "row": {k: _jsonable(v) for k, v in row.items() if k not in MACHINE_FIELDS},
        "first_seen_time": [_jsonable(float(v)) for v in truth.first_seen_time],
        "first_seen_by": [int(v) for v in truth.first_seen_by],
    }


def record() -> None:
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                            cwd=REFERENCE.parent).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True,
                           check=True, cwd=REFERENCE.parent).stdout.strip()
    if dirty:
        raise SystemExit("record on a clean checkout: the file names the commit it was recorded on")
    episodes = [{"setup": s, "origin": o, "seed": seed, "overrides": list(ov), **run_reference_episode(s, o, seed, ov)}
                for s, o, seed, ov in EPISODES]
    REFERENCE.write_text(json.dumps({"commit": commit, "world": "plaza", "seconds": EPISODE_SECONDS,
                                     "episodes": episodes}, separators=(",", ":")) + "\n")
    print(f"recorded {len(episodes)} episodes on {commit} into {REFERENCE}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--record", action="store_true", help="record the reference on this (clean) commit")
    if parser.parse_args().record:
        record()
