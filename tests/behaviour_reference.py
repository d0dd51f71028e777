"""Behaviour references: short lockstep episodes whose results must not change unless behaviour is meant to.

Each reference is a few in-process episodes that exercise every core (simulator, tracker, explorer,
planner, participant, passers-by); their result rows and per-cell first-seen times are recorded
with the commit they were recorded on, and tests/test_behaviour_reference.py compares, exactly.

* ``plaza``: three 120 s episodes (levels 1-3, origins A/B/C, one with passers-by), recorded on
  the commit before issue 15's restructuring.
* ``campus``: two 60 s episodes on the protocol's map (collab_l3 with passers-by, collab_l1
  without), recorded on the commit before issue 17's speed-ups: a speed-up must leave them
  bit-identical, on the map whose size the speed-ups are for.

A refactoring or a speed-up never re-records; a change meant to change behaviour re-records every
reference in a commit of its own::

    python -m tests.behaviour_reference --record                  # every reference, on a clean checkout
    python -m tests.behaviour_reference --record --world campus   # one (a new reference)
    pytest tests/test_behaviour_reference.py                      # compares
"""

from __future__ import annotations

import argparse
import gzip
import json
import math
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from experiments.interaction import FIELDS as INTERACTION_FIELDS

DATA = Path(__file__).with_name("data")
# Result-row fields that measure the machine, not the behaviour.
MACHINE_FIELDS = ("wall_s", "real_time_factor", "cpu_s", "real_time_factor_cpu")
# Result-row fields added after a reference was recorded (issues 14, 18, 19): compared once it is re-recorded with them.
NEWER_FIELDS = ("participant_style", "theory_of_mind", "brier", "brier_seen_only", "brier_isotropic",
                "robots", "agent_contributions", *INTERACTION_FIELDS)


@dataclass(frozen=True)
class Reference:
    world: str
    seconds: float
    # (setup, origin, seed, config overrides)
    episodes: tuple[tuple[str, str, int, tuple[str, ...]], ...]
    # Campus has 36,000 cells, most never seen in a short episode: 660 KB as text, 8 KB gzipped.
    gzipped: bool = False

    @property
    def path(self) -> Path:
        return DATA / f"behaviour_reference_{self.world}.json{'.gz' if self.gzipped else ''}"

    def load(self) -> dict:
        raw = gzip.decompress(self.path.read_bytes()) if self.gzipped else self.path.read_bytes()
        return json.loads(raw)

    def save(self, content: dict) -> None:
        raw = (json.dumps(content, separators=(",", ":")) + "\n").encode()
        self.path.write_bytes(gzip.compress(raw, mtime=0) if self.gzipped else raw)


REFERENCES = {r.world: r for r in (
    Reference("plaza", 120.0, (
        ("collab_l3", "A", 1, ("sim.walkers=4",)),
        ("collab_l2", "B", 2, ()),
        ("collab_l1", "C", 3, ()),
    )),
    Reference("campus", 60.0, (
        ("collab_l3", "A", 7, ("sim.walkers=4",)),
        ("collab_l1", "C", 8, ()),
    ), gzipped=True),
)}


def _jsonable(value):
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    return value


def run_reference_episode(world: str, seconds: float, setup: str, origin: str, seed: int,
                          overrides: tuple[str, ...]) -> dict:
    """One episode's behaviour: its result row (machine fields dropped) and per-cell first-seen truth."""
    from experiments.episode import simulate_episode
    from experiments.setups import EpisodeSpec

    spec = EpisodeSpec(world, setup, origin, seed, seconds)
    row, _, _, truth = simulate_episode(spec, None, list(overrides))  # truth: services.sim.truth.EpisodeMetrics
    return {
        "row": {k: _jsonable(v) for k, v in row.items() if k not in MACHINE_FIELDS},
        "first_seen_time": [_jsonable(float(v)) for v in truth.first_seen_time],
        "first_seen_by": [int(v) for v in truth.first_seen_by],
    }


def clean_commit() -> str:
    """The commit HEAD names, refusing a checkout with changes (a reference names the commit it was recorded on)."""
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                            cwd=DATA).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True,
                           check=True, cwd=DATA).stdout.strip()
    if dirty:
        raise SystemExit("record on a clean checkout: the file names the commit it was recorded on")
    return commit


def record(reference: Reference, commit: str) -> None:
    episodes = [{"setup": s, "origin": o, "seed": seed, "overrides": list(ov),
                 **run_reference_episode(reference.world, reference.seconds, s, o, seed, ov)}
                for s, o, seed, ov in reference.episodes]
    reference.save({"commit": commit, "world": reference.world, "seconds": reference.seconds, "episodes": episodes})
    print(f"recorded {len(episodes)} {reference.world} episodes on {commit} into {reference.path}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--record", action="store_true", help="record the reference(s) on this (clean) commit")
    parser.add_argument("--world", choices=sorted(REFERENCES), help="only this reference (default: all)")
    args = parser.parse_args()
    if args.record:
        commit = clean_commit()  # once: the first reference written makes the checkout dirty
        for name in [args.world] if args.world else list(REFERENCES):
            record(REFERENCES[name], commit)
