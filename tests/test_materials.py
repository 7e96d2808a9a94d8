"""Materials: verify's BSDF for the report's material, the CLI's check, a white-PLA carving."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh

from shadowqr.cli import main
from shadowqr.fabrication.materials import MATERIALS
from shadowqr.verify.render import RenderSettings, bsdf_dict, surface_of

LIGHT = np.array([math.cos(math.radians(12.0)), 0.0, math.sin(math.radians(12.0))])


def report_with(material: dict | None) -> dict:
    report = {"frame": {"origin": [0, 0, 10], "normal": [0, 0, 1], "u": [0, 1, 0],
                        "v": [1, 0, 0]},
              "light": {"direction": LIGHT.tolist()},
              "qr": {"modules": 21, "module_size_mm": 1.5}}
    if material is not None:
        report["material"] = material
    return report


def test_verify_uses_roughplastic_for_a_glossy_report():
    glossy = bsdf_dict(surface_of(report_with(MATERIALS["pla-white"].to_dict())))
    assert glossy["type"] == "roughplastic" and glossy["distribution"] == "ggx"
    assert glossy["alpha"] == 0.15 and glossy["int_ior"] == 1.46
    assert glossy["diffuse_reflectance"]["value"] == [0.8] * 3
    matte = bsdf_dict(surface_of(report_with(MATERIALS["nylon-white"].to_dict())))
    assert matte == {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.75] * 3}}
    old = bsdf_dict(surface_of(report_with(None)))
    assert old["type"] == "diffuse" and old["reflectance"]["value"] == [0.36] * 3
    override = surface_of(report_with(MATERIALS["pla-white"].to_dict()),
                          RenderSettings(albedo=0.5))
    assert override["roughness"] is None and override["albedo"] == 0.5
    with pytest.raises(ValueError, match="material"):
        surface_of(report_with({"albedo": 1.5}))


def test_renderer_loads_the_glossy_bsdf():
    pytest.importorskip("mitsuba")
    from shadowqr.verify.render import Renderer

    r = Renderer(trimesh.creation.box((20, 20, 20)),
                 report_with(MATERIALS["pla-white"].to_dict()), RenderSettings(spp=4))
    assert r.material["roughness"] == 0.15
    assert "roughplastic" in str(r._shape.bsdf()).lower()


def test_unknown_material_is_one_line_exit_2(tmp_path, capsys):
    source = tmp_path / "box.stl"
    trimesh.creation.box((80, 80, 20)).export(source)
    code = main(["embed", str(source), "-o", str(tmp_path / "out.stl"), "--text", "x",
                 "--at", "0,0,10", "--material", "unobtainium"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and "--material" in err and "pla-white" in err


@pytest.mark.slow
def test_a_carving_made_for_pla_white_reads_in_the_path_tracer_at_pla_white():
    pytest.importorskip("mitsuba")
    from shadowqr import embed
    from shadowqr.verify import run_verification

    result = embed(trimesh.creation.box((80, 80, 20)), "HELLO", (0, 0, 10), version=2,
                   material="pla-white")
    assert result.report["material"]["name"] == "pla-white"
    verdict = run_verification(result.mesh, result.report, spp=32,
                               settings=RenderSettings(px_per_module=5),
                               with_ambient_check=False).verdict
    assert verdict["render"]["material"]["roughness"] == 0.15
    assert verdict["passed"], verdict["reason"]


@pytest.mark.slow
def test_the_report_and_the_cli_say_which_materials_it_reads_in(tmp_path, capsys):
    box = tmp_path / "box.stl"
    trimesh.creation.box((80, 80, 20)).export(box)
    assert main(["embed", str(box), "-o", str(tmp_path / "part.stl"), "--text", "hello",
                 "--at", "0,0,10", "--version", "2", "--light-azimuth", "90", "--rotate", "0",
                 "--material", "pla-white"]) == 0
    err = capsys.readouterr().err
    report = json.loads((tmp_path / "part.stl.report.json").read_text())
    reads = report["material"]["predicted_reads_in"]
    assert report["material"]["name"] == "pla-white" and "pla-white" in reads
    assert set(reads) <= set(MATERIALS)
    assert f"reads (predicted) in: {', '.join(reads)}" in err
    assert "print: " in err and report["print"]["words"] in err
