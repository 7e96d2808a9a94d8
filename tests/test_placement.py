"""Automatic placement (issue 7): ``placement.find_spots``, ``resolve_auto_at``, the preview and
``shadowqr place``.

The strong checks: the best spot embeds and decodes on the bunny, a sphere, a cylinder and the
solid vase; on the bunny it is no worse (minimal light elevation, mean carving depth) than each
of 20 random valid surface points; ``--prefer-side -z`` picks the underside.

A random point is valid when the pipeline's own place and sample stages accept it
(``placement.check_spots``: the functions ``embed`` runs, azimuth search included, on the whole
mesh; the numbers it gives are ``embed``'s, as the first test and one random point embedded in
full show). A full ``embed`` of 20 random points would take minutes: its mesh check alone takes
seconds a point.
"""
from __future__ import annotations

import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
import trimesh
from PIL import Image

from shadowqr import embed
from shadowqr.cli import main
from shadowqr.config import Options
from shadowqr.errors import OptionError, PlacementError
from shadowqr.io.meshes import load_mesh
from shadowqr.verify import verify_result
from shadowqr.placement import (check_spots, find_spots, largest_module_size, parse_box,
                                parse_side, preview_spots, resolve_auto, resolve_auto_at)
from shadowqr.placement.sizing import AUTO_MAX_ELEVATION_DEG
from conftest import DATA, bunny_path, smooth_sphere

TEXT = "https://example.com/p/42"
#: The bunny comparison: a version-2 code with 1.2 mm modules (as in test_pipeline), carved with
#: the initial method (whose depth the search predicts).
BUNNY = dict(version=2, module_size_mm=1.2, method="initial")
RANDOM_SPOTS = 20
RANDOM_TRIES = 56
#: A random spot may beat the chosen one by this little (the search samples the surface).
ELEVATION_TOLERANCE_DEG = 0.5
DEPTH_TOLERANCE_MM = 0.05


def _cylinder():
    return trimesh.creation.cylinder(radius=100.0, height=200.0, sections=256)


def _vase():
    vase = trimesh.load(DATA / "vase_solid_gcf.off")
    vase.apply_scale(150.0)
    return vase


@pytest.fixture(scope="module")
def bunny_best(bunny):
    spots = find_spots(bunny, TEXT, options=Options(**BUNNY), count=3)
    result = embed(bunny, TEXT, spots[0]["at"], **BUNNY)
    return spots, result.report


def _check_on_bunny(points):
    """Run in a worker process: ``check_spots`` on the bunny."""
    return check_spots(bunny_path(), TEXT, points, Options(**BUNNY))


def _random_valid_spots(mesh, wanted: int, tries: int, seed: int = 1, chunk: int = 4):
    """The first ``wanted`` of ``tries`` random surface points (uniform by area) the pipeline
    accepts, as (point, spot) pairs; two processes check chunks of points in turn."""
    points, _ = trimesh.sample.sample_surface(mesh, tries, seed=seed)
    points = np.asarray(points)
    chunks = [points[i:i + chunk] for i in range(0, tries, chunk)]
    valid = []
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=2, mp_context=context) as pool:
        for part, spots in zip(chunks, pool.map(_check_on_bunny, chunks)):
            valid += [(p, s) for p, s in zip(part, spots) if s is not None]
            if len(valid) >= wanted:
                pool.shutdown(wait=True, cancel_futures=True)
                break
    return valid[:wanted]


# -- the search -------------------------------------------------------------------------------


@pytest.mark.slow
def test_bunny_best_spot_decodes_and_beats_random_spots(bunny, bunny_best):
    spots, report = bunny_best
    best = spots[0]
    assert report["metrics"]["decoded"] is True
    # The spot's numbers are what embed finds there.
    theta, depth = report["light"]["min_elevation_deg"], report["metrics"]["mean_depth_mm"]
    assert theta == pytest.approx(best["min_elevation_deg"], abs=0.05)
    assert depth == pytest.approx(best["predicted_mean_depth_mm"], abs=0.01)
    randoms = _random_valid_spots(bunny, RANDOM_SPOTS, RANDOM_TRIES)
    assert len(randoms) == RANDOM_SPOTS
    for point, spot in randoms:
        assert theta <= spot["min_elevation_deg"] + ELEVATION_TOLERANCE_DEG, point
        assert depth <= spot["predicted_mean_depth_mm"] + DEPTH_TOLERANCE_MM, point
        assert best["score"] <= spot["score"], point
    # The oracle is embed: one random point in full.
    point, spot = randoms[0]
    full = embed(bunny, TEXT, point, **BUNNY).report
    assert full["light"]["min_elevation_deg"] == pytest.approx(spot["min_elevation_deg"],
                                                               abs=1e-3)
    assert full["metrics"]["mean_depth_mm"] == pytest.approx(spot["predicted_mean_depth_mm"],
                                                             abs=1e-3)


