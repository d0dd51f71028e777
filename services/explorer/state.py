"""The explorer's state file: what it must get back after a crash (DESIGN.md §3, "nothing is lost").

One ``.npz`` per robot and search grid holds the episode id, the grid hash, the explored bits, the instructions
in force (their own encoding, so shapes and expiry come back exactly) and the ids of every
instruction already answered, and with theory of mind the predicted probability that the person searched each
cell. Writes go to a temporary file in the same directory and are renamed
over the old one (``os.replace`` is atomic), so a reader sees the old state or the new one, never
half of either. A missing, unreadable or foreign file reads as "no state" with a logged reason.

    store = StateStore(default_state_path("r1", search.hash))
    store.save(ExplorerState(...))
    state = store.load()         # ExplorerState or None
"""

from __future__ import annotations

import json
import logging
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.contract import codec
from common.contract.messages import Instruction, InstructionSet
from common.runtime.state_files import state_folder, write_npz_atomically

log = logging.getLogger("srs.explorer.state")

# Bump when the layout changes: older files then read as "no state" instead of as garbage.
STATE_FORMAT = 1
GRID_HASH_DIGITS = 12  # of the search grid's hash in the file name: enough to tell worlds and cell sizes apart


def default_state_path(robot_id: str, grid_hash: str, state_dir: str = "") -> Path:
    """``state_dir`` or ``$SRS_STATE_DIR/explorer`` or ``~/.cache/srs-search/explorer``, then ``<robot id>-<grid>.npz``.

    One file per robot and search grid (the first 12 hex digits of its hash): a belief only means
    something on its own grid, so an explorer started on another world neither reads nor
    overwrites it, and coming back to a world finds that world's state.
    """
    base = state_folder(state_dir, "explorer")
    return base / f"{robot_id}-{grid_hash[:GRID_HASH_DIGITS]}.npz"


@dataclass
class ExplorerState:
    """Everything the explorer needs to resume an episode."""

    episode_id: str
    grid_hash: str
    explored: np.ndarray  # uint8 [n_cells], the ExplorationMap bits
    instructions: list[Instruction] = field(default_factory=list)  # accepted and still in force
    answered: dict[str, str] = field(default_factory=dict)  # instruction id -> last state answered
    # With theory of mind: q_h as ExplorationMap.partner_searched carries it (uint8); empty without it.
    partner_searched: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.uint8))


class StateStore:
    """Atomic load/save of an `ExplorerState` at one path."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.writes = 0

    def save(self, state: ExplorerState) -> None:
        header = json.dumps({"format": STATE_FORMAT, "episode_id": state.episode_id, "grid_hash": state.grid_hash,
                             "answered": state.answered})
        instructions = codec.encode(InstructionSet(stamp=0.0, hid="", instructions=list(state.instructions)))
        write_npz_atomically(self.path, header=np.array(header), explored=np.asarray(state.explored, dtype=np.uint8),
                             instructions=np.frombuffer(instructions, dtype=np.uint8),
                             partner_searched=np.asarray(state.partner_searched, dtype=np.uint8))
        self.writes += 1

    def load(self) -> ExplorerState | None:
        if not self.path.exists():
            return None
        try:
            with open(self.path, "rb") as handle, np.load(handle, allow_pickle=False) as archive:
                header = json.loads(str(archive["header"]))
                explored = np.array(archive["explored"], dtype=np.uint8)
                blob = archive["instructions"].tobytes()
                # Files written before theory of mind was kept have no prediction: none is restored.
                partner = (np.array(archive["partner_searched"], dtype=np.uint8) if "partner_searched" in archive.files
                           else np.zeros(0, dtype=np.uint8))
            if header.get("format") != STATE_FORMAT:
                log.warning("state file %s has format %r, expected %d: starting fresh", self.path,
                            header.get("format"), STATE_FORMAT)
                return None
            instructions = codec.decode(blob, InstructionSet).instructions
            return ExplorerState(episode_id=str(header["episode_id"]), grid_hash=str(header["grid_hash"]),
                                 explored=explored, instructions=instructions,
                                 answered={str(k): str(v) for k, v in header["answered"].items()},
                                 partner_searched=partner)
        except (OSError, ValueError, KeyError, EOFError, TypeError, zipfile.BadZipFile, codec.DecodeError) as exc:
            log.warning("state file %s is unreadable (%s): starting fresh", self.path, exc)
            return None
