"""Mesh build: the region's triangles replaced by the carved lattice, stitched watertight.

The lattice's narrow strips between modules are the module walls; the thin annulus between the
lattice's border and the replaced faces' boundary loop is ear-clipped in the frame plane with
every vertex of both rings kept (no T-junction). Faces outside the region are untouched, so the
output is watertight whenever the input is.
"""
from __future__ import annotations

import mapbox_earcut
import numpy as np
import trimesh

from ..errors import ShadowQRError
from ..datatypes import Frame, Heightfield

#: Outer-loop vertices within this doubled triangle area (times the seam's squared extent) of
#: the line through their neighbours are collinear for the ear clipper: far above its rounding
#: (1e-16), far below any real corner.
SLIVER_CROSS = 1e-10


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
    scale = float(np.ptp(points, axis=0).max()) ** 2
    # A coarse mesh's loop has long (nearly) collinear runs (rims, meridians seen edge-on):
    # ear clipping cuts zero-area ears there, so those vertices are put back as fans instead.
    corners = _loop_corners(points[:n_outer], SLIVER_CROSS * scale)
    kept = np.concatenate([corners, np.arange(n_outer, len(points))])
    ends = np.array([len(corners), len(kept)], dtype=np.uint32)
    tri = np.asarray(mapbox_earcut.triangulate_float64(points[kept], ends), dtype=np.int64)
    tri = kept[tri.reshape(-1, 3)]
    if len(tri) == 0:
        raise ShadowQRError("could not triangulate the seam around the code (ear clipping "
                            "returned nothing); please report this mesh")
    cross = _orient(points, tri)
    if np.any(np.abs(cross) <= 1e-14 * scale):
        raise ShadowQRError("the seam around the code has a degenerate triangle; please report "
                            "this mesh")
    # Ear clipping emits every triangle in its polygon's traversal order, so one turn for all
    # keeps neighbours consistent; a per-triangle turn by its own sign would not where a fan
    # below folds over a loop that doubles back on itself.
    if cross.sum() < 0:
        tri = tri[:, [0, 2, 1]]
    rings = [np.arange(n_outer), np.arange(n_outer, len(points))]
    tri = _restore_dropped(tri, rings, points)
    # Ear clipping and the fans above leave long slivers that cut under a curved surface;
    # Lawson flips turn them into the constrained Delaunay triangulation: short edges between
    # neighbouring ring and loop vertices, so the seam hugs the original surface.
    tri = _delaunay_flips(points, tri)
    # Face +N: clockwise in the (x, y) frame plane (y runs down).
    return ids[tri[:, [0, 2, 1]]]


def _loop_corners(xy: np.ndarray, tolerance: float) -> np.ndarray:
    """Indices (ascending) of the closed polygon ``xy``'s vertices that are kept as corners:
    a vertex whose doubled triangle area with the last kept corner and its next vertex is at
    most ``tolerance`` lies on that line (or repeats a point) and is left out."""
    k = len(xy)
    if k <= 3:
        return np.arange(k)
    prev, nxt = np.roll(xy, 1, axis=0), np.roll(xy, -1, axis=0)
    turn = np.abs((xy[:, 0] - prev[:, 0]) * (nxt[:, 1] - prev[:, 1])
                  - (xy[:, 1] - prev[:, 1]) * (nxt[:, 0] - prev[:, 0]))
    start = int(np.argmax(turn))            # the sharpest corner is surely kept
    kept = [start]
    for step in range(1, k):
        i, j = (start + step) % k, (start + step + 1) % k
        a, p, b = xy[kept[-1]], xy[i], xy[j]
        area = (p[0] - a[0]) * (b[1] - a[1]) - (p[1] - a[1]) * (b[0] - a[0])
        if abs(area) > tolerance:
            kept.append(i)
    if len(kept) < 3:
        return np.arange(k)
    return np.sort(np.asarray(kept, dtype=np.int64))


def _orient(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    a, b, c = points[tri[:, 0]], points[tri[:, 1]], points[tri[:, 2]]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])


