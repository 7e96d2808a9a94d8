"""The alignment mark (``--mark arrow``): an arrow engraved beside the code, outside its quiet
zone, pointing toward the lamp; printable; the code and the default output untouched."""
from __future__ import annotations

import argparse

import numpy as np
import pytest

from conftest import SHORT_PAYLOAD, box_mesh

TOP_Z = 10.0                      # the box fixtures' top face


def _located(mesh, rotate: float, **settings):
    """The code's spot and light on the box top (no carving: the mark's own tests)."""
    from shadowqr.code import qr
    from shadowqr.config import Options
    from shadowqr.surface import orient, spot
    from shadowqr.surface.model import prepare

    options = Options(**settings)
    model = prepare(mesh)
    grid = qr.encode(SHORT_PAYLOAD, version=2, ecc=options.ecc, mask=0)
    origin, face = orient.snap_to_surface(model.mesh, (0.0, 0.0, TOP_Z),
                                          options.module_size_mm)
    located, lamp = spot.locate(model, origin, face, grid, rotate, options, lattice=False)
    return model, located, lamp, options


def _sunk(mesh, depth_mm: float) -> np.ndarray:
    """(k, 3) vertices of the box top sunk by about ``depth_mm`` (the mark's floor)."""
    vertices = np.asarray(mesh.vertices)
    return vertices[np.abs(vertices[:, 2] - (TOP_Z - depth_mm)) < 1e-6]


def _tip_direction(points_xy: np.ndarray) -> np.ndarray:
    """(2,) unit: where an arrow of points points, read from its shape alone. Along the
    arrow's axis the half holding the head is far wider than the shaft's half; across it the
    two halves are mirror images."""
    centred = points_xy - points_xy.mean(axis=0)
    _, _, axes = np.linalg.svd(centred, full_matrices=False)
    best = None
    for axis, across in ((axes[0], axes[1]), (axes[1], axes[0])):
        along = centred @ axis
        spread = [np.std(centred[side] @ across) for side in (along > 0, along < 0)]
        lopsided = abs(spread[0] - spread[1])
        if best is None or lopsided > best[0]:
            best = (lopsided, axis if spread[0] > spread[1] else -axis)
    return best[1]


def _in_plane(direction) -> np.ndarray:
    d = np.asarray(direction, dtype=np.float64)[:2]
    return d / np.linalg.norm(d)


def _outside_code(points: np.ndarray, frame, half_mm: float) -> np.ndarray:
    """(k,) how far each point lies outside the code's square (quiet zone included)."""
    local = frame.to_frame(points)
    return np.abs(local[:, :2]).max(axis=1) - half_mm


def test_arrow_cells_draw_an_arrow_with_its_tip_on_row_0():
    from shadowqr.carving import mark

    cells = mark.arrow_cells()
    rows = np.flatnonzero(cells.any(axis=1))
    widths = cells.sum(axis=1)[rows]
    assert len(rows) == mark.ARROW_CELLS and np.array_equal(cells, cells[:, ::-1])
    head = np.arange(1, 2 * mark.HEAD_ROWS, 2)
    assert np.array_equal(widths[:mark.HEAD_ROWS], head)            # 45° sides, from the tip
    assert np.all(widths[mark.HEAD_ROWS:] == mark.SHAFT_CELLS)
    assert rows[0] == mark.BORDER_CELLS and not cells[:, :mark.BORDER_CELLS].any()


@pytest.mark.parametrize("rotate", [0.0, 90.0, 180.0, 270.0])
def test_arrow_points_toward_the_lamp_outside_the_quiet_zone(flat_box, rotate):
    from shadowqr.carving import mark, printability

    model, located, lamp, options = _located(flat_box, rotate)
    marked = mark.carve_mark(model.mesh, located, lamp, options)
    floor = _sunk(marked.mesh, options.mark_depth_mm)
    assert len(floor) > 100
    assert _tip_direction(floor[:, :2]) @ _in_plane(lamp.direction) > 0.9
    gap = _outside_code(floor, located.frame, located.field.half_size_mm)
    assert gap.min() > options.module_size_mm
    assert marked.report["gap_to_quiet_zone_mm"] == pytest.approx(gap.min(), abs=1e-3)
    assert marked.report["side"] == "lamp"
    assert np.allclose(marked.report["points_to"][:2], _in_plane(lamp.direction), atol=1e-6)
    check = printability.check_mesh(marked.mesh, True)
    assert check["ok"] and check["watertight"], check


def test_mark_depth_is_what_was_asked(flat_box):
    from shadowqr.carving import mark

    model, located, lamp, options = _located(flat_box, 0.0, mark_depth_mm=0.5)
    marked = mark.carve_mark(model.mesh, located, lamp, options)
    assert marked.report["depth_mm"] == pytest.approx(0.5, abs=1e-9)
    assert np.asarray(marked.mesh.vertices)[:, 2].max() == pytest.approx(TOP_Z)
    below_top = np.asarray(marked.mesh.vertices)[:, 2] < TOP_Z - 1e-9
    assert np.asarray(marked.mesh.vertices)[below_top, 2].max() == pytest.approx(TOP_Z - 0.5)
    # The engraving removes the arrow's area times its depth (walls a few microns wide).
    area = mark.arrow_cells().sum() * marked.report["cell_mm"] ** 2
    assert -marked.report["volume_change_mm3"] == pytest.approx(0.5 * area, rel=0.02)
    assert marked.report["min_feature_mm"] >= options.min_feature_mm


