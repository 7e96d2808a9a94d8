"""Directional visibility ``V(p, l)`` on a height field: the cast shadows of eq. 2.

A ray leaves each sample centre toward the light; the sample is shadowed when the occlusion
surface (linear within modules, vertical walls at steps, see docs/method/shading.md) rises
above it inside the grid. A light along a grid axis takes an exact running-maximum path; any
other direction an exact march over the lines the ray crosses.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .heightfield import SampleGrid

__all__ = ["SHADOW_TOLERANCE_MM", "visibility"]

SHADOW_TOLERANCE_MM = 1e-9
"""A sample is shadowed when the surface rises more than this above its light ray."""

_AXIS_EPS = 1e-12
"""Relative size of an in-plane light component below which the light is along a grid axis."""

_CORNER_EPS = 1e-9
"""In sample units: a ray point this close to a module border counts as on it (both sides)."""

_EVENT_BLOCK = 4
"""Ray events in the first vectorised step of the general march (then doubling)."""


def visibility(h: np.ndarray, l: np.ndarray, grid: SampleGrid,
               method: str = "auto") -> np.ndarray:
    """True where the sample sees the light (see :meth:`Shader.visibility`).

    Parameters
    ----------
    h : (H, W) ndarray of float
        Checked heights (mm).
    l : (3,) ndarray of float
        Unit light, frame coordinates, ``z > 0``.
    grid : SampleGrid
    method : {'auto', 'axis', 'march'}

    Returns
    -------
    (H, W) bool
    """
    lx, ly, lz = l
    horiz = math.hypot(lx, ly)
    if horiz <= _AXIS_EPS:  # straight overhead: a height field never occludes
        return np.ones(h.shape, dtype=bool)
    slope = lz / horiz  # tan(elevation)
    along_cols = abs(ly) <= _AXIS_EPS * abs(lx)
    along_rows = abs(lx) <= _AXIS_EPS * abs(ly)
    if method == "auto":
        method = "axis" if (along_cols or along_rows) else "march"
    if method == "axis":
        if along_cols:
            return _axis_visibility(h, slope, lx < 0, grid)
        if along_rows:
            return _axis_visibility(h.T, slope, ly < 0, grid).T
        raise ValueError("method='axis' needs a light along a grid axis")
    if method == "march":
        return _march_visibility(h, lx / horiz, ly / horiz, slope, grid)
    raise ValueError(f"unknown method {method!r}")


def _axis_visibility(h: np.ndarray, slope: float, reverse: bool,
                     grid: SampleGrid) -> np.ndarray:
    """Light along +columns (``reverse``: -columns). ``h`` (H, W); returns (H, W) bool.

    Candidates for sample ``i`` are the centres ``j > i`` (height ``h_j`` at ``j - i``
    samples) and the tops of the module borders ``b > i`` at ``b - 1/2 - i``: the far
    module's first sample at a wall, the higher extrapolated edge at a continuous border
    (everything in between is linear along the ray). Shadowed iff
    ``max_{j>i} C_j > h_i - i dx tan + tol`` with ``C_j = height_j - pos_j dx tan``: a
    suffix running maximum.
    """
    if reverse:
        h = h[:, ::-1]
    H, W = h.shape
    s = grid.samples_per_module
    g = grid.spacing_mm * slope
    pos = np.arange(W, dtype=np.float64)
    C = h - pos * g
    b = np.arange(s, W, s)
    if b.size:
        top = h[:, b]
        if s >= 2:
            cont = np.repeat(grid.column_continuity(h), s, axis=0)
            e_left = 1.5 * h[:, b - 1] - 0.5 * h[:, b - 2]
            e_right = 1.5 * top - 0.5 * h[:, b + 1]
            top = np.where(cont, np.maximum(e_left, e_right), top)
        C[:, b] = np.maximum(C[:, b], top - (b - 0.5) * g)
    suffix = np.maximum.accumulate(C[:, ::-1], axis=1)[:, ::-1]
    ahead = np.full((H, W), -np.inf)
    ahead[:, :-1] = suffix[:, 1:]
    vis = ~(ahead > h - pos * g + SHADOW_TOLERANCE_MM)
    return vis[:, ::-1] if reverse else vis


# -- the occlusion surface on grid lines ------------------------------------------------------


@dataclass(frozen=True)
class _LineGrid:
    """Heights seen as L lines of N positions: ``h.T`` for crossings of column lines (X
    events: lines = columns, positions along the rows), ``h`` for row lines (Y events)."""

    values: np.ndarray
    """(L * N,) the heights, raveled."""
    shape: tuple[int, int]
    """(L, N)."""
    along_p: np.ndarray
    """(kL, kN + 1) raveled: 0.5 where the border before position-module m of line-module
    lm is continuous (0 at the grid's edges), else 0 -- the half-sample extension."""
    cross_p: np.ndarray
    """(kN, kL + 1) raveled: the same for the borders between line-modules."""


def _line_grids(h: np.ndarray, grid: SampleGrid) -> tuple[_LineGrid, _LineGrid]:
    """The X-event and Y-event line grids of ``h``."""
    xa = grid.column_continuity(h)  # (kr, kc-1): borders between column-modules
    xb = grid.column_continuity(h.T)  # (kc, kr-1): borders between row-modules

    def pad_cols(a):  # False at the grid's edges; raveled, as half-sample extensions
        return 0.5 * np.pad(a, ((0, 0), (1, 1)), constant_values=False).ravel()

    hT = np.ascontiguousarray(h.T)
    return (_LineGrid(hT.ravel(), hT.shape, pad_cols(xb), pad_cols(xa)),
            _LineGrid(np.ascontiguousarray(h).ravel(), h.shape, pad_cols(xa), pad_cols(xb)))


def _module_interp(lg: _LineGrid, s: int, li, lm, c, m):
    """Height on line ``li`` (module ``lm``) at position ``c`` inside position-module ``m``.

    Linear between the module's samples; in the half-sample band next to a border it is
    extrapolated if the border is continuous, else clamped flat (the cell top).
    """
    gf, N, along_p = lg.values, lg.shape[1], lg.along_p
    lo = m * s
    if s == 1:
        return gf[li * N + lo]
    k = lm * (N // s + 1) + m  # along_p raveled, as half-sample extensions
    yy = np.minimum(np.maximum(c - 0.5, lo - along_p[k]), (lo + (s - 1)) + along_p[k + 1])
    r0 = np.minimum(np.maximum(yy.astype(np.int64), lo), lo + (s - 2))  # yy >= -0.5
    at = li * N + r0
    v0 = gf[at]
    return v0 + (yy - r0) * (gf[at + 1] - v0)


def _side_interp(lg: _LineGrid, s: int, li, c, m, side):
    """:func:`_module_interp`, continued across a line border if ``side`` says so."""
    L = lg.shape[0]
    lm = li // s
    v = _module_interp(lg, s, li, lm, c, m)
    if side is not None and s >= 2:
        inner, jb = side
        cont = lg.cross_p[m * (L // s + 1) + jb] > 0
        if cont.any():
            vi = _module_interp(lg, s, np.minimum(np.maximum(inner, 0), L - 1), lm, c, m)
            v = np.where(cont, v + 0.5 * (v - vi), v)
    return v


def _line_values(lg: _LineGrid, s: int, line, coord, side=None):
    """Occlusion surface on grid lines, -inf off the grid.

    ``line``: integer line index; ``coord``: continuous position along the line in sample
    units (grid border at 0 and ``N``; sample ``i`` centred at ``i + 1/2``). ``side``: None on
    a sample-centre line; for one side of a line border, ``(inner, border)``: the inner
    neighbour line (same module) and the border number, so the value is extrapolated to the
    border when it is continuous. On a position border (within ``_CORNER_EPS``) both
    position-modules count -- the wall top.
    """
    L, N = lg.shape
    kN = N // s
    valid = (line >= 0) & (line < L) & (coord >= 0.0) & (coord <= N)
    li = np.minimum(np.maximum(line, 0), L - 1)
    c = np.minimum(np.maximum(coord, 0.0), float(N))
    b = np.rint(c / s)  # nearest position border
    m = np.minimum(np.floor(c / s), kN - 1).astype(np.int64)
    val = _side_interp(lg, s, li, c, m, side)
    near = (np.abs(c - b * s) < _CORNER_EPS) & (b > 0) & (b < kN)
    if near.any():
        idx = np.nonzero(near)
        bi = b[idx].astype(np.int64)
        m2 = np.where(m[idx] == bi, bi - 1, bi)
        side2 = None if side is None else (side[0][idx], side[1][idx])
        val[idx] = np.maximum(val[idx], _side_interp(lg, s, li[idx], c[idx], m2, side2))
    val[~valid] = -np.inf
    return val


# -- the general march ------------------------------------------------------------------------


def _events(dX, dY, a, b, t_lim, use_x, use_y, s):
    """Sorted events ``(t, kind, o1, o2)`` for one phase; kind 0 = X line, 1 = Y line.

    For an X-line event the occluder is on column(s) ``c0 + o1`` and ``c0 + o2`` (equal for
    a sample-centre line; the near and far side of a module border); similarly for Y with
    rows. ``t`` is the in-plane distance in samples.
    """
    ts, kinds, o1s, o2s = [], [], [], []
    for use, d, ph, kind in ((use_x, dX, b, 0), (use_y, dY, a, 1)):
        if not use:
            continue
        ad, sg = abs(d), (1 if d > 0 else -1)
        kmax = int(math.floor(t_lim * ad)) + 1
        k = np.arange(1, kmax + 1)
        ts.append(k / ad)
        kinds.append(np.full(k.size, kind))
        o1s.append(sg * k)
        o2s.append(sg * k)
        first = (s - ph - 0.5) if sg > 0 else (ph + 0.5)
        dist = first + s * np.arange(0, int(math.ceil(t_lim * ad / s)) + 1)
        dist = dist[dist / ad <= t_lim + 1.0]
        ts.append(dist / ad)
        kinds.append(np.full(dist.size, kind))
        o1s.append(sg * np.rint(dist - 0.5).astype(np.int64))
        o2s.append(sg * np.rint(dist + 0.5).astype(np.int64))
    t = np.concatenate(ts)
    order = np.argsort(t, kind="stable")
    return (t[order], np.concatenate(kinds)[order], np.concatenate(o1s)[order],
            np.concatenate(o2s)[order])


def _event_tables(dX, dY, t_lim, use_x, use_y, s):
    """Events of every phase ``(row % s, col % s)``, padded to one length with ``t = inf``.

    All samples of one phase meet the same events at the same distances and relative line
    offsets. Returns ``(T, K, O1, O2)``, each (phases, events); phase ``a * (s or 1) + b``.
    """
    pa = list(range(s)) if use_y else [None]
    pb = list(range(s)) if use_x else [None]
    tables = [_events(dX, dY, a, b, t_lim, use_x, use_y, s) for a in pa for b in pb]
    L = max(tb[0].size for tb in tables)
    T_tab = np.full((len(tables), L), np.inf)
    K_tab = np.full((len(tables), L), -1, dtype=np.int64)
    O1_tab = np.zeros((len(tables), L), dtype=np.int64)
    O2_tab = np.zeros((len(tables), L), dtype=np.int64)
    for i, (t, kind, o1, o2) in enumerate(tables):
        T_tab[i, :t.size], K_tab[i, :t.size] = t, kind
        O1_tab[i, :t.size], O2_tab[i, :t.size] = o1, o2
    return T_tab, K_tab, O1_tab, O2_tab


def _ahead_bound(h, s, dX, dY, use_x, use_y) -> np.ndarray:
    """(H, W): an upper bound of the occlusion surface over the samples at and beyond each
    sample in the ray's direction (a quadrant; the sample's own row or column for a ray
    along an axis).

    Within a module, the surface (interpolated, or extrapolated to a continuous border)
    never exceeds ``max + 1.5 (max - min)`` of the module's samples (the most negative
    bilinear extrapolation weights sum to -1.5).
    """
    H, W = h.shape
    m = h.reshape(H // s, s, W // s, s)
    hi, lo = m.max(axis=(1, 3)), m.min(axis=(1, 3))
    up = np.kron(hi + 1.5 * (hi - lo), np.ones((s, s)))
    if use_x:
        up = up[:, ::-1] if dX > 0 else up
        up = np.maximum.accumulate(up, axis=1)
        up = up[:, ::-1] if dX > 0 else up
    if use_y:
        up = up[::-1, :] if dY > 0 else up
        up = np.maximum.accumulate(up, axis=0)
        up = up[::-1, :] if dY > 0 else up
    return up


@dataclass(frozen=True)
class _Rays:
    """One ray per sample, from its centre ``(X0, Y0)`` at height ``h0``, rising ``g`` mm
    per sample unit along the unit in-plane direction ``(dX, dY)`` (cols, rows)."""

    H: int
    W: int
    dX: float
    dY: float
    g: float
    use_x: bool
    use_y: bool
    R0: np.ndarray
    C0: np.ndarray
    X0: np.ndarray
    Y0: np.ndarray
    h0: np.ndarray
    ahead: np.ndarray
    """:func:`_ahead_bound` of the heights."""


def _finished(rays: _Rays, idx, t_end) -> np.ndarray:
    """The ray at ``t_end`` is above anything left ahead of it, or off the grid."""
    H, W, dX, dY = rays.H, rays.W, rays.dX, rays.dY
    with np.errstate(invalid="ignore"):
        xe = rays.X0[idx] + t_end * dX
        ye = rays.Y0[idx] + t_end * dY
        off = ~((xe >= 0) & (xe <= W) & (ye >= 0) & (ye <= H))
    # the samples the surface can use from there on: rows/cols from one before the one
    # containing the point (interpolation, a wall's two sides), onward
    if rays.use_y:
        ye = np.nan_to_num(ye, nan=0.0, posinf=H, neginf=0.0)
        rr = np.floor(ye) - (1 if dY > 0 else -1)
        rr = np.clip(rr, 0, H - 1).astype(np.int64)
    else:
        rr = rays.R0[idx]
    if rays.use_x:
        xe = np.nan_to_num(xe, nan=0.0, posinf=W, neginf=0.0)
        cc = np.floor(xe) - (1 if dX > 0 else -1)
        cc = np.clip(cc, 0, W - 1).astype(np.int64)
    else:
        cc = rays.C0[idx]
    with np.errstate(invalid="ignore"):
        above = rays.h0[idx] + t_end * rays.g > rays.ahead[rr, cc] + SHADOW_TOLERANCE_MM
    return off | above


def _block_hits(rays: _Rays, grids, s, active, t, kind, o1, o2) -> np.ndarray:
    """(active.size,) bool: the ray meets the surface at one of this block of events."""
    hit = np.zeros(active.size, dtype=bool)
    for kd, lines0, pos0, dpos in ((0, rays.C0, rays.Y0, rays.dY),
                                   (1, rays.R0, rays.X0, rays.dX)):
        lg = grids[kd]
        for wall in (False, True):
            sel = (kind == kd) & ((o1 != o2) if wall else (o1 == o2))
            si, ei = np.nonzero(sel)
            if si.size == 0:
                continue
            smp = active[si]
            tt = t[si, ei]
            z = rays.h0[smp] + tt * rays.g + SHADOW_TOLERANCE_MM
            coord = pos0[smp] + tt * dpos
            near = lines0[smp] + o1[si, ei]
            if not wall:
                v = _line_values(lg, s, near, coord)
            else:  # a module border: the higher of its two sides
                far = lines0[smp] + o2[si, ei]
                step = np.sign(far - near)
                jb = np.clip(np.maximum(near, far) // s, 0, lg.shape[0] // s)
                v = np.maximum(_line_values(lg, s, near, coord, (near - step, jb)),
                               _line_values(lg, s, far, coord, (far + step, jb)))
            hit[si[v > z]] = True
    return hit


def _march_visibility(h: np.ndarray, dX: float, dY: float, slope: float,
                      grid: SampleGrid) -> np.ndarray:
    """General in-plane direction ``(dX, dY)`` (unit, cols/rows). Returns (H, W) bool.

    The samples march together, a block of events at a time, each event evaluated exactly
    (linear along the line, walls as the higher side); a sample leaves the march once
    shadowed, above everything ahead of it, or off the grid.
    """
    H, W = h.shape
    s = grid.samples_per_module
    g = grid.spacing_mm * slope  # ray rise per sample unit travelled
    hmax = float(h.max())
    grids = _line_grids(h, grid)
    use_x = abs(dX) > _AXIS_EPS
    use_y = abs(dY) > _AXIS_EPS
    t_lim = min(math.hypot(H, W) + 2.0, (hmax - float(h.min())) / g + 1.0)
    T_tab, K_tab, O1_tab, O2_tab = _event_tables(dX, dY, t_lim, use_x, use_y, s)
    L = T_tab.shape[1]
    R0, C0 = np.divmod(np.arange(H * W), W)
    phase = (R0 % s if use_y else 0) * (s if use_x else 1) + (C0 % s if use_x else 0)
    rays = _Rays(H, W, dX, dY, g, use_x, use_y, R0, C0, C0 + 0.5, R0 + 0.5, h.ravel(),
                 _ahead_bound(h, s, dX, dY, use_x, use_y))

    shadow = np.zeros(H * W, dtype=bool)
    active = np.arange(H * W)
    active = active[~_finished(rays, active, np.zeros(active.size))]
    e0, block = 0, _EVENT_BLOCK
    while e0 < L and active.size:
        ph = phase[active]
        ev = slice(e0, min(L, e0 + block))
        t = T_tab[ph, ev]
        hit = _block_hits(rays, grids, s, active, t, K_tab[ph, ev], O1_tab[ph, ev],
                          O2_tab[ph, ev])
        e0, block = ev.stop, 2 * block  # most rays end early: start small, then grow
        shadow[active[hit]] = True
        active = active[~hit]
        if active.size:
            active = active[~_finished(rays, active, t[~hit, -1])]
    return ~shadow.reshape(H, W)
