"""The placement search's coarse surface: heights from rays cast onto a grid, read back
bilinearly, with engraved or embossed features filled as the pipeline fills them."""
from __future__ import annotations

import math

import numpy as np

from ..errors import PlacementError
from ..surface import sampling

#: Steps (height jumps between neighbouring coarse cells steeper by this slope than the faces
#: hit there) enclose features the coarse tier fills, as the pipeline fills them.
STEP_SLOPE = 1.0


class FramePatch:
    """Heights of a surface in another frame with the same origin and normal (a turned
    square): a point's height along N does not depend on the in-plane axes."""

    def __init__(self, surface, frame):
        self.surface = surface
        self.frame = frame

    def heights_at(self, x_mm, y_mm):
        x = np.asarray(x_mm, dtype=np.float64).ravel()
        y = np.asarray(y_mm, dtype=np.float64).ravel()
        pts = self.frame.origin + x[:, None] * self.frame.u + y[:, None] * self.frame.v
        local = self.surface.frame.to_frame(pts)
        return self.surface.heights_at(local[:, 0], local[:, 1])

    @staticmethod
    def many(surface, frames, gx, gy) -> list[np.ndarray]:
        """Heights on the grid ``gx, gy`` of each of ``frames``, in one query."""
        x, y = gx.ravel(), gy.ravel()
        pts = np.concatenate([f.origin + x[:, None] * f.u + y[:, None] * f.v for f in frames])
        local = surface.frame.to_frame(pts)
        h = surface.heights_at(local[:, 0], local[:, 1])
        return [part.reshape(gx.shape) for part in np.split(h, len(frames))]


class GridSurface:
    """Heights over a frame's plane sampled on a regular grid, read back bilinearly."""

    def __init__(self, frame, coords: np.ndarray, grid: np.ndarray, faces: np.ndarray):
        self.frame = frame
        self.coords = coords
        self.step = coords[1] - coords[0]
        self.grid = grid
        self.faces = faces

    @classmethod
    def from_rays(cls, model, frame, radius_mm: float, step_mm: float) -> "GridSurface":
        """The first surface met along -N by rays from ``2 * radius_mm`` above the frame's
        plane, on a grid over the disc of ``radius_mm``; PlacementError where one misses."""
        n = int(math.ceil(2.0 * radius_mm / step_mm)) + 1
        coords = np.linspace(-radius_mm, radius_mm, n)
        gx, gy = np.meshgrid(coords, coords)
        inside = np.flatnonzero(np.hypot(gx, gy).ravel() <= radius_mm)
        starts = frame.to_mesh(np.stack([gx.ravel()[inside], gy.ravel()[inside],
                                         np.full(len(inside), 2.0 * radius_mm)], axis=1))
        down = np.repeat(-frame.normal[None], len(starts), axis=0)
        faces, rays, locations = model.ray.intersects_id(starts, down, multiple_hits=False,
                                                         return_locations=True)
        if len(rays) == 0:
            raise PlacementError("the surface has a gap under the region")
        # NaN where a ray misses (off the model's edge): heights read there are NaN, and the
        # azimuths whose square needs them are skipped, as the pipeline skips them.
        h = np.full(gx.size, np.nan)
        h[inside[rays]] = (locations - frame.origin) @ frame.normal
        # The slope each hit face allows (a jump beyond it between neighbours is a step).
        cosine = np.clip(np.abs(np.asarray(model.face_normals)[faces] @ frame.normal), 0.05, 1.0)
        slope = np.full(gx.size, np.inf)
        slope[inside[rays]] = np.sqrt(1.0 - cosine ** 2) / cosine
        h, plain = fill_features(h.reshape(gx.shape), slope.reshape(gx.shape),
                                  coords[1] - coords[0])
        surface = cls(frame, coords, h, np.unique(faces))
        surface.top = 2.0 * radius_mm
        # Where the point sits in a filled feature (a letter's floor), the nearest cell of the
        # surface around it: a better seed (the pipeline grows its patch from the seed face).
        hits = np.full((gx.size, 3), np.nan)
        hits[inside[rays]] = locations
        centre = np.unravel_index(int(np.argmin(np.hypot(gx, gy))), gx.shape)
        surface.seed = None
        if not plain[centre] and plain.any():
            r, c = np.nonzero(plain)
            k = int(np.argmin((r - centre[0]) ** 2 + (c - centre[1]) ** 2))
            surface.seed = hits.reshape(gx.shape + (3,))[r[k], c[k]]
        return surface

    def heights_at(self, x_mm, y_mm):
        from scipy.ndimage import map_coordinates
        x = (np.asarray(x_mm, dtype=np.float64).ravel() - self.coords[0]) / self.step
        y = (np.asarray(y_mm, dtype=np.float64).ravel() - self.coords[0]) / self.step
        return map_coordinates(self.grid, [y, x], order=1, mode="nearest", prefilter=False)


def fill_features(h: np.ndarray, slope: np.ndarray, step: float) -> np.ndarray:
    """Engraved or embossed features enclosed by steps (lettering on a face) replaced by the
    harmonic interpolation of the surface around them, as ``sampling.SurfacePatch`` fills them
    for the pipeline. A step is a jump between neighbouring heights that the faces hit there
    do not explain: more than ``(their slope + STEP_SLOPE) * step``; the surface is what the
    disc's rim reaches without crossing one. NaN (no surface) stays NaN. Returns the heights
    and the mask of that surface."""
    from scipy import ndimage

    finite = np.isfinite(h)
    with np.errstate(invalid="ignore"):
        allow_x = (np.maximum(slope[:, 1:], slope[:, :-1]) + STEP_SLOPE) * step
        allow_y = (np.maximum(slope[1:, :], slope[:-1, :]) + STEP_SLOPE) * step
        jump_x = np.abs(np.diff(h, axis=1)) > allow_x
        jump_y = np.abs(np.diff(h, axis=0)) > allow_y
    if not (jump_x.any() or jump_y.any()):
        return h, finite
    steps = np.zeros(h.shape, dtype=bool)
    steps[:, 1:] |= jump_x
    steps[:, :-1] |= jump_x
    steps[1:, :] |= jump_y
    steps[:-1, :] |= jump_y
    plain = finite & ~steps
    labels, _ = ndimage.label(plain)
    # The rim: plain cells next to no-surface (outside the disc, off the model) or the border.
    edge = ~ndimage.binary_erosion(finite, border_value=0)
    outer = np.unique(labels[edge & plain])
    surface = plain & np.isin(labels, outer[outer > 0])
    unknown = finite & ~surface
    if not unknown.any() or not surface.any():
        return h, surface
    # Laplace needs every neighbour finite: give the no-surface cells their nearest surface
    # value first (they stay NaN in the result).
    index = ndimage.distance_transform_edt(~surface, return_distances=False, return_indices=True)
    values = h[tuple(index)]
    values[unknown] = sampling.harmonic_fill(np.where(unknown, 0.0, values), unknown)
    return np.where(finite, values, np.nan), surface
