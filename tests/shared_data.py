"""Locating ../shared (read-only reference maps and laser data); tests skip cleanly without it.

    from tests.shared_data import shared_path
    yaml = shared_path("maps/tb3_world/map.yaml")   # a Path, or pytest.skip when absent

SRS_SHARED overrides the location (default: the repo's sibling folder ``shared``).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_root() -> Path | None:
    root = Path(os.environ.get("SRS_SHARED", REPO.parent / "shared"))
    return root if root.is_dir() else None


def shared_path(relative: str) -> Path:
    root = shared_root()
    if root is None:
        pytest.skip("../shared is absent (a user's clone has none): reference-data test skipped")
    path = root / relative
    if not path.exists():
        pytest.skip(f"{path} is absent: reference-data test skipped")
    return path
