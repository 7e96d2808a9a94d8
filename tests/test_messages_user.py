"""What a new user sees (issue 25): no library chatter, a model in inches named as such, a
self-intersection warning only where the input crosses itself under the code, and an internal
error that says how to carve the same part again."""
from __future__ import annotations

import logging
import re
import subprocess
import sys

import numpy as np
import pytest
import trimesh

import shadowqr
from shadowqr.carving import printability
from shadowqr.cli import main
from shadowqr.errors import ShadowQRError
from shadowqr.surface import fit

URL = "https://example.com/p/42"
SELF_CROSSING = "crosses itself"


def _trophy() -> trimesh.Trimesh:
    """A thin stem on a wide, thin disc: trimesh's even sampling comes short on it."""
    base = trimesh.creation.cylinder(radius=60.0, height=3.0, sections=96)
    stem = trimesh.creation.cylinder(radius=2.0, height=120.0, sections=32)
    stem.apply_translation((0.0, 0.0, 61.5))
    return trimesh.util.concatenate([base, stem])


def _box_file(tmp_path, name: str, size) -> str:
    path = tmp_path / f"{name}.stl"
    trimesh.creation.box(size).export(path)
    return str(path)


def _one_error(err: str) -> str:
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("shadowqr: error: ")
    return lines[0]


# -- 1. library chatter -------------------------------------------------------------------


