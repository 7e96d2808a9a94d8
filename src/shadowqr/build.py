"""Mesh build: the region's triangles replaced by the carved lattice, stitched watertight.

The lattice (``Heightfield.vertex_*``) is triangulated as a grid whose narrow strips between
modules form the near-vertical module walls. Between the lattice's square border and the outer
boundary loop of the replaced faces lies a thin annulus on the uncarved surface (inside the
quiet zone's margin); it is triangulated by ear clipping in the frame plane, with every vertex
of both rings kept so no T-junction appears. Vertices of the input outside the replaced faces
keep their positions and the faces around them are untouched, so the output is watertight
whenever the input is.
"""
from __future__ import annotations

import mapbox_earcut
import numpy as np
import trimesh

from .errors import ShadowQRError
from .types import Frame, Heightfield


def lattice_faces(rows: int, cols: int) -> np.ndarray:
    """(2 (rows-1) (cols-1), 3) int64 triangles of a row-major vertex grid, facing +N.

    With ``u x v = -N`` a triangle (p00, p10, p01) of grid points faces +N.
    """
    idx = np.arange(rows * cols, dtype=np.int64).reshape(rows, cols)
    p00 = idx[:-1, :-1].ravel()
    p01 = idx[:-1, 1:].ravel()
    p10 = idx[1:, :-1].ravel()
    p11 = idx[1:, 1:].ravel()
    return np.concatenate([np.stack([p00, p10, p01], 1), np.stack([p01, p10, p11], 1)])


def border_ring(rows: int, cols: int) -> np.ndarray:
    """Indices of a row-major grid's border, once around."""
    idx = np.arange(rows * cols, dtype=np.int64).reshape(rows, cols)
    return np.concatenate([idx[0, :-1], idx[:-1, -1], idx[-1, :0:-1], idx[:0:-1, 0]])


def build(mesh: trimesh.Trimesh, frame: Frame, field: Heightfield, vertex_heights_mm: np.ndarray,
          boundary_loop: np.ndarray) -> trimesh.Trimesh:
    """The carved mesh.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The input (scaled) mesh.
    frame : Frame
    field : Heightfield
        Its ``patch_faces`` are removed.
    vertex_heights_mm : (Hv, Wv) float64
        Carved heights on the lattice.
    boundary_loop : (k,) int64
        Outer boundary loop of the removed faces (``SurfacePatch.boundary_loop``).
    """
    rows, cols = vertex_heights_mm.shape
    gx, gy = np.meshgrid(field.vertex_x_mm, field.vertex_y_mm)
    lattice_xyh = np.stack([gx.ravel(), gy.ravel(), vertex_heights_mm.ravel()], axis=1)
    lattice_vertices = frame.to_mesh(lattice_xyh)
    n_input = len(mesh.vertices)
    faces_lattice = lattice_faces(rows, cols) + n_input
    ring = border_ring(rows, cols) + n_input
    gap = _annulus(frame.to_frame(mesh.vertices[boundary_loop])[:, :2], lattice_xyh[ring - n_input, :2],
                   np.asarray(boundary_loop, dtype=np.int64), ring)
    keep = np.ones(len(mesh.faces), dtype=bool)
    keep[field.patch_faces] = False
    vertices = np.vstack([np.asarray(mesh.vertices, dtype=np.float64), lattice_vertices])
    faces = np.vstack([np.asarray(mesh.faces, dtype=np.int64)[keep], faces_lattice, gap])
    # Drop the vertices only the removed faces used; the rest keep their order and position.
    used = np.zeros(len(vertices), dtype=bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    out = trimesh.Trimesh(vertices=vertices[used], faces=remap[faces], process=False,
                          validate=False)
    return out


def _annulus(outer_xy: np.ndarray, inner_xy: np.ndarray, outer_ids: np.ndarray,
             inner_ids: np.ndarray) -> np.ndarray:
    """Triangles (k, 3) of mesh vertex ids filling the region between two rings, facing +N."""
    points = np.vstack([outer_xy, inner_xy]).astype(np.float64)
    ids = np.concatenate([outer_ids, inner_ids])
    n_outer = len(outer_xy)
    ends = np.array([n_outer, len(points)], dtype=np.uint32)
    tri = np.asarray(mapbox_earcut.triangulate_float64(points, ends), dtype=np.int64).reshape(-1, 3)
    if len(tri) == 0:
        raise ShadowQRError("could not triangulate the seam around the code (ear clipping "
                            "returned nothing); please report this mesh")
    rings = [np.arange(n_outer), np.arange(n_outer, len(points))]
    tri = _restore_dropped(tri, rings, points)
    # Orient every triangle to face +N: clockwise in the (x, y) frame plane (y runs down).
    a, b, c = points[tri[:, 0]], points[tri[:, 1]], points[tri[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    scale = float(np.ptp(points, axis=0).max()) ** 2
    if np.any(np.abs(cross) <= 1e-14 * scale):
        raise ShadowQRError("the seam around the code has a degenerate triangle; please report "
                            "this mesh")
    flip = cross > 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    return ids[tri]


def _restore_dropped(tri: np.ndarray, rings: list[np.ndarray], points: np.ndarray) -> np.ndarray:
    """Put back ring vertices that ear clipping dropped as collinear.

    A dropped run of vertices lies on the edge between the kept ring neighbours ``a`` and ``b``;
    that edge belongs to exactly one triangle ``(a, b, c)``, which is replaced by the fan from
    ``c`` through the dropped vertices.
    """
    triangles = [tuple(int(i) for i in t) for t in tri]
    edge_owner: dict[tuple[int, int], int] = {}
    for index, t in enumerate(triangles):
        for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            edge_owner[(min(e), max(e))] = index
    used = np.zeros(len(points), dtype=bool)
    used[tri.ravel()] = True
    for ring in rings:
        kept = [i for i in ring if used[i]]
        if len(kept) == len(ring):
            continue
        if len(kept) < 2:
            raise ShadowQRError("the seam around the code collapsed; please report this mesh")
        position = {int(v): p for p, v in enumerate(ring)}
        for a, b in zip(kept, kept[1:] + kept[:1]):
            pa, pb = position[int(a)], position[int(b)]
            gap = (pb - pa) % len(ring)
            if gap <= 1:
                continue
            dropped = [int(ring[(pa + s) % len(ring)]) for s in range(1, gap)]
            key = (min(a, b), max(a, b))
            if key not in edge_owner:
                raise ShadowQRError("the seam around the code lost an edge; please report this "
                                    "mesh")
            owner = edge_owner.pop(key)
            t = triangles[owner]
            c = [v for v in t if v not in (a, b)][0]
            chain = [int(a)] + dropped + [int(b)]
            new = [(chain[i], chain[i + 1], c) for i in range(len(chain) - 1)]
            triangles[owner] = new[0]
            for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
                edge_owner.pop((min(e), max(e)), None)
            for j, n_t in enumerate(new):
                index = owner if j == 0 else len(triangles)
                if j > 0:
                    triangles.append(n_t)
                for e in ((n_t[0], n_t[1]), (n_t[1], n_t[2]), (n_t[2], n_t[0])):
                    edge_owner[(min(e), max(e))] = index
    return np.asarray(triangles, dtype=np.int64)
