"""Materials: the light model's inter-reflection and coat, verify's BSDF, the CLI's check."""
from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from shadowqr.cli import main
from shadowqr.datatypes import ShadeConfig
from shadowqr.fabrication.materials import MATERIALS
from shadowqr.simulate.interreflection import cavity, coat_factor, fresnel
from shadowqr.simulate.shade import Shader
from shadowqr.verify.render import RenderSettings, bsdf_dict, surface_of

S, DX = 5, 0.3
LIGHT = np.array([math.cos(math.radians(12.0)), 0.0, math.sin(math.radians(12.0))])


def pit_field() -> np.ndarray:
    """A 6 x 6 module field with a two-module pit 1.5 mm deep in the middle."""
    m = np.zeros((6, 6))
    m[2:4, 2:4] = -1.5
    return np.kron(m, np.ones((S, S)))


def linear(shader: Shader, h: np.ndarray, light) -> np.ndarray:
    """Illumination over a flat open surface's (the tone mapping's reference, before gamma)."""
    q = shader.images(np.zeros_like(h), h, LIGHT)
    return (q.Qa if light is None else q.Qad) ** (1.0 / shader.config.gamma)


def test_pit_floor_brightens_with_albedo_and_equals_the_old_model_at_zero():
    h = pit_field()
    floor = h < -1.0
    values = []
    for rho in (1e-9, 0.15, 0.36, 0.6, 0.8, 0.9):
        for light in (None, LIGHT):
            values.append(linear(Shader(DX, S, ShadeConfig(albedo=rho)), h, light)[floor].mean())
    ambient, lit = values[0::2], values[1::2]
    assert np.all(np.diff(ambient) > 0) and np.all(np.diff(lit) > 0)
    old = ShadeConfig(albedo=1e-9, interreflection=False)
    for light, new in ((None, ambient[0]), (LIGHT, lit[0])):
        assert new == pytest.approx(linear(Shader(DX, S, old), h, light)[floor].mean(),
                                    rel=1e-6)
    # Bounded: a pit never outshines the flat open surface, and at 0.9 it is still darker.
    assert max(ambient + lit) < 1.0
    assert lit[-1] < 0.8


def test_cavity_closed_form_limits():
    o = np.linspace(0.0, 1.0, 11)
    a0, d0 = cavity(o, 0.0)
    np.testing.assert_allclose(a0, o) and np.testing.assert_allclose(d0, 1.0)
    a1, _ = cavity(o[1:], 1.0)  # white furnace: every sample sees the sky's radiance
    np.testing.assert_allclose(a1, 1.0, rtol=1e-12)
    a, _ = cavity(o, 0.8)
    assert np.all(a >= o) and np.all(a <= 1.0 + 1e-12)


def test_coat_factor_and_fresnel():
    assert fresnel(1.0, 1.5) == pytest.approx(0.04, rel=1e-12)
    assert fresnel(0.0, 1.5) == pytest.approx(1.0)
    np.testing.assert_array_equal(coat_factor([0.1, 0.5, 1.0], None), 1.0)
    k = coat_factor(np.array([0.1, 0.2, 0.5, 1.0]), 1.46)
    assert np.all(np.diff(k) > 0) and k[-1] > 1.0 > k[0]


def test_glossy_material_darkens_the_grazing_lit_term_only_relative_to_ambient():
    h = np.zeros((20, 20))
    matte = Shader(DX, S, ShadeConfig(albedo=0.8))
    glossy = Shader(DX, S, ShadeConfig(albedo=0.8, coat_ior=1.46))
    # Flat surface: white in both (the reference carries the coat too).
    assert np.all(matte.images(h, h, LIGHT).Qad == 1.0)
    assert np.all(glossy.images(h, h, LIGHT).Qad == 1.0)
    assert glossy.illumination(h, LIGHT).mean() < matte.illumination(h, LIGHT).mean()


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
