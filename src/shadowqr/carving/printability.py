"""Printability checks of a carved mesh (lengths in mm): is it a clean solid
(``check_mesh``), how narrow are its carved features (``min_feature_mm``), how thick are its
walls (``wall_thickness_mm``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

#: Faces with an area at or below this (mm²) are degenerate.
DEGENERATE_AREA_MM2 = 1e-12
#: Height changes (mm) of the carved displacement below this are not steps.
STEP_TOLERANCE_MM = 0.01
#: A lattice interval is a step (a wall) when its slope |dh| / dx exceeds this (45°).
STEP_SLOPE = 1.0
#: Hits closer than this (mm) to the start point are the start surface itself.
WALL_MIN_HIT_MM = 1e-4

# Ray casting for self-intersections happens in a copy of the mesh scaled to ~100 units, in
# float32 (embree). Segment ends are trimmed by this fraction of the edge length (and at least
# this many scaled units) so the faces around the edge's own vertices are not reported.
_SCALED_EXTENT = 100.0
_END_TRIM_FRACTION = 1e-3
_END_TRIM_MIN = 1e-5
_MAX_RECASTS = 8
# Float64 confirmation of embree's hits: the sine of the smallest angle between an edge and a
# face plane it can be said to cross, and the slack on barycentric coordinates.
_PARALLEL_SINE = 1e-7
_BARYCENTRIC_TOLERANCE = 1e-9


# -- the solid --------------------------------------------------------------------------------


def check_mesh(mesh: trimesh.Trimesh, input_watertight: bool,
               crossing_faces: np.ndarray | None = None) -> dict:
    """Check that ``mesh`` is a clean, printable solid.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    input_watertight : bool
        Whether the mesh it was made from was watertight. If not, the output cannot be either,
        and ``ok`` does not ask for it (nor for a manifold status, nor for a volume).
    crossing_faces : (k,) int, optional
        Look for self-intersections among these faces only (the neighbourhood of an edit);
        every other check covers the whole mesh.

    Returns
    -------
    dict
        ``watertight`` (bool), ``winding_consistent`` (bool), ``manifold_status`` (str, the
        manifold3d ``Error`` name, ``"NoError"`` for a valid manifold, ``"unavailable"`` when
        manifold3d is not installed), ``degenerate_faces`` (int, area <= 1e-12 mm²),
        ``duplicate_faces`` (int, faces repeating another's vertex set), ``self_intersections``
        (int, edges that pierce a face they do not touch), ``volume_mm3`` (float) and ``ok``
        (bool, every check passed).
    """
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    watertight = bool(mesh.is_watertight)
    winding = bool(mesh.is_winding_consistent)
    status = manifold_status(vertices, faces)
    if len(faces):
        areas = 0.5 * np.linalg.norm(np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]],
                                              vertices[faces[:, 2]] - vertices[faces[:, 0]]),
                                     axis=1)
        degenerate = int(np.count_nonzero(~(areas > DEGENERATE_AREA_MM2)))
        ids = _canonical_ids(vertices)[faces]
        unique = int(_row_ids(np.sort(ids, axis=1)).max()) + 1
        duplicate = int(len(faces) - unique)
    else:
        degenerate = duplicate = 0
    tested = faces if crossing_faces is None else faces[np.asarray(crossing_faces, dtype=np.int64)]
    crossings = self_intersections(vertices, tested)
    volume = float(mesh.volume) if len(faces) else 0.0
    result = {"watertight": watertight, "winding_consistent": winding, "manifold_status": status,
              "degenerate_faces": degenerate, "duplicate_faces": duplicate,
              "self_intersections": int(crossings), "volume_mm3": volume}
    result["ok"] = is_ok(result, input_watertight) and len(faces) > 0
    return result


def is_ok(result: dict, input_watertight: bool, allowed_crossings: int = 0) -> bool:
    """The verdict of ``check_mesh``'s measurements; ``allowed_crossings`` self-intersections
    are accepted (those the input already had where it was edited)."""
    ok = result["degenerate_faces"] == 0 and result["duplicate_faces"] == 0 \
        and result["self_intersections"] <= allowed_crossings
    if input_watertight:
        ok = ok and result["watertight"] and result["winding_consistent"] \
            and result["manifold_status"] in ("NoError", "unavailable") \
            and result["volume_mm3"] > 0
    return bool(ok)


def manifold_status(vertices: np.ndarray, faces: np.ndarray) -> str:
    """The manifold3d status of the mesh as the ``Error`` member's name (``"NoError"`` for a
    valid 2-manifold, ``"NotManifold"`` for an open or non-manifold one)."""
    try:
        import manifold3d
    except ImportError:  # an optional (test) dependency
        return "unavailable"
    if len(faces) == 0:
        return "EmptyMesh"
    mesh = manifold3d.Mesh(vert_properties=np.ascontiguousarray(vertices, dtype=np.float32),
                           tri_verts=np.ascontiguousarray(faces, dtype=np.uint32))
    # manifold3d 4 raises for a mesh that is not a manifold; 3.x returns a solid with a status.
    raised = tuple(getattr(manifold3d, name) for name in ("ManifoldError",)
                   if hasattr(manifold3d, name))
    try:
        status = manifold3d.Manifold(mesh).status()
    except raised as exc:
        status = exc.code
    return "NoError" if status == manifold3d.Error.NoError else status.name


def _canonical_ids(vertices: np.ndarray) -> np.ndarray:
    """(n,) int64: one id per distinct vertex position (exact), so unmerged copies agree."""
    return _row_ids(np.asarray(vertices, dtype=np.float64) + 0.0)  # + 0.0: -0.0 becomes 0.0


def _row_ids(rows: np.ndarray) -> np.ndarray:
    """(n,) int64 ids of the distinct rows of a 2D array, numbered in sorted order."""
    if len(rows) == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.lexsort(rows.T[::-1])
    ordered = rows[order]
    new = np.ones(len(rows), dtype=bool)
    new[1:] = np.any(ordered[1:] != ordered[:-1], axis=1)
    ids = np.empty(len(rows), dtype=np.int64)
    ids[order] = np.cumsum(new) - 1
    return ids


def self_intersections(vertices: np.ndarray, faces: np.ndarray) -> int:
    """Number of mesh edges that pierce a face sharing no vertex with them.

    If two triangles intersect other than along shared vertices or edges, an edge of one of
    them crosses the other, so testing every edge segment against every face finds every
    self-intersection except coplanar overlaps and mere touching (which no ray test sees).
    Each unique edge becomes an embree ray from its first vertex, limited to its length and
    trimmed at both ends. Embree works in float32 and reports spurious hits for rays lying in
    the plane of a distant coplanar face, so each hit is confirmed by an exact float64
    segment-triangle test; unconfirmed hits, and hits on faces sharing a vertex with the edge
    (position-wise), are skipped by recasting just past them (at most 8 times an edge).

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int

    Returns
    -------
    int
        Edges with at least one crossing (a lower bound of crossing pairs).
    """
    edges, _, pierced = _crossing_edges(vertices, faces)
    return int(np.count_nonzero(pierced >= 0))


def crossing_pairs(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(p, 3) int64: the crossings ``self_intersections`` counts, one row per face owning a
    crossing edge: (the edge's number, 0 to the count - 1; the owning face; the face the edge
    pierces first), faces as rows of ``faces``."""
    edges, canon_faces, pierced = _crossing_edges(vertices, faces)
    crossing = np.flatnonzero(pierced >= 0)
    if len(crossing) == 0:
        return np.zeros((0, 3), dtype=np.int64)
    width = int(canon_faces.max()) + 1
    key = edges[crossing, 0] * width + edges[crossing, 1]          # unique, as edges are
    sides = np.sort(canon_faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    side_key = sides[:, 0] * width + sides[:, 1]
    order = np.argsort(key)
    at = np.minimum(np.searchsorted(key[order], side_key), len(key) - 1)
    owned = key[order][at] == side_key
    number = order[at[owned]]
    return np.stack([number, np.flatnonzero(owned) // 3, pierced[crossing[number]]], axis=1)


def _crossing_edges(vertices, faces) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(unique edges (k, 2) as canonical vertex ids, the faces in canonical ids, (k,) the row
    of ``faces`` each edge pierces first or -1): ``self_intersections``' work."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    none = (np.zeros((0, 2), dtype=np.int64), faces, np.zeros(0, dtype=np.int64))
    if len(faces) < 2:
        return none
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    ids = _canonical_ids(vertices)
    canon_faces = ids[faces]
    # Representative position per canonical id.
    positions = np.zeros((ids.max() + 1, 3))
    positions[ids] = vertices
    lo = positions.min(axis=0)
    extent = float(np.max(positions.max(axis=0) - lo))
    if not np.isfinite(extent) or extent <= 0:
        return none
    scale = _SCALED_EXTENT / extent
    scaled = ((positions - lo) * scale).astype(np.float32)
    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene=scene, vertices=scaled, indices=canon_faces.astype(np.int32))
    rays = _edge_rays(canon_faces, scaled, int(ids.max()) + 1)
    return rays.edges, canon_faces, _cast_edge_rays(scene, rays, canon_faces, positions)


def edit_crossings(original: trimesh.Trimesh, edited: trimesh.Trimesh,
                   tested: np.ndarray) -> dict:
    """How many of the crossing edges among the ``tested`` faces of ``edited`` (``original``
    with some faces replaced, the others unchanged) the input already had.

    Like is compared with like: the input's crossings are counted among the same unchanged
    faces plus the faces the edit replaced (matched by their corners' positions), and a
    crossing of the edit's new faces is the input's when an unchanged face party to it crossed
    a replaced face (the finer new triangles cross it with more edges than the old did).
    Crossings between unchanged faces are the input's by construction.

    Returns
    -------
    dict
        ``crossings`` (edges, as ``self_intersections`` counts them), ``inherited`` (of them,
        the input's), ``in_edit`` (of those, the ones a new face is party to: the input
        crossed itself where it was edited).
    """
    vertices, faces = np.asarray(edited.vertices), np.asarray(edited.faces)[tested]
    after = crossing_pairs(vertices, faces)
    count = int(after[:, 0].max()) + 1 if len(after) else 0
    if count == 0:
        return {"crossings": 0, "inherited": 0, "in_edit": 0}
    lo, hi = vertices[faces].min(axis=(0, 1)), vertices[faces].max(axis=(0, 1))
    old = np.asarray(original.vertices)[np.asarray(original.faces)]
    near = np.flatnonzero(np.all((old.min(axis=1) <= hi) & (old.max(axis=1) >= lo), axis=1))
    new_all = np.asarray(edited.triangles)
    boxed = np.all((new_all.min(axis=1) <= hi) & (new_all.max(axis=1) >= lo), axis=1)
    k_old, k_box, k_tested = np.split(
        _triangle_ids(np.concatenate([old[near], new_all[boxed], vertices[faces]])),
        [len(near), len(near) + int(np.count_nonzero(boxed))])
    replaced = ~np.isin(k_old, k_box)
    base = near[replaced | np.isin(k_old, k_tested)]
    before = crossing_pairs(original.vertices, np.asarray(original.faces)[base])
    was_replaced = replaced[np.searchsorted(near, base)]
    with_replaced = _per_edge(before, was_replaced)
    # Unchanged faces that crossed a replaced one: the input's crossings in the edited area.
    crossed = k_old[np.searchsorted(near, base[_faces_of(before, with_replaced)])]
    unchanged = np.isin(k_tested, k_old)
    has_new = _per_edge(after, ~unchanged)
    has_crossed = _per_edge(after, unchanged & np.isin(k_tested, crossed))
    inherited = ~has_new | has_crossed
    return {"crossings": count, "inherited": int(np.count_nonzero(inherited)),
            "in_edit": int(np.count_nonzero(inherited & has_new))}


def _per_edge(pairs: np.ndarray, flag: np.ndarray) -> np.ndarray:
    """(edges,) bool: some face party to each crossing edge of ``pairs`` (an owner or the
    pierced face) has ``flag``."""
    count = int(pairs[:, 0].max()) + 1 if len(pairs) else 0
    hit = np.zeros(count, dtype=bool)
    np.logical_or.at(hit, pairs[:, 0], flag[pairs[:, 1]] | flag[pairs[:, 2]])
    return hit


def _faces_of(pairs: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """The faces (owners and pierced) party to the crossing edges flagged in ``edges``."""
    rows = pairs[edges[pairs[:, 0]]] if len(pairs) else pairs
    return np.unique(rows[:, 1:])


def _triangle_ids(triangles: np.ndarray) -> np.ndarray:
    """(k,) int64: one id per distinct triangle (its corner positions, in any order)."""
    flat = np.asarray(triangles, dtype=np.float64).reshape(-1, 3) + 0.0
    corner = _row_ids(flat).reshape(-1, 3)
    return _row_ids(np.sort(corner, axis=1))


@dataclass(frozen=True)
class _EdgeRays:
    """The unique edges of a mesh as trimmed rays in the scaled copy."""

    edges: np.ndarray
    """(k, 2) canonical vertex ids."""
    start: np.ndarray
    """(k, 3) float64: the edge's first vertex (scaled)."""
    direction: np.ndarray
    """(k, 3) float64 unit direction toward the second vertex."""
    length: np.ndarray
    """(k,) edge length (scaled units)."""
    trim: np.ndarray
    """(k,) length cut off at either end."""


def _edge_rays(canon_faces: np.ndarray, scaled: np.ndarray, id_count: int) -> _EdgeRays:
    """Every unique edge of ``canon_faces`` long enough to survive its end trims."""
    edges = np.sort(canon_faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    edges = edges[edges[:, 0] != edges[:, 1]]
    key = edges[:, 0] * id_count + edges[:, 1]
    edges = edges[np.unique(key, return_index=True)[1]]
    a = scaled[edges[:, 0]].astype(np.float64)
    b = scaled[edges[:, 1]].astype(np.float64)
    length = np.linalg.norm(b - a, axis=1)
    keep = length > 0
    edges, a, b, length = edges[keep], a[keep], b[keep], length[keep]
    direction = (b - a) / length[:, None]
    trim = np.maximum(_END_TRIM_FRACTION * length, _END_TRIM_MIN)
    keep = length > 2.0 * trim
    return _EdgeRays(edges=edges[keep], start=a[keep], direction=direction[keep],
                     length=length[keep], trim=trim[keep])


def _cast_edge_rays(scene, rays: _EdgeRays, canon_faces: np.ndarray,
                    positions: np.ndarray) -> np.ndarray:
    """(k,) int64: the face each edge's ray confirmedly crosses first among those it does
    not touch, -1 where none."""
    edges, a, direction, length, trim = rays.edges, rays.start, rays.direction, rays.length, \
        rays.trim
    start = trim.copy()          # current ray start, distance from a
    stop = length - trim
    live = np.arange(len(edges))
    crossing = np.full(len(edges), -1, dtype=np.int64)
    for _ in range(_MAX_RECASTS):
        if len(live) == 0:
            break
        origins = (a[live] + start[live, None] * direction[live]).astype(np.float32)
        dists = (stop[live] - start[live]).astype(np.float32)
        hit = scene.run(origins, direction[live].astype(np.float32), dists=dists, output=1)
        prim = np.asarray(hit["primID"], dtype=np.int64)
        tfar = np.asarray(hit["tfar"], dtype=np.float64)
        got = prim >= 0
        if not got.any():
            break
        cast = live[got]
        tri = canon_faces[prim[got]]
        touches = np.any((tri == edges[cast, 0:1]) | (tri == edges[cast, 1:2]), axis=1)
        # Embree (float32) proposes, float64 decides: a ray lying in the plane of a distant
        # coplanar face (a sloped groove bottom) can report a hit that is not there.
        real = ~touches
        real[real] = _segment_crosses(positions[edges[cast[real], 0]],
                                      positions[edges[cast[real], 1]],
                                      positions[tri[real]], trim[cast[real]] / length[cast[real]])
        crossing[cast[real]] = prim[got][real]
        # Recast the other rays just past their hit.
        again = cast[~real]
        start[again] = start[again] + tfar[got][~real] + trim[again]
        live = again[start[again] < stop[again]]
    return crossing


def _segment_crosses(a: np.ndarray, b: np.ndarray, triangles: np.ndarray,
                     end_fraction: np.ndarray) -> np.ndarray:
    """(k,) bool: segment ``a -> b`` crosses triangle (k, 3, 3) at a fraction of its length in
    ``(end_fraction, 1 - end_fraction)``, not parallel to its plane (float64 Möller-Trumbore)."""
    d = b - a
    e1 = triangles[:, 1] - triangles[:, 0]
    e2 = triangles[:, 2] - triangles[:, 0]
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    # Parallel (coplanar) within ~1e-7 rad: the edge test cannot decide; not a crossing.
    scale = np.linalg.norm(d, axis=1) * np.linalg.norm(np.cross(e1, e2), axis=1)
    ok = np.abs(det) > _PARALLEL_SINE * scale
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    t_vec = a - triangles[:, 0]
    u = np.einsum("ij,ij->i", t_vec, p) * inv
    q = np.cross(t_vec, e1)
    v = np.einsum("ij,ij->i", d, q) * inv
    s = np.einsum("ij,ij->i", e2, q) * inv
    tol = _BARYCENTRIC_TOLERANCE
    return ok & (u >= -tol) & (v >= -tol) & (u + v <= 1.0 + tol) & (s > end_fraction) & \
        (s < 1.0 - end_fraction)


# -- carved features --------------------------------------------------------------------------


def min_feature_mm(heights_mm: np.ndarray, x_mm: np.ndarray, y_mm: np.ndarray,
                   original_heights: np.ndarray, tolerance_mm: float = STEP_TOLERANCE_MM,
                   step_slope: float = STEP_SLOPE) -> dict:
    """The narrowest carved feature and the steepest side of raised features.

    Rows and columns of the carved displacement ``d = heights - original`` are scanned for
    *steps*: neighbouring lattice points whose displacement differs by more than
    ``tolerance_mm`` at a slope steeper than ``step_slope`` (the near-vertical walls between
    modules; a sloped groove bottom is not a step). A *feature* is the stretch between two
    consecutive steps of a row or column (a plateau, ridge, groove or terrace); its width is
    the horizontal distance from the top of one wall to the foot of the next, so the walls
    themselves (``wall_mm`` wide) never count as features.

    Parameters
    ----------
    heights_mm : (H, W) float
        Carved heights of the lattice (``Carving.vertex_heights_mm``).
    x_mm : (W,) float
        Frame x of the lattice columns.
    y_mm : (H,) float
        Frame y of the lattice rows.
    original_heights : (H, W) float
        Heights of the uncarved surface on the same lattice.
    tolerance_mm, step_slope : float

    Returns
    -------
    dict
        ``min_feature_mm`` (float, None when nothing is carved), ``where`` ([row, col] of the
        feature's first lattice point, None likewise), ``max_overhang_deg`` (float: the
        steepest side wall of raised features, degrees from the frame plane = the build plate;
        90 is a vertical wall, 0.0 when nothing is raised) and ``features`` (int, how many).
    """
    h = np.asarray(heights_mm, dtype=np.float64)
    d = h - np.asarray(original_heights, dtype=np.float64)
    x = np.asarray(x_mm, dtype=np.float64)
    y = np.asarray(y_mm, dtype=np.float64)
    if d.ndim != 2 or d.shape != (len(y), len(x)):
        raise ValueError(f"heights {d.shape} do not match the lattice ({len(y)}, {len(x)})")
    best = (np.inf, None)
    count = 0
    # Rows (along x), then columns (along y) via the transpose.
    for disp, coords, transpose in ((d, x, False), (d.T, y, True)):
        width, where, n = _narrowest_run(disp, coords, tolerance_mm, step_slope)
        count += n
        if where is not None and width < best[0]:
            best = (width, [int(where[1]), int(where[0])] if transpose else
                    [int(where[0]), int(where[1])])
    overhang = max(_raised_wall_angle(h, d, x, tolerance_mm),
                   _raised_wall_angle(h.T, d.T, y, tolerance_mm))
    return {"min_feature_mm": None if best[1] is None else float(best[0]),
            "where": best[1], "max_overhang_deg": float(overhang), "features": int(count)}


def _narrowest_run(disp: np.ndarray, coords: np.ndarray, tol: float, slope: float):
    """(width, (row, col) of the run's first point, number of runs) over the rows of ``disp``."""
    if disp.shape[1] < 2:
        return np.inf, None, 0
    dx = np.diff(coords)
    dd = np.diff(disp, axis=1)
    step = (np.abs(dd) > tol) & (np.abs(dd) > slope * np.abs(dx)[None, :])
    narrow = np.abs(dx) < 0.5 * np.median(np.abs(dx))
    if narrow.any():
        # A lattice with wall intervals (the mesh lattice: two vertices a wall_mm apart at
        # every module edge): only those are steps; a steep groove floor is not a wall.
        step &= narrow[None, :]
    best_width, best_where, count = np.inf, None, 0
    for row in np.flatnonzero(step.any(axis=1)):
        s = np.flatnonzero(step[row])           # step k lies between points k and k + 1
        # Neighbouring steps that climb (or fall) the same way are one wall over several
        # lattice intervals, not a feature of zero width between two walls.
        sign = np.sign(dd[row, s])
        new_wall = np.ones(len(s), dtype=bool)
        new_wall[1:] = (np.diff(s) > 1) | (sign[1:] != sign[:-1])
        wall_first = s[new_wall]
        wall_last = s[np.append(new_wall[1:], True)]
        if len(wall_first) < 2:
            continue
        first = wall_last[:-1] + 1              # a run starts after one wall ...
        last = wall_first[1:]                   # ... and ends where the next one begins
        widths = coords[last] - coords[first]
        count += len(widths)
        k = int(np.argmin(widths))
        if widths[k] < best_width:
            best_width, best_where = float(widths[k]), (int(row), int(first[k]))
    return best_width, best_where, count


def _raised_wall_angle(h: np.ndarray, d: np.ndarray, coords: np.ndarray, tol: float) -> float:
    """Steepest slope (degrees) of the lattice intervals that descend from a raised point."""
    if h.shape[1] < 2:
        return 0.0
    dx = np.abs(np.diff(coords))[None, :]
    dh = np.diff(h, axis=1)
    raised_left = d[:, :-1] > tol
    raised_right = d[:, 1:] > tol
    # Side walls of raised features: intervals leaving a raised point toward a lower one.
    sides = (raised_left & (dh < -tol)) | (raised_right & (dh > tol))
    if not sides.any():
        return 0.0
    angles = np.degrees(np.arctan2(np.abs(dh), np.broadcast_to(dx, dh.shape)))
    return float(angles[sides].max())


# -- shells -----------------------------------------------------------------------------------


def wall_thickness_mm(mesh: trimesh.Trimesh, points: np.ndarray, inward_dirs: np.ndarray
                      ) -> np.ndarray:
    """Distance from each surface point along its inward direction to the next surface.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    points : (k, 3) float
        Points on the surface.
    inward_dirs : (k, 3) float
        Inward directions (``-N``), need not be unit length.

    Returns
    -------
    (k,) float64
        Distance to the first hit farther than 1e-4 mm (the inner wall of a shell); ``inf``
        where the ray leaves the mesh without a hit.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    dirs = np.asarray(inward_dirs, dtype=np.float64).reshape(-1, 3)
    norms = np.linalg.norm(dirs, axis=1)
    out = np.full(len(points), np.inf)
    valid = norms > 0
    if not valid.any():
        return out
    dirs = np.where(valid[:, None], dirs / np.where(valid, norms, 1.0)[:, None], 0.0)
    index = np.flatnonzero(valid)
    locations, ray, _ = mesh.ray.intersects_location(points[index], dirs[index],
                                                     multiple_hits=True)
    if len(ray) == 0:
        return out
    ray = np.asarray(ray, dtype=np.int64)
    distance = np.einsum("ij,ij->i", np.asarray(locations) - points[index][ray], dirs[index][ray])
    ahead = distance > WALL_MIN_HIT_MM
    nearest = np.full(len(index), np.inf)
    np.minimum.at(nearest, ray[ahead], distance[ahead])
    out[index] = nearest
    return out