def test_no_room_beside_the_code_is_a_clear_error():
    from shadowqr.carving import mark
    from shadowqr.errors import PlacementError

    # The code's 49.5 mm square fits the 54 mm face; the mark needs 12.5 mm more.
    model, located, lamp, options = _located(box_mesh((54.0, 54.0, 20.0)), 0.0)
    with pytest.raises(PlacementError) as info:
        mark.carve_mark(model.mesh, located, lamp, options)
    message = str(info.value)
    assert "\n" not in message and message.endswith("or use --mark none")
    assert "on the lamp's side" in message and "on the far side" in message


def test_embed_without_room_for_the_mark_stops_before_carving(tmp_path, capsys):
    from shadowqr.cli import main

    source, out = tmp_path / "small.stl", tmp_path / "out.stl"
    box_mesh((54.0, 54.0, 20.0)).export(source)
    assert main(["embed", str(source), "-o", str(out), "--text", SHORT_PAYLOAD, "--at",
                 "0,0,10", "--version", "2", "--mark", "arrow"]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("shadowqr: error: no room for the alignment mark")
    assert "\n" not in error and "--mark none" in error
    assert sorted(p.name for p in tmp_path.iterdir()) == ["small.stl"]


def test_engraving_into_the_min_wall_is_refused():
    from shadowqr.carving import mark
    from shadowqr.errors import PlacementError

    # A 1 mm plate: 0.3 mm deep leaves 0.7 mm, under --min-wall 0.8.
    plate = box_mesh((80.0, 80.0, 1.0))
    plate.apply_translation((0.0, 0.0, TOP_Z - 0.5))
    model, located, lamp, options = _located(plate, 0.0)
    with pytest.raises(PlacementError, match="--min-wall 0.8 mm.*--mark-depth"):
        mark.carve_mark(model.mesh, located, lamp, options)
    model, located, lamp, options = _located(plate, 0.0, min_wall_mm=0.5)
    assert mark.carve_mark(model.mesh, located, lamp, options).report["depth_mm"] == 0.3


def test_mark_options_are_checked_and_reach_the_cli():
    from shadowqr.cli import embed as embed_cli
    from shadowqr.config import Options
    from shadowqr.errors import OptionError

    with pytest.raises(OptionError, match="--mark must be one of none, arrow"):
        Options(mark="circle")
    with pytest.raises(OptionError, match="--mark-depth"):
        Options(mark="arrow", mark_depth_mm=0.0)
    parser = argparse.ArgumentParser()
    embed_cli.add_args(parser)
    base = ["in.stl", "-o", "out.stl", "--text", "x", "--at", "0,0,0"]
    options = embed_cli.options_from(parser.parse_args(base + ["--mark", "arrow",
                                                               "--mark-depth", "0.4"]))
    assert (options.mark, options.mark_depth_mm) == ("arrow", 0.4)
    assert embed_cli.options_from(parser.parse_args(base)).mark == "none"


# -- the whole embed --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def marked_box(flat_box):
    from shadowqr.pipeline import embed

    return embed(flat_box, SHORT_PAYLOAD, (0.0, 0.0, TOP_Z), version=2, mark="arrow")


@pytest.mark.slow
def test_embed_keeps_the_code_and_carves_the_mark_outside_it(marked_box, carved_box):
    from shadowqr.datatypes import Frame

    report = marked_box.report
    frame = Frame(**{k: np.asarray(v) for k, v in report["frame"].items()})
    half = 0.5 * report["qr"]["region_size_mm"]
    before = {tuple(p) for p in np.asarray(carved_box.mesh.vertices)}
    after = np.asarray(marked_box.mesh.vertices)
    new = np.array([p for p in after if tuple(p) not in before])
    # Every vertex the mark added lies beyond the quiet zone, a module or more away ...
    assert len(new) > 1000
    assert _outside_code(new, frame, half).min() > report["qr"]["module_size_mm"]
    # ... and every vertex of the carved code (quiet zone included) is still there.
    code = np.asarray(carved_box.mesh.vertices)
    code = code[_outside_code(code, frame, half) < 0]
    kept = {tuple(p) for p in after}
    assert all(tuple(p) in kept for p in code)
    floor = _sunk(marked_box.mesh, report["mark"]["depth_mm"])
    floor = floor[_outside_code(floor, frame, half) > 0]
    assert _tip_direction(floor[:, :2]) @ _in_plane(report["light"]["direction"]) > 0.9


@pytest.mark.slow
def test_embed_with_mark_is_printable_reads_and_reports_it(marked_box, carved_box):
    from shadowqr.carving import printability

    report = marked_box.report
    assert report["metrics"]["decoded"] and report["metrics"]["mesh_check"]["ok"]
    check = printability.check_mesh(marked_box.mesh, True)
    assert check["ok"] and check["watertight"], check
    entry = report["mark"]
    assert entry["shape"] == "arrow" and entry["depth_mm"] == pytest.approx(0.3)
    assert entry["gap_to_quiet_zone_mm"] > report["qr"]["module_size_mm"]
    assert 0.0 < entry["ambient_disparity"] < 0.2 and entry["ambient_darkening"] > 0.0
    assert "mark" not in carved_box.report
    assert report["options"]["mark"] == "arrow" and carved_box.report["options"]["mark"] == "none"
