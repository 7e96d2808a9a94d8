"""Printability (issue 6): the checks of ``shadowqr.carving.printability`` on known-good and known-bad
meshes, every carved output of this file passing them, and byte-identical, self-describing
output of ``shadowqr embed`` run twice."""
import hashlib
import json

import numpy as np
import pytest
import trimesh

import shadowqr
from shadowqr.cli import main
from shadowqr.config import Options
from shadowqr.errors import UserError
from shadowqr.pipeline import embed
from shadowqr.carving.printability import check_mesh, min_feature_mm, wall_thickness_mm
from shadowqr.surface.sampling import lattice_coordinates
from conftest import box_mesh, smooth_sphere
from shell_mesh import thin_vase, vase_profile

KEYS = {"watertight", "winding_consistent", "manifold_status", "degenerate_faces",
        "duplicate_faces", "self_intersections", "volume_mm3", "ok"}


# -- check_mesh -------------------------------------------------------------------------------


def test_clean_box_is_ok():
    result = check_mesh(box_mesh(), input_watertight=True)
    assert set(result) == KEYS
    assert result["ok"] is True
    assert result["watertight"] and result["winding_consistent"]
    assert result["manifold_status"] == "NoError"
    assert result["degenerate_faces"] == result["duplicate_faces"] == 0
    assert result["self_intersections"] == 0
    assert result["volume_mm3"] == pytest.approx(80 * 80 * 20)
    json.dumps(result)  # plain types, fit for the report


def test_disjoint_and_nested_shells_do_not_intersect():
    outer = trimesh.creation.box((10, 10, 10))
    apart = trimesh.creation.box((2, 2, 2))
    apart.apply_translation((20, 0, 0))
    cavity = trimesh.creation.box((2, 2, 2))
    cavity.invert()
    for extra in (apart, cavity):
        result = check_mesh(trimesh.util.concatenate([outer, extra]), input_watertight=True)
        assert result["self_intersections"] == 0 and result["ok"], result


def test_overlapping_boxes_self_intersect():
    a = trimesh.creation.box((10, 10, 10))
    b = trimesh.creation.box((10, 10, 10))
    b.apply_translation((5, 5, 5))
    result = check_mesh(trimesh.util.concatenate([a, b]), input_watertight=True)
    # Topologically two clean closed shells: only the geometric test sees the problem.
    assert result["watertight"] and result["manifold_status"] == "NoError"
    assert result["self_intersections"] > 0
    assert result["ok"] is False


def test_vertex_pushed_through_the_opposite_face_self_intersects():
    box = box_mesh().subdivide().subdivide()
    vertices = box.vertices.copy()
    top = np.flatnonzero((np.abs(vertices[:, 2] - 10) < 1e-9)
                         & (np.abs(vertices[:, :2]).max(axis=1) < 30))[0]
    vertices[top, 2] = -15.0  # through the bottom (z = -10)
    pushed = trimesh.Trimesh(vertices, box.faces, process=False)
    result = check_mesh(pushed, input_watertight=True)
    assert result["watertight"] and result["winding_consistent"]
    assert result["self_intersections"] > 0 and result["ok"] is False


def test_removed_face_is_not_watertight():
    box = box_mesh()
    open_box = trimesh.Trimesh(box.vertices, box.faces[1:], process=False)
    result = check_mesh(open_box, input_watertight=True)
    assert result["watertight"] is False and result["ok"] is False
    assert result["manifold_status"] != "NoError"
    # From an open input an open output is all one can ask for.
    assert check_mesh(open_box, input_watertight=False)["ok"] is True


def test_flipped_face_is_inconsistent():
    box = box_mesh()
    faces = box.faces.copy()
    faces[0] = faces[0, ::-1]
    result = check_mesh(trimesh.Trimesh(box.vertices, faces, process=False), True)
    assert result["winding_consistent"] is False and result["ok"] is False


def test_degenerate_and_duplicate_faces_are_counted():
    box = box_mesh()
    faces = np.vstack([box.faces, box.faces[3:4, [1, 2, 0]], [[0, 0, 1]]])
    result = check_mesh(trimesh.Trimesh(box.vertices, faces, process=False), False)
    assert result["duplicate_faces"] == 1
    assert result["degenerate_faces"] == 1
    assert result["ok"] is False