def test_spots_are_ranked_spread_and_complete(bunny_best):
    spots, _ = bunny_best
    assert [s["rank"] for s in spots] == [1, 2, 3]
    scores = [s["score"] for s in spots]
    assert scores == sorted(scores)
    region = spots[0]["region_size_mm"]
    assert region == pytest.approx(33 * 1.2)
    for a in spots:
        for key in ("at", "normal", "min_elevation_deg", "azimuth_deg",
                    "predicted_mean_depth_mm", "wall_mm", "score"):
            assert key in a
        assert np.isclose(np.linalg.norm(a["normal"]), 1.0, atol=1e-5)
        assert a["wall_mm"] is not None and a["wall_mm"] > a["predicted_max_depth_mm"]
        for b in spots:
            if a is not b:
                assert np.linalg.norm(np.subtract(a["at"], b["at"])) >= 0.5 * region


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sphere", "cylinder"])
def test_best_spot_embeds_and_decodes(name):
    mesh, kw = {"sphere": (smooth_sphere(40.0), {"module_size_mm": 1.0}),
                "cylinder": (_cylinder(), {"module_size_mm": 1.5})}[name]
    best = find_spots(mesh, TEXT, version=2, count=1, **kw)[0]
    report = embed(mesh, TEXT, best["at"], version=2, **kw).report
    assert report["metrics"]["decoded"] is True
    assert report["light"]["min_elevation_deg"] == pytest.approx(best["min_elevation_deg"],
                                                                   abs=0.5)
    if name == "cylinder":
        # The flat caps need no light elevation at all; the curved side does.
        assert abs(best["normal"][2]) > 0.999 and best["min_elevation_deg"] < 0.5


@pytest.mark.slow
def test_resolve_auto_at_on_the_vase_matches_embed():
    mesh = _vase()
    options = Options(version=2, module_size_mm=1.5)
    at, spot = resolve_auto_at(mesh, TEXT, options)
    # At the spot's own turn (with the turn automatic, a turn whose optimized carving fails
    # the ±10° lamp check gives way to another, whose initial carving differs).
    report = embed(mesh, TEXT, at, options, rotate_deg=spot["rotate_deg"]).report
    assert report["metrics"]["decoded"] is True
    assert report["light"]["azimuth_deg"] == pytest.approx(spot["azimuth_deg"])
    assert report["light"]["min_elevation_deg"] == pytest.approx(spot["min_elevation_deg"],
                                                                   abs=1e-3)
    assert report["metrics"]["stages"]["initial"]["mean_depth_mm"] == \
        pytest.approx(spot["predicted_mean_depth_mm"], abs=1e-3)
    assert np.allclose(report["frame"]["normal"], spot["normal"], atol=1e-5)


@pytest.mark.slow
def test_the_best_spot_does_not_depend_on_how_many_are_listed(bunny):
    # It did: --at auto (3 spots) searched less deeply than `place` (5), and the local search
    # moved only the best spot, so on the bunny it chose a spot scoring 29.7 where `place`
    # listed one scoring 25.8 (and on another bunny a 54° spot where one needed 43°).
    options, text = Options(module_size_mm=1.2), "https://example.com/p/000042"
    best = [find_spots(bunny, text, options=options, count=n)[0] for n in (1, 3, 5)]
    assert [b["at"] for b in best[1:]] == [best[0]["at"]] * 2
    at, spot = resolve_auto_at(bunny, text, options)
    assert spot["score"] <= best[0]["score"] + 1e-6


