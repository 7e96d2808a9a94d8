"""The robustness sweep: curves, decode window, the 2D reference and the plots."""
import contextlib
import io
import json

import numpy as np
import pytest
from PIL import Image

from shadowqr.phone.camera import PhoneCamera
from shadowqr.cli import main
from shadowqr.io.meshes import mesh_bytes
from shadowqr.verify.plots import grid_png, sweep_png
from shadowqr.code.qr import encode
from shadowqr.verify.render import Renderer, RenderSettings
from shadowqr.verify.sweep import (SweepPlan, decode_window, reference_code, reference_reflectance,
                                   sweep)

PAYLOAD = "hello"
DECODERS = ("zxing", "opencv", "any")


@pytest.fixture(scope="module")
def carved(tmp_path_factory, carved_box):
    folder = tmp_path_factory.mktemp("sweep")
    result = carved_box
    (folder / "box_qr.stl").write_bytes(mesh_bytes(result.mesh, ".stl"))
    (folder / "box_qr.report.json").write_text(json.dumps(result.report))
    return folder, result


@pytest.fixture(scope="module")
def quick_sweep(carved):
    """(folder, exit code, stdout, sweep.json) of ``shadowqr sweep --quick`` with the
    elevation x azimuth grid."""
    folder, _ = carved
    out = folder / "quick"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = main(["sweep", str(folder / "box_qr.stl"), "--report",
                     str(folder / "box_qr.report.json"), "--quick", "--workers", "1",
                     "--azimuths", "-10,0,10", "--out", str(out)])
    return out, code, stdout.getvalue(), json.loads((out / "sweep.json").read_text())


@pytest.mark.slow
def test_quick_sweep_curves(quick_sweep, carved):
    out, code, stdout, result = quick_sweep
    report = carved[1].report
    assert code == 0
    assert stdout.startswith("sweep: decode window") and stdout.count("\n") == 1
    assert result["quick"] is True and result["trials"] == 8
    assert set(result["curves"]) == {"elevation", "azimuth", "ambient", "tilt"}
    for name, curve in result["curves"].items():
        assert curve["unit"] and curve["label"]
        assert set(curve["rates"]) == set(DECODERS)
        for rates in [curve["rates"]] + ([curve["reference_2d"]] if "reference_2d" in curve
                                         else []):
            for decoder in DECODERS:
                values = rates[decoder]
                assert len(values) == len(curve["x"]) >= 2, name
                assert all(0.0 <= v <= 1.0 for v in values)
                # "any" succeeds whenever one decoder does.
                if decoder != "any":
                    assert all(a >= v for a, v in zip(rates["any"], values))
    design = report["light"]["elevation_deg"]
    elevation = result["curves"]["elevation"]
    assert design in elevation["x"]
    assert elevation["rates"]["any"][elevation["x"].index(design)] >= 0.9
    # The design point is shared: azimuth offset 0 and ambient 1x are the same photos.
    azimuth = result["curves"]["azimuth"]
    assert azimuth["rates"]["any"][azimuth["x"].index(0.0)] >= 0.9
    tilt = result["curves"]["tilt"]
    assert tilt["x"][0] == 0.0 and tilt["reference_2d"]["any"][0] == 1.0
    assert result["curves"]["ambient"]["reference_2d"]["any"] == [1.0] * 3
    assert set(result["ambient_only"]["rates"]) == set(DECODERS)
    assert result["ambient_only"]["rates"]["any"] <= 0.1  # unobtrusive: ambient alone fails
    window = result["decode_window"]
    assert window["design_elevation_deg"] == design
    assert window["low_deg"] <= design <= window["high_deg"]
    assert result["timings_s"]["total"] > 0


