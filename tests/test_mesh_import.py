"""Tests for common.world.mesh_import and `srs map from-mesh`: small OBJ models written here, and the
BRL CAD model of ../shared against the map shipped beside it (skipped when ../shared is absent)."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from app import map_cli
from common.world.maps import load_map
from common.world.mesh_import import PGM_FREE, PGM_OCCUPIED, PGM_UNKNOWN, MeshError, mesh_to_map, read_obj, write_map
from tests.shared_data import shared_path

RES = 0.1


# ----- building small models ---------------------------------------------------
class Model:
    """Collects polygons and writes them as OBJ text (1-based ``v``/``f`` lines)."""

    def __init__(self):
        self.vertices: list[tuple[float, float, float]] = []
        self.faces: list[list[int]] = []

    def polygon(self, *points):
        start = len(self.vertices) + 1
        self.vertices.extend(points)
        self.faces.append(list(range(start, start + len(points))))
        return self

    def floor(self, x0, y0, x1, y1, z):
        """Horizontal rectangle facing up (counter-clockwise seen from above)."""
        return self.polygon((x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z))

    def ceiling(self, x0, y0, x1, y1, z):
        """Horizontal rectangle facing down."""
        return self.polygon((x0, y0, z), (x0, y1, z), (x1, y1, z), (x1, y0, z))

    def wall(self, xa, ya, xb, yb, z0, z1):
        """Vertical rectangle above the segment (xa, ya)-(xb, yb)."""
        return self.polygon((xa, ya, z0), (xb, yb, z0), (xb, yb, z1), (xa, ya, z1))

    def box(self, x0, y0, x1, y1, z0, z1):
        """A closed box: top, bottom and four sides."""
        self.floor(x0, y0, x1, y1, z1).ceiling(x0, y0, x1, y1, z0)
        for xa, ya, xb, yb in ((x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)):
            self.wall(xa, ya, xb, yb, z0, z1)
        return self

    def text(self) -> str:
        lines = [f"v {x} {y} {z}" for x, y, z in self.vertices]
        lines += ["f " + " ".join(map(str, face)) for face in self.faces]
        return "# written by the test\n" + "\n".join(lines) + "\n"

    def write(self, path):
        path.write_text(self.text())
        return path


def import_model(tmp_path, model: Model, **options):
    return mesh_to_map(read_obj(model.write(tmp_path / "model.obj")), resolution=RES, **options)


def pixel_at(result, x, y) -> int:
    return int(result.pixels[int((y - result.origin[1]) / RES), int((x - result.origin[0]) / RES)])


def ground_at(result, x, y) -> float:
    return float(result.ground_z[int((y - result.origin[1]) / RES), int((x - result.origin[0]) / RES)])


# ----- the method on small models --------------------------------------------
def test_a_box_on_a_floor_walls_off_its_footprint(tmp_path):
    result = import_model(tmp_path, Model().floor(0, 0, 10, 10, 0.0).box(4, 4, 6, 6, 0.0, 1.0), seed=(1.0, 1.0))
    # The floor runs on under the box (the lowest surface): only the box's walls keep the fill out.
    assert pixel_at(result, 5.0, 5.0) == PGM_OCCUPIED and np.isnan(ground_at(result, 5.0, 5.0))
    assert pixel_at(result, 3.85, 5.0) == PGM_FREE and pixel_at(result, 4.05, 5.0) == PGM_OCCUPIED
    assert pixel_at(result, 6.15, 5.0) == PGM_FREE and pixel_at(result, 5.95, 5.0) == PGM_OCCUPIED
    # A wall on x = 4 falls in the cells starting there: 21 x 21 cells from 4.0 to 6.1.
    assert result.free_area_m2 == pytest.approx(100.0 - 2.1**2)
    assert pixel_at(result, -0.5, 5.0) == PGM_UNKNOWN  # the border beyond the model
    assert result.origin == (-1.0, -1.0) and result.pixels.shape == (120, 120)
    assert ground_at(result, 1.0, 1.0) == 0.0


def test_a_ramp_is_walkable_and_its_ground_is_interpolated(tmp_path):
    model = Model().floor(0, 0, 5, 5, 0.0).floor(10, 0, 15, 5, 1.0)
    model.polygon((5, 0, 0.0), (10, 0, 1.0), (10, 5, 1.0), (5, 5, 0.0))  # 0.02 m per cell, n_z = 0.98
    result = import_model(tmp_path, model, seed=(1.0, 2.5))
    assert result.free_area_m2 == pytest.approx(75.0)
    assert ground_at(result, 7.55, 2.5) == pytest.approx(0.51, abs=1e-4)
    assert ground_at(result, 12.0, 2.5) == pytest.approx(1.0)


def test_a_platform_whose_step_is_too_high_is_not_reached(tmp_path):
    model = Model().floor(0, 0, 10, 5, 0.0).floor(10, 0, 15, 5, 0.5).wall(10, 0, 10, 5, 0.0, 0.5)
    low = import_model(tmp_path, model, seed=(2.0, 2.5))
    assert pixel_at(low, 12.0, 2.5) == PGM_OCCUPIED and pixel_at(low, 2.0, 2.5) == PGM_FREE
    assert low.free_area_m2 == pytest.approx(50.0)
    # Seeded on the platform, the floor is the unreachable part (the wall's cells on x = 10 too).
    high = import_model(tmp_path, model, seed=(12.0, 2.5))
    assert pixel_at(high, 2.0, 2.5) == PGM_OCCUPIED and high.free_area_m2 == pytest.approx(24.5)
    # With a 0.6 m step the 0.5 m face is no wall and the step is walkable.
    assert import_model(tmp_path, model, seed=(2.0, 2.5), step=0.6).free_area_m2 == pytest.approx(75.0)
    # Without a face the ground step alone stops the fill.
    bare = Model().floor(0, 0, 10, 5, 0.0).floor(10, 0, 15, 5, 0.5)
    assert import_model(tmp_path, bare, seed=(2.0, 2.5)).free_area_m2 == pytest.approx(50.0)


def test_an_overhang_above_head_height_does_not_block(tmp_path):
    model = Model().floor(0, 0, 10, 4, 0.0).box(4, 0, 6, 4, 2.5, 3.0)
    assert import_model(tmp_path, model, seed=(1.0, 2.0)).free_area_m2 == pytest.approx(40.0)
    # Taller people (head 3 m) would hit it: its sides become walls that cut the floor in three.
    tall = import_model(tmp_path, model, seed=(1.0, 2.0), head=3.0)
    assert tall.free_area_m2 == pytest.approx(16.0)
    assert pixel_at(tall, 5.0, 2.0) == PGM_OCCUPIED and pixel_at(tall, 8.0, 2.0) == PGM_OCCUPIED


def test_without_a_seed_the_largest_walkable_region_is_free(tmp_path):
    model = Model().floor(0, 0, 10, 5, 0.0).floor(10, 0, 14, 5, 0.5).wall(10, 0, 10, 5, 0.0, 0.5)
    result = import_model(tmp_path, model)
    assert result.free_area_m2 == pytest.approx(50.0) and pixel_at(result, 2.0, 2.5) == PGM_FREE


def test_a_base_slab_under_everything_is_dropped(tmp_path):
    model = Model().floor(0, 0, 10, 10, 0.0).box(4, 4, 6, 6, 0.0, 1.0).ceiling(-2, -2, 12, 12, -2.0)
    detected = import_model(tmp_path, model, seed=(1.0, 1.0))
    assert detected.dropped_slab_faces == 2  # the quad's two triangles
    assert pixel_at(detected, -1.0, -1.0) == PGM_UNKNOWN  # only the slab was there
    kept = import_model(tmp_path, model, seed=(1.0, 1.0), drop_below=-10.0)
    assert kept.dropped_slab_faces == 0 and pixel_at(kept, -1.0, -1.0) == PGM_OCCUPIED
    assert kept.free_area_m2 == detected.free_area_m2
    # A lowest level facing up is a floor and stays, unless --drop-below names it.
    plate = Model().floor(-2, -2, 12, 12, -3.0).floor(0, 0, 10, 10, 0.0)
    assert import_model(tmp_path, plate, seed=(1.0, 1.0)).dropped_slab_faces == 0
    assert ground_at(import_model(tmp_path, plate, seed=(1.0, 1.0)), 1.0, 1.0) == -3.0
    dropped = import_model(tmp_path, plate, seed=(1.0, 1.0), drop_below=-1.0)
    assert ground_at(dropped, 1.0, 1.0) == 0.0 and dropped.free_area_m2 == pytest.approx(100.0)


def test_bad_seeds_and_settings_are_refused(tmp_path):
    model = Model().floor(0, 0, 10, 10, 0.0).box(4, 4, 6, 6, 0.0, 1.0)
    with pytest.raises(MeshError, match="outside the model's footprint"):
        import_model(tmp_path, model, seed=(50.0, 1.0))
    with pytest.raises(MeshError, match="not on walkable ground"):
        import_model(tmp_path, model, seed=(4.05, 5.0))
    with pytest.raises(MeshError, match="step must be a positive"):
        import_model(tmp_path, model, step=float("nan"))
    with pytest.raises(MeshError, match="use a coarser --res"):
        mesh_to_map(read_obj(model.write(tmp_path / "huge.obj")), resolution=0.0005)  # 24,000² cells


# ----- OBJ reading -----------------------------------------------------------------
def test_faces_in_every_index_form_and_polygons_are_read(tmp_path):
    path = tmp_path / "forms.obj"
    path.write_text(
        "mtllib x.mtl\no square\nv 0 0 0\nv 1 0 0\nv 1 1 0 1.0\nv 0 1 0 0.5 0.5 0.5\n"
        "vt 0 0\nvt 1 0\nvn 0 0 1\ng floor\ns off\nusemtl grey\n"
        "f 1/1/1 2/2/1 3//1 4 # a comment\n"
        "f -4 -2 -1\n"
    )
    mesh = read_obj(path)
    assert mesh.vertices.shape == (4, 3) and mesh.name == "forms"
    assert mesh.triangles.tolist() == [[0, 1, 2], [0, 2, 3], [0, 2, 3]]


@pytest.mark.parametrize(
    "text, line, problem",
    [
        ("v 0 0\n", 1, "needs x y z"),
        ("v 0 0 0\nv 0 zero 0\n", 2, "must be numbers"),
        ("v 0 0 inf\n", 1, "finite"),
        ("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 4\n", 4, "out of range"),
        ("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 0\n", 4, "out of range"),
        ("v 0 0 0\nv 1 0 0\nv 1 1 0\n\nf -4 1 2\n", 5, "out of range"),
        ("v 0 0 0\nv 1 0 0\nf 1 2\n", 3, "at least 3"),
        ("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1/x 2 3\n", 4, "not an integer"),
        ("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1/1/1/1 2 3\n", 4, "v/vt/vn"),
        ("v 0 0 0\ncurv 0 1 1 2\n", 2, "unsupported OBJ statement 'curv'"),
    ],
)
def test_malformed_obj_errors_name_the_file_and_line(tmp_path, text, line, problem):
    path = tmp_path / "bad.obj"
    path.write_text(text)
    with pytest.raises(MeshError, match=problem) as error:
        read_obj(path)
    assert f"{path}:{line}:" in str(error.value)


def test_missing_empty_and_binary_files_are_refused(tmp_path):
    with pytest.raises(MeshError, match="no such file"):
        read_obj(tmp_path / "absent.obj")
    (tmp_path / "empty.obj").write_text("# nothing\nv 0 0 0\n")
    with pytest.raises(MeshError, match="no faces"):
        read_obj(tmp_path / "empty.obj")
    (tmp_path / "binary.obj").write_bytes(b"\xff\xfe\x00v")
    with pytest.raises(MeshError, match="cannot read it as a text OBJ"):
        read_obj(tmp_path / "binary.obj")


# ----- srs map from-mesh ------------------------------------------------------
def run_map_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    map_cli.register(parser.add_subparsers(dest="cmd"))
    args = parser.parse_args(argv)
    return args.func(args)


def test_from_mesh_writes_a_map_server_map_that_loads(tmp_path, capsys):
    model = Model().floor(0, 0, 10, 10, 0.0).box(4, 4, 6, 6, 0.0, 1.0).write(tmp_path / "yard.obj")
    out = tmp_path / "out"
    assert run_map_cli(["map", "from-mesh", str(model), "--out", str(out), "--seed", "1,1", "--name", "x"]) == 0
    assert "x.yaml" in capsys.readouterr().out
    grid = load_map(out / "x.yaml")
    assert grid.free_area_m2 == pytest.approx(100.0 - 2.1**2) and grid.origin == (-1.0, -1.0)
    assert not grid.is_free([[-0.5, 5.0]])[0]  # unknown (205) loads as blocked
    ground = np.load(out / "ground_z.npy")
    assert ground.shape == grid.shape and ground.dtype == np.float32
    assert (np.isfinite(ground) == np.flipud(grid.free)).all()  # image row order, NaN off the free area
    # The default name is the model's; a bad model exits 2 naming the file.
    assert run_map_cli(["map", "from-mesh", str(model), "--out", str(out)]) == 0
    assert (out / "yard.yaml").exists()
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nf 1 1 1 9\n")
    assert run_map_cli(["map", "from-mesh", str(bad), "--out", str(out)]) == 2
    assert f"{bad}:2:" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run_map_cli(["map", "from-mesh", str(model), "--out", str(out), "--seed", "1"])


# ----- the BRL model ------------------------------------------------------------
BRL = "maps/brl_upc_campus_nord"


@pytest.fixture(scope="module")
def brl_import():
    model = shared_path(f"{BRL}/source/BRL_final.obj")
    return mesh_to_map(read_obj(model), resolution=0.1, seed=(30.0, 40.0))


def on_common_canvas(first, second):
    """Both free masks (row 0 = lowest y) placed by their world origins on one canvas."""
    assert first.resolution == second.resolution
    corner = np.minimum(first.origin, second.origin)
    shift = [(np.array(grid.origin) - corner) / first.resolution for grid in (first, second)]
    assert all(np.allclose(s, np.round(s), atol=1e-6) for s in shift), "origins differ by a fraction of a pixel"
    shift = [np.round(s).astype(int) for s in shift]
    width = max(s[0] + g.shape[1] for s, g in zip(shift, (first, second)))
    height = max(s[1] + g.shape[0] for s, g in zip(shift, (first, second)))
    placed = []
    for (ox, oy), grid in zip(shift, (first, second)):
        canvas = np.zeros((height, width), bool)
        canvas[oy : oy + grid.shape[0], ox : ox + grid.shape[1]] = grid.free
        placed.append(canvas)
    return placed


def test_brl_model_matches_the_shipped_map(brl_import, tmp_path):
    shipped = load_map(shared_path(f"{BRL}/brl_upc_campus_nord.yaml"))
    written = load_map(write_map(brl_import, tmp_path, "brl"))
    assert written.free_area_m2 == pytest.approx(brl_import.free_area_m2)
    assert written.free_area_m2 == pytest.approx(shipped.free_area_m2, rel=0.02)
    ours, theirs = on_common_canvas(written, shipped)
    iou = np.count_nonzero(ours & theirs) / np.count_nonzero(ours | theirs)
    assert iou >= 0.95
    assert written.largest_free_region().sum() == written.free.sum()  # one connected region, as shipped


def test_brl_ground_height_matches_the_shipped_one(brl_import):
    shipped = np.load(shared_path(f"{BRL}/brl_ground_height.npz"))
    assert float(shipped["resolution"]) == brl_import.resolution
    assert tuple(np.asarray(shipped["origin"], float)[:2]) == brl_import.origin
    ours = np.flipud(brl_import.ground_z)  # image row order, like the shipped array
    both = np.isfinite(ours) & np.isfinite(shipped["ground_z"])
    assert both.sum() > 0.95 * np.isfinite(shipped["ground_z"]).sum()
    assert np.median(np.abs(ours[both] - shipped["ground_z"][both])) < 0.01
    assert np.nanmin(ours) == pytest.approx(-4.9, abs=0.1) and np.nanmax(ours) == pytest.approx(6.7, abs=0.1)
