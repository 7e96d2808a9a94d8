"""The Python API says what the command line says: 'auto' forms, and every user error is a
``shadowqr.UserError`` (no ValueError or TypeError from deep inside)."""
import pytest
import trimesh

import shadowqr
from shadowqr import Options, UserError
from conftest import box_mesh

TEXT = "https://example.com/p/42"


@pytest.mark.slow
def test_auto_spot_size_and_light():
    box = box_mesh((100.0, 100.0, 30.0))
    result = shadowqr.embed(box, TEXT, at="auto", module_size_mm="auto",
                            light_elevation_deg="auto")
    report = result.report
    assert report["metrics"]["decoded"]
    assert report["placement"]["auto"] is True
    assert report["qr"]["module_size_auto"]["module_size_mm"] == report["qr"]["module_size_mm"]
    assert report["qr"]["module_size_mm"] > 1.2
    assert report["light"]["elevation_auto"] is True


def test_auto_module_size_at_a_given_point():
    box = box_mesh((100.0, 100.0, 30.0))
    result = shadowqr.embed(box, "hello", at=(0, 0, 15), module_size_mm="AUTO", version=1)
    assert result.report["qr"]["module_size_mm"] > 1.2
    assert "placement" not in result.report


def test_options_say_auto():
    options = Options(light_elevation_deg="auto", light_azimuth_deg="Auto", rotate_deg="auto",
                      module_size_mm="auto")
    assert options.light_elevation_deg is None and options.rotate_deg is None
    assert options.module_size_auto


@pytest.mark.parametrize("kwargs", [
    {"module_size_mm": "big"}, {"module_size_mm": [1.5]}, {"version": "2"}, {"version": 2.5},
    {"ecc": 3}, {"light_elevation_deg": "steep"}, {"light_elevation_deg": 95},
    {"scale": "2"}, {"alpha": None}, {"seed": 1.5}, {"no_such_option": 1},
    {"mask": 9}, {"method": "laser"}])
def test_bad_options_are_user_errors(kwargs):
    with pytest.raises(UserError):
        shadowqr.embed(box_mesh(), "hello", at=(0, 0, 10), **kwargs)


@pytest.mark.parametrize("at", [(0, 0), "centre", (0, 0, float("nan")), None, [[0, 0, 10]] * 2])
def test_bad_points_are_user_errors(at):
    with pytest.raises(UserError):
        shadowqr.embed(box_mesh(), "hello", at=at)


@pytest.mark.parametrize("mesh", [42, None, b"solid", "missing.stl"])
def test_bad_meshes_are_user_errors(mesh):
    with pytest.raises(UserError):
        shadowqr.embed(mesh, "hello", at=(0, 0, 10))


@pytest.mark.parametrize("text", ["", None, 42])
def test_bad_text_is_a_user_error(text):
    with pytest.raises(UserError):
        shadowqr.embed(box_mesh(), text, at=(0, 0, 10))


def test_options_object_must_be_options():
    with pytest.raises(UserError):
        shadowqr.embed(box_mesh(), "hello", at=(0, 0, 10), options={"version": 2})


def test_a_too_large_code_is_a_placement_error_with_what_fits():
    with pytest.raises(shadowqr.errors.PlacementError, match="would fit"):
        shadowqr.embed(trimesh.creation.box((40, 40, 10)), "hello", at=(0, 0, 5),
                       module_size_mm=3.0)