def test_unmerged_vertices_still_count_as_shared():
    """An STL-like soup (every face its own vertices) of a clean box: no false crossings."""
    box = smooth_sphere(10.0)
    soup = trimesh.Trimesh(box.triangles.reshape(-1, 3),
                           np.arange(3 * len(box.faces)).reshape(-1, 3), process=False)
    result = check_mesh(soup, input_watertight=False)
    assert result["self_intersections"] == 0
    assert result["duplicate_faces"] == 0


@pytest.mark.slow
def test_large_mesh_is_checked():
    """A 327,680-face sphere is checked clean (its speed is a benchmark matter, not a test's)."""
    sphere = trimesh.creation.icosphere(subdivisions=7, radius=40.0)
    result = check_mesh(sphere, input_watertight=True)
    assert result["ok"] is True
    small = smooth_sphere(40.0)
    shifted = small.copy()
    shifted.apply_translation((1.0, 0.0, 0.0))
    assert check_mesh(trimesh.util.concatenate([small, shifted]), True)["self_intersections"] > 0


# -- min_feature_mm ---------------------------------------------------------------------------

M, WALL, PER = 1.5, 0.02, 6  # module, wall, lattice points a module (5 samples + 1)


def _lattice(module_depths, rows=4):
    """Heights (rows, W), x (W,), y (rows,), original (rows, W) for one row of modules carved
    to ``module_depths`` (mm, + = outward), on the pipeline's vertex lattice."""
    n = len(module_depths)
    x = lattice_coordinates(n, M, PER, 0.5 * WALL)
    y = np.arange(rows) * 0.3
    d = np.repeat(np.asarray(module_depths, dtype=float), PER)
    original = np.zeros((rows, len(x)))
    return original + d[None, :], x, y, original


def test_narrowest_groove_between_walls():
    heights, x, y, original = _lattice([0, 0, -0.5, 0, 0, -0.5, -0.5, 0, 0])
    result = min_feature_mm(heights, x, y, original)
    # One-module groove (module 2): the module minus its wall, walls themselves don't count.
    assert result["min_feature_mm"] == pytest.approx(M - WALL)
    assert result["where"] == [0, 2 * PER]
    assert result["max_overhang_deg"] == 0.0          # nothing raised
    assert result["features"] == 3 * len(y)           # groove, ridge, groove on every row


def test_steep_groove_floor_is_not_a_wall():
    """A groove whose floor climbs steeper than 45° inside the module (steep lights, curved
    spots) is one feature between the lattice's two walls, not features of zero width."""
    heights, x, y, original = _lattice([0, 0, -0.5, 0, 0])
    groove = slice(2 * PER, 3 * PER)
    heights[:, groove] = original[:, groove] - np.linspace(2.5, 0.1, PER)[None, :]
    result = min_feature_mm(heights, x, y, original)
    assert result["min_feature_mm"] == pytest.approx(M - WALL)


def test_two_module_features_are_wider():
    heights, x, y, original = _lattice([0, -0.5, -0.5, 0, 0, -0.3, -0.3, 0])
    assert min_feature_mm(heights, x, y, original)["min_feature_mm"] == \
        pytest.approx(2 * M - WALL)


def test_sloped_groove_bottom_is_one_feature():
    heights, x, y, original = _lattice([0, 0, -0.5, 0, 0])
    groove = slice(2 * PER, 3 * PER)
    heights[:, groove] = original[:, groove] - np.linspace(0.2, 0.6, PER)[None, :]
    result = min_feature_mm(heights, x, y, original)
    assert result["min_feature_mm"] == pytest.approx(M - WALL)


def test_narrow_feature_along_columns_and_uniform_grid():
    x = np.arange(100) * 0.1
    y = np.arange(80) * 0.1
    original = 0.01 * x[None, :] ** 2 + 0.0 * y[:, None]   # curved surface, not a step
    d = np.zeros((80, 100))
    d[:, 30:34] = -0.3                                       # 0.3 mm groove along x
    d[40:43, 50:] = -0.4                                     # 0.2 mm groove along y
    result = min_feature_mm(original + d, x, y, original)
    assert result["min_feature_mm"] == pytest.approx(0.2)
    assert result["where"] == [40, 50]