def test_place_on_a_trophy_prints_no_sampling_chatter(tmp_path):
    mesh = _trophy()
    assert len(trimesh.sample.sample_surface_even(mesh, 200, seed=0)[0]) < 200   # comes short
    path = tmp_path / "trophy.stl"
    mesh.export(path)
    # A real process: pytest's log capture would hide what trimesh prints on a terminal.
    run = subprocess.run([sys.executable, "-m", "shadowqr", "place", str(path), "--text", "hi",
                          "--version", "1", "--module-size", "1.2", "--count", "1"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "samples" not in run.stderr, run.stderr
    assert "rank" in run.stdout


def test_the_users_own_sampling_still_warns(caplog):
    """The warning is dropped only during shadowqr's sampling, not for the user's own."""
    mesh = _trophy()
    with caplog.at_level(logging.WARNING, logger="trimesh.sample"):
        points, _ = fit.sample_surface_even(mesh, 200, 0)
        assert len(points) < 200 and not caplog.records
        trimesh.sample.sample_surface_even(mesh, 200, seed=0)
    assert any("samples" in r.getMessage() for r in caplog.records)


# -- 2. a model in other units --------------------------------------------------------------


def test_a_part_drawn_in_inches_is_told_to_scale(tmp_path, capsys):
    path = _box_file(tmp_path, "inch", (250 / 25.4, 120 / 25.4, 60 / 25.4))
    out = tmp_path / "out.stl"
    assert main(["embed", path, "-o", str(out), "--text", URL, "--at", "auto"]) == 2
    line = _one_error(capsys.readouterr().err)
    assert line.endswith("the model is only 9.84 mm across: if it was drawn in inches, "
                         "pass --scale 25.4"), line
    assert not out.exists()


def test_inches_at_a_given_point_scale_the_point_too(tmp_path, capsys):
    path = _box_file(tmp_path, "inch", (250 / 25.4, 120 / 25.4, 60 / 25.4))
    out = tmp_path / "out.stl"
    assert main(["embed", path, "-o", str(out), "--text", URL, "--at", "0,0,1.1811"]) == 2
    line = _one_error(capsys.readouterr().err)
    assert "if it was drawn in inches, pass --scale 25.4 --at 0.00,0.00,30.00" in line, line


def test_a_part_drawn_in_metres_is_told_to_scale(tmp_path, capsys):
    path = _box_file(tmp_path, "metre", (0.25, 0.12, 0.06))
    assert main(["place", path, "--text", URL]) == 2
    line = _one_error(capsys.readouterr().err)
    assert "the model is only 0.25 mm across: if it was drawn in metres, pass --scale 1000" \
        in line, line


def test_a_small_part_in_mm_gets_no_units_advice(tmp_path, capsys):
    """30 mm read as inches would be a 762 mm part: no one's print, so no such advice."""
    path = _box_file(tmp_path, "small", (30.0, 30.0, 10.0))
    assert main(["embed", path, "-o", str(tmp_path / "o.stl"), "--text", URL,
                 "--at", "auto"]) == 2
    line = _one_error(capsys.readouterr().err)
    assert "no spot on this model has room" in line and "--scale 25.4" not in line
    assert "drawn in" not in line


# -- 3. the self-intersection warning ---------------------------------------------------------


def _two_boxes(offset, size=(8.0, 8.0, 6.0)) -> trimesh.Trimesh:
    """An 80 x 80 x 20 box and a small one crossing it, concatenated without a union."""
    small = trimesh.creation.box(size)
    small.apply_translation(offset)
    return trimesh.util.concatenate([trimesh.creation.box((80.0, 80.0, 20.0)), small])


def _replace_top(mesh: trimesh.Trimesh, lift: float = 0.0) -> trimesh.Trimesh:
    """``mesh`` with the big box's top (z = 10) re-triangulated finer, raised by ``lift``, as
    ``build`` does it: the other faces first and unchanged, the new ones after them."""
    top = np.flatnonzero(np.all(np.isclose(mesh.triangles[:, :, 2], 10.0), axis=1) &
                         (np.ptp(mesh.triangles[:, :, 0], axis=1) > 50))
    grid = trimesh.creation.box((80.0, 80.0, 20.0))
    for _ in range(4):
        grid = grid.subdivide()
    new = grid.triangles[np.all(np.isclose(grid.triangles[:, :, 2], 10.0), axis=1)]
    keep = np.setdiff1d(np.arange(len(mesh.faces)), top)
    triangles = np.concatenate([mesh.triangles[keep], new + (0.0, 0.0, lift)])
    return trimesh.Trimesh(vertices=triangles.reshape(-1, 3),
                           faces=np.arange(3 * len(triangles)).reshape(-1, 3))


def test_crossings_are_compared_with_the_inputs_on_the_same_faces():
    """A finer top crossing the small box where the old top did: more crossing edges, all the
    input's; raised 8 mm it crosses the small box elsewhere (its top, 3 mm lower): added."""
    original = _two_boxes((15.0, 15.0, 8.0))
    same = _replace_top(original)
    found = printability.edit_crossings(original, same, np.arange(len(same.faces)))
    assert found["crossings"] > printability.self_intersections(original.vertices,
                                                                original.faces) > 0
    assert found["inherited"] == found["crossings"] and found["in_edit"] > 0
    clean = trimesh.creation.box((80.0, 80.0, 20.0))
    near_top = _two_boxes((15.0, 15.0, 19.0), (8.0, 8.0, 4.0))          # z from 17 to 21
    lifted = _replace_top(near_top, lift=8.0)                          # the top at z = 18
    found = printability.edit_crossings(near_top, lifted, np.arange(len(lifted.faces)))
    assert printability.self_intersections(near_top.vertices, near_top.faces) == 0
    assert found["crossings"] > 0 and found["inherited"] == 0
    finer = _replace_top(clean)
    assert printability.edit_crossings(clean, finer, np.arange(len(finer.faces))) == \
        {"crossings": 0, "inherited": 0, "in_edit": 0}


@pytest.mark.slow
def test_an_input_crossing_itself_under_the_code_is_carved_with_a_warning():
    result = shadowqr.embed(_two_boxes((15.0, 15.0, 8.0)), "hello", at=(-15.0, -15.0, 10.0),
                            version=2, method="initial")
    check = result.report["metrics"]["mesh_check"]
    assert check["ok"] and check["self_intersections"] == check["input_self_intersections"] > 0
    crossing = [w for w in result.report["warnings"] if SELF_CROSSING in w]
    assert len(crossing) == 1 and "nothing to do" in crossing[0], result.report["warnings"]
    assert result.report["metrics"]["decoded"]


@pytest.mark.slow
def test_crossings_away_from_the_code_give_no_warning():
    """The small box pokes out of the bottom, 20 mm below and 30 mm aside: the carving neither
    adds nor touches those crossings (the old check called them "near the code")."""
    mesh = _two_boxes((20.0, 20.0, -12.0), (10.0, 10.0, 20.0))
    result = shadowqr.embed(mesh, "hello", at=(-10.0, -10.0, 10.0), version=1, method="initial")
    check = result.report["metrics"]["mesh_check"]
    assert check["ok"] and check.get("input_self_intersections", 0) > 0
    assert not [w for w in result.report["warnings"] if SELF_CROSSING in w]


@pytest.mark.slow
def test_a_clean_input_gets_no_crossing_warning(carved_box):
    assert carved_box.report["metrics"]["mesh_check"]["self_intersections"] == 0
    assert not [w for w in carved_box.report["warnings"] if SELF_CROSSING in w]


# -- 4. an internal error that can be reported -----------------------------------------------


@pytest.mark.slow
def test_an_invalid_carving_names_the_flags_that_carve_it_again(monkeypatch):
    box = trimesh.creation.box((80.0, 80.0, 20.0))
    settings = dict(version=1, method="initial")
    report = shadowqr.embed(box, "hello", at="auto", **settings).report
    real = printability.check_mesh

    def failing(*args, **kwargs):
        return {**real(*args, **kwargs), "ok": False}

    monkeypatch.setattr(printability, "check_mesh", failing)
    with pytest.raises(ShadowQRError) as caught:
        shadowqr.embed(box, "hello", at="auto", **settings)
    message = str(caught.value)
    assert message.startswith("internal error: the carved mesh failed its validity check")
    flags = dict(re.findall(r"--([a-z-]+) (\S+)", message.split("again: ", 1)[1]))
    assert [float(c) for c in flags["at"].split(",")] == \
        pytest.approx(report["placement"]["at"], abs=0.006)
    assert float(flags["module-size"]) == report["qr"]["module_size_mm"]
    assert int(flags["version"]) == report["qr"]["version"]
    assert flags["ecc"] == report["qr"]["ecc"] and int(flags["mask"]) == report["qr"]["mask"]
    assert float(flags["rotate"]) == report["rotate_deg"]
    assert float(flags["light-elevation"]) == \
        pytest.approx(report["light"]["elevation_deg"], abs=0.006)
    assert float(flags["light-azimuth"]) == \
        pytest.approx(report["light"]["azimuth_deg"], abs=0.006)
    assert flags["method"] == "initial"