#: ``--at auto`` acceptance meshes with the module size each gets (a 40 mm sphere is too curved
#: for a version-2 code of 1.2 mm modules at a sane elevation; 1.0 mm is what test_pipeline uses).
AUTO_SCENES = {"bunny": (lambda: load_mesh(bunny_path()), 1.2),
               "sphere": (lambda: smooth_sphere(40.0), 1.0),
               "cylinder": (_cylinder, 1.5),
               "vase": (_vase, 1.5)}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(AUTO_SCENES))
def test_auto_spot_embeds_and_passes_the_independent_verification(name):
    """Issue 7's acceptance: ``--at auto`` (default method) embeds, and the physically based
    render decodes at the design light and +-2.5 degrees."""
    make, size = AUTO_SCENES[name]
    mesh = make()
    at, options, spot, info = resolve_auto(mesh, TEXT, Options(version=2, module_size_mm=size))
    assert info is None and options.module_size_mm == size
    result = embed(mesh, TEXT, at, options)
    report = result.report
    assert report["metrics"]["decoded"] is True
    assert report["light"]["min_elevation_deg"] == pytest.approx(spot["min_elevation_deg"],
                                                                   abs=1e-3)
    verdict = verify_result(result, original_mesh=mesh)
    assert verdict["passed"] is True, verdict["reason"]
    assert all(c["ok"] for c in verdict["conditions"]), verdict["conditions"]
    assert verdict["ambient"]["ok"] is True


def _box():
    return trimesh.creation.box((80.0, 80.0, 20.0))


@pytest.mark.slow
def test_largest_module_size_on_a_box_face_stops_at_the_edge():
    # A version-2 code is 33 modules with its quiet zone, plus a module of margin each side:
    # 35 x 2.2 = 77 mm fits the 80 mm face, 35 x 2.3 = 80.5 mm does not.
    size, info = largest_module_size(_box(), TEXT, (0, 0, 10), Options(version=2))
    assert size == pytest.approx(2.2)
    assert "edge" in info["limit"]
    assert info["spot"]["region_size_mm"] == pytest.approx(33 * 2.2)
    sizes = [t[0] for t in info["tried"]]
    assert sizes[0] == pytest.approx(1.2) and 2.3 in sizes and len(sizes) == len(set(sizes))
    # The oracle: the exact tier itself accepts 2.2 mm and refuses 2.3 mm there.
    ok, refused = (check_spots(_box(), TEXT, [(0, 0, 10)], Options(version=2, module_size_mm=m))[0]
                   for m in (2.2, 2.3))
    assert ok is not None and refused is None
    result = embed(_box(), TEXT, (0, 0, 10), version=2, module_size_mm=size)
    assert result.report["metrics"]["decoded"] is True


@pytest.mark.slow
def test_largest_module_size_on_a_sphere_stops_at_the_elevation_limit():
    mesh = smooth_sphere(150.0)
    size, info = largest_module_size(mesh, TEXT, (0, 0, 150), Options(version=2))
    assert size > 1.2
    assert info["spot"]["min_elevation_deg"] <= AUTO_MAX_ELEVATION_DEG
    assert "elevation" in info["limit"]
    bigger = [t for t in info["tried"] if t[0] > size]
    assert bigger and all(t[1] is None or t[1] > AUTO_MAX_ELEVATION_DEG for t in bigger)
    assert any(abs(t[0] - size - 0.1) < 1e-9 for t in bigger)


def test_largest_module_size_refuses_a_spot_nothing_fits():
    small = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    with pytest.raises(PlacementError, match="mm modules do not fit"):
        largest_module_size(small, TEXT, (0, 0, 10), Options(version=4))


