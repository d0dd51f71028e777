"""Files a service keeps across restarts: where they live, and writing them so a reader never sees half of one.

    path = state_folder(cfg["state_dir"], "explorer") / "r1-0123abcd.npz"
    write_npz_atomically(path, header=np.array(json.dumps(h)), explored=explored)

The folder is the service's ``state_dir`` parameter if set, else ``$SRS_STATE_DIR/<service>``,
else ``~/.cache/srs-search/<service>``. A file is written beside its final name and renamed over
it (``os.replace`` is atomic): a crash mid-write leaves the old file, and no temporary one.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np


def state_folder(state_dir: str, service: str) -> Path:
    """Where ``service`` keeps its state (see the module docstring)."""
    if state_dir:
        return Path(state_dir).expanduser()
    if os.environ.get("SRS_STATE_DIR"):
        return Path(os.environ["SRS_STATE_DIR"]) / service
    return Path.home() / ".cache" / "srs-search" / service


def write_npz_atomically(path: Path, **arrays: np.ndarray) -> None:
    """``np.savez(path, **arrays)``, all or nothing; OSError if the folder cannot be written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=path.parent, prefix=path.stem, suffix=".tmp", delete=False) as tmp:
        try:
            np.savez(tmp, **arrays)
        except BaseException:
            tmp.close()
            os.unlink(tmp.name)
            raise
    os.replace(tmp.name, path)
