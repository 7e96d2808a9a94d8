"""Generated thin-walled test shells (nothing read from disk).

``thin_vase``: a vase of revolution with an open top, as one watertight solid: outer surface,
inner surface (the exact offset of the outer profile by ``wall_mm`` along its inward normal, so
the wall measured along -N is ``wall_mm`` everywhere on the side), a solid bottom and a rim.
"""
from __future__ import annotations

import numpy as np
import trimesh


def vase_profile(z, radius_mm=30.0, amplitude_mm=5.0, height_mm=80.0, waves=1.0):
    """Outer radius r(z) and its derivative dr/dz of the vase."""
    z = np.asarray(z, dtype=np.float64)
    k = 2.0 * np.pi * waves / height_mm
    return radius_mm + amplitude_mm * np.sin(k * z), amplitude_mm * k * np.cos(k * z)


def thin_vase(wall_mm: float = 2.0, radius_mm: float = 30.0, amplitude_mm: float = 5.0,
              height_mm: float = 80.0, waves: float = 1.0, bottom_mm: float | None = None,
              segments: int = 180, rings: int = 120) -> trimesh.Trimesh:
    """A watertight, consistently wound thin-walled vase, axis +z, base on z = 0, open top.

    Parameters
    ----------
    wall_mm : float
        Side wall thickness, measured along the outer surface's inward normal.
    radius_mm, amplitude_mm, height_mm, waves : float
        Outer profile ``r(z) = radius + amplitude * sin(2 pi waves z / height)``.
    bottom_mm : float, optional
        Thickness of the solid bottom (default ``wall_mm``).
    segments : int
        Vertices around each ring.
    rings : int
        Rings along the height, on each of the outer and inner surfaces.
    """
    bottom_mm = wall_mm if bottom_mm is None else float(bottom_mm)
    if not 0 < wall_mm < radius_mm - amplitude_mm:
        raise ValueError("the wall must be thinner than the smallest radius")
    theta = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    cos, sin = np.cos(theta), np.sin(theta)
    # Outer profile, rings from z = 0 to z = height.
    z_out = np.linspace(0.0, height_mm, rings)
    r_out, _ = vase_profile(z_out, radius_mm, amplitude_mm, height_mm, waves)
    # Inner profile: the outer curve offset by wall_mm along the inward normal (-1, r') / s,
    # computed densely, then resampled at evenly spaced heights from the floor to its top.
    zd = np.linspace(0.0, height_mm, 20 * rings)
    rd, slope = vase_profile(zd, radius_mm, amplitude_mm, height_mm, waves)
    norm = np.sqrt(1.0 + slope ** 2)
    r_off = rd - wall_mm / norm
    z_off = zd + wall_mm * slope / norm
    if np.any(np.diff(z_off) <= 0):
        raise ValueError("the wall is too thick for this profile's curvature")
    z_in = np.linspace(bottom_mm, z_off[-1], rings)
    if z_in[0] < z_off[0]:
        raise ValueError("bottom_mm must exceed the offset profile's start height")
    r_in = np.interp(z_in, z_off, r_off)

    def ring_points(r, z):
        return np.stack([np.outer(r, cos), np.outer(r, sin),
                         np.repeat(z[:, None], segments, axis=1)], axis=-1).reshape(-1, 3)

    outer = ring_points(r_out, z_out)
    inner = ring_points(r_in, z_in)
    n_out = len(outer)
    vertices = np.vstack([outer, inner, [[0.0, 0.0, 0.0]], [[0.0, 0.0, bottom_mm]]])
    c_bottom, c_floor = len(vertices) - 2, len(vertices) - 1
    j = np.arange(segments)
    jn = (j + 1) % segments

    def band(lower, upper):
        """Quads between two rings (vertex id arrays), facing outward for ccw rings."""
        return np.concatenate([np.stack([lower[j], lower[jn], upper[jn]], 1),
                               np.stack([lower[j], upper[jn], upper[j]], 1)])

    def ring(base, index):
        return base + index * segments + j

    faces = []
    for i in range(rings - 1):
        faces.append(band(ring(0, i), ring(0, i + 1)))                       # outer, outward
        faces.append(band(ring(n_out, i), ring(n_out, i + 1))[:, ::-1])      # inner, inward
    faces.append(band(ring(0, rings - 1), ring(n_out, rings - 1)))            # rim
    outer0 = ring(0, 0)
    faces.append(np.stack([np.full(segments, c_bottom), outer0[jn], outer0[j]], 1))  # -z
    inner0 = ring(n_out, 0)
    faces.append(np.stack([np.full(segments, c_floor), inner0[j], inner0[jn]], 1))   # +z
    mesh = trimesh.Trimesh(vertices=vertices, faces=np.concatenate(faces), process=False)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def region(mesh, at, total, module_mm, s=5):
    """(frame, patch, field, light_axis) of a region of ``total`` modules at ``at``: what the
    shell tests carve on."""
    from shadowqr.surface import orient, sampling

    half = 0.5 * total * module_mm
    origin, face = orient.snap_to_surface(mesh, at, module_mm)
    frame, axis = orient.make_frame(origin, orient.region_normal(mesh, origin, face, half), 90.0)
    patch = sampling.SurfacePatch(mesh, frame, half, face, margin_mm=0.1)
    return frame, patch, sampling.sample(patch, total, module_mm, s, 0.02), axis