def test_nothing_carved_has_no_feature():
    x = np.linspace(-5, 5, 60)
    original = np.sin(x)[None, :] * np.ones((30, 1))         # steep but uncarved
    result = min_feature_mm(original.copy(), x, np.linspace(-3, 3, 30), original)
    assert result["min_feature_mm"] is None and result["where"] is None
    assert result["max_overhang_deg"] == 0.0 and result["features"] == 0


def test_raised_feature_walls():
    heights, x, y, original = _lattice([0, 0, 0.5, 0, 0])
    result = min_feature_mm(heights, x, y, original)
    assert result["min_feature_mm"] == pytest.approx(M - WALL)
    assert result["max_overhang_deg"] == pytest.approx(np.degrees(np.arctan2(0.5, WALL)))
    # A raised plateau with ramps: 45° up, 26.6° down.
    x = np.arange(60) * 0.1
    d = np.zeros(60)
    d[25:30] = np.arange(1, 6) * 0.1
    d[30:40] = 0.5
    d[40:50] = 0.5 - np.arange(1, 11) * 0.05
    original = np.zeros((3, 60))
    result = min_feature_mm(original + d, x, np.arange(3) * 0.1, original)
    assert result["max_overhang_deg"] == pytest.approx(45.0)


def test_min_feature_of_a_real_carving():
    """The pipeline's initial carving of a flat box: narrowest feature = module - wall."""
    from shadowqr.carving import carve
    from shadowqr.surface import orient, sampling
    from shadowqr.code import qr
    from shadowqr.datatypes import CarvePlan

    mesh = box_mesh()
    grid = qr.encode("https://example.com/p/42", version=2, ecc="M")
    total = grid.total_modules
    half = 0.5 * total * M
    origin, face = orient.snap_to_surface(mesh, (0, 0, 10), M)
    frame, axis = orient.make_frame(origin, orient.region_normal(mesh, origin, face, half), 90.0)
    patch = sampling.SurfacePatch(mesh, frame, half, face, margin_mm=0.1)
    field = sampling.sample(patch, total, M, 5, WALL)
    plan = CarvePlan(dark=grid.padded_dark(), rates=np.zeros((total, total)), light_axis=axis,
                     shadow_margin_mm=0.01)
    carving = carve.carve(field, patch, plan, np.tan(np.radians(12.0)))
    result = min_feature_mm(carving.vertex_heights_mm, field.vertex_x_mm, field.vertex_y_mm,
                            field.vertex_heights_mm)
    assert result["min_feature_mm"] == pytest.approx(M - WALL)
    assert result["features"] > 100


# -- wall_thickness_mm ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def vase():
    return thin_vase(wall_mm=2.0)


def test_vase_is_a_clean_solid(vase):
    assert vase.is_watertight and vase.is_winding_consistent and vase.volume > 0
    assert check_mesh(vase, input_watertight=True)["ok"] is True


def _outer_faces(mesh, z_lo, z_hi):
    centres = mesh.triangles_center
    radius = np.linalg.norm(centres[:, :2], axis=1)
    outer, _ = vase_profile(centres[:, 2])
    pick = (np.abs(radius - outer) < 0.05) & (centres[:, 2] > z_lo) & (centres[:, 2] < z_hi)
    return centres[pick], mesh.face_normals[pick]


@pytest.mark.parametrize("wall", [2.0, 1.0])
def test_wall_thickness_of_a_thin_vase(wall, vase):
    mesh = vase if wall == 2.0 else thin_vase(wall_mm=wall)
    points, normals = _outer_faces(mesh, 30.0, 50.0)      # mid-height, slanted side (r' != 0)
    assert len(points) > 1000
    thickness = wall_thickness_mm(mesh, points, -normals)
    assert thickness.shape == (len(points),)
    assert np.all(np.abs(thickness - wall) < 0.1), (thickness.min(), thickness.max())
    # Outward there is nothing: inf.
    assert np.all(np.isinf(wall_thickness_mm(mesh, points[:50], normals[:50])))


def test_wall_thickness_of_a_solid_box():
    box = box_mesh()
    t = wall_thickness_mm(box, [[0, 0, 10], [0, 0, -10], [40, 0, 0]],
                          [[0, 0, -1], [0, 0, 2], [-1, 0, 0]])
    np.testing.assert_allclose(t, [20.0, 20.0, 80.0], atol=1e-4)


