"""Sampling (paper §4.1): the region as a single-valued height field along N.

``SurfacePatch`` selects the input faces under the region (code + quiet zone), proves that they
form a hole-free, fold-free height field over it, and answers height queries at any in-plane
point by exact barycentric interpolation on those faces. ``sample`` builds the two lattices of
``Heightfield`` from it.
"""
from __future__ import annotations

import numpy as np
import trimesh

from ..errors import PlacementError
from .orient import connected_faces
from ..datatypes import Frame, Heightfield

#: Faces whose normal tilts away from N by more than 90° plus this are undercuts. Steps and
#: undercuts enclosed by the region (engraved lettering, say) are allowed: the scanner sees the
#: top surface, which is what the height field holds, and the carved lattice replaces them.
#: Where such a face reaches the region's border the surface folds over: refused.
UNDERCUT_TOLERANCE = 1e-6


class MeshTopology:
    """Per-mesh facts every patch needs, computed once (edge ids, boundary edges, centres)."""

    def __init__(self, mesh: trimesh.Trimesh):
        self.mesh = mesh
        self.face_edges = np.asarray(mesh.edges_unique_inverse).reshape(-1, 3)
        counts = np.bincount(self.face_edges.ravel(), minlength=len(mesh.edges_unique))
        self.open_edge = counts == 1
        self.nonmanifold_edge = counts > 2
        self.triangles = np.asarray(mesh.triangles)
        self.face_normals = np.asarray(mesh.face_normals)
        self.centers, self.radii = _bounding_balls(self.triangles)

    def faces_near(self, point: np.ndarray, radius_mm: float) -> np.ndarray:
        """(F,) bool: faces that may come within ``radius_mm`` of ``point``."""
        return np.linalg.norm(self.centers - point, axis=1) <= radius_mm + self.radii


def faces_near(triangles: np.ndarray, point: np.ndarray, radius_mm: float) -> np.ndarray:
    """(k,) int: the faces of ``triangles`` (F, 3, 3) that may come within ``radius_mm`` of
    ``point`` (``MeshTopology.faces_near`` for a mesh without its topology)."""
    centers, radii = _bounding_balls(np.asarray(triangles))
    return np.flatnonzero(np.linalg.norm(centers - point, axis=1) <= radius_mm + radii)


