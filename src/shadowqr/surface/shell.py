"""Thin shells: how deep the carving may go inward before the wall behind it (along -N, to
the next surface of the mesh) gets thinner than a minimum; ``check_inward`` names the worst
spot when a carving cuts deeper than allowed."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from ..fabrication.printed import is_ideal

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


# -- the wall bound a carving is clamped at ------------------------------------------------------

def lays_lines(profile) -> bool:
    """Whether ``profile`` (a ``PrintProfile``) builds walls of extrusion lines: a printer whose
    steps show (``fabrication.printed.is_ideal`` is False), i.e. FDM."""
    return profile is not None and not is_ideal(profile)


def wall_reserve_mm(min_wall_mm: float, profile=None) -> float:
    """The wall to leave behind the carving: ``min_wall_mm``, for an FDM ``profile`` (a
    ``PrintProfile``) rounded up to whole lines of its ``line_mm``, at least one (a slicer lays a
    wall as whole lines: a fraction is dropped or over-extruded, not printed as the model says).
    """
    min_wall = float(min_wall_mm)
    if not lays_lines(profile):
        return min_wall
    line = float(profile.line_mm)
    return max(1, int(np.ceil(min_wall / line - 1e-9))) * line


@dataclass(frozen=True, eq=False)
class WallBound:
    """The wall behind a region's samples and what the carving must leave of it."""

    thickness: np.ndarray
    """(H, W) wall along ``-N`` (``wall_behind_mm``; inf where nothing is behind)."""
    cosine: np.ndarray
    """(H, W) ``|n . N|`` of the inner wall, floored at ``MIN_OBLIQUITY``."""
    reserve_mm: float
    """Wall to leave, perpendicular to the inner wall (``wall_reserve_mm``)."""
    line_mm: float | None
    """The FDM line width the reserve is a multiple of (None: any wall prints)."""

    @classmethod
    def measure(cls, mesh: trimesh.Trimesh, frame: Frame, field: Heightfield,
                min_wall_mm: float, profile=None) -> "WallBound":
        thickness, cosine = wall_behind_mm(mesh, frame, field)
        thickness.flags.writeable = False      # shared by every layout's judge: read only
        return cls(thickness=thickness, cosine=np.maximum(cosine, MIN_OBLIQUITY),
                   reserve_mm=wall_reserve_mm(min_wall_mm, profile),
                   line_mm=float(profile.line_mm) if lays_lines(profile) else None)

    @property
    def limit(self) -> np.ndarray:
        """(H, W) deepest inward cut (``inward_limit_mm`` with this reserve)."""
        return self.thickness - self.reserve_mm / self.cosine

    def thinnest_mm(self, min_wall_mm: float) -> float:
        """The report's ``thinnest_wall_behind_mm``: the least of ``inward_limit_mm`` (at
        ``min_wall_mm``) plus ``min_wall_mm``; inf where nothing is behind."""
        return float(np.min(self.thickness - float(min_wall_mm) / self.cosine)) + min_wall_mm

    def wall_left_mm(self, displacement: np.ndarray, lattice: np.ndarray | None = None,
                     field: Heightfield | None = None) -> float:
        """The thinnest wall (perpendicular to the inner wall) left behind a carving with
        ``displacement`` on the samples (and ``lattice`` displacement on ``field``'s vertex
        lattice, where the neighbouring samples' wall counts, as ``limit_on_lattice`` does)."""
        left = self._left(np.maximum(-np.asarray(displacement, dtype=np.float64), 0.0),
                          self.limit, self.cosine)
        if lattice is not None and field is not None:
            depth = np.maximum(-np.asarray(lattice, dtype=np.float64), 0.0)
            left = min(left, self._left(depth, limit_on_lattice(self.limit, field),
                                        limit_on_lattice(self.cosine, field)))
        return left

    def _left(self, depth: np.ndarray, limit: np.ndarray, cosine: np.ndarray) -> float:
        # reserve + slack * cos is (thickness - depth) * cos at a sample, exactly the reserve
        # where the carving was clamped at the bound.
        left = self.reserve_mm + (limit - depth) * cosine
        left = left[np.isfinite(left)]
        return float(left.min()) if left.size else float("inf")


