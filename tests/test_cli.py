"""The command line: a thin shell over the library; files, report contract, errors."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from PIL import Image

from shadowqr.phone import decode
from shadowqr.cli import main

CONTRACT = {"tool", "input", "payload", "qr", "frame", "light", "metrics", "timings_s", "outputs"}


@pytest.fixture(scope="module")
def box_file(tmp_path_factory, flat_box):
    path = tmp_path_factory.mktemp("in") / "box.stl"
    flat_box.export(path)
    return path


@pytest.fixture(scope="module")
def embedded(box_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    code = main(["embed", str(box_file), "-o", str(out / "box_qr.stl"), "--text", "hello shadowqr",
                 "--at", "0,0,10", "--version", "2", "--preview", str(out / "prev"),
                 "--report", str(out / "report.json")])
    return code, out


def test_embed_writes_mesh_report_previews(embedded):
    code, out = embedded
    assert code == 0
    mesh = trimesh.load(out / "box_qr.stl")
    assert mesh.is_watertight
    report = json.loads((out / "report.json").read_text())
    assert CONTRACT <= set(report)
    for key in ("mean_depth_mm", "max_inward_mm", "max_outward_mm", "visual_disparity",
                "symbol_contrast", "flipped_modules", "decoded"):
        assert key in report["metrics"]
    for key in ("qr", "sample", "shade", "modules", "carve", "post", "build", "check", "total"):
        assert key in report["timings_s"]
    assert report["payload"] == "hello shadowqr"
    assert report["metrics"]["decoded"] is True
    assert {"U.png", "Qa.png", "Qad.png", "depth.png", "depth_initial.png", "depth_modules.png",
            "depth_carve.png", "profile.png", "convergence.png"} <= set(report["outputs"]["previews"])
    for name in ("profile.png", "convergence.png"):
        assert Image.open(out / "prev" / name).size[0] > 600
    lit = np.asarray(Image.open(out / "prev" / "Qad.png").convert("L"), dtype=np.float64) / 255
    assert decode.decode_zxing(lit) == "hello shadowqr"
    assert np.allclose(np.linalg.norm(report["light"]["direction"]), 1.0)


@pytest.mark.parametrize("ext", ["3mf", pytest.param("obj", marks=pytest.mark.slow),
                                 pytest.param("ply", marks=pytest.mark.slow)])
def test_output_formats(box_file, tmp_path, ext):
    target = tmp_path / f"out.{ext}"
    assert main(["embed", str(box_file), "-o", str(target), "--text", "x", "--at", "0,0,10",
                 "--version", "1"]) == 0
    loaded = trimesh.load(target, force="mesh")
    assert loaded.is_watertight
    assert (tmp_path / f"out.{ext}.report.json").exists()


def test_user_error_is_one_line_and_writes_nothing(box_file, tmp_path, capsys):
    target = tmp_path / "never.stl"
    code = main(["embed", str(box_file), "-o", str(target), "--text", "x", "--at", "0,0,30"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("shadowqr: error:")
    assert "from the surface" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_demo(tmp_path):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["metrics"]["decoded"]
    assert trimesh.load(tmp_path / "bunny_qr.stl").is_watertight
    for name in ("U.png", "Qa.png", "Qad.png", "depth.png"):
        assert (tmp_path / name).stat().st_size > 0
    lit = np.asarray(Image.open(tmp_path / "Qad.png").convert("L"), dtype=np.float64) / 255
    # The preview shows the layered print's stair lines pixel-sharp; a phone's optics blur
    # them (the simulator decodes through its camera model), so one pixel of blur here.
    from scipy import ndimage
    assert decode.decode_zxing(ndimage.gaussian_filter(lit, 1.0)) == report["payload"]


@pytest.mark.slow
def test_embed_at_auto(tmp_path):
    """--at auto searches the surface and carves the best spot it found."""
    source = tmp_path / "cylinder.stl"
    trimesh.creation.cylinder(radius=60, height=120, sections=128).export(source)
    out = tmp_path / "c.stl"
    assert main(["embed", str(source), "-o", str(out), "--text", "hello", "--at", "auto",
                 "--version", "1"]) == 0
    report = json.loads((tmp_path / "c.stl.report.json").read_text())
    assert report["placement"]["auto"] is True
    assert report["metrics"]["decoded"] is True
    assert np.allclose(report["frame"]["origin"], report["placement"]["at"], atol=1.5)


def test_objective_and_budget_flags_reach_the_options():
    import argparse

    from shadowqr.cli import embed as embed_cli

    parser = argparse.ArgumentParser()
    embed_cli.add_args(parser)
    args = parser.parse_args(["in.stl", "-o", "out.stl", "--text", "x", "--at", "0,0,0",
                              "--alpha", "1", "--beta", "0", "--ecc-budget", "0.25"])
    options = embed_cli.options_from(args)
    assert (options.alpha, options.beta, options.ecc_budget) == (1.0, 0.0, 0.25)
    defaults = embed_cli.options_from(parser.parse_args(["in.stl", "-o", "out.stl", "--text",
                                                          "x", "--at", "0,0,0"]))
    assert (defaults.alpha, defaults.beta, defaults.ecc_budget) == (0.5, 0.5, 0.5)
