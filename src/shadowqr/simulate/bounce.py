"""One diffuse bounce off the lit module walls: the inner reflections of paper §5.4.

Eq. 2 has no inter-reflection term, yet a wall facing the light brightens the lower floor in
front of it. The model (lit part of a wall, view factor, reach) is in docs/method/shading.md.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from .heightfield import SampleGrid, module_normals

__all__ = ["wall_bounce", "wall_view", "strip_view", "facing_strip_view"]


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


def strip_view(x: float, h, y0, y1):
    """View factor from a floor point to the part ``y0 .. y1`` (lateral, mm from the point)
    of a vertical rectangle at distance ``x`` whose top is ``h`` above the point (bottom at
    the point's height); ``wall_view(x, h, w) = strip_view(x, h, -w, w)``."""
    r = np.sqrt(x * x + h * h)

    def one_sided(w):
        return (np.arctan(w / x) - x / r * np.arctan(w / r)) / (2.0 * np.pi)

    return one_sided(y1) - one_sided(y0)


def facing_strip_view(x: float, h, y0, y1):
    """As :func:`strip_view` for a point whose surface faces the wall (normal toward it):
    the element-to-parallel-rectangle factor (its corner at the point's foot on the wall)."""
    b = h / x

    def one_sided(w):
        a = w / x
        qa, qb = np.sqrt(1.0 + a * a), np.sqrt(1.0 + b * b)
        return (a / qa * np.arctan(b / qa) + b / qb * np.arctan(a / qb)) / (2.0 * np.pi)

    return one_sided(y1) - one_sided(y0)


#: Height step (mm) of the tabulated strip factors; linear interpolation between entries is
#: within 1e-4 of the exact factor at the sample spacings used (docs/method/shading.md).
TABLE_STEP_MM = 0.004


@functools.lru_cache(maxsize=16)
def _strip_tables(dx: float, reach: int, entries: int) -> tuple[np.ndarray, np.ndarray]:
    """(reach, 2 reach + 1, entries + 1) strip factors (floor-facing, wall-facing) at distance
    ``(k + 1/2) dx``, lateral strip ``j``, and wall top ``i * TABLE_STEP_MM`` above the point."""
    k = np.arange(reach)[:, None, None]
    j = np.arange(-reach, reach + 1)[None, :, None]
    h = np.arange(entries + 1)[None, None, :] * TABLE_STEP_MM
    x, y0, y1 = (k + 0.5) * dx, (j - 0.5) * dx, (j + 0.5) * dx
    return strip_view(x, h, y0, y1), facing_strip_view(x, h, y0, y1)


def _tabulated(table: np.ndarray, k: int, j: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``table[k, j]`` at heights ``h`` (mm, within the table)."""
    t = h / TABLE_STEP_MM
    i = np.minimum(t.astype(np.int64), table.shape[2] - 2)
    f = t - i
    row = table[k]
    return row[j, i] * (1.0 - f) + row[j, i + 1] * f


def _bounce_along_rows(g: np.ndarray, smooth: np.ndarray, tilt: np.ndarray, comp: float,
                       lz: float, grid: SampleGrid, reach: int) -> np.ndarray:
    """Bounce onto ``g`` from walls lit by the light's in-plane component ``comp`` along
    rows, the light arriving from the high-index side.

    A floor sample sees the wall of its own sample row and of the rows up to ``reach`` to
    either side, each a strip one sample wide with its own lit part (a lit trench several
    modules long lights its floor from all of its length, not one module's width). ``tilt``
    is ``(n_z, n_w)`` per sample: the normal's components along N and toward the walls (low
    index); the view factor is linear in the normal, and a floor sloping up away from the
    wall (a carving rate) sees it better. The lateral component is left out (it cancels
    for a wall symmetric about the point)."""
    dx = grid.spacing_mm
    slope = lz / abs(comp)
    height, width = g.shape
    borders, top, bottom, lit = _lit_walls(g, smooth, slope, grid)
    pad = ((reach, reach), (0, 0))
    top_p, bottom_p = np.pad(top, pad), np.pad(bottom, pad)
    acc = np.zeros_like(g)
    blocked = np.zeros(lit.shape, dtype=bool)
    rise = float(np.max(top) - np.min(g)) if lit.any() else 0.0
    entries = 1 << max(6, int(math.ceil(math.log2(rise / TABLE_STEP_MM + 2.0))))
    floor_t, facing_t = _strip_tables(float(dx), int(reach), entries)
    for k in range(reach):
        # Walls whose k-th sample in front still lies on the grid (distinct columns).
        inside = borders + k < width
        if not inside.any():
            break
        cols = borders[inside] + k
        floor = g[:, cols]
        nz, nw = tilt[0][:, cols], tilt[1][:, cols]
        blocked[:, inside] |= floor >= top[:, inside]  # behind a higher sample: no wall seen
        seen_p = np.pad(lit & ~blocked, pad)[:, inside]
        # Only the (few) pairs that see a lit wall: the factors cost most of the time.
        offsets = np.arange(-reach, reach + 1)
        lateral = np.stack([seen_p[reach + j:reach + j + height] for j in offsets])
        jj, r, c = np.nonzero(lateral & ~blocked[:, inside])
        base = floor[r, c]
        w, wr = np.flatnonzero(inside)[c], r + reach + offsets[jj]
        a = np.maximum(bottom_p[wr, w] - base, 0.0)
        b = np.maximum(top_p[wr, w] - base, 0.0)
        pair = nz[r, c] * (_tabulated(floor_t, k, jj, b) - _tabulated(floor_t, k, jj, a)) \
            + nw[r, c] * (_tabulated(facing_t, k, jj, b) - _tabulated(facing_t, k, jj, a))
        view = np.bincount(r * floor.shape[1] + c, weights=pair,
                           minlength=floor.size).reshape(floor.shape)
        acc[:, cols] += np.maximum(view, 0.0) * abs(comp)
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
    n = module_normals(h, grid)
    for axis, comp in ((0, float(l[0])), (1, float(l[1]))):
        if abs(comp) < 1e-9:
            continue
        # Work on rows with the light arriving from the high-index side.
        g = h if axis == 0 else h.T
        smooth = np.repeat(across_cols if axis == 0 else across_rows.T, s, axis=0)
        # The normal's component toward the walls: along -(the oriented column axis).
        toward = -(n[..., 0] if axis == 0 else n[..., 1].T)
        tilt = np.stack([n[..., 2] if axis == 0 else n[..., 2].T, toward])
        if comp < 0:
            g, smooth, tilt = g[:, ::-1], smooth[:, ::-1], tilt[:, :, ::-1] * [[[1.0]], [[-1.0]]]
        acc = _bounce_along_rows(g, smooth, tilt, comp, float(l[2]), grid, reach)
        if comp < 0:
            acc = acc[:, ::-1]
        out += acc if axis == 0 else acc.T
    return out
