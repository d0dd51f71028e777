"""Experiments on any map: origins as names, as poses (`--origins 'A=12,3;B=40,22,1.57'`) or from a map_server sidecar.

A map_server copy of plaza without named origins stands for a researcher's own SLAM map; bad
poses (outside, in an obstacle, in a pocket cut off from the searched region, too near a wall)
are refused before any episode runs, with messages that say which origin and why.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from common.world.maps import OccupancyGrid, load_map, origins_sidecar, save_map_server
from experiments import cli
from experiments.origins import parse_origins
from experiments.records import read_results, read_series
from tests.shared_data import shared_path


def srs(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="srs")
    cli.register(parser.add_subparsers())
    args = parser.parse_args(list(argv))
    return args.func(args)


def plaza_map_server(folder, *, origins: bool = False, free=None) -> str:
    plaza = load_map("plaza")
    grid = OccupancyGrid(plaza.free if free is None else free, plaza.resolution, plaza.origin, "mine",
                         plaza.origins if origins else {})
    path = folder / "mine.yaml"
    save_map_server(grid, path)
    return str(path)


def test_origins_are_names_poses_or_both():
    assert parse_origins("A,B,C") == {"A": None, "B": None, "C": None}
    assert parse_origins(" A=12,3 ; B=40,22,1.57 ") == {"A": (12.0, 3.0, 0.0), "B": (40.0, 22.0, 1.57)}
    assert parse_origins("A;door-2=-3.5,4") == {"A": None, "door-2": (-3.5, 4.0, 0.0)}
    for text, message in (("A=12", "a pose is x,y or x,y,theta"), ("A=1,2,3,4", "a pose is x,y"),
                          ("A=1,nan", "a pose is x,y"), ("A/B=1,2", "part of the episode file names"),
                          ("A__B", "part of the episode file names"), ("A,A", "given twice"),
                          (" , ", "at least one origin"), ("=1,2", "origin name ''")):
        with pytest.raises(ValueError, match=message):
            parse_origins(text)


def test_poses_on_a_map_server_map_run_episodes(tmp_path, capsys):
    world = plaza_map_server(tmp_path)
    out = tmp_path / "results"
    assert srs("experiment", "--world", world, "--setups", "robot_only,person_only", "--origins",
               "east=13,16.5;south_1=21,14,1.5708", "--episodes", "1", "--timeout", "4", "--out", str(out),
               "--jobs", "2") == 0
    rows = {r["episode"]: r for r in read_results(out)}
    assert sorted(rows) == ["person_only__east__s0", "person_only__south_1__s0", "robot_only__east__s0",
                            "robot_only__south_1__s0"]
    assert all(r["world"] == world and r["duration"] == pytest.approx(4.0) and r["p_end"] > r["p0"] for r in rows.values())
    series = read_series(out / "episodes" / "robot_only__south_1__s0.csv")
    assert (series["robot_x"][0], series["robot_y"][0]) == (21.0, 14.0)
    assert series["robot_theta"][0] == pytest.approx(1.5708)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["starts"] == {"east": [13.0, 16.5, 0.0], "south_1": [21.0, 14.0, 1.5708]}
    # The same name at another pose would resume into episodes that started elsewhere: refused.
    assert srs("experiment", "--world", world, "--setups", "robot_only", "--origins", "east=13,17", "--episodes", "1",
               "--timeout", "4", "--out", str(out)) == 2
    assert "started elsewhere from origin(s) east (was [13.0, 16.5, 0.0])" in capsys.readouterr().err


def test_a_sidecar_names_the_origins_of_a_map_server_map(tmp_path):
    world = plaza_map_server(tmp_path, origins=True)
    assert "[origins]" in origins_sidecar(world).read_text()
    assert load_map(world).origins == load_map("plaza").origins
    out = tmp_path / "results"
    assert srs("experiment", "--world", world, "--setups", "robot_only", "--origins", "B", "--episodes", "1",
               "--timeout", "3", "--out", str(out)) == 0
    series = read_series(out / "episodes" / "robot_only__B__s0.csv")
    assert (series["robot_x"][0], series["robot_y"][0]) == load_map("plaza").origins["B"][:2]
    origins_sidecar(world).write_text("[origins]\nA = [1.0]\n")
    with pytest.raises(ValueError, match=r"mine.origins.toml: origin 'A' must be \[x, y\] or \[x, y, theta\]"):
        load_map(world)


def test_bad_poses_are_clear_errors_before_any_episode(tmp_path, capsys):
    plaza = load_map("plaza")
    free = plaza.free.copy()
    # A ring of wall around an open spot leaves a free pocket the searched region does not reach.
    iy, ix = np.unravel_index(np.argmax(plaza.clearance), plaza.shape)
    yy, xx = np.mgrid[: plaza.shape[0], : plaza.shape[1]]
    ring = np.hypot(yy - iy, xx - ix)
    free[(ring >= 15) & (ring < 18)] = False
    pocket = plaza.pixel_center(iy, ix)
    blocked = plaza.pixel_center(*np.argwhere(~plaza.free & (plaza.clearance == 0))[len(np.argwhere(~plaza.free)) // 2])
    world = plaza_map_server(tmp_path, free=free)
    out = tmp_path / "results"
    origins = (f"out=100,3;wall={blocked[0]:.2f},{blocked[1]:.2f};pocket={pocket[0]:.2f},{pocket[1]:.2f};"
               "tight=0.15,0.15;A")
    assert srs("experiment", "--world", world, "--setups", "robot_only,collab_l3", "--origins", origins,
               "--episodes", "1", "--timeout", "3", "--out", str(out)) == 2
    err = capsys.readouterr().err
    assert "origin 'A' is not a named origin of map 'mine' (it has none): give its pose, A=x,y[,theta], or list it " \
           f"in {tmp_path / 'mine.origins.toml'}" in err
    assert "origin 'out': origin (100.00, 3.00) is outside the map (x 0.0..30.0, y 0.0..24.0)" in err
    assert f"origin 'wall': origin ({blocked[0]:.2f}, {blocked[1]:.2f}) is inside an obstacle" in err
    assert "origin 'pocket': origin" in err and "is not connected to the searched area" in err
    assert "origin 'tight': origin (0.15, 0.15) is closer to an obstacle than the robot radius" in err
    assert not out.exists()


def test_poses_on_a_real_slam_map(tmp_path):
    """nav2's depot map (a real map_server map, no named origins): two starts picked in its open space run."""
    yaml = shared_path("maps/nav2_depot/depot.yaml")
    grid = load_map(yaml)
    region = grid.largest_free_region() & (grid.clearance > 1.0)
    picks = np.argwhere(region)[[0, -1]]
    (x0, y0), (x1, y1) = (grid.pixel_center(*p) for p in picks)
    out = tmp_path / "results"
    assert srs("experiment", "--world", str(yaml), "--setups", "robot_only", "--origins",
               f"P={x0:.2f},{y0:.2f};Q={x1:.2f},{y1:.2f},3.14", "--episodes", "1", "--timeout", "3",
               "--out", str(out), "--jobs", "2") == 0
    assert [r["episode"] for r in read_results(out)] == ["robot_only__P__s0", "robot_only__Q__s0"]
