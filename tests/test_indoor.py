"""Indoor worlds by seed (common.world.indoor) and `srs map generate indoor`."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from common.world.indoor import STYLES, IndoorSpec, generate_indoor, world_toml
from common.world.maps import FOUR_CONNECTED, MapError, load_map, rasterise, read_vector_world

REPO = Path(__file__).resolve().parents[1]
SRS = str(REPO / ".venv" / "bin" / "srs")
ROBOT_FITS = 0.3 + 0.1  # the 0.6 m robot with the planner's default margin
LAYOUTS = range(20)  # the benchmark's layouts


@pytest.mark.parametrize("seed", LAYOUTS)
def test_every_layout_keeps_its_size_ranges_and_the_robot_reaches_every_room(seed):
    layout = generate_indoor(seed)
    spec = layout.spec
    grid = layout.grid()
    for room in layout.rooms:
        assert spec.room[0] - 1e-9 <= room.x1 - room.x0 <= spec.room[1] + 1e-9
        assert spec.room[0] - 1e-9 <= room.y1 - room.y0 <= spec.room[1] + 1e-9
    for corridor in layout.corridors:
        width = min(corridor.x1 - corridor.x0, corridor.y1 - corridor.y0)
        assert spec.corridor[0] - 1e-9 <= width <= spec.corridor[1] + 1e-9
    assert layout.doors and all(spec.door[0] - 1e-9 <= d.width <= spec.door[1] + 1e-9 for d in layout.doors)
    # The robot fits through every door: one connected region holds all rooms and corridors.
    labels, _ = ndimage.label(grid.clearance >= ROBOT_FITS, structure=FOUR_CONNECTED)
    centres = np.array([s.centre for s in layout.rooms + layout.corridors])
    regions = labels[grid.world_to_pixel(centres)]
    assert np.all(regions > 0) and len(set(regions.tolist())) == 1
    assert all(bool(grid.is_free(np.array(pose[:2]))) for pose in grid.origins.values())
    x0, y0, x1, y1 = grid.bounds
    assert x1 - x0 >= spec.length[0] and np.linalg.norm(np.subtract(grid.origins["A"][:2], grid.origins["B"][:2])) >= 30.0


def test_the_seed_fixes_the_layout_and_both_styles_come_out():
    assert world_toml(generate_indoor(7).world) == world_toml(generate_indoor(7).world)
    assert world_toml(generate_indoor(7).world) != world_toml(generate_indoor(8).world)
    assert {generate_indoor(seed).style for seed in LAYOUTS} == set(STYLES)
    assert generate_indoor(7, style="suites").style == "suites" and not generate_indoor(7, style="suites").corridors
    with pytest.raises(MapError, match="style"):
        generate_indoor(1, style="castle")
    with pytest.raises(MapError, match="resolution"):
        generate_indoor(1, IndoorSpec(resolution=0.5))


@pytest.mark.parametrize("style", STYLES)
def test_doors_are_openings_in_walls_and_paths_through_them_are_counted(style):
    layout = generate_indoor(4, style=style)
    grid = layout.grid()
    t = layout.spec.wall
    for k, door in enumerate(layout.doors):
        x0, y0, x1, y1 = door.opening(t)
        assert bool(grid.is_free(np.array([(x0 + x1) / 2, (y0 + y1) / 2])))
        # Just beyond either end of the opening the wall is solid.
        along = np.array([1.0, 0.0]) if door.axis == "x" else np.array([0.0, 1.0])
        for side in (-1, 1):
            assert not bool(grid.is_free(np.array([door.x, door.y]) + side * (door.width / 2 + 0.1) * along))
        across = np.array([0.0, 1.0]) if door.axis == "x" else np.array([1.0, 0.0])
        through = np.array([door.x, door.y]) + np.outer([-1.0, 1.0], across)
        assert layout.doors_crossed(through) == [k]
        assert layout.doors_crossed(through + 3 * door.width * along) != [k]


def test_the_toml_and_the_map_server_map_give_back_the_same_grid(tmp_path):
    proc = subprocess.run([SRS, "map", "generate", "indoor", "--seed", "5", "--out", str(tmp_path / "w")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "indoor_5" in proc.stdout and "doors" in proc.stdout
    layout = generate_indoor(5)
    grid = layout.grid()
    from_toml = rasterise(read_vector_world(tmp_path / "w" / "indoor_5.toml"))
    assert np.array_equal(from_toml.free, grid.free) and from_toml.origins == grid.origins
    from_yaml = load_map(tmp_path / "w" / "indoor_5.yaml")
    assert np.array_equal(from_yaml.free, grid.free) and from_yaml.origin == grid.origin
    facts = json.loads((tmp_path / "w" / "indoor_5.layout.json").read_text())
    assert facts["seed"] == 5 and len(facts["doors"]) == len(layout.doors) and set(facts["origins"]) == {"A", "B", "C", "D"}
    bad = subprocess.run([SRS, "map", "generate", "indoor", "--seed", "5", "--out", str(tmp_path / "x"), "--resolution", "0.5"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "resolution" in bad.stderr and not (tmp_path / "x").exists()
