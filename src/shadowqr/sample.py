"""Sampling (paper §4.1): the region as a single-valued height field along N.

``SurfacePatch`` selects the input faces under the region (code + quiet zone), proves that they
form a hole-free, fold-free height field over it, and answers height queries at any in-plane
point by exact barycentric interpolation on those faces. ``sample`` builds the two lattices of
``Heightfield`` from it.
"""
from __future__ import annotations

import numpy as np
import trimesh

from .errors import PlacementError
from .place import connected_faces
from .types import Frame, Heightfield

#: A face counts as facing the scanner when its normal is within this angle of N.
MAX_FACE_TILT_DEG = 87.0


class SurfacePatch:
    """The faces of ``mesh`` under the square ``|x|, |y| <= half_size_mm`` of ``frame``.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    frame : Frame
    half_size_mm : float
        Half the side of the region (code + quiet zone).
    seed_face : int
        A face at the region's centre; the patch is the connected set of faces around it.
    margin_mm : float
        The patch covers the square grown by this much, so its boundary stays clear of the
        region's edge.

    Raises
    ------
    PlacementError
        The region folds over, has a hole, runs over the mesh boundary, or is hidden from the
        scanner by another part of the model.
    """

    def __init__(self, mesh: trimesh.Trimesh, frame: Frame, half_size_mm: float, seed_face: int,
                 margin_mm: float):
        self.mesh = mesh
        self.frame = frame
        self.half_size_mm = float(half_size_mm)
        reach = self.half_size_mm + float(margin_mm)
        self.reach_mm = reach
        local = frame.to_frame(mesh.vertices)
        tri = local[mesh.faces]                                   # (F, 3, 3) frame coordinates
        hits = _triangles_meet_square(tri[:, :, :2], reach)
        faces = connected_faces(mesh, hits, seed_face)
        self.faces = faces
        self.local_vertices = local
        self._triangles = tri[faces]
        self._validate()

    # -- validation -------------------------------------------------------------------------

    def _validate(self) -> None:
        mesh, faces = self.mesh, self.faces
        cos_limit = np.cos(np.radians(MAX_FACE_TILT_DEG))
        facing = mesh.face_normals[faces] @ self.frame.normal
        if np.any(facing < cos_limit):
            worst = faces[np.argmin(facing)]
            where = _fmt(mesh.triangles_center[worst])
            raise PlacementError(
                f"the region folds over or runs over an edge of the model near {where} (a surface "
                "there faces away from the scanner); choose a flatter spot or a smaller code "
                "(smaller --module-size or --version)")
        # Every edge of the patch must be shared by two faces of the mesh: an edge used once is
        # the mesh's own boundary (a hole or an open rim) inside the region.
        edges = mesh.edges_sorted.reshape(-1, 3, 2)[faces].reshape(-1, 2)
        all_edges = mesh.edges_sorted
        unique_all, counts_all = np.unique(all_edges, axis=0, return_counts=True)
        boundary_all = unique_all[counts_all == 1]
        if len(boundary_all):
            inside = _rows_in(edges, boundary_all)
            if np.any(inside):
                where = _fmt(mesh.vertices[edges[np.flatnonzero(inside)[0]]].mean(axis=0))
                raise PlacementError(
                    f"the mesh has a hole or an open boundary inside the region near {where}; "
                    "repair the mesh or move the code (--at) away from it")
        # The patch must be a disc: one boundary loop (Euler characteristic 1).
        unique_patch, counts_patch = np.unique(edges, axis=0, return_counts=True)
        if np.any(counts_patch > 2):
            raise PlacementError("the region contains non-manifold edges; repair the mesh first")
        n_vertices = len(np.unique(mesh.faces[faces]))
        euler = n_vertices - len(unique_patch) + len(faces)
        if euler != 1:
            raise PlacementError(
                "the surface under the region is not a simple patch (it has a hole or a handle); "
                "choose a flatter spot or a smaller code")
        loop = self.boundary_loop()
        points = self.local_vertices[loop, :2]
        if _self_intersects(points):
            raise PlacementError("the surface around the region overlaps itself when seen along "
                                 "the scanning direction; choose a flatter spot or a smaller code")

    def boundary_loop(self) -> np.ndarray:
        """(k,) int64 vertex indices of the patch's outer boundary, in face-winding order."""
        faces = self.mesh.faces[self.faces]
        directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        forward = {(int(a), int(b)) for a, b in directed}
        nxt = {}
        for a, b in directed:
            a, b = int(a), int(b)
            if (b, a) not in forward:
                if a in nxt:
                    raise PlacementError("the region's boundary touches itself (a pinched "
                                         "surface); choose another spot")
                nxt[a] = b
        if not nxt:
            raise PlacementError("the surface under the region is closed; choose another spot")
        start = min(nxt)
        loop = [start]
        while True:
            following = nxt[loop[-1]]
            if following == start:
                break
            loop.append(following)
            if len(loop) > len(nxt):
                raise PlacementError("the region's boundary is not a single loop; choose "
                                     "another spot")
        if len(loop) != len(nxt):
            raise PlacementError("the surface under the region has a hole; choose another spot")
        return np.asarray(loop, dtype=np.int64)

    # -- queries ----------------------------------------------------------------------------

    def heights_at(self, x_mm: np.ndarray, y_mm: np.ndarray) -> np.ndarray:
        """Original surface heights along N at in-plane points.

        Parameters
        ----------
        x_mm, y_mm : (k,) float64
            Frame coordinates inside the patch.

        Returns
        -------
        (k,) float64 heights in mm.

        Raises
        ------
        PlacementError
            A point not covered by the patch (a hole) or covered twice at different heights
            (a fold).
        """
        x = np.asarray(x_mm, dtype=np.float64).ravel()
        y = np.asarray(y_mm, dtype=np.float64).ravel()
        return _rasterize(self._triangles, x, y)

    def grid_heights(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """(len(ys), len(xs)) heights on the tensor grid of sorted coordinates ``xs``, ``ys``."""
        gx, gy = np.meshgrid(xs, ys)
        return self.heights_at(gx.ravel(), gy.ravel()).reshape(gx.shape)


def lattice_coordinates(total_modules: int, module_size_mm: float, per_module: int,
                        inset_mm: float) -> np.ndarray:
    """Positions of ``per_module`` points a module, from ``inset`` after each module's first
    edge to ``inset`` before its second, for ``total_modules`` modules centred on 0."""
    half = 0.5 * total_modules * module_size_mm
    starts = np.arange(total_modules) * module_size_mm - half
    local = np.linspace(inset_mm, module_size_mm - inset_mm, per_module)
    return (starts[:, None] + local[None, :]).ravel()


def sample_centres(total_modules: int, module_size_mm: float, per_module: int) -> np.ndarray:
    """Centres of ``per_module`` equal cells a module."""
    half = 0.5 * total_modules * module_size_mm
    step = module_size_mm / per_module
    return (np.arange(total_modules * per_module) + 0.5) * step - half


def sample(patch: SurfacePatch, total_modules: int, module_size_mm: float,
           samples_per_module: int = 5, wall_mm: float = 0.02) -> Heightfield:
    """Resample the region on the shading grid and on the mesh lattice.

    Parameters
    ----------
    patch : SurfacePatch
    total_modules : int
        Modules a side, quiet zone included.
    module_size_mm : float
    samples_per_module : int
        ``s``; the paper uses 5 x 5 a module (§6).
    wall_mm : float
        Horizontal width of the walls between modules of different depth.
    """
    s = int(samples_per_module)
    xs = sample_centres(total_modules, module_size_mm, s)
    vx = lattice_coordinates(total_modules, module_size_mm, s + 1, 0.5 * wall_mm)
    return Heightfield(
        module_size_mm=float(module_size_mm), samples_per_module=s,
        total_modules=int(total_modules),
        sample_x_mm=xs, sample_y_mm=xs.copy(), heights_mm=patch.grid_heights(xs, xs),
        vertex_x_mm=vx, vertex_y_mm=vx.copy(), vertex_heights_mm=patch.grid_heights(vx, vx),
        wall_mm=float(wall_mm), patch_faces=patch.faces.copy())


# -- geometry helpers ---------------------------------------------------------------------------


def _triangles_meet_square(tri2: np.ndarray, half: float) -> np.ndarray:
    """(F,) bool: projected triangles (F, 3, 2) that meet the open square |x|, |y| < half.

    Separating-axis test on the square's two axes and the triangle's three edge normals.
    """
    lo = tri2.min(axis=1)
    hi = tri2.max(axis=1)
    meets = np.all((hi > -half) & (lo < half), axis=1)
    corners = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    for i in range(3):
        a = tri2[:, i]
        b = tri2[:, (i + 1) % 3]
        c = tri2[:, (i + 2) % 3]
        edge = b - a
        normal = np.stack([-edge[:, 1], edge[:, 0]], axis=1)
        side_c = np.einsum("fk,fk->f", c - a, normal)
        side_corners = np.einsum("fck,fk->fc", corners[None, :, :] - a[:, None, :], normal)
        # Separated when every corner lies strictly on the side opposite the third vertex.
        separated = np.where(side_c[:, None] >= 0, side_corners <= 0, side_corners >= 0).all(axis=1)
        meets &= ~separated
    return meets


def _rasterize(tri: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Heights at points (x, y) from triangles ``tri`` (T, 3, 3) in frame coordinates."""
    heights = np.full(len(x), np.nan)
    spread = np.zeros(len(x))
    order = np.argsort(x, kind="stable")
    xs_sorted = x[order]
    tri2 = tri[:, :, :2]
    lo = tri2.min(axis=1)
    hi = tri2.max(axis=1)
    eps = 1e-9 * max(1.0, float(np.abs(tri2).max()))
    start = np.searchsorted(xs_sorted, lo[:, 0] - eps, side="left")
    stop = np.searchsorted(xs_sorted, hi[:, 0] + eps, side="right")
    lengths = stop - start
    chunk = 2_000_000
    t0 = 0
    total_faces = len(tri)
    while t0 < total_faces:
        # Take faces until the candidate count reaches the chunk size.
        cum = np.cumsum(lengths[t0:])
        t1 = t0 + max(1, int(np.searchsorted(cum, chunk, side="right")))
        t1 = min(t1, total_faces)
        idx_faces = np.arange(t0, t1)
        n = lengths[idx_faces]
        face_of = np.repeat(idx_faces, n)
        if len(face_of):
            offsets = np.repeat(np.cumsum(n) - n, n)
            local = np.arange(len(face_of)) - offsets
            point = order[start[face_of] + local]
            px, py = x[point], y[point]
            inside_y = (py >= lo[face_of, 1] - eps) & (py <= hi[face_of, 1] + eps)
            face_of, point, px, py = face_of[inside_y], point[inside_y], px[inside_y], py[inside_y]
            a = tri[face_of, 0]
            b = tri[face_of, 1]
            c = tri[face_of, 2]
            v0x, v0y = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
            v1x, v1y = c[:, 0] - a[:, 0], c[:, 1] - a[:, 1]
            wx, wy = px - a[:, 0], py - a[:, 1]
            det = v0x * v1y - v1x * v0y
            ok = np.abs(det) > 0
            det = np.where(ok, det, 1.0)
            l1 = (wx * v1y - v1x * wy) / det
            l2 = (v0x * wy - wx * v0y) / det
            l0 = 1.0 - l1 - l2
            tol = 1e-9
            inside = ok & (l0 >= -tol) & (l1 >= -tol) & (l2 >= -tol)
            h = l0 * a[:, 2] + l1 * b[:, 2] + l2 * c[:, 2]
            point, h = point[inside], h[inside]
            first = np.isnan(heights[point])
            # Record the spread of heights where several faces cover a point (shared edges must
            # agree; a fold does not).
            seen = ~first
            if np.any(seen):
                np.maximum.at(spread, point[seen], np.abs(heights[point[seen]] - h[seen]))
            # Points first hit by several faces in this chunk: fold their spread too.
            if np.any(first):
                uniq, inv = np.unique(point[first], return_inverse=True)
                lo_h = np.full(len(uniq), np.inf)
                hi_h = np.full(len(uniq), -np.inf)
                np.minimum.at(lo_h, inv, h[first])
                np.maximum.at(hi_h, inv, h[first])
                np.maximum.at(spread, uniq, hi_h - lo_h)
                heights[uniq] = lo_h
        t0 = t1
    missing = np.isnan(heights)
    if np.any(missing):
        i = int(np.flatnonzero(missing)[0])
        raise PlacementError(
            f"the surface has a gap under the region (no surface at in-plane point "
            f"{x[i]:.2f}, {y[i]:.2f} mm from the centre); choose a spot away from holes and "
            "edges, or a smaller code")
    scale = max(1.0, float(np.abs(tri[:, :, 2]).max()))
    if np.any(spread > 1e-6 * scale + 1e-6):
        i = int(np.argmax(spread))
        raise PlacementError(
            f"the surface overlaps itself under the region (two layers {spread[i]:.2f} mm apart "
            f"at {x[i]:.2f}, {y[i]:.2f} mm from the centre); choose a flatter spot or a smaller "
            "code")
    return heights


def _self_intersects(points: np.ndarray) -> bool:
    """Whether the closed polygon ``points`` (k, 2) has two non-adjacent edges that cross."""
    k = len(points)
    if k < 4:
        return False
    a = points
    b = np.roll(points, -1, axis=0)
    i, j = np.triu_indices(k, 2)
    keep = ~((i == 0) & (j == k - 1))
    i, j = i[keep], j[keep]
    # Bounding-box prefilter keeps the exact test on few pairs.
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    overlap = np.all((lo[i] <= hi[j]) & (lo[j] <= hi[i]), axis=1)
    i, j = i[overlap], j[overlap]
    if len(i) == 0:
        return False

    def orient(p, q, r):
        return (q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0])

    d1 = orient(a[i], b[i], a[j])
    d2 = orient(a[i], b[i], b[j])
    d3 = orient(a[j], b[j], a[i])
    d4 = orient(a[j], b[j], b[i])
    proper = (d1 * d2 < 0) & (d3 * d4 < 0)
    return bool(np.any(proper))


def _rows_in(rows: np.ndarray, table: np.ndarray) -> np.ndarray:
    """(len(rows),) bool: which int rows (k, 2) appear in ``table`` (m, 2)."""
    big = np.int64(max(int(rows.max(initial=0)), int(table.max(initial=0))) + 1)
    keys = rows[:, 0].astype(np.int64) * big + rows[:, 1]
    table_keys = table[:, 0].astype(np.int64) * big + table[:, 1]
    return np.isin(keys, table_keys)


def _fmt(point) -> str:
    return "(" + ", ".join(f"{c:.1f}" for c in np.asarray(point)) + ")"
