"""The scan guidance: the report's ``scan`` block, the phone distances, scan_guide.png and
``shadowqr guide``."""
from __future__ import annotations

import copy
import dataclasses
import io
import json
import math

import numpy as np
import pytest
from PIL import Image

from shadowqr.cli import main
from shadowqr import results
from shadowqr.cli.embed import summary
from shadowqr.guide import phone
from shadowqr.guide.figure import FIGURE_PX, build_scene, scan_guide_png
from shadowqr.guide.scan import axis_words, scan_block
from shadowqr.surface import orient

from conftest import box_mesh


def make_report(origin, normal, azimuth_deg: float, elevation_deg: float = 21.0,
                module_mm: float = 1.5) -> dict:
    """A report's frame, light and qr as ``embed`` writes them, from the same orient functions
    the spot stage uses (reference right and up, counter-clockwise azimuth)."""
    frame, _ = orient.make_frame(np.asarray(origin, float), np.asarray(normal, float),
                                 azimuth_deg)
    light = orient.light_vector(frame.normal, azimuth_deg, elevation_deg)
    return {"payload": "hello",
            "frame": {k: getattr(frame, k).tolist() for k in ("origin", "normal", "u", "v")},
            "light": {"direction": light.tolist(), "elevation_deg": elevation_deg,
                      "azimuth_deg": azimuth_deg,
                      "predicted_window_deg": [elevation_deg - 3, elevation_deg + 3],
                      "predicted_azimuth_window_deg": [-10.0, 10.0]},
            "qr": {"version": 2, "ecc": "M", "mask": 0, "modules": 25,
                   "module_size_mm": module_mm, "quiet_zone_modules": 4,
                   "region_size_mm": 33 * module_mm}}


# -- words in the model's axes ----------------------------------------------------------------


@pytest.mark.parametrize("azimuth, side", [(0, "+X"), (90, "+Y"), (180, "−X"), (270, "−Y"),
                                           (45, "+X/+Y"), (10, "+X")])
def test_lamp_words_on_top_face(azimuth, side):
    # On a face looking up (+Z) azimuths are measured from +X toward +Y.
    scan = scan_block(make_report((0, 0, 10), (0, 0, 1), azimuth))
    assert scan["lamp"]["side"] == side
    assert scan["lamp"]["words"] == f"from the model's {side} side, 21° above the code's surface"
    assert scan["code_faces"]["side"] == "+Z"
    assert np.allclose(scan["lamp"]["direction_model"],
                       orient.light_vector(np.array([0, 0, 1.0]), azimuth, 21.0), atol=1e-6)


@pytest.mark.parametrize("azimuth, side", [(90, "+Z"), (270, "−Z"), (0, "−Y"), (180, "+Y")])
def test_lamp_words_on_a_wall_facing_minus_x(azimuth, side):
    # A face at -X: azimuth 90 is the model's up (+Z), azimuth 0 its right as seen from outside.
    scan = scan_block(make_report((-10, 0, 0), (-1, 0, 0), azimuth, elevation_deg=30.0))
    assert scan["lamp"]["side"] == side
    assert "30° above" in scan["lamp"]["words"]
    assert scan["code_faces"]["side"] == "−X"
    assert "−X-facing" in scan["code_faces"]["words"]


def test_axis_words_name_a_second_axis_only_when_significant():
    assert axis_words([0.0, 0.0, -2.0]) == "−Z"
    assert axis_words([0.9, 0.3, 0.0]) == "+X"          # 0.32 of the unit vector: not named
    assert axis_words([0.8, -0.6, 0.0]) == "+X/−Y"
    assert axis_words([-0.2, -0.18, 0.96]) == "+Z"      # the demo's code normal


def test_scan_block_windows_phone_and_advice():
    report = make_report((0, 0, 10), (0, 0, 1), 0.0)
    scan = scan_block(report)
    assert scan["elevation_window_deg"] == [18.0, 24.0]
    assert scan["azimuth_window_deg"] == [-10.0, 10.0]
    near, recommended, far = phone.phone_distance_mm(1.5, 49.5)
    assert scan["phone"]["distance_mm"] == recommended
    assert scan["phone"]["distance_range_mm"] == [round(near, 1), round(far, 1)]
    assert np.allclose(scan["phone"]["position_model"], [0, 0, 10 + recommended])
    assert np.allclose(scan["phone"]["looking_along_model"], [0, 0, -1])
    assert "not the scanning phone's flash" in scan["advice"]
    del report["light"]["predicted_azimuth_window_deg"]
    assert scan_block(report)["azimuth_window_deg"] is None
    json.dumps(scan)                                   # plain JSON types only