def _delaunay_flips(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Lawson's edge flips on counter-clockwise triangles until every interior edge is locally
    Delaunay; boundary edges (both rings) are never flipped, so the result is the constrained
    Delaunay triangulation of the annulus."""
    p = points.tolist()

    def orient(a, b, c):
        return (p[b][0] - p[a][0]) * (p[c][1] - p[a][1]) - (p[b][1] - p[a][1]) * (p[c][0] - p[a][0])

    def in_circle(a, b, c, d):
        ax, ay = p[a][0] - p[d][0], p[a][1] - p[d][1]
        bx, by = p[b][0] - p[d][0], p[b][1] - p[d][1]
        cx, cy = p[c][0] - p[d][0], p[c][1] - p[d][1]
        det = ((ax * ax + ay * ay) * (bx * cy - cx * by) - (bx * bx + by * by) * (ax * cy - cx * ay)
               + (cx * cx + cy * cy) * (ax * by - bx * ay))
        size = ax * ax + ay * ay + bx * bx + by * by + cx * cx + cy * cy
        return det > 1e-12 * size * size

    triangles = [list(map(int, t)) for t in tri]
    owners: dict[tuple[int, int], list[int]] = {}
    for index, (a, b, c) in enumerate(triangles):
        for e in ((a, b), (b, c), (c, a)):
            owners.setdefault((min(e), max(e)), []).append(index)
    stack = [e for e, o in owners.items() if len(o) == 2]
    budget = 50 * len(triangles) + 1000
    while stack and budget > 0:
        budget -= 1
        e = stack.pop()
        owner = owners.get(e)
        if owner is None or len(owner) != 2:
            continue
        t1, t2 = owner
        a, b = e
        tri1, tri2 = triangles[t1], triangles[t2]
        # Rotate t1 to (a, b, c) and t2 to (b, a, d), both counter-clockwise.
        while not (tri1[0] == a and tri1[1] == b):
            if tri1[0] == b and tri1[1] == a:
                a, b = b, a
                continue
            tri1 = tri1[1:] + tri1[:1]
        c = tri1[2]
        d = [v for v in tri2 if v not in (a, b)][0]
        if not in_circle(a, b, c, d):
            continue
        if orient(c, a, d) <= 0 or orient(d, b, c) <= 0:
            continue
        for (x, y), t in (((a, b), t1), ((b, c), t1), ((c, a), t1),
                          ((a, d), t2), ((d, b), t2)):
            owners[(min(x, y), max(x, y))].remove(t)
        del owners[(min(a, b), max(a, b))]
        triangles[t1] = [c, a, d]
        triangles[t2] = [d, b, c]
        for (x, y), t in (((c, a), t1), ((a, d), t1), ((d, c), t1),
                          ((d, b), t2), ((b, c), t2), ((c, d), t2)):
            key = (min(x, y), max(x, y))
            lst = owners.setdefault(key, [])
            if t not in lst:
                lst.append(t)
        for x, y in ((a, d), (d, b), (b, c), (c, a)):
            key = (min(x, y), max(x, y))
            if len(owners.get(key, ())) == 2:
                stack.append(key)
    return np.asarray(triangles, dtype=np.int64)


def _runs_along(t: tuple, a: int, b: int) -> bool:
    """Whether triangle ``t`` traverses its edge from ``a`` to ``b`` (not from ``b`` to ``a``)."""
    return any(t[i] == a and t[(i + 1) % 3] == b for i in range(3))


def _fan(chain: list[int], c: int, forward: bool) -> list[tuple[int, int, int]]:
    """Triangles from ``c`` over the path ``chain``, wound as a triangle traversing the path's
    ends ``forward`` (first to last) or backward: the winding comes from the neighbours, not
    from each triangle's own sign, which a path doubling back on itself would turn over."""
    pairs = zip(chain[:-1], chain[1:])
    return [(p, q, c) if forward else (p, c, q) for p, q in pairs]


def _restore_dropped(tri: np.ndarray, rings: list[np.ndarray], points: np.ndarray) -> np.ndarray:
    """Put back ring vertices that ear clipping dropped as collinear.

    A dropped run of vertices lies on the edge between the kept ring neighbours ``a`` and ``b``;
    that edge belongs to exactly one triangle ``(a, b, c)``, which is replaced by the fan from
    ``c`` through the dropped vertices, wound as that triangle is.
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
            new = _fan([int(a)] + dropped + [int(b)], c, _runs_along(t, int(a), int(b)))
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
