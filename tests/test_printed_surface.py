"""The surface as printed (fabrication.printed): layers along U, lines rounding steps within a
layer; the judge shading it; ``--print-up auto`` choosing the orientation."""
import time

import numpy as np
import pytest
import trimesh

from shadowqr import embed
from shadowqr.cli import main
from shadowqr.config import Options
from shadowqr.errors import FacesLayersError, OptionError
from shadowqr.fabrication import orientation, printed
from shadowqr.fabrication.printers import PRINTERS

LAYER, LINE = 0.2, 0.45
X = np.arange(-5.0, 5.0, 0.25)
Y = np.array([-0.25, 0.0, 0.25])
TAN30 = np.tan(np.radians(30.0))


def _how(up, phase=0.0):
    up = np.asarray(up, dtype=float)
    return printed.Printing(up / np.linalg.norm(up), LAYER, LINE, phase)


def _rows(profile):
    """A surface varying along x only, as the (3, W) grid ``quantise`` takes."""
    return np.tile(profile, (len(Y), 1))


def _by_definition(profile, how, span=1.5, steps=6001):
    """The printed top of each column by the definition, slowly: a column point is in the
    solid iff its projection along U onto its layer's mid-plane lies under the surface (the
    surface linearly interpolated between samples)."""
    ux, _, un = how.up_frame
    out = np.empty_like(profile)
    for i, x in enumerate(X):
        h = np.linspace(profile[i] - span, profile[i] + span, steps)
        z = ux * x + un * h - how.phase_mm
        shift = (np.floor(z / how.layer_mm) + 0.5) * how.layer_mm - z
        inside = h + shift * un <= np.interp(x + shift * ux, X, profile)
        out[i] = h[inside].max()
    return out


def test_flat_face_across_the_layers_is_unchanged():
    for level in (0.0, 0.4, -1.2):
        h = np.full((len(Y), len(X)), level)
        got = printed.printed_heights(h, X, Y, _how((0, 0, 1)))
        np.testing.assert_allclose(got, level, atol=1e-9)


def test_flat_face_between_layers_rounds_to_the_nearest_boundary():
    h = np.full((len(Y), len(X)), 0.27)
    np.testing.assert_allclose(printed.printed_heights(h, X, Y, _how((0, 0, 1))), 0.2,
                               atol=1e-9)


def test_flat_vertical_wall_is_unchanged():
    h = np.zeros((len(Y), len(X)))
    for up in ((1, 0, 0), (-1, 0, 0), (0, 1, 0)):
        np.testing.assert_allclose(printed.printed_heights(h, X, Y, _how(up)), 0.0, atol=1e-9)


def test_slope_of_30_degrees_is_a_staircase_of_layer_steps():
    slope = X * TAN30
    got = printed.quantise(_rows(slope), X, Y, _how((0, 0, 1)))[1]
    steps = got / LAYER
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)      # treads on boundaries
    assert np.abs(got - slope).max() <= LAYER / 2 + 1e-9
    # One tread per layer: (range of x) * tan30 / layer of them, each t / tan30 = 0.35 mm wide.
    assert len(np.unique(np.round(steps))) == pytest.approx(np.ptp(slope) / LAYER, abs=1.5)
    np.testing.assert_allclose(got, _by_definition(slope, _how((0, 0, 1))), atol=1e-3)


def test_face_tilted_30_degrees_from_the_layers_saws_about_itself():
    how = _how((np.sin(np.radians(30.0)), 0.0, np.cos(np.radians(30.0))))
    got = printed.quantise(_rows(np.zeros_like(X)), X, Y, how)[1]
    np.testing.assert_allclose(got, _by_definition(np.zeros_like(X), how), atol=1e-3)
    # A riser every layer, t / sin30 = 0.4 mm apart: the samples (0.25 mm) repeat every 2 mm.
    np.testing.assert_allclose(got[8:], got[:-8], atol=1e-9)
    assert not np.allclose(got[4:], got[:-4], atol=1e-3)
    assert 0.05 < np.ptp(got) < LAYER