# -- embed outputs are printable --------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("mesh, at, overrides", [
    (box_mesh(), (0, 0, 10), dict(version=2)),
    (box_mesh(), (5, -3, 10), dict(version=3, ecc="H", module_size_mm=1.2, rotate_deg=90.0)),
    (box_mesh(), (0, 0, -10), dict(version=2, light_azimuth_deg=200.0, mask=3)),
    (smooth_sphere(), (0, 0, 40), dict(version=2)),
    (smooth_sphere(), (23.1, 23.1, 23.1), dict(version=2, light_elevation_deg=55.0)),
], ids=["box", "box-options", "box-bottom", "sphere", "sphere-diagonal"])
def test_embed_output_passes_check_mesh(mesh, at, overrides):
    result = embed(mesh, "https://example.com/p/42", at, **overrides)
    check = check_mesh(result.mesh, input_watertight=True)
    assert check["ok"] is True, check
    assert result.report["metrics"]["decoded"] is True


def test_embed_on_open_mesh_passes_check_mesh():
    box = box_mesh().subdivide().subdivide()
    open_box = trimesh.Trimesh(box.vertices, box.faces[box.face_normals[:, 2] > -0.5])
    result = embed(open_box, "hello", (0, 0, 10), version=2)
    assert result.report["input"]["watertight"] is False
    assert check_mesh(result.mesh, input_watertight=False)["ok"] is True


@pytest.mark.slow
def test_embed_on_thin_wall_refuses_clearly(vase):
    """Where the wall cannot hold the carving, embed refuses naming the spot and the fix (on
    a resin print in grey resin: the --min-wall reserve as it is, no line widths)."""
    resin = dict(material="resin-grey", printer="resin")
    at = (35.0 * np.cos(0.01), 35.0 * np.sin(0.01), 20.0)
    with pytest.raises(UserError, match="into the wall.*--min-wall"):
        embed(vase, "hi", at, version=1, module_size_mm=0.8, min_wall_mm=1.95, **resin)
    # With the default reserve (0.8 mm) the cut clamped at the wall needs about 2.1 mm of
    # outward carving: the default --max-height refuses, saying so; allowed 3 mm, it carves a
    # clean solid.
    with pytest.raises(UserError, match="--max-height"):
        embed(vase, "hi", at, version=1, module_size_mm=0.8, **resin)
    result = embed(vase, "hi", at, version=1, module_size_mm=0.8, max_height_mm=3.0, **resin)
    assert check_mesh(result.mesh, input_watertight=True)["ok"] is True
    assert result.report["metrics"]["max_inward_mm"] <= 2.0 - 0.8 + 0.05


@pytest.mark.parametrize("version,module", [(1, 0.8),
                                            pytest.param(2, 1.0, marks=pytest.mark.slow)])
def test_thin_shell_keeps_min_wall_measured_on_output(version, module):
    """A 2 mm shell (open-top cylinder, generated): the code is carved, the output is a valid
    solid, and the wall left behind every carved point, measured on the OUTPUT mesh, is at least
    --min-wall (0.8 mm)."""
    shell = thin_vase(wall_mm=2.0, radius_mm=50.0, amplitude_mm=0.0, height_mm=100.0)
    result = embed(shell, "hi", (50.0, 0.0, 50.0), version=version, module_size_mm=module)
    assert result.report["metrics"]["decoded"]
    assert check_mesh(result.mesh, input_watertight=True)["ok"] is True
    frame = result.report["frame"]
    origin, normal, u, v = (np.array(frame[k]) for k in ("origin", "normal", "u", "v"))
    depth = result.images["depth"]
    s = result.report["options"]["samples_per_module"]
    half = 0.5 * result.report["qr"]["region_size_mm"]
    xs = (np.arange(depth.shape[1]) + 0.5) * (2 * half / depth.shape[1]) - half
    gx, gy = np.meshgrid(xs, xs)
    carved = depth < -1e-6
    assert carved.any()
    # Points just above the carved surface, cast inward along -N through the output mesh: the
    # first hit is the carved floor, the second the inner wall.
    starts = origin + gx[carved][:, None] * u + gy[carved][:, None] * v + 5.0 * normal
    locations, rays, _ = result.mesh.ray.intersects_location(
        starts, np.repeat(-normal[None], len(starts), 0), multiple_hits=True)
    along = (starts[rays] - locations) @ normal
    walls = []
    for ray in np.unique(rays):
        hits = np.sort(along[rays == ray])
        if len(hits) >= 2:
            walls.append(hits[1] - hits[0])
    walls = np.array(walls)
    assert len(walls) > 0.9 * carved.sum()
    assert walls.min() >= 0.8 - 0.02, walls.min()
    del s


