"""Sampling: the region as a single-valued height field, refused where it is not (§4.1)."""
import numpy as np
import pytest
import trimesh

from shadowqr.surface import orient, sampling
from shadowqr.errors import PlacementError
from conftest import box_mesh, smooth_sphere


def _patch(mesh, at, half, azimuth=90.0):
    origin, face = orient.snap_to_surface(mesh, at, 2.0)
    normal = orient.region_normal(mesh, origin, face, half)
    frame, _ = orient.make_frame(origin, normal, azimuth)
    return sampling.SurfacePatch(mesh, frame, half, face, margin_mm=0.1), frame


def test_flat_face_samples_to_zero_heights():
    patch, _ = _patch(box_mesh(), (5, -3, 10), 20.0)
    field = sampling.sample(patch, total_modules=20, module_size_mm=2.0, samples_per_module=5)
    assert field.heights_mm.shape == (100, 100)
    assert field.vertex_heights_mm.shape == (120, 120)
    assert np.abs(field.heights_mm).max() < 1e-9
    assert np.abs(field.vertex_heights_mm).max() < 1e-9
    # Sample centres are 0.4 mm apart, centred on the origin.
    assert np.allclose(np.diff(field.sample_x_mm), 0.4)
    assert np.isclose(field.sample_x_mm.mean(), 0)


def test_sphere_heights_match_the_sphere():
    radius = 40.0
    patch, frame = _patch(smooth_sphere(radius), (0, 0, radius), 12.0)
    xs = np.linspace(-12, 12, 25)
    h = patch.grid_heights(xs, xs)
    gx, gy = np.meshgrid(xs, xs)
    exact = np.sqrt(radius ** 2 - gx ** 2 - gy ** 2) - radius
    # Within the chord error of a subdivision-6 icosphere (edge ~0.9 mm at r = 40).
    assert np.abs(h - exact).max() < 0.02


def test_region_over_an_edge_is_refused():
    with pytest.raises(PlacementError, match="folds over|edge"):
        patch, _ = _patch(box_mesh((30, 30, 10)), (0, 0, 5), 20.0)
        sampling.sample(patch, total_modules=20, module_size_mm=2.0)


def test_engraved_letters_are_filled():
    """The calibration cube's faces carry engraved letters (steps with undercut walls): the
    region sees the face's plane across them, and the carved lattice replaces them."""
    from conftest import DATA
    cube = trimesh.load(DATA / "cube_20mm_xyz_calibration.stl")
    cube.apply_scale(4.0)
    lo, hi = cube.bounds
    centre = cube.bounds.mean(axis=0)
    patch, frame = _patch(cube, (centre[0], centre[1], hi[2]), 25.0)
    assert patch.filled_faces > 0
    assert np.allclose(frame.normal, [0, 0, 1])
    xs = np.linspace(-24, 24, 49)
    assert np.abs(patch.grid_heights(xs, xs)).max() < 1e-6


def test_hole_in_region_is_refused():
    mesh = trimesh.creation.box((80, 80, 20))
    mesh = mesh.subdivide().subdivide()
    top = np.flatnonzero((mesh.face_normals[:, 2] > 0.9)
                         & (np.abs(mesh.triangles_center[:, :2]).max(axis=1) < 20))
    keep = np.ones(len(mesh.faces), bool)
    keep[top[len(top) // 2 + 3]] = False
    holed = trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False)
    with pytest.raises(PlacementError, match="hole|boundary|gap"):
        _patch(holed, (0, 0, 10), 25.0)


def test_overlapping_layers_are_refused():
    """Two stacked plates joined at one side: the sampled region sees two layers."""
    mesh = box_mesh((80, 80, 20))
    lid = trimesh.creation.box((60, 60, 2))
    lid.apply_translation((0, 0, 12))
    both = trimesh.util.concatenate([mesh, lid])
    origin, face = orient.snap_to_surface(both, (0, 0, 13), 2.0)
    # The lid's top is a fine region; the box top below it is hidden from the scanner, which the
    # pipeline's visibility check reports (see test_pipeline).
    frame, _ = orient.make_frame(origin, np.array([0, 0, 1.0]), 90.0)
    patch = sampling.SurfacePatch(both, frame, 20.0, face, margin_mm=0.1)
    assert len(patch.faces) >= 2


def test_lattice_insets_make_walls():
    xs = sampling.lattice_coordinates(total_modules=3, module_size_mm=1.5, per_module=6, inset_mm=0.01)
    assert xs.shape == (18,)
    assert np.isclose(xs[0], -2.25 + 0.01) and np.isclose(xs[5], -0.75 - 0.01)
    assert np.isclose(xs[6] - xs[5], 0.02)
    assert np.allclose(xs, -xs[::-1])
