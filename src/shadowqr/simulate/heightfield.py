"""The height-field surface the light terms share: its sample grid, the input checks, the
per-module normals and which module borders are walls (see docs/method/shading.md)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["SampleGrid", "check_heights", "unit_light", "module_normals"]


@dataclass(frozen=True)
class SampleGrid:
    """Geometry of the sample grid: spacing, module size and the wall threshold."""

    spacing_mm: float
    """Sample spacing ``dx`` (mm), the same along rows and columns."""
    samples_per_module: int
    """``s``: modules are ``s x s`` sample blocks."""
    wall_threshold_mm: float
    """A module border whose sides, extrapolated to it, disagree by more than this is a wall."""

    def column_continuity(self, h: np.ndarray) -> np.ndarray:
        """Continuity of the borders between column-modules of ``h``.

        Each module is extrapolated linearly from its two outermost samples to the border (the
        one-sided slope the normals use); the border is continuous when the two extrapolated
        edges agree within ``wall_threshold_mm`` along all of it.

        Parameters
        ----------
        h : (H, W) ndarray of float
            Heights (mm), ``H`` and ``W`` multiples of ``s``.

        Returns
        -------
        (H/s, W/s - 1) bool
            True where the border between modules ``(i, j)`` and ``(i, j + 1)`` is continuous.
        """
        s = self.samples_per_module
        H, W = h.shape
        b = np.arange(s, W, s)
        if s < 2 or b.size == 0:
            return np.zeros((H // s, b.size), dtype=bool)
        e_left = 1.5 * h[:, b - 1] - 0.5 * h[:, b - 2]
        e_right = 1.5 * h[:, b] - 0.5 * h[:, b + 1]
        mismatch = np.abs(e_left - e_right).reshape(H // s, s, b.size).max(axis=1)
        return mismatch <= self.wall_threshold_mm


def check_heights(heights_mm, samples_per_module: int) -> np.ndarray:
    """Heights as a float64 array, checked.

    Parameters
    ----------
    heights_mm : (H, W) array_like of float
        Heights (mm); ``H`` and ``W`` multiples of ``samples_per_module``, all finite.
    samples_per_module : int

    Returns
    -------
    (H, W) float64

    Raises
    ------
    ValueError
        On a wrong shape or a non-finite height.
    """
    h = np.asarray(heights_mm, dtype=np.float64)
    s = samples_per_module
    if h.ndim != 2 or h.shape[0] == 0 or h.shape[1] == 0:
        raise ValueError(f"heights must be a non-empty 2-D array, got shape {h.shape}")
    if h.shape[0] % s or h.shape[1] % s:
        raise ValueError(f"heights shape {h.shape} is not a multiple of "
                         f"samples_per_module={s}")
    if not np.all(np.isfinite(h)):
        raise ValueError("heights contain NaN or infinity")
    return h


def unit_light(light_frame) -> np.ndarray:
    """The light direction normalised (a unit vector is returned bit for bit as given).

    Parameters
    ----------
    light_frame : (3,) array_like of float
        Toward the light, frame coordinates (u, v, N).

    Returns
    -------
    (3,) float64 unit vector with ``z > 0``.

    Raises
    ------
    ValueError
        For a zero or non-finite vector, or a light from below the surface.
    """
    l = np.asarray(light_frame, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(l))
    if not (n > 0 and math.isfinite(n)):
        raise ValueError(f"light direction must be a non-zero vector, got {light_frame}")
    if abs(n - 1.0) > 1e-12:
        l = l / n
    if not l[2] > 0:
        raise ValueError(f"light must come from above the surface (z > 0), got {light_frame}")
    return l


def module_normals(h: np.ndarray, grid: SampleGrid) -> np.ndarray:
    """Unit normals from the height gradient taken within each module block only.

    Parameters
    ----------
    h : (H, W) ndarray of float
        Checked heights (mm).
    grid : SampleGrid

    Returns
    -------
    (H, W, 3) float64
        ``(-dh/dx, -dh/dy, 1) / norm`` in frame coordinates; ``np.gradient`` per ``s x s``
        block (one-sided at block borders), so a step does not tilt its border samples.
    """
    H, W = h.shape
    s = grid.samples_per_module
    if s == 1:
        gx = np.zeros_like(h)
        gy = np.zeros_like(h)
    else:
        blocks = h.reshape(H // s, s, W // s, s)
        gy, gx = np.gradient(blocks, grid.spacing_mm, axis=(1, 3))
        gx = gx.reshape(H, W)
        gy = gy.reshape(H, W)
    n = np.empty((H, W, 3))
    inv = 1.0 / np.sqrt(1.0 + gx * gx + gy * gy)
    n[..., 0] = -gx * inv
    n[..., 1] = -gy * inv
    n[..., 2] = inv
    return n
