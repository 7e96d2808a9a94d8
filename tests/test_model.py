"""The prepared model: one load per command, shared by placement, sizing, embed and previews."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

import shadowqr
from shadowqr.cli import main
from shadowqr.errors import OptionError
from shadowqr.surface import spot
from shadowqr.surface.model import Model, prepare
from shadowqr.carving.layouts import choose_symbol
from shadowqr.config import Options


@pytest.fixture
def loads(monkeypatch):
    """Counts the meshes loaded: files read (every file goes through trimesh.load) and meshes
    prepared (a stage re-preparing an in-memory mesh counts too)."""
    import shadowqr.surface.model as model_module

    count = []

    def counted(real, what):
        def wrapper(*args, **kwargs):
            count.append(what)
            return real(*args, **kwargs)
        return wrapper

    monkeypatch.setattr(trimesh, "load", counted(trimesh.load, "file"))
    monkeypatch.setattr(model_module, "load_mesh", counted(model_module.load_mesh, "model"))
    return count


@pytest.fixture
def box_file(tmp_path):
    path = tmp_path / "box.stl"
    trimesh.creation.box((80, 80, 20)).export(path)
    return path


@pytest.mark.slow
def test_embed_at_auto_with_auto_size_reads_the_file_once(box_file, tmp_path, loads):
    out = tmp_path / "out.stl"
    assert main(["embed", str(box_file), "-o", str(out), "--text", "hi", "--at", "auto",
                 "--module-size", "auto", "--preview", str(tmp_path / "p")]) == 0
    assert out.exists() and loads == ["model", "file"]


def test_place_with_auto_size_and_preview_reads_the_file_once(box_file, tmp_path, loads,
                                                              capsys):
    assert main(["place", str(box_file), "--text", "hi", "--module-size", "auto",
                 "--count", "2", "--preview", str(tmp_path / "spots.png")]) == 0
    assert (tmp_path / "spots.png").exists() and loads == ["model", "file"]


def test_a_model_is_prepared_once_and_passed_through(box_file, loads):
    model = prepare(box_file)
    result = shadowqr.embed(model, "hi", at=(0, 0, 10), version=2)
    assert loads == ["model", "file"]
    assert result.model is model
    assert result.report["input"]["mesh"] == "box.stl"
    assert result.report["input"]["sha256"] == model.sha256


def test_a_prepared_model_keeps_its_scale(box_file):
    model = prepare(box_file, scale=2.0)
    assert np.allclose(model.mesh.extents, (160, 160, 40))
    assert prepare(model, 2.0) is model and prepare(model) is model
    with pytest.raises(OptionError, match="prepared at scale 2"):
        prepare(model, 3.0)


def test_locate_finds_the_light_the_report_gives():
    model = prepare(trimesh.creation.box((80, 80, 20)))
    options = Options(version=2, module_size_mm=1.5)
    grid, rotate = choose_symbol("hi", options)
    origin, face = np.array([0.0, 0.0, 10.0]), int(np.argmax(model.mesh.face_normals[:, 2]))
    located, lamp = spot.locate(model, origin, face, grid, rotate, options)
    assert isinstance(model, Model)
    assert np.allclose(located.frame.normal, (0, 0, 1))
    # A flat face needs no light at all: the design elevation is the floor.
    assert lamp.min_elevation_deg == pytest.approx(0.0, abs=1e-9)
    assert lamp.elevation_deg == options.elevation_floor_deg
    assert lamp.azimuth_deg == 90.0        # ties go to the light from the reference up
    report = shadowqr.embed(model, "hi", at=tuple(origin), version=2,
                            module_size_mm=1.5).report
    assert report["light"]["elevation_deg"] == pytest.approx(lamp.elevation_deg)
    assert np.allclose(report["light"]["direction"], lamp.direction)
