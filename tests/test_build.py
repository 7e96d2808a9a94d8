"""Mesh build: carved lattice stitched watertight into the untouched rest of the mesh."""
import numpy as np
import pytest

from shadowqr.carving import build, carve
from shadowqr.surface import orient, sampling
from shadowqr.code import qr
from shadowqr.datatypes import CarvePlan
from conftest import box_mesh, smooth_sphere


def _carved(mesh, at, version=2, module=1.5, elevation=12.0, azimuth=90.0):
    grid = qr.encode("https://example.com/p/42", version=version, ecc="M")
    total = grid.total_modules
    half = 0.5 * total * module
    origin, face = orient.snap_to_surface(mesh, at, module)
    normal = orient.region_normal(mesh, origin, face, half)
    frame, axis = orient.make_frame(origin, normal, azimuth)
    patch = sampling.SurfacePatch(mesh, frame, half, face, margin_mm=0.1)
    field = sampling.sample(patch, total, module, 5)
    plan = CarvePlan(dark=grid.padded_dark(), rates=np.zeros((total, total)), light_axis=axis,
                     shadow_margin_mm=0.01)
    carving = carve.carve(field, patch, plan, np.tan(np.radians(elevation)))
    out = build.build(mesh, frame, field, carving.vertex_heights_mm, patch.boundary_loop())
    return out, frame, field, patch, carving, grid


@pytest.fixture(scope="module")
def box_result():
    mesh = box_mesh()
    return (mesh,) + _carved(mesh, (0, 0, 10))


def test_watertight_and_clean(box_result):
    mesh, out, *_ = box_result
    assert out.is_watertight
    assert out.is_winding_consistent
    assert out.is_volume
    assert np.all(out.area_faces > 0)
    assert len(np.unique(np.sort(out.faces, axis=1), axis=0)) == len(out.faces)
    # Same Euler characteristic (genus) as the input.
    assert out.euler_number == mesh.euler_number


def test_vertices_outside_region_unchanged(box_result):
    mesh, out, frame, field, patch, *_ = box_result
    interior = np.setdiff1d(np.unique(mesh.faces[patch.faces]), patch.boundary_loop())
    kept = np.setdiff1d(np.arange(len(mesh.vertices)), interior)
    # Every kept input vertex appears in the output with exactly the same coordinates.
    out_rows = {tuple(v) for v in np.asarray(out.vertices)}
    assert all(tuple(v) in out_rows for v in np.asarray(mesh.vertices)[kept])
    # Faces away from the region are the input's faces, untouched.
    away = np.setdiff1d(np.arange(len(mesh.faces)), patch.faces)
    out_faces = {tuple(sorted(map(tuple, out.vertices[f]))) for f in out.faces}
    assert all(tuple(sorted(map(tuple, mesh.vertices[f]))) in out_faces for f in mesh.faces[away])


def test_volume_change_equals_carved_volume(box_result):
    mesh, out, frame, field, patch, carving, grid = box_result
    # Integrate the lattice displacement with the trapezoid rule of the actual triangulation:
    # the box top is flat, so the removed volume is exactly the integral of the depth.
    d = carving.vertex_heights_mm - field.vertex_heights_mm
    xs, ys = field.vertex_x_mm, field.vertex_y_mm
    # Each triangle of a grid cell contributes area/3 * sum of its corner displacements.
    dx = np.diff(xs)[None, :]
    dy = np.diff(ys)[:, None]
    cell = dx * dy
    tri1 = d[:-1, :-1] + d[1:, :-1] + d[:-1, 1:]
    tri2 = d[:-1, 1:] + d[1:, :-1] + d[1:, 1:]
    expected = float((cell / 2 / 3 * (tri1 + tri2)).sum())
    assert np.isclose(out.volume - mesh.volume, expected, rtol=1e-9, atol=1e-6)
    assert expected < 0


def test_mesh_heights_match_carving(box_result):
    """Ray-cast the built mesh along -N at the sample centres: the surface is where the
    carving says (on a flat face the lattice interpolation is exact)."""
    mesh, out, frame, field, patch, carving, grid = box_result
    gx, gy = np.meshgrid(field.sample_x_mm, field.sample_y_mm)
    top = frame.to_mesh(np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 5.0)], 1))
    hits, index_ray, _ = out.ray.intersects_location(top, np.repeat(-frame.normal[None], len(top), 0),
                                                     multiple_hits=False)
    h = np.full(len(top), np.nan)
    h[index_ray] = frame.to_frame(hits)[:, 2]
    assert np.abs(h - carving.sample_heights_mm.ravel()).max() < 1e-6


def test_black_modules_are_in_shadow_by_construction(box_result):
    """Every black sample is at least distance * tan(theta) + delta below its occluding edge."""
    mesh, out, frame, field, patch, carving, grid = box_result
    tan_e = np.tan(np.radians(12.0))
    dark = grid.padded_dark()
    d = carving.displacement(field)
    s = 5
    m = 1.5
    n = grid.total_modules
    for c in range(n):
        for r in range(1, n):
            if dark[r, c] and not dark[r - 1, c]:
                end = r
                while end + 1 < n and dark[end + 1, c]:
                    end += 1
                rows = slice(r * s, (end + 1) * s)
                y = field.sample_y_mm[rows]
                y_edge = r * m - 0.5 * n * m
                need = (y - y_edge) * tan_e + 0.01
                assert np.allclose(-d[rows, c * s:(c + 1) * s], need[:, None], atol=1e-9)
    assert np.all(d[~np.repeat(np.repeat(dark, s, 0), s, 1)] == 0)


def test_sphere_build_watertight():
    mesh = smooth_sphere()
    out, *_ = _carved(mesh, (0, 0, 40), module=1.0, elevation=30.0)
    assert out.is_watertight and out.is_winding_consistent
    assert np.all(out.area_faces > 0)


def test_large_faces_are_stitched():
    """A box whose top is two triangles: the seam must keep every collinear lattice vertex."""
    mesh = box_mesh((70, 70, 10))
    out, *_ = _carved(mesh, (0, 0, 5))
    assert len(mesh.faces) == 12
    assert out.is_watertight and out.is_winding_consistent


def test_seam_hugs_a_curved_surface():
    """Outside the carved symbol (quiet zone, seam, untouched rest) the output stays on the
    sphere to within the input's chord error: no slivers cutting under the surface."""
    radius = 40.0
    mesh = smooth_sphere(radius)
    out, frame, field, patch, carving, grid = _carved(mesh, (0, 0, radius), module=1.0,
                                                        elevation=30.0)
    local = frame.to_frame(out.triangles_center)
    symbol_half = 0.5 * grid.size * 1.0
    outside = np.maximum(np.abs(local[:, 0]), np.abs(local[:, 1])) > symbol_half + 0.01
    deviation = np.abs(np.linalg.norm(out.triangles_center[outside], axis=1) - radius)
    assert deviation.max() < 0.05
    normals_radial = out.triangles_center[outside] / np.linalg.norm(
        out.triangles_center[outside], axis=1)[:, None]
    assert np.min(np.sum(out.face_normals[outside] * normals_radial, axis=1)) > np.cos(np.radians(10))
