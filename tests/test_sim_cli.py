"""`srs sim scan`: the one-shot laser, its file format and its errors."""

from __future__ import annotations

import math

import numpy as np

from app.cli import main


def test_scan_writes_laserscan_fields_and_sees_a_leg(tmp_path, capsys):
    out = tmp_path / "scan.npz"
    assert main(["sim", "scan", "plaza", "--pose", "13,16.5,0", "--leg", "15,16.5", "--leg", "13,18.5,0.08",
                 "--noise", "0", "--out", str(out)]) == 0
    with np.load(out) as scan:
        ranges = scan["ranges"]
        assert ranges.dtype == np.float32 and ranges.shape == (1081,)
        angle_min, inc = float(scan["angle_min"]), float(scan["angle_increment"])
        assert math.isclose(angle_min, -math.radians(135)) and math.isclose(inc, math.radians(270) / 1080)
        assert float(scan["range_min"]) == 0.1 and float(scan["range_max"]) == 30.0
    ahead = int(round(-angle_min / inc))  # beam 540 points along the heading
    assert ranges[ahead] == np.float32(2.0 - 0.06)
    left = int(round((math.pi / 2 - angle_min) / inc))
    assert abs(ranges[left] - (2.0 - 0.08)) < 1e-5
    assert "1081 beams" in capsys.readouterr().out


def test_scan_options_and_noise(tmp_path):
    out = tmp_path / "scan.npz"
    assert main(["sim", "scan", "plaza", "--pose", "13,16.5,0", "--beams", "91", "--fov", "90", "--range-max", "2.5",
                 "--out", str(out)]) == 0
    with np.load(out) as scan:
        ranges = scan["ranges"]
    assert ranges.shape == (91,) and np.isposinf(ranges).any()
    finite = ranges[np.isfinite(ranges)]
    assert finite.size and finite.max() <= 2.5


def test_scan_errors_name_the_problem(tmp_path, capsys):
    out = tmp_path / "scan.npz"
    assert main(["sim", "scan", "plaza", "--pose", "5,5,0", "--out", str(out)]) == 2
    assert "inside an obstacle" in capsys.readouterr().err
    assert main(["sim", "scan", "plaza", "--pose=-5,5,0", "--out", str(out)]) == 2
    assert "outside map" in capsys.readouterr().err
    missing = tmp_path / "nope.yaml"
    assert main(["sim", "scan", str(missing), "--pose", "1,1,0", "--out", str(out)]) == 2
    assert str(missing) in capsys.readouterr().err
    assert main(["sim", "scan", "plaza", "--pose", "1,1", "--out", str(out)]) == 2
    assert "--pose" in capsys.readouterr().err
    assert not out.exists()


def test_node_refuses_a_missing_or_malformed_map_naming_the_file(tmp_path, capsys):
    missing = tmp_path / "missing.yaml"
    assert main(["sim", "--map", str(missing)]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and "not found" in err
    bad = tmp_path / "bad.yaml"
    bad.write_text("image: x.pgm\nresolution: fast\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.2\n")
    assert main(["sim", "--map", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "resolution" in err


def test_node_refuses_inconsistent_rates_and_bad_origins(capsys):
    assert main(["sim", "--map", "plaza", "--set", "sim.laser_hz=30.0"]) == 2
    assert "laser_hz" in capsys.readouterr().err
    assert main(["sim", "--map", "plaza", "--origin", "Q"]) == 2
    assert "unknown origin 'Q'" in capsys.readouterr().err


def test_sim_starts_at_a_pose_on_a_map_without_origins(tmp_path):
    """An imported map has no named origins: --origin x,y[,theta] starts the episode there."""
    import subprocess
    import sys

    from common.world.maps import load_map, save_map_server

    grid = load_map("plaza")
    unlabelled = type(grid)(free=grid.free, resolution=grid.resolution, origin=grid.origin, name="plain")
    save_map_server(unlabelled, tmp_path / "plain.yaml")
    x, y, _ = grid.origins["A"]
    bad = subprocess.run([sys.executable, "-m", "app.cli", "sim", "--map", str(tmp_path / "plain.yaml"),
                          "--origin", "1,2,3,4"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--origin: expected 2 or 3 comma-separated finite numbers, got '1,2,3,4'" in bad.stderr
    refused = subprocess.run([sys.executable, "-m", "app.cli", "sim", "--map", str(tmp_path / "plain.yaml")],
                             capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2 and "unknown origin 'A'" in refused.stderr
    from common.contract.keys import Keys
    from common.world.map_source import search_grid_for
    from services.params import load_config
    from services.sim.core import SimCore

    cfg = load_config()
    plain = load_map(str(tmp_path / "plain.yaml"))
    core = SimCore(plain, search_grid_for(plain, cfg["search"]), cfg["sim"], cfg["search"], Keys())
    ok, why = core.reset("", x, y, 1.0)
    assert ok, why


def test_scan_shows_the_world_s_clutter_when_it_is_on(tmp_path, capsys):
    bare, cluttered = tmp_path / "bare.npz", tmp_path / "cluttered.npz"
    # From the middle passage of the plaza, facing east: a bench, a bin and an outdoor table ahead.
    for out, clutter in ((bare, "none"), (cluttered, "all")):
        assert main(["sim", "scan", "plaza", "--pose", "15.5,11.0,0", "--noise", "0", "--clutter", clutter,
                     "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "clutter none: 0 items" in text and "clutter all: 16 items" in text
    with np.load(bare) as a, np.load(cluttered) as b:
        nearer = b["ranges"] < a["ranges"] - 0.05
    assert 30 < nearer.sum() < 600  # benches and a bin in front of the walls, not a wall of clutter
