"""Independent verification: Mitsuba renders of a synthetic carved plate, decoded for real.

The plate is built here, not by shadowqr: a 60 x 60 x 5 mm box whose top carries a segno QR code
as pits. Light comes from the code's top (-v side) at elevation theta; each black run of modules
along v, behind a white module, gets a floor sloped parallel to the light, just below the light
ray through the white edge (depth = distance * tan(theta) + 0.01 mm), so it lies in cast shadow.
Neighbouring modules meet in near-vertical walls 0.05 mm wide (a single-valued height field, so
the solid is closed and watertight).
"""
import json
import math

import numpy as np
import pytest
import segno
import trimesh

from shadowqr.phone.camera import PhoneCamera
from shadowqr.phone.decode import read_zxing
from shadowqr.verify.render import (RenderSettings, Renderer, camera_axes, frame_from_report,
                                    render, rotate_light, select_variant)
from shadowqr.verify.run import run_verification, save_images, verify

PAYLOAD = "https://example.com/p/42"
ELEVATION_DEG = 15.0
FAST = RenderSettings(px_per_module=5, spp=16)


# -- the synthetic plate --------------------------------------------------------------------


def heightfield_solid(xs, ys, heights, bottom):
    """Closed mesh over the grid ``xs`` x ``ys`` (ascending, mesh coordinates): top surface
    ``z = heights[i, j]`` at ``(xs[j], ys[i])``, flat bottom at ``z = bottom``, vertical sides."""
    ny, nx = heights.shape
    gx, gy = np.meshgrid(xs, ys)
    top = np.stack([gx, gy, heights], -1).reshape(-1, 3)
    base = np.stack([gx, gy, np.full_like(gx, bottom)], -1).reshape(-1, 3)
    index = np.arange(ny * nx).reshape(ny, nx)
    a, b, c, d = index[:-1, :-1], index[:-1, 1:], index[1:, 1:], index[1:, :-1]
    cap = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                          np.stack([a, c, d], -1).reshape(-1, 3)])
    n = ny * nx
    ring = np.concatenate([index[0, :], index[1:, -1], index[-1, -2::-1], index[-2:0:-1, 0]])
    following = np.roll(ring, -1)
    sides = np.concatenate([np.stack([ring, ring + n, following + n], -1),
                            np.stack([ring, following + n, following], -1)])
    faces = np.concatenate([cap, cap[:, ::-1] + n, sides])
    return trimesh.Trimesh(np.concatenate([top, base]), faces, process=True)


def carved_plate(payload=PAYLOAD, version=2, module_mm=1.5, elevation_deg=ELEVATION_DEG,
                 plate_mm=60.0, thickness_mm=5.0, wall_mm=0.05, margin_mm=0.01, quiet=4,
                 carve=True):
    """(mesh, report, dark) for a plate carved for light from the code's top (-v side)."""
    qr = segno.make_qr(payload, version=version, error="m", boost_error=False)
    dark = np.pad(np.array(qr.matrix, dtype=bool), quiet)
    total = dark.shape[0]
    side = total * module_mm
    tan = math.tan(math.radians(elevation_deg))
    run_start = np.zeros(dark.shape, dtype=int)  # row where each black run along +v starts
    for c in range(total):
        for r in range(total):
            if dark[r, c]:
                run_start[r, c] = run_start[r - 1, c] if r > 0 and dark[r - 1, c] else r
    edges = np.arange(total + 1) * module_mm - side / 2
    inner = np.sort(np.concatenate([edges[:-1] + wall_mm / 2, edges[1:] - wall_mm / 2]))
    lines = np.concatenate([[-plate_mm / 2], inner, [plate_mm / 2]])  # frame x and frame y
    heights = np.zeros((lines.size, lines.size))  # [frame-y index, frame-x index]
    if carve:
        for i, y in enumerate(lines):
            r = int(np.floor((y + side / 2) / module_mm))
            for j, x in enumerate(lines):
                c = int(np.floor((x + side / 2) / module_mm))
                if 0 <= r < total and 0 <= c < total and dark[r, c]:
                    # The white corner the light grazes: top edge of the run, minus half a wall.
                    y_edge = run_start[r, c] * module_mm - side / 2 - wall_mm / 2
                    heights[i, j] = -((y - y_edge) * tan + margin_mm)
    # Frame: origin at the top centre, N = +z, u = +x, v = -y (so mesh y = -frame y).
    mesh = heightfield_solid(lines, -lines[::-1], heights[::-1], -thickness_mm)
    theta = math.radians(elevation_deg)
    report = {
        "payload": payload,
        "qr": {"version": version, "ecc": "M", "mask": qr.mask, "modules": total - 2 * quiet,
               "module_size_mm": module_mm, "quiet_zone_modules": quiet},
        "frame": {"origin": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0], "u": [1.0, 0.0, 0.0],
                  "v": [0.0, -1.0, 0.0]},
        # From the surface toward the light: cos(theta) * (-v) + sin(theta) * N.
        "light": {"direction": [0.0, math.cos(theta), math.sin(theta)],
                  "elevation_deg": elevation_deg, "azimuth_deg": 90.0},
    }
    return mesh, report, dark