@pytest.mark.slow
def test_cli_module_size_auto_light_margin_and_window(tmp_path, capsys):
    mesh = tmp_path / "box.stl"
    _box().export(mesh)
    out = tmp_path / "out.stl"
    code = main(["embed", str(mesh), "-o", str(out), "--text", TEXT, "--at", "0,0,10",
                 "--version", "2", "--module-size", "auto", "--light-margin", "15",
                 "--method", "initial"])
    assert code == 0, capsys.readouterr().err
    report = json.loads(out.with_name(out.name + ".report.json").read_text())
    assert report["qr"]["module_size_mm"] == pytest.approx(2.2)
    assert report["qr"]["module_size_auto"]["module_size_mm"] == pytest.approx(2.2)
    light = report["light"]
    # A flat face needs no elevation: the design is the margin, and the margin is reported.
    assert light["min_elevation_deg"] == pytest.approx(0.0, abs=1e-6)
    assert light["elevation_deg"] == pytest.approx(15.0) and light["margin_deg"] == \
        pytest.approx(15.0)
    low, high = light["predicted_window_deg"]
    assert low <= 15.0 - 2.5 and high >= 15.0 + 2.5
    assert main(["embed", str(mesh), "-o", str(out), "--text", TEXT, "--at", "0,0,10",
                 "--module-size", "big"]) == 2
    assert main(["embed", str(mesh), "-o", str(out), "--text", TEXT, "--at", "0,0,10",
                 "--light-margin", "-1"]) == 2
    err = capsys.readouterr().err
    assert "--module-size must be millimetres or 'auto'" in err and "--light-margin" in err


@pytest.mark.slow
def test_at_and_size_auto_together_grow_the_code(tmp_path):
    """Both automatic: a spot, then the largest code there (the search reruns at that size)."""
    at, options, spot, info = resolve_auto(_box(), TEXT, Options(version=2),
                                           module_size_auto=True)
    assert options.module_size_mm == info["module_size_mm"] >= 2.0
    assert spot["region_size_mm"] == pytest.approx(33 * options.module_size_mm)
    assert abs(at[2] - 10.0) < 1e-6
    result = embed(_box(), TEXT, at, options)
    assert result.report["metrics"]["decoded"] is True


def test_place_cli_module_size_auto(tmp_path, capsys):
    mesh = tmp_path / "box.stl"
    _box().export(mesh)
    assert main(["place", str(mesh), "--text", TEXT, "--version", "2", "--count", "1",
                 "--candidates", "40", "--module-size", "auto"]) == 0
    out = capsys.readouterr().out
    assert "module size auto:" in out
    size = float(out.split("--module-size ")[1].split()[0])
    assert 1.2 < size <= 2.2


def test_deterministic_and_seeded():
    mesh = _cylinder()
    a = find_spots(mesh, TEXT, version=2, count=2, candidates=60, seed=3)
    b = find_spots(mesh, TEXT, version=2, count=2, candidates=60, seed=3)
    assert a == b
    c = find_spots(mesh, TEXT, version=2, count=2, candidates=60, seed=4)
    assert [s["at"] for s in c] != [s["at"] for s in a]


def test_avoid_boxes_keep_the_region_clear():
    mesh = _cylinder()
    first = find_spots(mesh, TEXT, version=2, count=1, candidates=60)[0]
    at = np.asarray(first["at"])
    box = (at - 5.0, at + 5.0)
    spots = find_spots(mesh, TEXT, version=2, count=2, candidates=60, avoid=[box])
    reach = 0.5 * np.sqrt(2.0) * first["region_size_mm"]
    for spot in spots:
        gap = np.maximum(np.maximum(box[0] - spot["at"], np.subtract(spot["at"], box[1])), 0)
        assert np.linalg.norm(gap) > reach
    # A box around the whole model leaves nothing: a PlacementError that says why.
    with pytest.raises(PlacementError, match="--avoid"):
        find_spots(mesh, TEXT, version=2, count=1, candidates=60,
                   avoid=["-200,-200,-200,200,200,200"])


def test_too_big_a_code_is_refused():
    small = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    with pytest.raises(PlacementError, match="no spot on this model has room for the code"):
        find_spots(small, TEXT, version=4, module_size_mm=2.0, count=1, candidates=40)


# -- parsing ------------------------------------------------------------------------------------


@pytest.mark.parametrize("text,expected", [
    ("-z", (0, 0, -1)), ("+x", (1, 0, 0)), ("Y", (0, 1, 0)), ("0,0,-2", (0, 0, -1)),
    ((1, 1, 0), (0.7071, 0.7071, 0))])
def test_parse_side(text, expected):
    assert np.allclose(parse_side(text), expected, atol=1e-4)