def _bounding_balls(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroid of each triangle and the distance from it to the farthest corner."""
    centers = triangles.mean(axis=1)
    return centers, np.linalg.norm(triangles - centers[:, None, :], axis=2).max(axis=1)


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
    topology : MeshTopology, optional
        Precomputed for ``mesh``; pass it when building many patches on one mesh.

    Raises
    ------
    PlacementError
        The region folds over, has a hole, runs over the mesh boundary, or is hidden from the
        scanner by another part of the model.
    """

    def __init__(self, mesh: trimesh.Trimesh, frame: Frame, half_size_mm: float, seed_face: int,
                 margin_mm: float, topology: MeshTopology | None = None):
        self.mesh = mesh
        self.frame = frame
        self.topology = topology if topology is not None else MeshTopology(mesh)
        self.half_size_mm = float(half_size_mm)
        reach = self.half_size_mm + float(margin_mm)
        self.reach_mm = reach
        # Only faces within the square's circumscribed ball (in 3D) can lie under it.
        near = np.flatnonzero(self.topology.faces_near(frame.origin, reach * np.sqrt(2.0) * 1.5))
        triangles = self.topology.triangles
        tri = frame.to_frame(triangles[near].reshape(-1, 3)).reshape(-1, 3, 3)
        hits = np.zeros(len(mesh.faces), dtype=bool)
        hits[near] = _triangles_meet_square(tri[:, :, :2], reach)
        faces = connected_faces(mesh, hits, seed_face)
        faces = self._fill_enclosed(faces)
        self.faces = faces
        facing = self.topology.face_normals[faces] @ frame.normal
        # Only faces with a footprint carry heights; vertical steps have none.
        self._triangles = frame.to_frame(
            triangles[faces[facing > 1e-9]].reshape(-1, 3)).reshape(-1, 3, 3)
        self._fill = None
        self.filled_faces = 0
        self._validate()
        if self.hidden_faces:
            self._prepare_fill(facing)

    def _fill_enclosed(self, faces: np.ndarray) -> np.ndarray:
        """Add faces that the patch surrounds although they miss the square (long slivers of a
        coarse mesh reaching around it), so the patch has no holes."""
        import scipy.sparse
        from scipy.sparse.csgraph import connected_components

        mesh = self.mesh
        n = len(mesh.faces)
        in_patch = np.zeros(n, dtype=bool)
        in_patch[faces] = True
        pairs = mesh.face_adjacency
        rest = ~in_patch[pairs[:, 0]] & ~in_patch[pairs[:, 1]]
        pairs = pairs[rest]
        graph = scipy.sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                                        shape=(n, n))
        _, labels = connected_components(graph, directed=False)
        # Outer boundary loop of the patch: the one enclosing the largest projected area. A
        # component of the other faces that does not touch it is a hole of the patch.
        patch_faces = mesh.faces[faces]
        edge_ids = self.topology.face_edges[faces]
        uses = np.bincount(edge_ids.ravel())
        on_boundary = uses[edge_ids] == 1
        starts = patch_faces[on_boundary]
        ends = np.roll(patch_faces, -1, axis=1)[on_boundary]
        if len(starts) == 0:
            return faces
        nxt = dict(zip(starts.tolist(), ends.tolist()))
        loops, seen = [], set()
        for start in starts.tolist():
            if start in seen:
                continue
            loop = [start]
            seen.add(start)
            while nxt.get(loop[-1]) is not None and nxt[loop[-1]] != start and len(loop) <= len(nxt):
                loop.append(nxt[loop[-1]])
                seen.add(loop[-1])
            loops.append(loop)
        if len(loops) == 1:
            return faces
        xy = self.frame.to_frame(mesh.vertices)[:, :2]

        def area(loop):
            p = xy[loop]
            return abs(0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))

        outer = set(max(loops, key=area))
        labels = np.where(in_patch, -1, labels)
        touching = np.zeros(len(mesh.faces), dtype=bool)
        touching[~in_patch] = np.isin(mesh.faces[~in_patch], list(outer)).any(axis=1)
        outside = np.unique(labels[touching & (labels >= 0)])
        enclosed = (labels >= 0) & ~np.isin(labels, outside)
        if not enclosed.any():
            return faces
        return np.flatnonzero(in_patch | enclosed)

    def _prepare_fill(self, facing: np.ndarray) -> None:
        """Fill engraved or embossed features enclosed by steps (lettering on a face).

        The faces reachable from the patch's border without crossing a step (a vertical or
        undercut face) are the surface the code sits on; features enclosed by steps are
        replaced by the harmonic (Laplace) interpolation of that surface across them, which is
        exact for planar and linear surfaces. The carved lattice then replaces them.
        """
        import scipy.sparse
        import scipy.sparse.linalg
        from scipy.sparse.csgraph import connected_components

        mesh, faces = self.mesh, self.faces
        front = facing > 1e-9
        index = -np.ones(len(mesh.faces), dtype=np.int64)
        index[faces[front]] = np.arange(int(front.sum()))
        pairs = mesh.face_adjacency
        both = (index[pairs[:, 0]] >= 0) & (index[pairs[:, 1]] >= 0)
        a, b = index[pairs[both, 0]], index[pairs[both, 1]]
        count = int(front.sum())
        graph = scipy.sparse.coo_matrix((np.ones(len(a)), (a, b)), shape=(count, count))
        _, labels = connected_components(graph, directed=False)
        loop = set(self.boundary_loop().tolist())
        front_faces = faces[front]
        touches = np.array([bool(loop.intersection(f)) for f in mesh.faces[front_faces].tolist()])
        outer = np.isin(labels, np.unique(labels[touches]))
        if not outer.any():
            # No surface facing the scanner reaches the region's edge: nothing to sit on.
            raise PlacementError("the surface at the edge of the code's region faces away from "
                                 "the scanner (the region spans a rim or an edge); choose a "
                                 "flatter spot, a smaller --module-size, or --at auto")
        if outer.all():
            return
        self.filled_faces = int((~outer).sum())
        outer_tri = self._triangles[outer]
        step = max(0.1, self.reach_mm / 200.0)
        coords = np.arange(-self.reach_mm, self.reach_mm + step, step)
        gx, gy = np.meshgrid(coords, coords)
        raw = _rasterize(outer_tri, gx.ravel(), gy.ravel(), allow_overlap=True,
                         allow_missing=True).reshape(gx.shape)
        unknown = np.isnan(raw)
        if unknown.any():
            raw[unknown] = harmonic_fill(raw, unknown)
        from scipy.interpolate import RegularGridInterpolator
        self._fill = (RegularGridInterpolator((coords, coords), raw, method="linear"),
                      outer_tri)

    def _local_faces(self) -> np.ndarray:
        """(f, 3, 3) the patch faces in frame coordinates."""
        tri = self.topology.triangles[self.faces]
        return self.frame.to_frame(tri.reshape(-1, 3)).reshape(-1, 3, 3)

    # -- validation -------------------------------------------------------------------------

    def _validate(self) -> None:
        mesh, faces, topo = self.mesh, self.faces, self.topology
        facing = topo.face_normals[faces] @ self.frame.normal
        local = self._local_faces()
        enclosed = np.all(np.abs(local[:, :, :2]).max(axis=2) < self.half_size_mm, axis=1)
        undercut = facing < -UNDERCUT_TOLERANCE
        self.hidden_faces = int(np.count_nonzero(facing <= 1e-9))
        if np.any(undercut & ~enclosed):
            worst = faces[np.flatnonzero(undercut & ~enclosed)[np.argmin(facing[undercut & ~enclosed])]]
            where = _fmt(mesh.triangles_center[worst])
            raise PlacementError(
                f"the region folds over or runs over an edge of the model near {where} (a surface "
                "there faces away from the scanner); choose a flatter spot or a smaller code "
                "(smaller --module-size or --version)")
        edge_ids = topo.face_edges[faces]
        # Every edge of the patch must be shared by two faces of the mesh: an edge used once is
        # the mesh's own boundary (a hole or an open rim) inside the region.
        if np.any(topo.open_edge[edge_ids]):
            bad = int(edge_ids.ravel()[np.flatnonzero(topo.open_edge[edge_ids].ravel())[0]])
            where = _fmt(mesh.vertices[mesh.edges_unique[bad]].mean(axis=0))
            raise PlacementError(
                f"the mesh has a hole or an open boundary inside the region near {where}; "
                "repair the mesh or move the code (--at) away from it")
        if np.any(topo.nonmanifold_edge[edge_ids]):
            raise PlacementError("the region contains non-manifold edges; repair the mesh first")
        # The patch must be a disc: one boundary loop (Euler characteristic 1).
        n_edges = len(np.unique(edge_ids))
        n_vertices = len(np.unique(mesh.faces[faces]))
        if n_vertices - n_edges + len(faces) != 1:
            raise PlacementError(
                "the surface under the region is not a simple patch (too curved: it wraps around, or it "
                "has a hole or a handle); "
                "choose a flatter spot or a smaller code")
        loop = self.boundary_loop()
        points = self.frame.to_frame(mesh.vertices[loop])[:, :2]
        if _self_intersects(points):
            raise PlacementError("the surface around the region overlaps itself when seen along "
                                 "the scanning direction; choose a flatter spot or a smaller code")

    def boundary_loop(self) -> np.ndarray:
        """(k,) int64 vertex indices of the patch's outer boundary, in face-winding order."""
        if getattr(self, "_loop", None) is not None:
            return self._loop
        faces = self.mesh.faces[self.faces]
        edge_ids = self.topology.face_edges[self.faces]
        uses = np.bincount(edge_ids.ravel())
        on_boundary = uses[edge_ids] == 1                      # (f, 3): edge (i, i+1) of face
        starts = faces[on_boundary]
        ends = np.roll(faces, -1, axis=1)[on_boundary]
        if len(starts) == 0:
            raise PlacementError("the surface under the region is closed; choose another spot")
        if len(np.unique(starts)) != len(starts):
            raise PlacementError("the region's boundary touches itself (a pinched surface); "
                                 "choose another spot")
        nxt = dict(zip(starts.tolist(), ends.tolist()))
        start = int(starts.min())
        loop = [start]
        while True:
            following = nxt.get(loop[-1])
            if following is None:
                raise PlacementError("the region's boundary is broken; repair the mesh")
            if following == start:
                break
            loop.append(following)
            if len(loop) > len(nxt):
                raise PlacementError("the region's boundary is not a single loop; choose "
                                     "another spot")
        if len(loop) != len(nxt):
            raise PlacementError("the surface under the region has a hole; choose another spot")
        self._loop = np.asarray(loop, dtype=np.int64)
        return self._loop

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
        if self._fill is None:
            return _rasterize(self._triangles, x, y, allow_overlap=self.hidden_faces > 0)
        interpolate, outer_tri = self._fill
        h = _rasterize(outer_tri, x, y, allow_overlap=True, allow_missing=True)
        missing = np.isnan(h)
        if missing.any():
            h[missing] = interpolate(np.stack([y[missing], x[missing]], axis=1))
        return h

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


