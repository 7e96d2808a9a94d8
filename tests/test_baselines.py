"""Baseline carvings: plain engraving and the self-shadow pits of [PLL*19]."""
from __future__ import annotations

import numpy as np
import pytest

from shadowqr.carving import baselines, build
from shadowqr.simulate import readability, shade
from shadowqr.surface import orient, sampling
from shadowqr.code import qr
from shadowqr.datatypes import Heightfield
from conftest import box_mesh

PAYLOAD = "https://example.com/p/42"
MODULE = 1.5
S = 5


def _flat_field(total: int, module: float = MODULE, s: int = S, wall: float = 0.02,
                heights=None) -> Heightfield:
    """A Heightfield built directly on the plane h = 0 (or on ``heights(x, y)``)."""
    xs = sampling.sample_centres(total, module, s)
    vx = sampling.lattice_coordinates(total, module, s + 1, 0.5 * wall)
    f = heights or (lambda x, y: np.zeros(np.broadcast(x, y).shape))
    return Heightfield(module_size_mm=module, samples_per_module=s, total_modules=total,
                       sample_x_mm=xs, sample_y_mm=xs.copy(),
                       heights_mm=f(xs[None, :], xs[:, None]),
                       vertex_x_mm=vx, vertex_y_mm=vx.copy(),
                       vertex_heights_mm=f(vx[None, :], vx[:, None]),
                       wall_mm=wall, patch_faces=np.zeros(0, dtype=np.int64))


def _box(version: int):
    grid = qr.encode(PAYLOAD, version=version, ecc="M")
    mesh = box_mesh()
    total = grid.total_modules
    half = 0.5 * total * MODULE
    origin, face = orient.snap_to_surface(mesh, (0, 0, 10), MODULE)
    normal = orient.region_normal(mesh, origin, face, half)
    frame, _ = orient.make_frame(origin, normal, 90.0)
    patch = sampling.SurfacePatch(mesh, frame, half, face, margin_mm=0.1)
    field = sampling.sample(patch, total, MODULE, S)
    return grid, mesh, frame, patch, field


def _expand(modules, per_module):
    return np.repeat(np.repeat(modules, per_module, axis=0), per_module, axis=1)


def _ambient(shader, heights):
    return shader.tone_map(shader.illumination(heights, None), None)


@pytest.fixture(scope="module")
def box_v2():
    grid, mesh, frame, patch, field = _box(2)
    shader = shade.Shader(field.sample_spacing_mm, S)
    carving, info = baselines.pit(field, grid.padded_dark(), grid.padded_function(), shader)
    return grid, mesh, frame, patch, field, shader, carving, info


# -- engrave ------------------------------------------------------------------------------------


def test_engrave_depth_exact_on_flat_field():
    grid = qr.encode(PAYLOAD, version=2, ecc="M")
    dark = grid.padded_dark()
    field = _flat_field(grid.total_modules)
    carving = baselines.engrave(field, dark, 0.8)
    assert carving.sample_heights_mm.shape == field.heights_mm.shape
    assert carving.vertex_heights_mm.shape == field.vertex_heights_mm.shape
    assert np.array_equal(carving.sample_heights_mm, np.where(_expand(dark, S), -0.8, 0.0))
    assert np.array_equal(carving.vertex_heights_mm, np.where(_expand(dark, S + 1), -0.8, 0.0))
    # The quiet zone has no black module: untouched.
    q = grid.quiet_zone * S
    d = carving.displacement(field)
    assert np.all(d[:q] == 0) and np.all(d[-q:] == 0) and np.all(d[:, :q] == 0)
    assert np.all(d[:, -q:] == 0)


def test_engrave_follows_a_curved_surface():
    """Flat floor parallel to the original surface: carved = original - depth along N."""
    grid = qr.encode("42", version=1, ecc="M")
    dark = grid.padded_dark()
    field = _flat_field(grid.total_modules, heights=lambda x, y: -0.002 * (x * x + y * y))
    carving = baselines.engrave(field, dark, 0.35)
    assert np.allclose(carving.sample_heights_mm - field.heights_mm,
                       np.where(_expand(dark, S), -0.35, 0.0), atol=1e-12)
    assert np.allclose(carving.vertex_heights_mm - field.vertex_heights_mm,
                       np.where(_expand(dark, S + 1), -0.35, 0.0), atol=1e-12)


def test_engrave_on_box_builds_watertight():
    grid, mesh, frame, patch, field = _box(2)
    dark = grid.padded_dark()
    carving = baselines.engrave(field, dark, 1.0)
    assert np.allclose(carving.displacement(field), np.where(_expand(dark, S), -1.0, 0.0),
                       atol=1e-12)
    out = build.build(mesh, frame, field, carving.vertex_heights_mm, patch.boundary_loop())
    assert out.is_watertight and out.is_winding_consistent
    # Removed volume: the black area (minus the walls' slivers) times the depth.
    black_area = dark.sum() * MODULE ** 2
    assert mesh.volume - out.volume == pytest.approx(black_area * 1.0, rel=0.03)


def test_engrave_rejects_bad_input():
    field = _flat_field(25)
    with pytest.raises(ValueError):
        baselines.engrave(field, np.zeros((24, 24), dtype=bool), 1.0)
    for depth in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            baselines.engrave(field, np.zeros((25, 25), dtype=bool), depth)


# -- pit -------------------------------------------------------------------------------------------


