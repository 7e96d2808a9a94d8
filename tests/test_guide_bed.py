"""The scan guide's bed picture (shadowqr.guide.bed): the part posed with the report's
``print.up_model`` up, on the plate, the code outlined, the printer and the axis in words."""
from __future__ import annotations

import copy
import io

import numpy as np
import pytest
from PIL import Image

from shadowqr.guide import bed
from shadowqr.guide.figure import BED_BOX, FIGURE_PX, scan_guide_png
from shadowqr.guide.scan import scan_block
from shadowqr.guide.sketch import step_lines
from shadowqr.surface import orient


def make_report(up_model=(0.0, 0.0, 1.0), printer="fdm", layer_mm=0.2) -> dict:
    """A report of a code on the 80 x 80 x 20 box's top face (z = 10), as ``embed`` writes
    it, with a ``print`` block (``up_model`` None: no orientation chosen)."""
    frame, _ = orient.make_frame(np.array([0.0, 0.0, 10.0]), np.array([0.0, 0.0, 1.0]), 0.0)
    light = orient.light_vector(frame.normal, 0.0, 21.0)
    report = {"payload": "hello",
              "frame": {k: getattr(frame, k).tolist() for k in ("origin", "normal", "u", "v")},
              "light": {"direction": light.tolist(), "elevation_deg": 21.0, "azimuth_deg": 0.0,
                        "predicted_window_deg": [18.0, 24.0],
                        "predicted_azimuth_window_deg": [-10.0, 10.0]},
              "qr": {"version": 2, "ecc": "M", "mask": 0, "modules": 25,
                     "module_size_mm": 1.5, "quiet_zone_modules": 4, "region_size_mm": 49.5},
              "print": {"printer": printer, "layer_mm": layer_mm, "line_mm": 0.45,
                        "up_model": None if up_model is None else list(up_model),
                        "up_auto": up_model is None, "shaded_as_printed": False}}
    if up_model is not None:
        label = bed.up_label(up_model)
        report["print"]["up_words"] = (f"print with the model's {label} up: the code on a "
                                       "vertical wall, lamp from above")
    return report


@pytest.fixture
def small_renders(monkeypatch):
    """Coarser ray-cast views (the same code path, fewer rays) keep the figure tests fast."""
    from shadowqr.guide import figure, sketch

    monkeypatch.setattr(figure, "RENDER_PX", 300)
    monkeypatch.setattr(sketch, "CLOSEUP_PX", 150)
    monkeypatch.setattr(bed, "BED_PX", 200)


# -- the pose ----------------------------------------------------------------------------------


@pytest.mark.parametrize("up", [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1),
                                (0, 0, -1), (0.956, -0.254, 0.147), (-0.3, 0.2, -0.93)])
def test_rotation_takes_up_to_plus_z_by_the_smallest_turn(up):
    up = np.asarray(up, dtype=float) / np.linalg.norm(up)
    r = bed.rotation_to_up(up)
    assert np.allclose(r @ up, [0, 0, 1], atol=1e-12)
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(r), 1.0)
    # The turn's angle is the angle between up and +Z: no turn about +Z on top of it.
    angle = np.degrees(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)))
    assert np.isclose(angle, np.degrees(np.arccos(up[2])), atol=1e-6)


def test_the_lowest_point_sits_on_the_bed(flat_box, bunny):
    for mesh, up in ((flat_box, (1.0, 0.0, 0.0)), (bunny, (0.956, -0.254, 0.147)),
                     (bunny, None)):
        pose = bed.bed_pose(mesh, up)
        placed = pose.to_bed(mesh.vertices)
        assert np.isclose(placed[:, 2].min(), 0.0, atol=1e-9)
        middle = 0.5 * (placed[:, :2].min(axis=0) + placed[:, :2].max(axis=0))
        assert np.allclose(middle, 0.0, atol=1e-9)             # centred on the plate
        assert np.allclose(pose.to_model(placed), mesh.vertices, atol=1e-9)
    # Standing on its side (+X up), the box is 80 mm tall; as it stands, 20 mm.
    assert np.isclose(np.ptp(bed.bed_pose(flat_box, (1, 0, 0)).to_bed(
        flat_box.vertices)[:, 2]), 80.0)
    stands = bed.bed_pose(flat_box, None)
    assert not stands.given and np.allclose(stands.rotation, np.eye(3))
    assert np.isclose(np.ptp(stands.to_bed(flat_box.vertices)[:, 2]), 20.0)


def test_bed_scene_plate_under_the_part_up_arrow_and_code(flat_box):
    scene = bed.build_bed(flat_box, make_report((1.0, 0.0, 0.0)))
    # The bed's up (the model's +X) points straight up the picture; the view looks down.
    assert np.allclose(scene.view.project([1.0, 0.0, 0.0])[0] * [1, 0], 0.0, atol=1e-9)
    assert scene.view.up @ [1.0, 0.0, 0.0] > 0 and scene.view.toward @ [1.0, 0.0, 0.0] > 0
    (x0, y0), (x1, y1) = scene.limits
    for polygon in scene.plate + [scene.outline, scene.arrow]:
        assert np.all((polygon > [x0, y0]) & (polygon < [x1, y1]))
    assert len(scene.plate) == 3                            # its top and two sides
    arrow = scene.arrow
    assert np.isclose(arrow[0, 0], arrow[1, 0]) and arrow[1, 1] > arrow[0, 1]
    assert scene.code_seen                                  # the code on a wall, facing out
    hidden = bed.build_bed(flat_box, make_report((0.0, 0.0, -1.0)))
    assert not hidden.code_seen                             # upside down: the code on the bed


