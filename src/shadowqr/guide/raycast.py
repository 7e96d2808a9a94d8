"""Orthographic ray-cast views of a mesh for the scan guide (trimesh's ray casting through
embree), shaded by the design lamp with its cast shadows, so the carved code shows."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from ..surface import orient

#: Share of the brightness from the sky (everywhere), the lamp (lit faces, with shadows) and a
#: soft light from the viewer (so faces the lamp misses still show their shape).
AMBIENT, LAMP, FILL = 0.18, 0.62, 0.32
#: Base colour of the part (a light grey-beige, like a plain print).
PART_RGB = np.array([0.93, 0.90, 0.84])


@dataclass(frozen=True)
class View:
    """An orthographic camera: it sits along ``toward`` and looks along ``-toward``."""

    toward: np.ndarray
    """(3,) unit, model coordinates: from the scene toward the camera."""
    right: np.ndarray
    """(3,) unit: the image's +x."""
    up: np.ndarray
    """(3,) unit: the image's +y (the model's +Z projected, +Y when looking along Z)."""

    @classmethod
    def looking_from(cls, toward, up=None) -> "View":
        """A view from ``toward``; ``up`` defaults to the model's +Z (``orient.reference_axes``)."""
        toward = np.asarray(toward, dtype=np.float64)
        toward = toward / np.linalg.norm(toward)
        if up is None:
            right, up = orient.reference_axes(toward)
        else:
            up = np.asarray(up, dtype=np.float64)
            up = up - (up @ toward) * toward
            up = up / np.linalg.norm(up)
            right = np.cross(up, toward)
        return cls(toward=toward, right=right, up=up)

    def project(self, points) -> np.ndarray:
        """(k, 3) model coordinates -> (k, 2) image-plane coordinates in mm."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return np.stack([points @ self.right, points @ self.up], axis=-1)


def visible_fraction(mesh: trimesh.Trimesh, points: np.ndarray, toward: np.ndarray,
                     lift_mm: float) -> float:
    """Share of ``points`` (lifted ``lift_mm`` off the surface along ``toward``) from which
    a ray toward the camera escapes the mesh."""
    toward = np.asarray(toward, dtype=np.float64)
    origins = np.asarray(points, dtype=np.float64) + lift_mm * toward
    hit = mesh.ray.intersects_any(origins, np.broadcast_to(toward, origins.shape))
    return float(1.0 - np.mean(hit))


def render(mesh: trimesh.Trimesh, view: View, lamp: np.ndarray, bounds: np.ndarray,
           pixels: int, *, lamp_gain: float = LAMP,
           fill: float = FILL) -> tuple[np.ndarray, tuple]:
    """(H, W, 4) RGBA float image of ``mesh`` over the image-plane ``bounds`` ((2, 2):
    [[x0, y0], [x1, y1]] in mm; ``pixels`` along the longer side), transparent where it
    misses, and the extent (left, right, bottom, top) it covers, for ``imshow``. ``lamp_gain``
    and ``fill`` weigh the lamp and the light from the viewer (see ``AMBIENT``)."""
    (x0, y0), (x1, y1) = bounds
    step = max(x1 - x0, y1 - y0) / pixels
    xs = x0 + step * (np.arange(int(np.ceil((x1 - x0) / step))) + 0.5)
    ys = y1 - step * (np.arange(int(np.ceil((y1 - y0) / step))) + 0.5)
    gx, gy = np.meshgrid(xs, ys)
    far = float(np.abs(mesh.vertices @ view.toward).max()) + 10.0
    origins = (gx.reshape(-1, 1) * view.right + gy.reshape(-1, 1) * view.up
               + far * view.toward)
    directions = np.broadcast_to(-view.toward, origins.shape)
    where, index_ray, index_tri = mesh.ray.intersects_location(origins, directions,
                                                               multiple_hits=False)
    grey = _shade(mesh, where, index_tri, view, lamp, lamp_gain, fill)
    image = np.zeros((gx.size, 4))
    image[index_ray, :3] = grey[:, None] * PART_RGB
    image[index_ray, 3] = 1.0
    extent = (x0, x0 + step * len(xs), y1 - step * len(ys), y1)
    return image.reshape(gx.shape + (4,)), extent


def _shade(mesh: trimesh.Trimesh, where: np.ndarray, faces: np.ndarray, view: View,
           lamp: np.ndarray, lamp_gain: float, fill_gain: float) -> np.ndarray:
    """Grey level of each hit: sky, the lamp unless something shadows it, a light from the
    viewer; flat per face, so the carved walls stay crisp."""
    normals = mesh.face_normals[faces]
    lamp_cos = np.clip(normals @ lamp, 0.0, None)
    lit = lamp_cos > 0
    # Start the shadow ray a little off the surface so it does not hit its own face.
    starts = where[lit] + 1e-3 * normals[lit] + 1e-3 * lamp
    shadowed = np.zeros(len(faces), dtype=bool)
    if lit.any():
        shadowed[lit] = mesh.ray.intersects_any(starts, np.broadcast_to(lamp, starts.shape))
    lamp_term = np.where(shadowed, 0.0, lamp_cos)
    fill = np.clip(normals @ view.toward, 0.0, None)
    return np.clip(AMBIENT + lamp_gain * lamp_term + fill_gain * fill, 0.0, 1.0)