def test_pit_info_and_shape(box_v2):
    grid, mesh, frame, patch, field, shader, carving, info = box_v2
    assert set(info) >= {"iterations", "unsatisfied_modules", "max_depth_mm"}
    assert isinstance(info["iterations"], int) and info["iterations"] > 0
    assert info["unsatisfied_modules"] == 0 == len(info["unsatisfied"])
    d = -carving.displacement(field)
    assert info["max_depth_mm"] == pytest.approx(d.max(), abs=1e-12)
    # Flat floors, one depth a module, on both lattices; white modules untouched.
    dark = grid.padded_dark()
    per_module = d[::S, ::S]
    assert np.allclose(d, _expand(per_module, S), atol=1e-12)
    assert np.allclose(field.vertex_heights_mm - carving.vertex_heights_mm,
                       _expand(per_module, S + 1), atol=1e-12)
    assert np.all(per_module[~dark] == 0)
    assert np.all(per_module[dark] > 0)


def test_pit_meets_margins_under_ambient_light(box_v2):
    grid, mesh, frame, patch, field, shader, carving, info = box_v2
    dark = grid.padded_dark()
    function = grid.padded_function()
    image = _ambient(shader, carving.sample_heights_mm)
    white = np.sort(image[_expand(~dark, S)])
    reference = white[-int(round(0.1 * white.size)):].mean()
    values = readability.module_values(image, S)
    margin = np.where(function, 0.2, 0.12)
    assert np.all(values[dark] <= reference - margin[dark])


def test_pit_depths_are_steps_and_function_deeper(box_v2):
    grid, mesh, frame, patch, field, shader, carving, info = box_v2
    dark = grid.padded_dark()
    function = grid.padded_function()
    depth = -carving.displacement(field)[::S, ::S]
    steps = depth / 0.05
    assert np.allclose(steps, np.round(steps), atol=1e-9)
    assert depth[dark & function].mean() >= depth[dark & ~function].mean()
    assert info["iterations"] == int(round(depth.max() / 0.05))


def test_pit_is_deterministic(box_v2):
    grid, mesh, frame, patch, field, shader, carving, info = box_v2
    again, info2 = baselines.pit(field, grid.padded_dark(), grid.padded_function(),
                                 shade.Shader(field.sample_spacing_mm, S))
    assert np.array_equal(again.sample_heights_mm, carving.sample_heights_mm)
    assert np.array_equal(again.vertex_heights_mm, carving.vertex_heights_mm)
    assert info2 == info


def test_pit_reports_capped_modules(box_v2):
    grid, mesh, frame, patch, field, shader, *_ = box_v2
    dark = grid.padded_dark()
    carving, info = baselines.pit(field, dark, grid.padded_function(), shader,
                                  max_depth_mm=0.32)
    depth = -carving.displacement(field)[::S, ::S]
    assert info["max_depth_mm"] == pytest.approx(0.3)
    assert info["iterations"] == 6
    assert info["unsatisfied_modules"] == len(info["unsatisfied"]) > 0
    for r, c in info["unsatisfied"]:
        assert dark[r, c] and depth[r, c] == pytest.approx(0.3)
    # Whatever is not reported meets its margin.
    image = _ambient(shader, carving.sample_heights_mm)
    white = np.sort(image[_expand(~dark, S)])
    reference = white[-int(round(0.1 * white.size)):].mean()
    values = readability.module_values(image, S)
    ok = values <= reference - np.where(grid.padded_function(), 0.2, 0.12)
    failing = {tuple(rc) for rc in info["unsatisfied"]}
    assert failing == {(int(r), int(c)) for r, c in zip(*np.nonzero(dark & ~ok))}


def test_pit_reads_under_ambient_light(box_v2):
    """The point of the self-shadow method: the code reads under ambient light alone.

    With the default margins (0.2 function, 0.12 data below the brightest whites) zxing-cpp
    reads the ambient image, but the global threshold of §5.1 (psi = midpoint of the 10 %
    lightest and darkest samples, pulled down by the deep finder pits) sits below the 0.88 of
    the shallow data pits, so the Reed-Solomon check of the binarised centres fails. A data
    margin of 0.2 passes every check.
    """
    grid, mesh, frame, patch, field, shader, carving, info = box_v2
    images = shader.images(field.heights_mm, carving.sample_heights_mm,
                           np.array([0.0, -np.cos(np.radians(12)), np.sin(np.radians(12))]))
    ambient = readability.readability(images.Qa, grid, S)
    assert ambient.decoded
    assert ambient.symbol_contrast > readability.MIN_SYMBOL_CONTRAST
    deeper, _ = baselines.pit(field, grid.padded_dark(), grid.padded_function(), shader,
                              data_margin=0.2)
    strict = readability.readability(_ambient(shader, deeper.sample_heights_mm), grid, S)
    assert readability.failure_reason(strict) is None
    assert strict.module_errors == 0


def test_pit_builds_watertight(box_v2):
    grid, mesh, frame, patch, field, shader, carving, info = box_v2
    out = build.build(mesh, frame, field, carving.vertex_heights_mm, patch.boundary_loop())
    assert out.is_watertight and out.is_winding_consistent


def test_pit_rejects_mismatched_shader_and_bad_step():
    field = _flat_field(25)
    dark = np.zeros((25, 25), dtype=bool)
    with pytest.raises(ValueError):
        baselines.pit(field, dark, dark, shade.Shader(0.1, S))
    with pytest.raises(ValueError):
        baselines.pit(field, dark, dark, shade.Shader(field.sample_spacing_mm, S), step_mm=0.0)


def test_pit_is_fast_enough_for_v4():
    import time
    grid, mesh, frame, patch, field = _box(4)
    shader = shade.Shader(field.sample_spacing_mm, S)
    t = time.perf_counter()
    _, info = baselines.pit(field, grid.padded_dark(), grid.padded_function(), shader)
    assert time.perf_counter() - t < 10.0
    assert info["unsatisfied_modules"] == 0