def test_the_plate_is_the_bed_plane_under_the_part(flat_box):
    pose = bed.bed_pose(flat_box, (0.0, 1.0, 0.0))
    top = bed.plate_top(flat_box, pose)
    assert np.allclose(top[:, 2], 0.0)
    placed = pose.to_bed(flat_box.vertices)
    assert np.all(top[:, :2].min(axis=0) < placed[:, :2].min(axis=0))
    assert np.all(top[:, :2].max(axis=0) > placed[:, :2].max(axis=0))
    # The part touches the plate (its bottom face, 80 x 20 mm, lies in it) and nothing is below.
    touching = placed[np.isclose(placed[:, 2], 0.0)]
    assert len(touching) == 4 and placed[:, 2].min() >= -1e-9
    # Drawn: the plate's top is the lowest of the picture at the part's foot.
    scene = bed.build_bed(flat_box, make_report((0.0, 1.0, 0.0)))
    foot = scene.view.project(pose.to_model(touching))
    assert scene.plate[0][:, 1].min() < foot[:, 1].min()


# -- the words ---------------------------------------------------------------------------------


def test_words_name_the_printer_layers_and_axis():
    report = make_report((1.0, 0.0, 0.0))
    assert bed.printer_words(report["print"]) == "FDM, 0.2 mm layers"
    caption = bed.caption(report)
    assert caption.startswith("FDM, 0.2 mm layers; ") and "model's +X up" in caption
    step = bed.print_step(report)
    assert step.startswith("Print it with the model's +X up (see the bed picture)")
    assert "FDM, 0.2 mm layers" in step and "vertical wall" in step
    lines = step_lines(scan_block(report), report, print_step=step)
    assert lines[0].startswith("1.  Print it with the model's +X up")
    assert any(line.startswith("2.  Code:") for line in lines)
    resin = make_report((0.956, -0.254, 0.147), printer="resin", layer_mm=0.05)
    assert bed.caption(resin).startswith("resin (MSLA), 0.05 mm layers; ")
    assert "model's ≈ +X up" in bed.print_step(resin)
    assert bed.up_label([0.0, 0.0, -1.0]) == "−Z"


def test_words_without_an_orientation_or_a_print_block():
    report = make_report(None)
    assert bed.report_up(report) is None
    assert "as the model stands" in bed.caption(report) and "+Z up" in bed.caption(report)
    assert bed.print_step(report).startswith("Print it as it stands, with the model's +Z up")
    del report["print"]
    assert bed.print_step(report) is None and bed.report_up(report) is None
    assert step_lines(scan_block(report), report)[0].startswith("1.  Code:")


# -- the figure --------------------------------------------------------------------------------


def _colour_pixels(png: bytes, hex_colour: str, tolerance: int = 12, box=None) -> int:
    """Pixels of ``hex_colour`` in the figure, or in its ``box`` (left, bottom, width, height
    as shares of the figure)."""
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int32)
    if box is not None:
        h, w = rgb.shape[:2]
        left, bottom, width, height = box
        rgb = rgb[int(h * (1 - bottom - height)):int(h * (1 - bottom)),
                  int(w * left):int(w * (left + width))]
    target = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)])
    return int((np.abs(rgb - target).max(axis=-1) < tolerance).sum())


def test_guide_still_draws_a_report_without_a_print_block(flat_box, small_renders):
    old = make_report((1.0, 0.0, 0.0))
    del old["print"]                                         # a report from before the block
    plain = scan_guide_png(flat_box, old)
    assert Image.open(io.BytesIO(plain)).size == FIGURE_PX
    assert _colour_pixels(plain, "#d4007a", 40) > 500        # the code outline, as before
    # No bed picture: only the anti-aliased edges of the words there come near its colour.
    assert _colour_pixels(plain, bed.PLATE_TOP, box=BED_BOX) < 200


@pytest.mark.slow
def test_guide_draws_the_bed_deterministically(flat_box, small_renders):
    report = make_report((1.0, 0.0, 0.0))
    png = scan_guide_png(flat_box, report)
    assert png == scan_guide_png(flat_box, report)           # deterministic
    assert Image.open(io.BytesIO(png)).size == FIGURE_PX
    assert _colour_pixels(png, bed.PLATE_TOP, box=BED_BOX) > 2000     # the plate's top
    stands = scan_guide_png(flat_box, make_report(None))     # no orientation: as it stands
    assert _colour_pixels(stands, bed.PLATE_TOP, box=BED_BOX) > 2000