def flipped(report, azimuth_deg=180.0):
    """The report with its light rotated about the normal (the plate is not changed)."""
    other = json.loads(json.dumps(report))
    other["light"]["direction"] = rotate_light(report["light"]["direction"],
                                               report["frame"]["normal"],
                                               azimuth_offset_deg=azimuth_deg).tolist()
    return other


@pytest.fixture(scope="module")
def plate():
    return carved_plate()


@pytest.fixture(scope="module")
def flat_plate():
    return carved_plate(carve=False)


# -- the plate itself -----------------------------------------------------------------------


def test_synthetic_plate_is_a_closed_solid(plate):
    mesh, report, dark = plate
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0
    longest = max(len(run) for col in dark.T
                  for run in "".join("1" if d else "0" for d in col).split("0"))
    depth_bound = longest * 1.5 * math.tan(math.radians(ELEVATION_DEG)) + 0.01
    assert -mesh.vertices[:, 2].min() == pytest.approx(5.0)
    top = mesh.vertices[mesh.vertices[:, 2] > -4.9, 2]
    assert top.max() == 0.0 and -top.min() <= depth_bound + 1e-9


# -- light and frame helpers ----------------------------------------------------------------


def test_rotate_light_azimuth_and_elevation():
    normal = np.array([0.0, 0.0, 1.0])
    theta = math.radians(15.0)
    d = np.array([0.0, math.cos(theta), math.sin(theta)])
    back = rotate_light(d, normal, azimuth_offset_deg=180.0)
    assert np.allclose(back, [0.0, -math.cos(theta), math.sin(theta)])
    # +90 deg is counter-clockwise seen from outside (+z): +y turns to -x.
    assert np.allclose(rotate_light(d, normal, azimuth_offset_deg=90.0),
                       [-math.cos(theta), 0.0, math.sin(theta)])
    higher = rotate_light(d, normal, elevation_offset_deg=5.0)
    assert math.degrees(math.asin(higher @ normal)) == pytest.approx(20.0)
    assert higher[0] == pytest.approx(0.0) and higher[1] > 0
    assert np.linalg.norm(rotate_light(d, normal, 7.0, 33.0)) == pytest.approx(1.0)
    # A light along the normal tilts toward the reference axis.
    tilted = rotate_light(normal, normal, elevation_offset_deg=-30.0, reference_u=[1, 0, 0])
    assert np.allclose(tilted, [math.cos(math.radians(60)), 0.0, math.sin(math.radians(60))])