@dataclass(frozen=True)
class Clamp:
    """What clamping a carving's inward cut at the wall bound changed."""

    samples: int
    """Shading samples that were cut deeper than the bound (raised to it)."""
    lattice_points: int
    """Mesh lattice vertices likewise."""
    cut_mm: float
    """The cut asked for where it overshot the bound most (0 when nothing was clamped)."""
    allowed_mm: float
    """The bound there."""
    where: tuple
    """Mesh coordinates of that spot."""
    deepest_mm: float
    """The deepest cut asked for anywhere (what a wall must take, plus the reserve)."""


def clamp_heights(heights: np.ndarray, original: np.ndarray, limit: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``heights`` raised where they cut deeper below ``original`` than ``limit`` allows (a
    negative limit: no inward cut at all), and the (bool) points raised by more than
    ``TOLERANCE_MM``."""
    h = np.asarray(heights, dtype=np.float64)
    floor = np.asarray(original, dtype=np.float64) - np.maximum(limit, 0.0)
    floor = np.where(np.isnan(floor), -np.inf, floor)
    return np.maximum(h, floor), h < floor - TOLERANCE_MM


def clamp_carving(sample_h: np.ndarray, vertex_h: np.ndarray, bound: WallBound, frame: Frame,
                  field: Heightfield) -> tuple[np.ndarray, np.ndarray, Clamp]:
    """The sample and lattice heights of a carving clamped at ``bound`` and what changed."""
    limit = bound.limit
    samples, hit = clamp_heights(sample_h, field.heights_mm, limit)
    vertices, hit_v = clamp_heights(vertex_h, field.vertex_heights_mm,
                                    limit_on_lattice(limit, field))
    depth = field.heights_mm - np.asarray(sample_h, dtype=np.float64)
    deepest = float(max(0.0, depth.max(initial=0.0)))
    if not hit.any():
        return samples, vertices, Clamp(int(hit.sum()), int(hit_v.sum()), 0.0, 0.0, (),
                                        deepest)
    excess = np.where(hit, depth - np.maximum(limit, 0.0), -np.inf)
    r, c = np.unravel_index(int(np.argmax(excess)), excess.shape)
    where = frame.to_mesh(np.array([field.sample_x_mm[c], field.sample_y_mm[r],
                                    field.heights_mm[r, c]]))
    return samples, vertices, Clamp(
        samples=int(hit.sum()), lattice_points=int(hit_v.sum()), cut_mm=float(depth[r, c]),
        allowed_mm=float(max(limit[r, c], 0.0)), where=tuple(round(float(v), 2) for v in where),
        deepest_mm=deepest)


def clamped_message(clamp: Clamp, bound: WallBound, why: str, rise_mm: float,
                    max_height_mm: float) -> str:
    """One line: the clamped carving does not read (``why``), with the numbers and the fixes."""
    spot = "(" + ", ".join(f"{v:.2f}" for v in clamp.where) + ")"
    if bound.line_mm is not None:
        kept = f"{bound.reserve_mm:.2f} mm wall ({int(round(bound.reserve_mm / bound.line_mm))} " \
               f"lines of {bound.line_mm:g} mm, --min-wall)"
        need = bound.line_mm * np.ceil((clamp.deepest_mm + bound.reserve_mm) / bound.line_mm
                                       - 1e-9)
    else:
        kept = f"{bound.reserve_mm:.2f} mm wall (--min-wall)"
        need = np.ceil((clamp.deepest_mm + bound.reserve_mm) * 10.0 - 1e-6) / 10.0
    if rise_mm >= max_height_mm - 0.05:
        height = f", or a larger --max-height (it rises {rise_mm:.2f} mm, at the " \
                 f"{max_height_mm:g} mm cap)"
    else:
        height = f" (its rise, {rise_mm:.2f} mm, is within --max-height {max_height_mm:g} mm)"
    return (f"the carving would cut {clamp.cut_mm:.2f} mm into the wall at {spot}, where at most "
            f"{clamp.allowed_mm:.2f} mm leaves the {kept}; clamped there "
            f"({clamp.samples} sample{'s' if clamp.samples != 1 else ''}) it would not read: "
            f"{why}; it needs a wall of {need:.2f} mm here{height}, or "
            f"{FIX.removeprefix('try ')}")
