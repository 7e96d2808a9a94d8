"""One diffuse bounce off the lit module walls: the inner reflections of paper §5.4.

Eq. 2 has no inter-reflection term, yet a wall facing the light brightens the lower floor in
front of it. The model (lit part of a wall, view factor, reach) is in docs/method/shading.md.
"""
from __future__ import annotations

import numpy as np

from .heightfield import SampleGrid

__all__ = ["wall_bounce", "wall_view"]


def wall_view(x: float, h, half_width: float):
    """View factor from a floor point to a vertical rectangle in front of it.

    Parameters
    ----------
    x : float
        Distance from the point to the wall (mm), ``> 0``.
    h : float or ndarray of float
        Height of the rectangle's top above the point (mm); its bottom is at the point's
        height.
    half_width : float
        Half the rectangle's width (mm), centred on the point.

    Returns
    -------
    float or ndarray
        The differential-area-to-rectangle factor, twice the one-sided one;
        ``(1 - x / sqrt(x^2 + h^2)) / 2`` for an infinitely wide wall.
    """
    r = np.sqrt(x * x + h * h)
    return (np.arctan(half_width / x) - x / r * np.arctan(half_width / r)) / np.pi


def _lit_walls(g: np.ndarray, smooth: np.ndarray, slope: float, grid: SampleGrid):
    """The walls of ``g`` (light arriving along rows from the high-index side).

    Returns ``(borders, top, bottom, lit)``: the border columns, the wall's top (the higher
    module, on the low-index side), the bottom of its lit part (the floor, or the shadow line
    of everything toward the light) and whether a lit part stands above the threshold.
    """
    s = grid.samples_per_module
    dx = grid.spacing_mm
    width = g.shape[1]
    # Shadow line height at border b: max over samples j >= b of h_j - (j + 0.5 - b) dx slope.
    reduced = g - (np.arange(width) + 0.5) * dx * slope
    ahead = np.maximum.accumulate(reduced[:, ::-1], axis=1)[:, ::-1]
    borders = np.arange(s, width, s)
    top = g[:, borders - 1]
    bottom = np.maximum(g[:, borders], ahead[:, borders] + borders * dx * slope)
    lit = (top > bottom + grid.wall_threshold_mm) & ~smooth[:, borders // s - 1]
    return borders, top, bottom, lit


def _bounce_along_rows(g: np.ndarray, smooth: np.ndarray, comp: float, lz: float,
                       grid: SampleGrid, reach: int) -> np.ndarray:
    """Bounce onto ``g`` from walls lit by the light's in-plane component ``comp`` along
    rows, the light arriving from the high-index side."""
    dx = grid.spacing_mm
    half_width = 0.5 * grid.samples_per_module * dx  # one module's wall, seen from its middle
    slope = lz / abs(comp)
    width = g.shape[1]
    borders, top, bottom, lit = _lit_walls(g, smooth, slope, grid)
    acc = np.zeros_like(g)
    blocked = np.zeros_like(lit)
    for k in range(reach):
        # Walls whose k-th sample in front still lies on the grid (distinct columns).
        inside = borders + k < width
        if not inside.any():
            break
        cols = borders[inside] + k
        floor = g[:, cols]
        blocked[:, inside] |= floor >= top[:, inside]  # behind a higher sample: no wall seen
        x = (k + 0.5) * dx
        a = np.maximum(bottom[:, inside] - floor, 0.0)
        b = np.maximum(top[:, inside] - floor, 0.0)
        view = wall_view(x, b, half_width) - wall_view(x, a, half_width)
        seen = lit[:, inside] & ~blocked[:, inside]
        acc[:, cols] += np.where(seen, view, 0.0) * abs(comp)
    return acc


def wall_bounce(h: np.ndarray, l: np.ndarray, grid: SampleGrid,
                reach_modules: float) -> np.ndarray:
    """``sum_walls (n_w . l) F`` per sample: one bounce per unit ``I_d`` and wall albedo.

    Parameters
    ----------
    h : (H, W) ndarray of float
        Checked heights (mm).
    l : (3,) ndarray of float
        Unit light, frame coordinates, ``z > 0``.
    grid : SampleGrid
    reach_modules : float
        How far in front of a wall its bounce is gathered, in modules.

    Returns
    -------
    (H, W) float64, 0 on a surface without walls facing the light.
    """
    s = grid.samples_per_module
    reach = int(round(reach_modules * s))
    out = np.zeros_like(h)
    if reach < 1:
        return out
    across_cols = grid.column_continuity(h)
    across_rows = grid.column_continuity(h.T).T
    for axis, comp in ((0, float(l[0])), (1, float(l[1]))):
        if abs(comp) < 1e-9:
            continue
        # Work on rows with the light arriving from the high-index side.
        g = h if axis == 0 else h.T
        smooth = np.repeat(across_cols if axis == 0 else across_rows.T, s, axis=0)
        if comp < 0:
            g, smooth = g[:, ::-1], smooth[:, ::-1]
        acc = _bounce_along_rows(g, smooth, comp, float(l[2]), grid, reach)
        if comp < 0:
            acc = acc[:, ::-1]
        out += acc if axis == 0 else acc.T
    return out
