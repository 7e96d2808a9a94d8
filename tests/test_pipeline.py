"""End-to-end embedding on the acceptance meshes (issue: End-to-end embedding).

Each case carves a real mesh and checks the strong things: the simulated lit image decodes to
the payload with zxing-cpp, unmirrored; the mesh is watertight and clean; vertices away from
the region are untouched; every black module sits below the light ray (depth bounds).
"""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from shadowqr.phone import decode
from shadowqr import embed
from shadowqr.errors import PayloadError, PlacementError
from conftest import DATA, bunny_path, smooth_sphere

PAYLOAD = "https://example.com/p/42"


def _cube():
    cube = trimesh.load(DATA / "cube_20mm_xyz_calibration.stl")
    cube.apply_scale(4.0)
    centre = cube.bounds.mean(axis=0)
    return cube, (centre[0], centre[1], cube.bounds[1, 2]), {}


def _vase():
    vase = trimesh.load(DATA / "vase_solid_gcf.off")
    vase.apply_scale(150.0)
    return vase, (0.0, 0.0, 38.955), {}


def _sphere():
    return smooth_sphere(40.0), (0.0, 0.0, 40.0), {"module_size_mm": 1.0}


def _bunny(version):
    at = (1.6, -25.3, 123.8) if version < 4 else (7.8, -33.1, 123.9)
    return trimesh.load(bunny_path()), at, {"module_size_mm": 1.2}


SCENES = {"cube": _cube, "vase": _vase, "sphere": _sphere}
#: The embeds that take several seconds each: run with the slow tests only.
SLOW_CASES = {("cube", 3), ("cube", 4), ("vase", 3), ("vase", 4), ("sphere", 4), ("bunny", 3),
              ("bunny", 4)}


def case(name, version):
    """The parameter (name, version), marked slow when it is one of SLOW_CASES."""
    marks = [pytest.mark.slow] if (name, version) in SLOW_CASES else []
    return pytest.param(name, version, marks=marks)


CASES = [case(name, v) for name in ("cube", "vase", "sphere", "bunny") for v in (2, 3, 4)]


@pytest.fixture(scope="module")
def results():
    cache = {}

    def get(name, version):
        if (name, version) not in cache:
            mesh, at, kw = _bunny(version) if name == "bunny" else SCENES[name]()
            cache[(name, version)] = (mesh, embed(mesh, PAYLOAD, at, version=version, **kw))
        return cache[(name, version)]
    return get


@pytest.mark.parametrize("name,version", CASES)
def test_decodes_and_is_watertight(results, name, version):
    mesh, result = results(name, version)
    report = result.report
    assert report["qr"]["version"] == version
    assert report["metrics"]["decoded"] is True
    # The lit image reads from the returned arrays, unmirrored: straight, or (the layered
    # surface of FDM can need it) as the judge's phone photographs it.
    read = decode.read_zxing(result.images["Qad"], upscale=4)
    if read is None:
        from shadowqr.simulate.readability import photograph
        photo = photograph(result.images["Qad"], report["options"]["samples_per_module"])
        read = decode.read_zxing(photo)
    assert read is not None and read.text == PAYLOAD
    assert read.mirrored is False
    # Under ambient light alone the simulated image does not read, or the report says so.
    ambient_reads = decode.decode_zxing(result.images["Qa"], upscale=4) is not None
    assert ambient_reads == report["metrics"]["ambient_decoded"]
    if report["light"]["elevation_deg"] <= 30:
        assert not ambient_reads
    else:
        assert not ambient_reads or any("ambient" in w for w in report["warnings"])
    out = result.mesh
    assert mesh.is_watertight and out.is_watertight and out.is_winding_consistent
    # The pipeline's own independent check (manifold3d, self-intersections) passed.
    assert report["metrics"]["mesh_check"]["ok"] is True
    check = report["metrics"]["mesh_check"]
    assert check["self_intersections"] <= check.get("input_self_intersections", 0)
    assert np.all(out.area_faces > 1e-12)
    assert len(np.unique(np.sort(out.faces, axis=1), axis=0)) == len(out.faces)


@pytest.mark.parametrize("name,version", [case("sphere", 2), case("bunny", 2), case("vase", 3)])
def test_untouched_outside_region(results, name, version):
    mesh, result = results(name, version)
    frame = result.report["frame"]
    origin, u, v = (np.array(frame[k]) for k in ("origin", "u", "v"))
    half = 0.5 * result.report["qr"]["region_size_mm"]
    d = mesh.vertices - origin
    far = np.maximum(np.abs(d @ u), np.abs(d @ v)) > half + 5.0
    far |= np.linalg.norm(d, axis=1) > 3 * half
    out_rows = {tuple(p) for p in np.asarray(result.mesh.vertices)}
    assert all(tuple(p) in out_rows for p in np.asarray(mesh.vertices)[far])