def test_code_edge_follows_the_turn_of_the_code():
    report = make_report((0, 0, 10), (0, 0, 1), 0.0)
    assert scan_block(report)["lamp"]["code_edge"] == "top"      # rotate 0: light from the top
    frame, _ = orient.make_frame(np.zeros(3), np.array([0, 0, 1.0]), 0.0, rotate_deg=90)
    report["frame"].update(u=frame.u.tolist(), v=frame.v.tolist())
    assert scan_block(report)["lamp"]["code_edge"] == "right"


# -- phone distances --------------------------------------------------------------------------


def test_phone_fov_and_limits():
    assert math.isclose(phone.horizontal_fov_deg(), 69.39, abs_tol=0.01)
    near, recommended, far = phone.phone_distance_mm(1.5, 49.5)
    width_far = 2 * far * math.tan(math.radians(phone.horizontal_fov_deg() / 2))
    assert math.isclose(1.5 * phone.FRAME_WIDTH_PX / width_far, phone.MIN_PX_PER_MODULE)
    assert near >= phone.MIN_FOCUS_MM
    width_near = 2 * near * math.tan(math.radians(phone.horizontal_fov_deg() / 2))
    assert 49.5 / width_near <= phone.MAX_FRAME_FILL + 1e-9
    assert near <= recommended <= far and recommended % phone.ROUND_MM == 0


def test_phone_distances_grow_with_the_module_size():
    ranges = [phone.phone_distance_mm(m, 33 * m) for m in (1.0, 1.5, 2.5, 4.0)]
    for smaller, larger in zip(ranges, ranges[1:]):
        assert larger[2] > smaller[2] and larger[1] >= smaller[1] and larger[0] >= smaller[0]
    # A big code: the frame-fill limit, not the focus, sets the nearest distance.
    assert ranges[-1][0] > phone.MIN_FOCUS_MM


def test_phone_too_small_modules_hold_at_the_focus_limit():
    assert phone.phone_distance_mm(0.2, 6.6) == (100.0, 100.0, 100.0)


# -- the figure -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def top_report():
    return make_report((0, 0, 10), (0, 0, 1), 0.0)


@pytest.fixture
def small_renders(monkeypatch):
    """Coarser ray-cast views (the same code path, a third of the rays) keep the figure
    tests fast."""
    from shadowqr.guide import figure, sketch

    monkeypatch.setattr(figure, "RENDER_PX", 400)
    monkeypatch.setattr(sketch, "CLOSEUP_PX", 200)


def test_scene_draws_outline_lamp_and_phone_inside_the_view(flat_box, top_report):
    scene = build_scene(flat_box, top_report)
    (x0, y0), (x1, y1) = scene.limits
    for points in (scene.outline, scene.lamp, scene.phone):
        assert np.all((points[:, 0] > x0) & (points[:, 0] < x1))
        assert np.all((points[:, 1] > y0) & (points[:, 1] < y1))
    left, right, bottom, top = scene.extent
    assert np.all((scene.outline[:, 0] > left) & (scene.outline[:, 0] < right))
    assert np.all((scene.outline[:, 1] > bottom) & (scene.outline[:, 1] < top))
    # The code face is seen: pixels inside the outline are the part, not background.
    h, w = scene.image.shape[:2]
    cx, cy = scene.code_centre
    col = int((cx - left) / (right - left) * w)
    row = int((top - cy) / (top - bottom) * h)
    assert scene.image[row, col, 3] == 1.0
    # The arrow comes from the lamp's side (+X for azimuth 0) and ends at the code.
    assert np.linalg.norm(scene.lamp[1] - scene.code_centre) < 0.1 * (x1 - x0)
    assert scene.phone_to_scale is False                # 80 mm box, phone > 100 mm away