def test_frame_from_report_checks_the_axes(plate):
    _, report, _ = plate
    view = frame_from_report(report)
    assert np.allclose(np.cross(view.u, view.v), -view.normal)
    assert view.total_modules == 33 and view.elevation_deg == ELEVATION_DEG
    mirrored = json.loads(json.dumps(report))
    mirrored["frame"]["v"] = [0.0, 1.0, 0.0]
    with pytest.raises(ValueError, match="u x v = -normal"):
        frame_from_report(mirrored)
    with pytest.raises(ValueError, match="lacks key"):
        frame_from_report({"frame": report["frame"]})


@pytest.mark.parametrize("kwargs", [dict(projection="fisheye"), dict(spp=0),
                                    dict(max_depth=1), dict(tilt_deg=90.0),
                                    dict(px_per_module=0), dict(distance_mm=0.0)])
def test_invalid_render_settings(kwargs):
    with pytest.raises(ValueError):
        RenderSettings(**kwargs)


def test_variant_is_chosen_once():
    first = select_variant()
    assert first in ("llvm_ad_rgb", "scalar_rgb", "llvm_ad_mono", "scalar_mono")
    assert select_variant() == first


# -- renders --------------------------------------------------------------------------------


def test_flat_plate_radiance_is_lambertian(flat_plate):
    """Top of a flat box: ambient L = rho * L_a, directional L = rho / pi * E * sin(theta)."""
    mesh, report, _ = flat_plate
    settings = RenderSettings(px_per_module=2, spp=32)
    renderer = Renderer(mesh, report, settings)
    centre = slice(10, -10)
    ambient = renderer.render_ambient(seed=3)[centre, centre]
    direct = renderer.render_directional(seed=4)[centre, centre]
    assert ambient.mean() == pytest.approx(0.36 * 32.6, rel=0.01)
    expected = 0.36 / math.pi * 1227.6 * math.sin(math.radians(ELEVATION_DEG))
    assert direct.mean() == pytest.approx(expected, rel=0.01)
    assert direct.std() < 0.01 * expected  # direct light has no Monte-Carlo noise here
    both = renderer.render(seed=3)[centre, centre]
    assert both.mean() == pytest.approx(ambient.mean() + expected, rel=0.01)


def test_render_shape_and_determinism(plate):
    mesh, report, _ = plate
    renderer = Renderer(mesh, report, FAST)
    assert renderer.resolution_px == (33 + 2) * 5
    assert renderer.code_box_px() == (5, 170, 5, 170)
    a = renderer.render(seed=5)
    assert a.shape == (175, 175) and a.dtype == np.float64 and np.all(a >= 0)
    assert np.array_equal(a, renderer.render(seed=5))
    assert not np.array_equal(a, renderer.render(seed=6))


def test_render_reads_upright_and_unmirrored(plate):
    """The image shows the code as read from outside: zxing finds it at 0 deg, not mirrored,
    with its top-left corner at the top-left of the code area."""
    mesh, report, _ = plate
    radiance = render(mesh, report, settings=FAST, seed=1)
    photo = PhoneCamera().capture(radiance, 1)
    found = read_zxing(photo)
    assert found is not None and found.text == PAYLOAD
    assert found.mirrored is False and found.orientation_deg == 0
    quiet_edge = 5 * (1 + 4)  # margin + quiet zone, in px
    assert np.allclose(found.corners_px[0], [quiet_edge, quiet_edge], atol=4)


def test_any_frame_orientation_renders_the_same_code(plate):
    """Rotate and move the plate and its report together: the photo must still read upright
    and unmirrored (the camera follows the frame, not the world axes)."""
    mesh, report, _ = plate
    rotation = trimesh.transformations.euler_matrix(0.7, -1.1, 2.3)
    rotation[:3, 3] = [120.0, -40.0, 300.0]
    moved = mesh.copy().apply_transform(rotation)
    turn = rotation[:3, :3]
    moved_report = json.loads(json.dumps(report))
    moved_report["frame"] = {k: (turn @ np.array(report["frame"][k])).tolist()
                             for k in ("normal", "u", "v")}
    moved_report["frame"]["origin"] = rotation[:3, 3].tolist()
    moved_report["light"]["direction"] = (turn @ np.array(report["light"]["direction"])).tolist()
    original = render(mesh, report, settings=FAST, seed=4)
    turned = render(moved, moved_report, settings=FAST, seed=4)
    assert np.abs(turned - original).mean() < 0.02 * original.mean()
    found = read_zxing(PhoneCamera().capture(turned, 4))
    assert found is not None and found.text == PAYLOAD
    assert found.mirrored is False and found.orientation_deg == 0