@pytest.mark.parametrize("name,version", [("cube", 2), ("sphere", 3), ("bunny", 2)])
def test_depth_bounds(results, name, version):
    """No sample is carved deeper (or raised higher) than the longest black run needs: L * m *
    tan(theta + tolerance), plus the surface's own slope along the run."""
    mesh, result = results(name, version)
    report = result.report
    m = report["qr"]["module_size_mm"]
    theta = report["light"]["elevation_deg"] + report["options"]["elevation_tolerance_deg"]
    tan_e = np.tan(np.radians(theta))
    depth = result.images["depth"]
    longest_run = 7   # finder-pattern sides; module suppression keeps data runs shorter
    slope = 0.0 if name == "cube" else 0.6   # tan of the largest surface tilt in the region
    bound = longest_run * m * (tan_e + slope) + 0.05
    assert -depth.min() <= bound
    assert depth.max() <= bound
    assert report["metrics"]["mean_depth_mm"] > 0
    assert np.isclose(report["metrics"]["max_inward_mm"], -depth.min(), atol=1e-4)
    assert np.isclose(report["metrics"]["max_outward_mm"], max(depth.max(), 0), atol=1e-4)
    # The optimized carving is shallower on average than the paper's initial carving.
    stages = report["metrics"]["stages"]
    assert stages["post"]["mean_depth_mm"] < stages["initial"]["mean_depth_mm"]


def test_frame_reads_from_outside(results):
    mesh, result = results("sphere", 2)
    frame = result.report["frame"]
    normal, u, v = (np.array(frame[k]) for k in ("normal", "u", "v"))
    assert np.allclose(np.cross(u, v), -normal, atol=1e-8)
    assert normal @ np.array([0, 0, 1.0]) > 0.999   # top of the sphere, outward
    light = np.array(result.report["light"]["direction"])
    assert light @ normal > 0
    # The light runs along a grid axis of the code, from the side the report names.
    side = {0: -v, 90: u, 180: v, 270: -u}[int(result.report["rotate_deg"]) % 360]
    inplane = light - (light @ normal) * normal
    assert np.allclose(inplane / np.linalg.norm(inplane), side, atol=1e-8)


def test_explicit_light_below_minimum_is_refused():
    mesh, at, kw = _sphere()
    with pytest.raises(PlacementError, match="at least"):
        embed(mesh, PAYLOAD, at, version=2, light_elevation_deg=10.0, **kw)


def test_explicit_light_just_above_minimum_warns():
    """A light less than the robustness check's 2.5° above what the spot needs is carved, but
    the report says a slightly lower lamp shadows white modules and names the elevation that
    leaves the margin."""
    box = trimesh.creation.box((120, 120, 20))
    warned = {}
    for elevation in (2.0, 3.0):
        report = embed(box, PAYLOAD, (0, 0, 10), version=2, light_elevation_deg=elevation,
                       method="initial").report
        assert report["light"]["min_elevation_deg"] == pytest.approx(0.0, abs=1e-6)
        warned[elevation] = [w for w in report["warnings"] if "lamp 2.5° lower" in w]
    assert len(warned[2.0]) == 1 and "--light-elevation 2.5 or more" in warned[2.0][0]
    assert warned[3.0] == []


def test_point_off_surface():
    mesh, at, kw = _sphere()
    with pytest.raises(PlacementError, match="from the surface"):
        embed(mesh, PAYLOAD, (0, 0, 45.0), version=2, **kw)


def test_too_curved_region():
    with pytest.raises(PlacementError, match="curved|folds|edge|gap|turns away"):
        embed(trimesh.creation.icosphere(subdivisions=5, radius=15.0), PAYLOAD, (0, 0, 15.0),
              version=4)


def test_payload_too_long_for_version():
    mesh, at, kw = _sphere()
    with pytest.raises(PayloadError, match="does not fit"):
        embed(mesh, "x" * 200, at, version=2, **kw)


@pytest.mark.parametrize("name,version", [case("bunny", 2), case("vase", 3), case("sphere", 4)])
def test_report_gives_the_margin_and_the_predicted_decode_window(results, name, version):
    _, result = results(name, version)
    light = result.report["light"]
    e = light["elevation_deg"]
    assert light["margin_deg"] == pytest.approx(e - light["min_elevation_deg"], abs=1e-3)
    assert light["margin_deg"] >= 7.0 - 1e-6          # the default margin (auto elevation)
    low, high = light["predicted_window_deg"]
    # The shadow lines are cut for e + 2° and outward ramps keep e - 2° clear; past that the
    # carved floors are lit at grazing angles only: the simulator reads the code 2.5° either way.
    assert low <= e - 2.5 and high >= e + 2.5


def test_decode_window_finds_the_furthest_reading_step_each_way_by_bisection():
    """The report's window: the last step that reads each way, within the reach and the
    limits, found with a few decodes (each is a shading of the carving) rather than one a step."""
    from shadowqr.carving.judge import decode_window
    seen = []

    def decodes(e):
        seen.append(e)
        return 17.2 <= e <= 23.9
    assert decode_window(decodes, 20.0, step=1.0) == [18.0, 23.0]
    assert 17.0 in seen and 24.0 in seen and len(seen) <= 2 * 4
    seen.clear()
    assert decode_window(decodes, 20.0, step=0.5) == [17.5, 23.5]
    assert len(seen) <= 2 * 5
    assert decode_window(lambda e: True, 10.0, step=1.0, reach=15.0) == [1.0, 25.0]
    assert decode_window(lambda e: True, 88.0, step=0.5) == [73.0, 89.0]
    assert decode_window(lambda e: False, 30.0) == [30.0, 30.0]