def _colour_pixels(png: bytes, hex_colour: str, tolerance: int = 40) -> int:
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int32)
    target = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)])
    return int((np.abs(rgb - target).max(axis=-1) < tolerance).sum())


def test_scan_guide_png_is_deterministic_and_draws_code_and_lamp(flat_box, top_report,
                                                                  small_renders):
    png = scan_guide_png(flat_box, top_report)
    assert png == scan_guide_png(flat_box, top_report)
    image = Image.open(io.BytesIO(png))
    assert image.size == FIGURE_PX
    assert "Software" not in image.info
    assert _colour_pixels(png, "#d4007a") > 500       # the code outline
    assert _colour_pixels(png, "#e08a00") > 500       # the lamp arrow and glyph


def test_guide_command_writes_and_refuses(tmp_path, flat_box, top_report, capsys,
                                          small_renders):
    mesh, report, out = tmp_path / "box.stl", tmp_path / "report.json", tmp_path / "guide.png"
    flat_box.export(mesh)
    report.write_text(json.dumps(top_report))
    args = ["guide", str(mesh), "--report", str(report), "-o", str(out)]
    assert main(args) == 0
    first = out.read_bytes()
    assert Image.open(out).size == FIGURE_PX
    assert main(args) == 2                              # exists, no --overwrite
    assert "already exists" in capsys.readouterr().err
    assert out.read_bytes() == first
    assert main(args + ["--overwrite"]) == 0
    assert out.read_bytes() == first                    # deterministic across runs


@pytest.mark.parametrize("change, message", [
    (lambda r: r.pop("frame"), "lacks 'frame'"),
    (lambda r: r.pop("light"), "lacks 'light'"),
    (lambda r: r["qr"].pop("region_size_mm"), "lacks 'qr.region_size_mm'"),
    (lambda r: r["frame"].update(origin=[500.0, 0.0, 0.0]), "not on the surface"),
])
def test_guide_command_bad_report(tmp_path, flat_box, top_report, capsys, change, message):
    mesh, report = tmp_path / "box.stl", tmp_path / "report.json"
    flat_box.export(mesh)
    bad = copy.deepcopy(top_report)
    change(bad)
    report.write_text(json.dumps(bad))
    assert main(["guide", str(mesh), "--report", str(report), "-o",
                 str(tmp_path / "g.png")]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "g.png").exists()


def test_guide_command_missing_report_and_wrong_suffix(tmp_path, flat_box, capsys):
    mesh = tmp_path / "box.stl"
    flat_box.export(mesh)
    assert main(["guide", str(mesh), "--report", str(tmp_path / "none.json"), "-o",
                 str(tmp_path / "g.png")]) == 2
    assert "report not found" in capsys.readouterr().err
    assert main(["guide", str(mesh), "--report", str(tmp_path / "none.json"), "-o",
                 str(tmp_path / "g.jpg")]) == 2
    assert "must end in .png" in capsys.readouterr().err


# -- the report of an embed -------------------------------------------------------------------


@pytest.mark.slow
def test_embed_report_has_scan_block_and_summary_lines(carved_box):
    report = carved_box.report
    scan = report["scan"]
    assert scan == scan_block(report)
    assert scan["code_faces"]["side"] == "+Z"           # carved on the box's top face
    light = np.asarray(report["light"]["direction"])
    dominant = int(np.argmax(np.abs(light[:2])))
    assert scan["lamp"]["side"].startswith(f"{'+' if light[dominant] > 0 else '−'}"
                                           f"{'XY'[dominant]}")
    lines = summary(report).splitlines()
    assert lines[1].startswith("  lamp: from the model's ") and "flash" in lines[1]
    assert lines[2].startswith("  phone: hold the phone ")
    # The tilt and the room the simulator predicts, in the block and in words.
    window = scan["phone"]["tilt_window_deg"]
    assert set(window) == {"toward_lamp", "away_from_lamp", "sideways"}
    assert min(window.values()) >= report["light"]["tilt_tolerance_deg"]
    assert scan["room"]["ambient_scale"] >= 1.0
    assert lines[3] == f"  room: {scan['room']['words']}"