# -- the CLI: deterministic, self-describing output -------------------------------------------

FORMATS = (".stl", ".3mf", ".ply", ".obj")
EMBED_ARGS = ["--text", "https://example.com/p/42", "--at", "0,0,10", "--version", "2"]


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory):
    """Input box, then for each format two runs of ``shadowqr embed`` in two folders, with the
    same relative output name (the report records the output paths)."""
    import os

    base = tmp_path_factory.mktemp("determinism")
    source = base / "box.stl"
    source.write_bytes(box_mesh().export(file_type="stl"))
    runs = {}
    cwd = os.getcwd()
    try:
        for run in ("a", "b"):
            folder = base / run
            folder.mkdir()
            os.chdir(folder)
            for ext in FORMATS:
                code = main(["embed", str(source), "-o", f"out{ext}", *EMBED_ARGS])
                assert code == 0
                # Each format keeps its own report, named after the whole output name.
                report = folder / f"out{ext}.report.json"
                assert report.exists()
                runs.setdefault(ext, []).append((folder / f"out{ext}", report))
    finally:
        os.chdir(cwd)
    return source, runs


def _without_timings(report: dict) -> dict:
    return {k: v for k, v in report.items() if k != "timings_s"}


@pytest.mark.slow
@pytest.mark.parametrize("ext", FORMATS)
def test_cli_output_is_byte_identical(cli_runs, ext):
    _, runs = cli_runs
    (mesh_a, report_a), (mesh_b, report_b) = runs[ext]
    assert mesh_a.read_bytes() == mesh_b.read_bytes()
    a, b = json.loads(report_a.read_text()), json.loads(report_b.read_text())
    # Reports differ only in the measured stage timings.
    assert _without_timings(a) == _without_timings(b)
    assert set(a["timings_s"]) == set(b["timings_s"])


def test_report_is_byte_identical_with_source_date_epoch(tmp_path, monkeypatch):
    """Reproducible-builds convention: with SOURCE_DATE_EPOCH set the report carries no
    wall-clock timings, so mesh AND report are byte-identical between runs."""
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "0")
    source = tmp_path / "box.stl"
    source.write_bytes(box_mesh().export(file_type="stl"))
    outputs = []
    for run in ("a", "b"):
        folder = tmp_path / run
        folder.mkdir()
        out = folder / "o.stl"
        monkeypatch.chdir(folder)
        assert main(["embed", str(source), "-o", "o.stl", *EMBED_ARGS, "--report", "r.json"]) == 0
        outputs.append((out.read_bytes(), (folder / "r.json").read_bytes()))
    assert outputs[0] == outputs[1]
    assert all(v is None for v in json.loads(outputs[0][1])["timings_s"].values())


@pytest.mark.slow
@pytest.mark.parametrize("ext", FORMATS)
def test_cli_output_reads_back_as_a_clean_solid(cli_runs, ext):
    _, runs = cli_runs
    mesh_path, _ = runs[ext][0]
    loaded = trimesh.load(mesh_path, force="mesh")
    check = check_mesh(loaded, input_watertight=True)
    assert check["ok"] is True, check
    assert len(loaded.faces) > 10000


@pytest.mark.slow
def test_report_records_tool_options_and_input_hash(cli_runs):
    source, runs = cli_runs
    report = json.loads(runs[".stl"][0][1].read_text())
    assert report["tool"] == {"name": "shadowqr", "version": shadowqr.__version__}
    assert report["input"]["sha256"] == hashlib.sha256(source.read_bytes()).hexdigest()
    assert report["input"]["path"] == str(source)
    expected = json.loads(json.dumps(Options(version=2).to_dict()))
    assert report["options"] == expected
    assert report["payload"] == "https://example.com/p/42"
    assert report["outputs"]["mesh"] == "out.stl"
