"""The command line as people type it: option values that start with a minus sign, run as real `srs` processes.

argparse reads ``--pose -3.2,5,0`` as two options and fails ("expected one argument"); `app.cli`
joins such a value to its option before parsing, for every subcommand. The map here is the plaza
moved so that its origins lie at negative coordinates.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.cli import build_parser, join_negative_values
from common.world.maps import load_map, save_map_server

REPO = Path(__file__).resolve().parents[1]
# Plaza's origin A (13, 16.5) lands at (-3.2, -5.5); origin B (21, 14) at (4.8, -8).
SHIFT = (-16.2, -22.0)
START = "-3.2,-5.5"


@pytest.fixture(scope="module")
def shifted_map(tmp_path_factory) -> Path:
    plaza = load_map("plaza")
    moved = type(plaza)(free=plaza.free, resolution=plaza.resolution, name="plaza_moved",
                        origin=(plaza.origin[0] + SHIFT[0], plaza.origin[1] + SHIFT[1]))
    path = tmp_path_factory.mktemp("map") / "plaza_moved.yaml"
    save_map_server(moved, path)
    return path


def srs(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app.cli", *argv], cwd=REPO, capture_output=True, text=True, timeout=120)


def test_sim_scan_takes_a_pose_with_negative_coordinates(shifted_map, tmp_path):
    out = tmp_path / "scan.npz"
    done = srs("sim", "scan", str(shifted_map), "--pose", f"{START},0", "--leg", "-1.2,-5.5", "--noise", "0",
               "--out", str(out))
    assert done.returncode == 0, done.stderr
    with np.load(out) as scan:
        ranges, angle_min, inc = scan["ranges"], float(scan["angle_min"]), float(scan["angle_increment"])
    assert ranges[int(round(-angle_min / inc))] == np.float32(2.0 - 0.06)  # the leg 2 m straight ahead


def test_plan_takes_a_start_and_a_goal_with_negative_coordinates(shifted_map, tmp_path):
    out = tmp_path / "plan.json"
    done = srs("plan", str(shifted_map), "--start", START, "--goal", "4.8,-8", "--nodes", "400", "--seed", "1",
               "--out", str(out))
    assert done.returncode == 0, done.stderr
    plan = json.loads(out.read_text())
    assert plan["start"] == [-3.2, -5.5] and plan["goal"] == [4.8, -8.0]


def test_explorer_fields_takes_a_disc_with_negative_coordinates(shifted_map, tmp_path):
    out = tmp_path / "fields.npz"
    done = srs("explorer", "fields", str(shifted_map), "--origin", START, "--explored-disc", f"{START},5",
               "--out", str(out))
    assert done.returncode == 0, done.stderr
    with np.load(out) as fields:
        assert np.isfinite(fields["R"]).any()


def test_only_options_that_take_one_value_are_joined():
    parser = build_parser()
    assert join_negative_values(parser, ["sim", "scan", "m", "--pose", "-3.2,5,0", "--seed", "-1"]) == \
        ["sim", "scan", "m", "--pose=-3.2,5,0", "--seed=-1"]
    # A flag keeps what follows; words, plain values and everything after "--" stay as typed.
    assert join_negative_values(parser, ["sim", "--autostart", "-3"]) == ["sim", "--autostart", "-3"]
    assert join_negative_values(parser, ["plan", "m", "--start", "A", "--goal", "-.5,2", "--", "--goal", "-1,2"]) == \
        ["plan", "m", "--start", "A", "--goal=-.5,2", "--", "--goal", "-1,2"]
    assert join_negative_values(parser, ["plan", "m", "--start", "--goal"]) == ["plan", "m", "--start", "--goal"]
