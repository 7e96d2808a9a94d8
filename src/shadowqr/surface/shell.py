"""Thin shells: how deep the carving may go inward before the wall behind it (along -N, to
the next surface of the mesh) gets thinner than a minimum; ``check_inward`` names the worst
spot when a carving cuts deeper than allowed."""
from __future__ import annotations

import numpy as np
import trimesh

from ..datatypes import Frame, Heightfield

#: Hits closer than this (mm) to the start point are the start surface itself.
MIN_HIT_MM = 1e-4
#: The cosine between N and the inner wall's normal is floored at this when the minimum wall is
#: measured perpendicular to the inner wall (a grazing hit would otherwise ask for any depth).
MIN_OBLIQUITY = 0.5
#: Carving deeper than the limit by at most this (mm) is not reported (rounding of a clip).
TOLERANCE_MM = 1e-6

#: The fixes, each of which makes the shadow-line carving shallower: its depth grows with the
#: tangent of the light's elevation and with the black runs' length in mm.

FIX = ("try a lower --light-elevation, a smaller --module-size, another --at, or a smaller "
       "--min-wall")


def wall_behind_mm(mesh: trimesh.Trimesh, frame: Frame, field: Heightfield,
                   ignore_faces: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Thickness of the material behind each shading sample along ``-N``.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The (uncarved) model the field was sampled from.
    frame : Frame
    field : Heightfield
    ignore_faces : (f,) int, optional
        Faces never counted as the wall behind; default ``field.patch_faces`` (the surface the
        carving replaces, which the rays start on).

    Returns
    -------
    thickness : (H, W) float64
        Distance from the sample (on the original surface) along ``-N`` to the first other
        surface farther than 1e-4 mm; ``inf`` where the ray leaves the mesh without one.
    cosine : (H, W) float64
        ``|n . N|`` of the face hit (1 where nothing is hit): 1 for an inner wall parallel to
        the surface, small for a grazing hit.
    """
    x = np.asarray(field.sample_x_mm, dtype=np.float64)
    y = np.asarray(field.sample_y_mm, dtype=np.float64)
    h = np.asarray(field.heights_mm, dtype=np.float64)
    shape = h.shape
    gx, gy = np.meshgrid(x, y)
    points = frame.to_mesh(np.stack([gx.ravel(), gy.ravel(), h.ravel()], axis=1))
    normal = np.asarray(frame.normal, dtype=np.float64)
    normal = normal / np.linalg.norm(normal)
    thickness = np.full(len(points), np.inf)
    cosine = np.ones(len(points))
    finite = np.all(np.isfinite(points), axis=1)
    index = np.flatnonzero(finite)
    if len(index) == 0 or len(mesh.faces) == 0:
        return thickness.reshape(shape), cosine.reshape(shape)
    dirs = np.broadcast_to(-normal, (len(index), 3))
    locations, ray, tri = mesh.ray.intersects_location(points[index], dirs, multiple_hits=True)
    ray = np.asarray(ray, dtype=np.int64)
    tri = np.asarray(tri, dtype=np.int64)
    if len(ray):
        distance = (np.asarray(locations, dtype=np.float64) - points[index][ray]) @ -normal
        keep = distance > MIN_HIT_MM
        skip = field.patch_faces if ignore_faces is None else ignore_faces
        skip = np.asarray(skip, dtype=np.int64)
        if len(skip):
            ignored = np.zeros(len(mesh.faces), dtype=bool)
            ignored[skip] = True
            keep &= ~ignored[tri]
        ray, tri, distance = ray[keep], tri[keep], distance[keep]
        # Nearest hit of each ray: sort by (ray, distance), take the first of each ray.
        order = np.lexsort((distance, ray))
        ray, tri, distance = ray[order], tri[order], distance[order]
        first = np.ones(len(ray), dtype=bool)
        first[1:] = ray[1:] != ray[:-1]
        rays = index[ray[first]]
        thickness[rays] = distance[first]
        cosine[rays] = np.abs(np.asarray(mesh.face_normals)[tri[first]] @ normal)
    return thickness.reshape(shape), cosine.reshape(shape)


def inward_limit_mm(mesh: trimesh.Trimesh, frame: Frame, field: Heightfield, min_wall_mm: float,
                    perpendicular: bool = True) -> np.ndarray:
    """The deepest the carving may go inward at each shading sample.

    The wall behind a sample is measured along ``-N`` from the original surface to the next
    surface of the mesh (the inner wall of a shell; solid material far away counts as its
    distance), ignoring the region's own faces (``field.patch_faces``), which the carving
    replaces. Carving ``d`` mm inward leaves ``thickness - d`` mm along ``-N``.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The model the field was sampled from.
    frame : Frame
    field : Heightfield
    min_wall_mm : float
        Thinnest wall to leave behind the carving.
    perpendicular : bool
        Measure ``min_wall_mm`` perpendicular to the inner wall rather than along ``-N``: where
        the inner wall is tilted by ``a`` from the surface, ``min_wall / cos(a)`` is kept along
        ``-N`` (``cos a`` floored at 0.5). Identical for parallel walls, more conservative for
        tilted ones (a curved shell away from the region's centre).

    Returns
    -------
    (H, W) float64
        ``thickness - min_wall`` (mm, over the sample grid); ``inf`` where nothing is behind
        (an open mesh); negative where the wall is already thinner than ``min_wall_mm``.
    """
    thickness, cosine = wall_behind_mm(mesh, frame, field)
    min_wall = float(min_wall_mm)
    if perpendicular:
        reserve = min_wall / np.maximum(cosine, MIN_OBLIQUITY)
    else:
        reserve = np.full(thickness.shape, min_wall)
    return thickness - reserve


def limit_on_lattice(limit_samples: np.ndarray, field: Heightfield) -> np.ndarray:
    """The inward limit on the vertex lattice: the minimum over the (up to 2 x 2) shading
    samples around each lattice vertex (conservative).

    Parameters
    ----------
    limit_samples : (H, W) float
        From ``inward_limit_mm``.
    field : Heightfield

    Returns
    -------
    (Hv, Wv) float64
    """
    limit = np.asarray(limit_samples, dtype=np.float64)
    if limit.shape != field.heights_mm.shape:
        raise ValueError(f"limit {limit.shape} does not match the sample grid "
                         f"{field.heights_mm.shape}")
    cols = _bracketing(np.asarray(field.sample_x_mm, dtype=np.float64),
                       np.asarray(field.vertex_x_mm, dtype=np.float64))
    rows = _bracketing(np.asarray(field.sample_y_mm, dtype=np.float64),
                       np.asarray(field.vertex_y_mm, dtype=np.float64))
    out = None
    for r in rows:
        for c in cols:
            part = limit[np.ix_(r, c)]
            out = part if out is None else np.minimum(out, part)
    return out


def _bracketing(samples: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the sample just at or before and just after each point (clipped)."""
    n = len(samples)
    after = np.clip(np.searchsorted(samples, points, side="left"), 0, n - 1)
    before = np.clip(np.searchsorted(samples, points, side="right") - 1, 0, n - 1)
    return before, after


def check_inward(displacement: np.ndarray, limit: np.ndarray, frame: Frame, field: Heightfield,
                 min_wall_mm: float | None = None) -> str | None:
    """Whether a carving cuts deeper inward than the wall behind it allows.

    Parameters
    ----------
    displacement : (H, W) or (Hv, Wv) float
        Carved minus original height (+ = outward), on the sample grid
        (``Carving.displacement(field)``) or on the vertex lattice
        (``vertex_heights_mm - field.vertex_heights_mm``).
    limit : same shape
        ``inward_limit_mm`` (samples) or ``limit_on_lattice`` (lattice).
    frame : Frame
    field : Heightfield
    min_wall_mm : float, optional
        Only to name the minimum wall (and the wall thickness) in the message.

    Returns
    -------
    str or None
        A one-line message naming the worst spot (mesh coordinates, depth needed and allowed)
        and the fix, when some point is carved deeper than allowed (inward carving where the
        wall is already thinner than the minimum counts too); None otherwise.
    """
    d = np.asarray(displacement, dtype=np.float64)
    limit = np.asarray(limit, dtype=np.float64)
    if d.shape != limit.shape:
        raise ValueError(f"displacement {d.shape} and limit {limit.shape} differ")
    if d.shape == field.heights_mm.shape:
        xs, ys, heights = field.sample_x_mm, field.sample_y_mm, field.heights_mm
    elif d.shape == field.vertex_heights_mm.shape:
        xs, ys, heights = field.vertex_x_mm, field.vertex_y_mm, field.vertex_heights_mm
    else:
        raise ValueError(f"displacement {d.shape} matches neither the sample grid "
                         f"{field.heights_mm.shape} nor the lattice "
                         f"{field.vertex_heights_mm.shape}")
    depth = -d                                   # inward depth, mm
    allowed = np.maximum(limit, 0.0)             # an already thin wall: no inward carving
    excess = np.where(depth > TOLERANCE_MM, depth - allowed, -np.inf)
    excess = np.where(np.isnan(excess), -np.inf, excess)
    bad = excess > TOLERANCE_MM
    if not bad.any():
        return None
    r, c = np.unravel_index(int(np.argmax(excess)), excess.shape)
    where = frame.to_mesh(np.array([xs[c], ys[r], heights[r, c]]))
    spot = "(" + ", ".join(f"{v:.2f}" for v in where) + ")"
    count = int(bad.sum())
    unit = "sample" if d.shape == field.heights_mm.shape else "lattice point"
    if min_wall_mm is not None:
        wall = f", --min-wall {float(min_wall_mm):.2f} mm"
    else:
        wall = ""
    return (f"the carving would cut {depth[r, c]:.2f} mm into the wall at {spot}, where at most "
            f"{allowed[r, c]:.2f} mm is allowed ({count} {unit}{'s' if count != 1 else ''} too "
            f"deep{wall}); {FIX}")
