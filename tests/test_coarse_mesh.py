"""Coarse meshes: large input triangles around the code stitch watertight, consistently wound
and manifold (issue 25, part 7: a low-poly solid vase failed its validity check).

The vase is generated here: a surface of revolution of 32 meridians and 32 rings whose caps
are zig-zag strips across the rim polygon, as CAD exporters triangulate them (2,044 faces, no
vertex inside a cap), 67 mm wide and 120 mm tall. A code on a cap reaches over the rim onto
the steep side, whose meridians seen along the normal are long collinear runs of loop vertices.
"""
import numpy as np
import pytest
import trimesh

from shadowqr.carving import build, printability

TEXT = "https://example.com/p/42"


def strip_cap(n: int) -> np.ndarray:
    """Triangles (n - 2, 3) over the convex polygon 0..n-1 (counter-clockwise), zig-zagging
    between its two sides from vertex 0: every one spans the polygon."""
    order, lo, hi = [0], 1, n - 1
    while lo <= hi:
        order.append(lo)
        lo += 1
        if lo <= hi:
            order.append(hi)
            hi -= 1
    tri = np.array([order[i:i + 3] for i in range(n - 2)], dtype=np.int64)
    # Zig-zag alternates the traversal; wind every triangle counter-clockwise like the polygon.
    angle = 2.0 * np.pi * tri / n
    a, b, c = (np.stack([np.cos(angle[:, k]), np.sin(angle[:, k])], 1) for k in range(3))
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    tri[cross < 0] = tri[cross < 0][:, [0, 2, 1]]
    return tri


def coarse_vase(segments: int = 32, rings: int = 32, height: float = 120.0) -> trimesh.Trimesh:
    """A closed low-poly vase, axis +z, base on z = 0: radius 32 mm at the base, a belly, a
    24 mm mouth."""
    t = np.linspace(0.0, 1.0, rings)
    radius = 32.0 + 2.5 * np.sin(np.pi * t) - 8.0 * t ** 2
    theta = 2.0 * np.pi * np.arange(segments) / segments
    vertices = np.stack([np.outer(radius, np.cos(theta)), np.outer(radius, np.sin(theta)),
                         np.repeat(height * t[:, None], segments, axis=1)], -1).reshape(-1, 3)
    j = np.arange(segments)
    jn = (j + 1) % segments
    faces = []
    for i in range(rings - 1):
        lo, up = i * segments, (i + 1) * segments
        faces += [np.stack([lo + j, lo + jn, up + jn], 1), np.stack([lo + j, up + jn, up + j], 1)]
    cap = strip_cap(segments)
    faces += [cap[:, [0, 2, 1]], (rings - 1) * segments + cap]
    return trimesh.Trimesh(vertices, np.concatenate(faces), process=False)


@pytest.fixture(scope="module")
def vase():
    mesh = coarse_vase()
    assert len(mesh.faces) == 2044
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    return mesh


def _is_clean_solid(mesh: trimesh.Trimesh) -> bool:
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    return bool(mesh.is_watertight and mesh.is_winding_consistent
                and printability.manifold_status(vertices, faces) == "NoError")


def _directed_edges_once(tri: np.ndarray) -> bool:
    edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    return len(np.unique(edges, axis=0)) == len(edges)


def test_seam_over_a_loop_doubling_back_is_consistently_wound():
    """A border face seen edge-on makes the loop run out and back along one line (0 -> 10 ->
    2 -> 4 along y = 10): the seam must still be one consistently wound annulus."""
    outer = np.array([[0, 0], [10, 0], [10, 10], [6, 10], [2, 10], [4, 10], [0, 10]], float)
    inner = np.array([[3, 3], [7, 3], [7, 7], [3, 7]], float)
    tri = build._annulus(outer, inner, np.arange(7), np.arange(7, 11))
    assert _directed_edges_once(tri)
    # Each loop edge once, against the loop's direction (the kept faces run along it).
    edges = {tuple(e) for t in tri for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))}
    loop = np.arange(7)
    assert all((int(b), int(a)) in edges for a, b in zip(loop, np.roll(loop, -1)))