@pytest.mark.slow
def test_embed_preview_writes_scan_guide(carved_box, tmp_path):
    result = dataclasses.replace(carved_box, report=copy.deepcopy(carved_box.report))
    preview = tmp_path / "prev"
    results.write(result, tmp_path / "box.stl", tmp_path / "report.json", preview)
    assert "scan_guide.png" in result.report["outputs"]["previews"]
    png = (preview / "scan_guide.png").read_bytes()
    assert Image.open(io.BytesIO(png)).size == FIGURE_PX
    assert png == scan_guide_png(carved_box.mesh, result.report)


def test_embed_cli_refuses_an_existing_scan_guide(tmp_path, capsys):
    mesh = tmp_path / "box.stl"
    box_mesh().export(mesh)
    preview = tmp_path / "prev"
    preview.mkdir()
    (preview / "scan_guide.png").write_bytes(b"mine")
    assert main(["embed", str(mesh), "-o", str(tmp_path / "out.stl"), "--text", "hi", "--at",
                 "0,0,10", "--preview", str(preview)]) == 2
    assert "scan_guide.png already exists" in capsys.readouterr().err
    assert (preview / "scan_guide.png").read_bytes() == b"mine"


# -- the phone's tilt ---------------------------------------------------------------------------


def test_phone_words_follow_the_predicted_tilt_window():
    narrow, wide = make_report((0, 0, 10), (0, 0, 1), 90), make_report((0, 0, 10), (0, 0, 1), 90)
    narrow["light"]["predicted_tilt_window_deg"] = {"toward_lamp": 7.5, "away_from_lamp": 5.0,
                                                    "sideways": 10.0}
    wide["light"]["predicted_tilt_window_deg"] = {"toward_lamp": 15.0, "away_from_lamp": 15.0,
                                                  "sideways": 15.0}
    narrow_phone, wide_phone = scan_block(narrow)["phone"], scan_block(wide)["phone"]
    # The promise is the window less one 2.5° step (the simulator's measured optimism),
    # rounded down: 7.5° predicted is 5° promised.
    assert "leaning up to 5° toward the lamp, 2° away from it and 7° sideways" \
        in narrow_phone["words"]
    assert narrow_phone["lean_deg"] == {"toward_lamp": 5, "away_from_lamp": 2, "sideways": 7}
    assert "leaning up to 12° any way" in wide_phone["words"]
    assert narrow_phone["tilt_window_deg"]["away_from_lamp"] == 5.0
    # No window predicted (an older report, a --method pit carving): the old advice.
    assert "within about 5°" in scan_block(make_report((0, 0, 10), (0, 0, 1), 90))["phone"][
        "words"]
    zero = make_report((0, 0, 10), (0, 0, 1), 90)
    zero["light"]["predicted_tilt_window_deg"] = {"toward_lamp": 2.5, "away_from_lamp": 5.0,
                                                  "sideways": 5.0}
    assert "in any tilted view" in scan_block(zero)["phone"]["words"]


def test_room_words_follow_the_predicted_room():
    dim, bright = make_report((0, 0, 10), (0, 0, 1), 90), make_report((0, 0, 10), (0, 0, 1), 90)
    dim["light"]["predicted_room_scale"] = 1.0
    bright["light"]["predicted_room_scale"] = 10.0
    dim_room, bright_room = scan_block(dim)["room"], scan_block(bright)["room"]
    # The paper's room and lamp as it measured them: 32.6 lux against 1227.6 lux, 2.7 %.
    assert dim_room["room_to_lamp"] == pytest.approx(32.6 / 1227.6, abs=1e-4)
    assert "up to 3 % of the lamp's" in dim_room["words"]
    assert dim_room["words"].endswith("a room up to about 27 lux, a dark room")
    # An office (about 300 lux and more) is 10 times the paper's room.
    assert "up to 27 % of the lamp's" in bright_room["words"]
    assert "a lit living room or kitchen or darker" in bright_room["words"]
    none = make_report((0, 0, 10), (0, 0, 1), 90)
    none["light"]["predicted_room_scale"] = 0.0
    assert "scan it in the dark" in scan_block(none)["room"]["words"]
    # An older report without a predicted room has no room block.
    assert scan_block(make_report((0, 0, 10), (0, 0, 1), 90))["room"] is None