@pytest.mark.parametrize("bad", ["--z", "w", "1,2", "0,0,0", "nan,0,1"])
def test_parse_side_refuses(bad):
    with pytest.raises(OptionError, match="--prefer-side"):
        parse_side(bad)


def test_parse_box():
    lower, upper = parse_box("10,-5,3,-10,5,-3")
    assert np.allclose(lower, (-10, -5, -3)) and np.allclose(upper, (10, 5, 3))
    lower, upper = parse_box(((0, 0, 0), (1, 2, 3)))
    assert np.allclose(upper, (1, 2, 3))
    with pytest.raises(OptionError, match="six numbers"):
        parse_box("1,2,3")


# -- CLI and preview ------------------------------------------------------------------------------


@pytest.mark.slow
def test_cli_prefer_underside_on_bunny(tmp_path, capsys):
    preview = tmp_path / "spots.png"
    listing = tmp_path / "spots.json"
    code = main(["place", str(bunny_path()), "--text", TEXT, "--version", "2",
                 "--module-size", "1.2", "--prefer-side", "-z", "--count", "2",
                 "--preview", str(preview), "--json", str(listing)])
    assert code == 0
    out = capsys.readouterr().out
    assert "min elev" in out and "--at=" in out
    spots = json.loads(listing.read_text())
    assert 1 <= len(spots) <= 2
    for spot in spots:
        assert np.dot(spot["normal"], (0, 0, -1)) > 0.5
    image = Image.open(preview)
    assert image.format == "PNG" and image.width > 600


def test_cli_errors_are_one_line(tmp_path, capsys):
    mesh = tmp_path / "cyl.stl"
    _cylinder().export(mesh)
    assert main(["place", str(mesh), "--text", TEXT, "--avoid", "-10,0,0,10,10"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("shadowqr: error: --avoid must be six numbers") and \
        err.count("\n") == 1
    assert main(["place", str(mesh), "--text", TEXT, "--count", "0"]) == 2
    assert main(["place", str(mesh), "--text", TEXT, "--preview", str(tmp_path / "x.jpg")]) == 2


def test_cli_lists_several_avoid_boxes(tmp_path, capsys):
    mesh = tmp_path / "cyl.stl"
    _cylinder().export(mesh)
    listing = tmp_path / "spots.json"
    code = main(["place", str(mesh), "--text", TEXT, "--version", "2", "--count", "2",
                 "--candidates", "120", "--avoid", "-200,-200,60,200,200,200",
                 "-200,-200,-200,200,200,-60", "--json", str(listing)])
    assert code == 0
    spots = json.loads(listing.read_text())
    # Both caps are boxed off: the spots are on the curved side.
    assert all(abs(s["normal"][2]) < 0.1 for s in spots)


def test_preview_marks_each_spot(tmp_path, bunny, bunny_best):
    spots, _ = bunny_best
    path = tmp_path / "p.png"
    views = preview_spots(bunny, spots, path)
    assert len(views) == 3
    pixels = np.asarray(Image.open(path).convert("RGB")).reshape(-1, 3).astype(int)
    # The rank colours are on the picture (rank 1 red, 2 orange, 3 yellow).
    for colour in ((230, 25, 75), (245, 130, 48), (255, 200, 0)):
        assert np.count_nonzero(np.all(np.abs(pixels - colour) <= 2, axis=1)) > 50


@pytest.mark.slow
def test_cli_at_auto_with_scale(tmp_path, capsys):
    """--at auto on a model drawn in cm: the spot is found on the scaled model, once."""
    mesh = tmp_path / "box_cm.stl"
    trimesh.creation.box((8.0, 8.0, 2.0)).export(mesh)   # 80 x 80 x 20 mm
    out = tmp_path / "out.stl"
    assert main(["embed", str(mesh), "-o", str(out), "--text", TEXT, "--at", "auto",
                 "--scale", "10", "--version", "2", "--method", "initial"]) == 0, \
        capsys.readouterr().err
    report = json.loads(out.with_name(out.name + ".report.json").read_text())
    assert report["placement"]["auto"] is True
    assert report["frame"]["origin"][2] == pytest.approx(10.0)
    assert report["metrics"]["decoded"] is True