@pytest.mark.parametrize("up", [(0, 0, 1), (1, 0, 0), (np.sin(0.9), 0, np.cos(0.9))])
def test_a_single_pit_matches_the_definition(up):
    pit = np.where(np.abs(X) < 1.3, -0.93, 0.0)
    how = _how(up)
    got = printed.quantise(_rows(pit), X, Y, how)[1]
    np.testing.assert_allclose(got, _by_definition(pit, how), atol=1e-3)
    if up == (0, 0, 1):
        assert got[np.abs(X) < 1.0].max() == pytest.approx(-1.0)     # 0.93 mm: five layers
        assert got[np.abs(X) > 1.5].min() == pytest.approx(0.0)


def test_line_rounding_softens_steps_within_a_layer_only():
    pit = _rows(np.where(np.abs(X) < 1.3, -1.0, 0.0))
    wall = printed.round_lines(pit, 0.25, _how((0, 1, 0)))     # layers are lines along x
    assert not np.allclose(wall, pit) and wall.min() >= -1.0 and wall.max() <= 0.0
    across = printed.round_lines(pit, 0.25, _how((1, 0, 0)))    # x is the stacking direction
    np.testing.assert_allclose(across, pit, atol=1e-6)


def test_fast_enough_for_the_judge():
    n = 165                                         # version 2 with its quiet zone, 5 a module
    x = np.arange(n) * 0.25
    rng = np.random.default_rng(0)
    h = np.kron(rng.uniform(-1.0, 0.5, (33, 33)), np.ones((5, 5))) + 0.01 * x[None, :] ** 1.5
    printed.printed_heights(h, x, x, _how((0.3, 0.5, 0.8)))
    start = time.perf_counter()
    for _ in range(5):
        printed.printed_heights(h, x, x, _how((0.3, 0.5, 0.8)))
    assert (time.perf_counter() - start) / 5 < 0.05


def test_resin_is_shaded_as_the_ideal_mesh_and_fdm_as_printed():
    assert printed.is_ideal(PRINTERS["resin"])
    assert not printed.is_ideal(PRINTERS["fdm"])
    assert not printed.is_ideal(PRINTERS["fdm-fine"])


def test_auto_candidates_never_put_the_code_face_down():
    normal, lamp = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.9, 0.4])
    found = orientation.candidates(normal, lamp)
    labels = [label for label, _ in found]
    assert "-Z" not in labels and "+Z" in labels
    wall = found[0][1]
    assert abs(wall @ normal) < 1e-9 and wall @ lamp > 0
    assert "vertical wall, lamp from above" in orientation.describe(wall, normal, lamp)


def test_bad_print_up_is_one_line_exit_2(tmp_path, capsys):
    box = tmp_path / "box.stl"
    box.write_bytes(trimesh.creation.box((80, 80, 20)).export(file_type="stl"))
    for bad in ("sideways", "0,0,0", "1,2"):
        code = main(["embed", str(box), "-o", str(tmp_path / "o.stl"), "--text", "hi",
                     "--at", "0,0,10", "--printer", "fdm", "--print-up", bad])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and "--print-up" in err[0], err
    assert not (tmp_path / "o.stl").exists()


def _box(printer, up):
    return embed(trimesh.creation.box((80, 80, 20)), "HELLO-26", (0, 0, 10),
                 Options(version=2, light_azimuth_deg=90, rotate_deg=0, printer=printer,
                         print_up=up))