@pytest.mark.slow
def test_quick_sweep_plot(quick_sweep):
    out, _, _, result = quick_sweep
    png = (out / "sweep.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    image = Image.open(io.BytesIO(png))
    image.verify()
    assert image.size[0] >= 1000 and image.size[1] >= 800
    assert b"Software" not in png and b"matplotlib" not in png
    assert result["plots"] == ["sweep.png", "sweep_grid.png"]
    assert sweep_png(result) == sweep_png(result)  # deterministic
    grid = (out / "sweep_grid.png").read_bytes()
    assert grid == grid_png(result) and b"matplotlib" not in grid
    Image.open(io.BytesIO(grid)).verify()


@pytest.mark.slow
def test_quick_sweep_grid(quick_sweep):
    """The elevation x azimuth grid: its azimuth-0 column is the elevation curve, its
    elevation-0 row the azimuth curve (the same photos), and 'read' marks >= 90 %."""
    _, _, stdout, result = quick_sweep
    grid = result["grid"]
    curves = result["curves"]
    assert grid["azimuth_offsets_deg"] == [-10.0, 0.0, 10.0] == curves["azimuth"]["x"]
    assert grid["elevation_offsets_deg"] == curves["elevation"]["offset_deg"]
    assert grid["elevation_deg"] == curves["elevation"]["x"]
    column = grid["azimuth_offsets_deg"].index(0.0)
    row = grid["elevation_offsets_deg"].index(0.0)
    for decoder in DECODERS:
        rates = grid["rates"][decoder]
        assert len(rates) == 3 and all(len(r) == 3 for r in rates)
        assert [r[column] for r in rates] == curves["elevation"]["rates"][decoder]
        assert rates[row] == curves["azimuth"]["rates"][decoder]
    assert grid["read"] == [[rate >= 0.9 for rate in r] for r in grid["rates"]["any"]]
    assert grid["read"][row][column]
    assert grid["points_read"] == sum(map(sum, grid["read"]))
    assert result["render"]["renders"] == 1 + 3 + 2 + 2 * 2 + 4
    assert f"elevation x azimuth grid: {grid['points_read']} of 9 light directions" in stdout


def test_decode_window():
    x = [6, 7, 8, 9, 10, 11, 12]
    window = decode_window(x, [0.0, 0.95, 1.0, 1.0, 0.5, 1.0, 1.0], 8.0)
    assert (window["low_deg"], window["high_deg"], window["width_deg"]) == (7.0, 9.0, 2.0)
    assert (window["low_offset_deg"], window["high_offset_deg"]) == (-1.0, 1.0)
    assert window["bounded_below"] and window["bounded_above"]
    open_ended = decode_window(x, [1.0] * 7, 9.0)
    assert (open_ended["low_deg"], open_ended["high_deg"]) == (6.0, 12.0)
    assert not open_ended["bounded_below"] and not open_ended["bounded_above"]
    assert decode_window(x, [1, 1, 1, 0.8, 1, 1, 1], 9.0)["low_deg"] is None


def test_reference_code_is_the_pipeline_symbol(carved):
    report = carved[1].report
    qr = report["qr"]
    dark = reference_code(report)
    quiet = qr["quiet_zone_modules"]
    grid = encode(PAYLOAD, version=qr["version"], ecc=qr["ecc"], mask=qr["mask"])
    assert dark.shape == (qr["modules"] + 2 * quiet,) * 2
    assert np.array_equal(dark[quiet:-quiet, quiet:-quiet], grid.dark)
    assert not dark[:quiet].any() and not dark[-quiet:].any()


@pytest.mark.slow
@pytest.mark.parametrize("tilt", [0.0, 30.0])
def test_reference_geometry_matches_the_renderer(carved, tilt):
    """The 2D reference is projected with the renderer's camera: the path-traced photo of the
    carved code lines up with it best at zero shift, and both decode."""
    _, result = carved
    renderer = Renderer(result.mesh, result.report,
                        RenderSettings(spp=8, projection="perspective", tilt_deg=tilt))
    photo = PhoneCamera().capture(renderer.render_ambient(seed=1)
                                  + renderer.render_directional(seed=2), 0).astype(np.float64)
    paper = reference_reflectance(result.report, renderer)
    assert paper.shape == photo.shape

    def correlation(dr, dc):
        return np.corrcoef(np.roll(photo, (dr, dc), (0, 1)).ravel(), paper.ravel())[0, 1]

    # The photo is not binary: the outward ramps face the light and are lit more brightly than
    # level white modules (0.84 at 30° tilt with ramps as steep as the light); alignment is the
    # shift test below.
    assert correlation(0, 0) > 0.8
    for shift in (-2, 2):
        assert correlation(0, shift) < correlation(0, 0)
        assert correlation(shift, 0) < correlation(0, 0)


@pytest.mark.slow
def test_parallel_decoding_gives_the_same_rates(carved):
    _, result = carved
    plan = SweepPlan(elevation_offsets_deg=(0.0,), azimuth_offsets_deg=(0.0,),
                     ambient_scales=(1.0,), tilts_deg=(0.0,), trials=3, spp=8)
    serial = sweep(result.mesh, result.report, plan=plan, trials=3, workers=1)
    parallel = sweep(result.mesh, result.report, plan=plan, trials=3, workers=2)
    assert serial["curves"] == parallel["curves"]
    assert serial["ambient_only"] == parallel["ambient_only"]
    assert "grid" not in serial  # only asked for


def test_sweep_user_errors(carved, tmp_path, capsys):
    folder, result = carved
    report = dict(result.report, qr={k: v for k, v in result.report["qr"].items()
                                     if k != "mask"})
    (tmp_path / "r.json").write_text(json.dumps(report))
    out = tmp_path / "out"
    code = main(["sweep", str(folder / "box_qr.stl"), "--report", str(tmp_path / "r.json"),
                 "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "lacks 'qr.mask'" in err[0]
    assert not out.exists()
    assert main(["sweep", str(folder / "box_qr.stl"), "--report",
                 str(folder / "box_qr.report.json"), "--trials", "0"]) == 2