def sample_grid(patch: SurfacePatch, total_modules: int, module_size_mm: float,
                samples_per_module: int) -> Heightfield:
    """The region's heights on the shading grid only (judging a spot needs no lattice)."""
    xs = sample_centres(total_modules, module_size_mm, samples_per_module)
    return grid_field(module_size_mm, samples_per_module, total_modules, xs,
                      patch.grid_heights(xs, xs))


def grid_field(module_size_mm: float, samples_per_module: int, total_modules: int,
               xs: np.ndarray, heights: np.ndarray, patch_faces=None) -> Heightfield:
    """A Heightfield whose lattice is its sample grid (carving the samples needs no more)."""
    faces = np.zeros(0, dtype=np.int64) if patch_faces is None else np.asarray(patch_faces)
    return Heightfield(module_size_mm=float(module_size_mm),
                       samples_per_module=int(samples_per_module),
                       total_modules=int(total_modules), sample_x_mm=xs, sample_y_mm=xs.copy(),
                       heights_mm=heights, vertex_x_mm=xs, vertex_y_mm=xs.copy(),
                       vertex_heights_mm=heights, wall_mm=0.02, patch_faces=faces)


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


def _candidate_pairs(tri2: np.ndarray, x: np.ndarray, y: np.ndarray, eps: float):
    """(face, point) index pairs whose point lies in the face's bounding box.

    Points are bucketed into square bins of about four points each; a face visits the bins its
    bounding box overlaps, so the work grows with the covered area, not with the grid's size.
    """
    lo = tri2.min(axis=1) - eps
    hi = tri2.max(axis=1) + eps
    x0, y0 = float(x.min()), float(y.min())
    span = max(float(x.max()) - x0, float(y.max()) - y0, 1e-9)
    bins_per_side = int(np.clip(np.sqrt(len(x) / 4.0), 1, 4096))
    size = span / bins_per_side * (1 + 1e-9)
    bx = np.minimum((x - x0) // size, bins_per_side - 1).astype(np.int64)
    by = np.minimum((y - y0) // size, bins_per_side - 1).astype(np.int64)
    key = by * bins_per_side + bx
    order = np.argsort(key, kind="stable")
    first = np.searchsorted(key[order], np.arange(bins_per_side * bins_per_side + 1))
    fx0 = np.clip((lo[:, 0] - x0) // size, 0, bins_per_side - 1).astype(np.int64)
    fx1 = np.clip((hi[:, 0] - x0) // size, 0, bins_per_side - 1).astype(np.int64)
    fy0 = np.clip((lo[:, 1] - y0) // size, 0, bins_per_side - 1).astype(np.int64)
    fy1 = np.clip((hi[:, 1] - y0) // size, 0, bins_per_side - 1).astype(np.int64)
    outside = (hi[:, 0] < x0) | (hi[:, 1] < y0) | (lo[:, 0] > x0 + span) | (lo[:, 1] > y0 + span)
    nx = np.where(outside, 0, fx1 - fx0 + 1)
    ny = np.where(outside, 0, fy1 - fy0 + 1)
    # Level 1: (face, bin) pairs.
    n_bins = nx * ny
    face_of = np.repeat(np.arange(len(tri2)), n_bins)
    local = np.arange(len(face_of)) - np.repeat(np.cumsum(n_bins) - n_bins, n_bins)
    bin_key = (fy0[face_of] + local // nx[face_of]) * bins_per_side + fx0[face_of] + local % nx[face_of]
    # Level 2: (face, point) pairs.
    counts = first[bin_key + 1] - first[bin_key]
    face_of2 = np.repeat(face_of, counts)
    local2 = np.arange(len(face_of2)) - np.repeat(np.cumsum(counts) - counts, counts)
    point = order[np.repeat(first[bin_key], counts) + local2]
    return face_of2, point


def harmonic_fill(values: np.ndarray, unknown: np.ndarray) -> np.ndarray:
    """Solve Laplace's equation for the ``unknown`` cells of a grid, the known cells fixed."""
    import scipy.sparse
    import scipy.sparse.linalg

    rows, cols = values.shape
    ids = -np.ones(values.shape, dtype=np.int64)
    ids[unknown] = np.arange(int(unknown.sum()))
    r, c = np.nonzero(unknown)
    n = len(r)
    diag = np.zeros(n)
    rhs = np.zeros(n)
    ii, jj = [], []
    for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        rr, cc = r + dr, c + dc
        valid = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols)
        diag[valid] += 1
        rv, cv = rr[valid], cc[valid]
        neighbour_unknown = unknown[rv, cv]
        src = np.flatnonzero(valid)
        ii.append(src[neighbour_unknown])
        jj.append(ids[rv[neighbour_unknown], cv[neighbour_unknown]])
        np.add.at(rhs, src[~neighbour_unknown], values[rv[~neighbour_unknown], cv[~neighbour_unknown]])
    ii = np.concatenate(ii)
    jj = np.concatenate(jj)
    matrix = scipy.sparse.csr_matrix((np.concatenate([diag, -np.ones(len(ii))]),
                                      (np.concatenate([np.arange(n), ii]),
                                       np.concatenate([np.arange(n), jj]))), shape=(n, n))
    return scipy.sparse.linalg.spsolve(matrix.tocsc(), rhs)


def _rasterize(tri: np.ndarray, x: np.ndarray, y: np.ndarray,
               allow_overlap: bool = False, allow_missing: bool = False) -> np.ndarray:
    """Heights at points (x, y) from triangles ``tri`` (T, 3, 3) in frame coordinates.

    Heights are the top surface, as the scanner sees it. Raises PlacementError where a point has
    no surface (a hole) or, unless ``allow_overlap`` (enclosed undercuts), two surfaces at
    different heights (a fold).
    """
    heights = np.full(len(x), np.nan)
    spread = np.zeros(len(x))
    if len(x) == 0:
        return heights
    tri2 = tri[:, :, :2]
    eps = 1e-9 * max(1.0, float(np.abs(tri2).max()))
    face_of, point = _candidate_pairs(tri2, x, y, eps)
    px, py = x[point], y[point]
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
    strictly = (np.minimum(np.minimum(l0, l1), l2) > 1e-6)[inside]
    h = (l0 * a[:, 2] + l1 * b[:, 2] + l2 * c[:, 2])[inside]
    point = point[inside]
    # On an edge or vertex several faces meet (at one height, or at a step's top and bottom:
    # the top is kept). Two faces covering the same point in their interiors are a fold.
    top = np.full(len(x), -np.inf)
    np.maximum.at(top, point, h)
    covered = np.isfinite(top)
    heights[covered] = top[covered]
    hi_h = np.full(len(x), -np.inf)
    lo_h = np.full(len(x), np.inf)
    np.maximum.at(hi_h, point[strictly], h[strictly])
    np.minimum.at(lo_h, point[strictly], h[strictly])
    twice = np.bincount(point[strictly], minlength=len(x)) > 1
    spread[twice] = hi_h[twice] - lo_h[twice]
    missing = ~covered
    if np.any(missing) and not allow_missing:
        i = int(np.flatnonzero(missing)[0])
        raise PlacementError(
            f"the surface has a gap under the region (no surface at in-plane point "
            f"{x[i]:.2f}, {y[i]:.2f} mm from the centre); choose a spot away from holes and "
            "edges, or a smaller code")
    scale = max(1.0, float(np.abs(tri[:, :, 2]).max()))
    if not allow_overlap and np.any(spread > 1e-6 * scale + 1e-6):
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


def _fmt(point) -> str:
    return "(" + ", ".join(f"{c:.1f}" for c in np.asarray(point)) + ")"