def test_mesh_may_be_given_as_arrays(plate):
    mesh, report, _ = plate
    a = render(mesh, report, settings=FAST, directional=False, seed=2)
    b = render((np.asarray(mesh.vertices), np.asarray(mesh.faces)), report, settings=FAST,
               directional=False, seed=2)
    assert np.array_equal(a, b)
    with pytest.raises(ValueError):
        render((np.zeros((3, 3)), np.array([[0, 1, 5]])), report, settings=FAST)


def test_shadows_are_real_3d_shadows(plate):
    """Under the design light the black modules are much darker than the white ones. With the
    light from the other side, the half of each pit floor nearer the run's start is lit at
    cos = sin(2 theta) (floor tilted by theta toward the light, light at theta), twice as bright
    as the flat white surface at sin(theta); the other half lies in the far edge's shadow."""
    mesh, report, dark = plate
    theta = math.radians(ELEVATION_DEG)
    renderer = Renderer(mesh, report, FAST)
    box = renderer.code_box_px()
    s = 5
    centres = (np.arange(dark.shape[0]) * s + s // 2) + box[0]
    design = renderer.render_directional(seed=1)[np.ix_(centres, centres)]
    back = renderer.render_directional(azimuth_offset_deg=180.0, seed=1)[np.ix_(centres, centres)]
    white = np.median(design[~dark])
    assert np.median(design[dark]) < 0.35 * white
    assert white == pytest.approx(0.36 / math.pi * 1227.6 * math.sin(theta), rel=0.01)
    lit_floor = 0.36 / math.pi * 1227.6 * math.sin(2 * theta)
    assert np.percentile(back[dark], 75) == pytest.approx(lit_floor, rel=0.02)
    assert np.percentile(back[dark], 10) < 0.1 * white


def test_perspective_tilted_camera_still_reads(plate):
    mesh, report, _ = plate
    settings = RenderSettings(px_per_module=5, spp=16, projection="perspective", tilt_deg=25.0)
    verdict = verify(mesh, report, settings=settings, spp=16)
    assert verdict["passed"], verdict["reason"]
    assert verdict["render"]["projection"] == "perspective"


def test_camera_axes_tilt_toward_the_heading(plate):
    """The eye moves toward the heading by the tilt; the image axes stay orthonormal and
    right-handed as the untilted camera's (right x down = -back); heading 90 = about u."""
    _, report, _ = plate
    view = frame_from_report(report)
    right, down, back = camera_axes(view, RenderSettings(projection="perspective"))
    assert np.allclose([right, down, back], [view.u, view.v, view.normal])
    for heading in (0.0, 90.0, -135.0):
        settings = RenderSettings(projection="perspective", tilt_deg=30.0,
                                  tilt_heading_deg=heading)
        right, down, back = camera_axes(view, settings)
        toward = (math.cos(math.radians(heading)) * view.u
                  + math.sin(math.radians(heading)) * view.v)
        assert back @ view.normal == pytest.approx(math.cos(math.radians(30.0)))
        assert back @ toward == pytest.approx(0.5)
        assert np.allclose(np.cross(right, down), -back)
    # Heading 90: a rotation about u, the camera moving toward +v (the sweep's tilt curve).
    right, down, back = camera_axes(view, RenderSettings(projection="perspective",
                                                         tilt_deg=20.0))
    assert np.allclose(right, view.u)
    assert back @ view.v == pytest.approx(math.sin(math.radians(20.0)))


def test_phone_view_follows_the_scan_guide(plate):
    """The tilted phone sits at the guide's recommended distance, at the preview frame's pixel
    density there, and tilts in the light's plane: + toward the lamp."""
    from shadowqr.guide.phone import FRAME_WIDTH_PX, horizontal_fov_deg, phone_distance_mm
    from shadowqr.verify.tilt import lamp_heading_deg, phone_renderer, tilt_side

    mesh, report, _ = plate
    renderer = Renderer(mesh, report, FAST)
    # The plate's light comes from the code's top edge (-v).
    assert lamp_heading_deg(renderer) == pytest.approx(-90.0)
    tilted = phone_renderer(renderer, report, 30.0)
    _, distance, _ = phone_distance_mm(1.5, 33 * 1.5)
    frame_mm = 2 * distance * math.tan(math.radians(horizontal_fov_deg() / 2))
    assert tilted.distance_mm == distance
    assert tilted.settings.px_per_module == pytest.approx(1.5 * FRAME_WIDTH_PX / frame_mm)
    assert tilted.settings.projection == "perspective"
    _, _, back = camera_axes(tilted.view, tilted.settings)
    assert back @ renderer.view.light > renderer.view.normal @ renderer.view.light
    assert [tilt_side(t) for t in (-15.0, 0.0, 15.0)] == [
        "away from the lamp", "along the normal", "toward the lamp"]


def test_verify_reports_camera_tilts(plate):
    """Tilted phone views are extra conditions: reported with their geometry and readers and
    photos, never deciding the verdict."""
    mesh, report, _ = plate
    result = run_verification(mesh, report, settings=FAST, spp=16, tilts_deg=(0.0, -30.0))
    verdict = result.verdict
    assert verdict["passed"], verdict["reason"]
    straight, away = verdict["tilts"]
    assert (straight["tilt_deg"], away["tilt_deg"]) == (0.0, -30.0)
    assert away["side"] == "away from the lamp" and straight["side"] == "along the normal"
    # Seen square-on and from the side away from the lamp, the flat plate's code reads.
    assert straight["ok"] and "zxing" in straight["decoded_by"]
    assert away["ok"] and away["decoded_by"] == [
        n for n, t in away["decoded"].items() if t == PAYLOAD]
    assert straight["distance_mm"] == away["distance_mm"] > 100.0
    assert result.images["photo_tilt-30"].dtype == np.uint8
    assert result.images["photo_tilt+0"].shape == (straight["resolution_px"],) * 2
    json.dumps(verdict)


# -- verdicts -------------------------------------------------------------------------------


def test_verify_passes_for_the_design_light(plate):
    mesh, report, _ = plate
    verdict = verify(mesh, report, settings=FAST, spp=16, azimuth_offsets_deg=(180.0,))
    assert verdict["passed"], verdict["reason"]
    design, opposite = verdict["conditions"]
    assert design["ok"] and PAYLOAD in design["decoded"].values()
    assert design["mirrored"] is False
    assert design["elevation_deg"] == ELEVATION_DEG
    assert verdict["ambient"]["ok"]
    assert verdict["ambient"]["decoded"] == {"zxing": None, "opencv": None}
    # The light from the opposite side: the floors are lit instead of shadowed.
    assert opposite["azimuth_offset_deg"] == 180.0 and not opposite["ok"]
    assert design["decoded_by"] == [n for n, t in design["decoded"].items() if t == PAYLOAD]
    assert opposite["decoded_by"] == []
    # Only the design light decides; the window tells which offsets read.
    assert verdict["window"] == {"elevation_offsets_read": [0.0], "azimuth_offsets_read": [0.0],
                                 "all_read": False}
    assert verdict["tilts"] == []
    assert verdict["reason"].startswith("decoded under the design light (elevation 15.0°)")
    json.dumps(verdict)  # JSON-ready


def test_verify_fails_with_the_light_from_the_other_side(plate):
    mesh, report, _ = plate
    verdict = verify(mesh, flipped(report), settings=FAST, spp=16)
    assert not verdict["passed"]
    assert verdict["conditions"][0]["decoded"] == {"zxing": None, "opencv": None}
    assert verdict["reason"].startswith(
        "no decoder read the code under the design light (elevation 15.0°)")


def test_verify_fails_on_an_uncarved_plate(flat_plate):
    mesh, report, _ = flat_plate
    verdict = verify(mesh, report, settings=FAST, spp=16)
    assert not verdict["passed"]
    assert verdict["conditions"][0]["decoded"] == {"zxing": None, "opencv": None}
    assert verdict["reason"].startswith("no decoder read the code under the design light")
    assert verdict["conditions"][0]["contrast"] < 0.15


def test_verify_reports_an_obtrusive_code():
    """A code painted on (dark albedo pits are not possible here, so: very deep, steep pits)
    that reads under ambient light must fail the ambient check with a clear reason."""
    mesh, report, _ = carved_plate(elevation_deg=60.0)  # deep pits: strong ambient occlusion
    verdict = verify(mesh, report, settings=FAST, spp=16)
    ambient = verdict["ambient"]
    assert ambient["decoded"]["zxing"] == PAYLOAD or ambient["decoded"]["opencv"] == PAYLOAD
    assert not ambient["ok"] and not verdict["passed"]
    assert verdict["reason"].startswith("the code is readable under ambient light alone")


def test_save_images(plate, tmp_path):
    mesh, report, _ = plate
    result = run_verification(mesh, report, settings=FAST, spp=8,
                              original_mesh=carved_plate(carve=False)[0])
    paths = save_images(result.images, tmp_path, prefix="plate_")
    names = {p.name for p in paths}
    assert {"plate_photo_lit_e+0.0_a+0.0.png", "plate_photo_ambient.png",
            "plate_radiance_ambient.png", "plate_ambient_difference.png"} <= names
    from PIL import Image

    with Image.open(tmp_path / "plate_photo_lit_e+0.0_a+0.0.png") as im:
        assert im.size == (175, 175) and im.mode == "L"


# -- end to end -----------------------------------------------------------------------------


@pytest.mark.slow
def test_end_to_end_verification(plate, flat_plate, tmp_path):
    """Full-resolution verification (8 px a module, 64 spp) with light-angle tolerance and the
    unobtrusiveness measure against the uncarved plate."""
    mesh, report, _ = plate
    result = run_verification(mesh, report, seed=0, spp=64,
                              elevation_offsets_deg=(0.0, -3.0, 3.0),
                              azimuth_offsets_deg=(180.0,), original_mesh=flat_plate[0])
    verdict = result.verdict
    assert verdict["passed"], verdict["reason"]
    by_offset = {(c["elevation_offset_deg"], c["azimuth_offset_deg"]): c
                 for c in verdict["conditions"]}
    assert by_offset[(0.0, 0.0)]["decoded"] == {"zxing": PAYLOAD, "opencv": PAYLOAD}
    assert by_offset[(-3.0, 0.0)]["ok"] and by_offset[(3.0, 0.0)]["ok"]
    assert not by_offset[(0.0, 180.0)]["ok"]
    assert verdict["ambient"]["ok"]
    unobtrusive = verdict["unobtrusiveness"]
    # Plain inward carving is visible under ambient light (the paper's optimisation exists to
    # shrink this), but far from a printed code's contrast.
    assert 0.0 < unobtrusive["rms"] < 0.2 and unobtrusive["mean"] < 0
    assert verdict["render"]["resolution_px"] == 35 * 8
    assert set(verdict["timings_s"]) >= {"render", "capture", "decode", "total"}
    assert len(save_images(result.images, tmp_path)) == len(result.images)