def test_fdm_face_up_is_refused_naming_what_prints(tmp_path, capsys):
    # Path-traced on the toolpaths, codes printed facing the layers read in 0 of 8 cases:
    # the embed refuses at once, in one line, and names a wall and resin.
    with pytest.raises(FacesLayersError) as caught:
        _box("fdm", "+Z")
    message = str(caught.value)
    for part in ("faces the layers", "0° from the bed's up", "--print-up auto",
                 "--printer resin"):
        assert part in message, (part, message)
    assert "larger modules" not in message          # the layered-print hint would mislead
    mesh = tmp_path / "box.stl"
    trimesh.creation.box((80, 80, 20)).export(mesh)
    code = main(["embed", str(mesh), "--text", "HELLO-26", "--at", "0,0,10", "--printer",
                 "fdm", "--print-up", "-Z", "--out", str(tmp_path / "o.stl")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "180° from the bed's up" in err[0], err
    assert not (tmp_path / "o.stl").exists()


@pytest.mark.slow
def test_fdm_face_up_with_write_unreadable_is_carved_as_printed():
    result = embed(trimesh.creation.box((80, 80, 20)), "HELLO-26", (0, 0, 10),
                   Options(version=2, light_azimuth_deg=90, rotate_deg=0, printer="fdm",
                           print_up="+Z", write_unreadable=True))
    block = result.report["print"]
    assert block["shaded_as_printed"] and block["up_model"] == [0.0, 0.0, 1.0]
    assert "orient" not in result.report["timings_s"]
    assert any("wall" in w for w in result.report["warnings"])


@pytest.mark.slow
def test_print_up_auto_on_the_flat_box_top_picks_and_says_it():
    result = _box("fdm", "auto")
    block = result.report["print"]
    assert block["up_auto"] and block["shaded_as_printed"]
    up = np.array(block["up_model"])
    assert up @ np.array([0.0, 0.0, 1.0]) > -np.cos(np.radians(45.0))     # never face down
    assert block["up_words"].startswith("print with the model's")
    assert {c["up"] for c in block["up_candidates"]} >= {"+X", "+Y", "+Z"}
    assert result.report["metrics"]["decoded"]


def test_on_a_wall_the_lamp_comes_from_above_across_the_layers():
    from shadowqr.surface import orient
    wall = np.array([1.0, 0.0, 0.0])
    fdm = Options(printer="fdm", print_up="+Z", module_size_mm=1.2)
    assert orientation.lamp_across_layers(fdm, wall, orient.reference_axes) \
        .light_azimuth_deg == pytest.approx(90.0)         # reference up is world +Z
    light = orient.light_vector(wall, 90.0, 20.0)
    assert light[2] > 0.3                                  # from above
    for unchanged in (Options(printer="resin", print_up="+Z", module_size_mm=1.2),
                      Options(printer="fdm", print_up="+Z", module_size_mm=1.2,
                              light_azimuth_deg=0.0),
                      Options(printer="fdm", print_up="+X", module_size_mm=1.2)):
        assert orientation.lamp_across_layers(unchanged, wall, orient.reference_axes) \
            is unchanged


def test_the_shadow_margin_is_a_layer_on_a_layered_printer_unless_given():
    assert Options().shadow_margin == pytest.approx(0.2)          # one of fdm's 0.2 mm layers
    assert Options(printer="fdm", layer_height_mm=0.12).shadow_margin == pytest.approx(0.12)
    assert Options(printer="resin").shadow_margin == pytest.approx(0.01)  # the paper's delta
    assert Options(printer="fdm", shadow_margin_mm=0.05).shadow_margin == pytest.approx(0.05)
    with pytest.raises(OptionError, match="shadow_margin_mm"):
        Options(shadow_margin_mm=-0.1)


def test_a_refused_automatic_elevation_is_tried_again_steeper(monkeypatch):
    from shadowqr.pipeline import Embedder
    from shadowqr.errors import UnreadableError

    calls = []

    def fake_carve(self, text, first, timer):
        calls.append((self.options.elevation_margin_deg, self.options.elevation_floor_deg,
                      self.options.shadow_margin))
        if len(calls) < 4:
            raise UnreadableError("6 finder-pattern module(s) darker; try a larger --module-size")
        class Result:
            report = {"light": {"elevation_deg": 32.0}, "warnings": []}
        return Result()

    monkeypatch.setattr(Embedder, "_carve", fake_carve)
    embedder = Embedder(trimesh.creation.box((80, 80, 20)), (0, 0, 10),
                        Options(module_size_mm=1.2, version=2))
    result = embedder.embed("HELLO-26")
    # As is, with the paper's margin, then 5° and 10° steeper with the layer's.
    assert calls == [(7.0, 12.0, 0.2), (7.0, 12.0, 0.01), (12.0, 17.0, 0.2), (17.0, 22.0, 0.2)]
    assert result.report["warnings"][0] == (
        "no carving read with the lamp at the lowest automatic elevation (22.0°: 6 "
        "finder-pattern module(s) darker); carved for a lamp 10° steeper, at 32.0°")
    calls.clear()
    given = Embedder(trimesh.creation.box((80, 80, 20)), (0, 0, 10),
                     Options(module_size_mm=1.2, version=2, light_elevation_deg=20))
    with pytest.raises(UnreadableError, match="finder"):
        given.embed("HELLO-26")
    assert [c[2] for c in calls] == [0.2, 0.01]                     # a given lamp stays