def test_seam_over_nearly_collinear_loop_vertices():
    """Loop vertices a hair off one line (a rim seen edge-on) are no ear for the clipper."""
    x = np.linspace(0.0, 10.0, 9)
    top = np.stack([x[::-1], 10.0 + 1e-13 * np.sin(7.0 * x)], 1)
    outer = np.vstack([[[0.0, 0.0], [10.0, 0.0]], top])
    inner = np.array([[3, 3], [7, 3], [7, 7], [3, 7]], float)
    n = len(outer)
    tri = build._annulus(outer, inner, np.arange(n), np.arange(n, n + 4))
    assert _directed_edges_once(tri)
    assert len(tri) == n + 4                      # an annulus: one triangle per ring vertex


def _carved_region(mesh, at, azimuth, module=1.2, elevation=20.0):
    """The carved mesh of a version-2 code at ``at`` (the builder alone, as embed calls it)."""
    from shadowqr.carving import carve
    from shadowqr.code import qr
    from shadowqr.datatypes import CarvePlan
    from shadowqr.surface import orient, sampling

    grid = qr.encode(TEXT, version=2, ecc="M")
    total, half, margin = grid.total_modules, 0.5 * grid.total_modules * module, 0.06
    origin, face = orient.snap_to_surface(mesh, at, module)
    normal = orient.region_normal(mesh, origin, face, half)
    frame, axis = orient.make_frame(origin, normal, azimuth)
    patch = sampling.SurfacePatch(mesh, frame, half, face, margin_mm=margin)
    field = sampling.sample(patch, total, module, 5)
    plan = CarvePlan(dark=grid.padded_dark(), rates=np.zeros((total, total)), light_axis=axis,
                     shadow_margin_mm=0.01)
    carving = carve.carve(field, patch, plan, np.tan(np.radians(elevation)))
    return build.build(mesh, frame, field, carving.vertex_heights_mm, patch.boundary_loop())


@pytest.mark.parametrize("at,azimuth", [((0.0, 0.0, 120.0), 17.0), ((0.0, 0.0, 120.0), 90.0),
                                        ((-6.0, 2.0, 0.0), 17.0), ((3.0, -2.0, 0.0), 90.0)],
                         ids=["mouth-17", "mouth-90", "base-off-centre-17", "base-90"])
def test_seam_on_a_cap_reaching_over_the_rim(vase, at, azimuth):
    """The region's corners reach over the rim onto the steep side (meridians seen edge-on)."""
    out = _carved_region(vase, at, azimuth)
    assert _is_clean_solid(out)
    assert printability.check_mesh(out, input_watertight=True)["ok"]


@pytest.mark.slow
def test_code_on_the_base_of_a_coarse_vase_decodes(vase):
    from shadowqr import pipeline

    result = pipeline.embed(vase, TEXT, (-6.0, 2.0, 0.0), module_size_mm=1.2,
                            light_azimuth_deg=17.0, rotate_deg=0)
    assert _is_clean_solid(result.mesh)
    assert result.report["metrics"]["decoded"]


@pytest.mark.slow
@pytest.mark.parametrize("angle,z", [(0.0, 60.0), (130.0, 40.0), (250.0, 80.0)])
def test_code_on_the_side_of_a_coarse_vase(vase, angle, z):
    from shadowqr import pipeline

    direction = np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle)), 0.0])
    hits, _, _ = vase.ray.intersects_location([[0.0, 0.0, z]], [direction])
    at = hits[np.argmax(hits @ direction)]
    result = pipeline.embed(vase, TEXT, at, module_size_mm=1.2, light_azimuth_deg=90.0,
                            rotate_deg=0)
    assert _is_clean_solid(result.mesh)
    assert result.report["metrics"]["decoded"]
