"""Ambient occlusion on a height field (paper eq. 1), horizon-based along lattice directions.

The model (slices, horizon surface, the analytic arc integral) is described in
docs/method/shading.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..datatypes import ShadeConfig
from .heightfield import SampleGrid

__all__ = ["HorizonSlice", "AoSampling", "ao_sampling", "ambient_occlusion"]

_WALL_REACH_MODULES = 1.0
"""Off the axes, wall tops between grid lines are sought out to this many modules (farther
out, missing a wall by half a step changes the horizon little)."""


# -- the sampling, built once per Shader --------------------------------------------------


def _lattice_directions(count: int) -> list[tuple[int, int]]:
    """Primitive integer directions ``(a, b)`` = (cols, rows), at least ``count`` of them.

    The set is all primitive vectors with ``max(|a|, |b|) <= M`` for the smallest ``M`` that
    gives ``count`` directions (8 for M = 1, 16 for M = 2, 32 for M = 3, ...); ``count <= 4``
    gives the 4 axes. Rays along lattice lines need no 2-D interpolation, and the set is
    closed under 90-degree rotations and mirrors. Sorted by angle in ``[0, 2 pi)``.
    """
    if count <= 4:
        dirs = [(1, 0), (0, 1), (-1, 0), (0, -1)]
    else:
        m = 1
        while True:
            dirs = [(a, b) for a in range(-m, m + 1) for b in range(-m, m + 1)
                    if (a, b) != (0, 0) and math.gcd(abs(a), abs(b)) == 1]
            if len(dirs) >= count:
                break
            m += 1
    return sorted(dirs, key=lambda d: math.atan2(d[1], d[0]) % (2 * math.pi))


@dataclass(frozen=True)
class _Candidate:
    """One horizon candidate along an AO direction: a point on a grid line."""

    kind: str
    """'pt': the sample at (di, dj). 'mid_r' / 'mid_c': the midpoint between (di, dj) and
    (di + 1, dj) / (di, dj + 1) -- the wall top if they are on two sides of a wall.
    'lerp_r' / 'lerp_c': the point ``frac`` of the way from (di, dj) to that neighbour.
    'wall_r' / 'wall_c': the same midpoint, but only where a wall stands there (else no
    candidate); 'wall_x': the corner of the cells (di..di+1, dj..dj+1) where a wall meets it."""
    di: int
    """Row offset of the (first) sample."""
    dj: int
    """Column offset of the (first) sample."""
    frac: float
    """For the 'lerp' kinds: fraction of the way to the second sample, in (0, 1)."""
    inv_dist_mm: float
    """1 / (in-plane distance from the sample, mm)."""


def _axis_candidates(a: int, b: int, radius: float, spacing: float) -> list[_Candidate]:
    """Along an axis: every half sample (sample centres and the midpoints where walls stand)."""
    out = []
    sj, si = int(np.sign(a)), int(np.sign(b))
    k = 1
    while 0.5 * k <= radius + 1e-12:
        inv = 1.0 / (0.5 * k * spacing)
        q = k // 2
        if k % 2 == 0:
            out.append(_Candidate("pt", si * q, sj * q, 0.0, inv))
        elif b == 0:  # between columns dj and dj + 1
            dj = q if a > 0 else -q - 1
            out.append(_Candidate("mid_c", 0, dj, 0.5, inv))
        else:
            di = q if b > 0 else -q - 1
            out.append(_Candidate("mid_r", di, 0, 0.5, inv))
        k += 1
    return out


def _wall_candidate(a: int, b: int, k: int, inv: float) -> _Candidate:
    """The wall top halfway before major line ``k``: the nearest sample along the minor axis
    as a flat cell top, or the cells around a corner."""
    if abs(a) >= abs(b):
        dj = k - 1 if a > 0 else -k
        y = (k - 0.5) * b / abs(a)
        if y - math.floor(y) == 0.5:
            return _Candidate("wall_x", math.floor(y), dj, 0.0, inv)
        return _Candidate("wall_c", round(y), dj, 0.0, inv)
    di = k - 1 if b > 0 else -k
    x = (k - 0.5) * a / abs(b)
    if x - math.floor(x) == 0.5:
        return _Candidate("wall_x", di, math.floor(x), 0.0, inv)
    return _Candidate("wall_r", di, round(x), 0.0, inv)


def _line_candidate(a: int, b: int, k: int, inv: float) -> _Candidate:
    """The ray's point on major line ``k``, interpolated between the two samples there."""
    if abs(a) >= abs(b):  # column lines: exact column, interpolate between rows
        dj = k * (1 if a > 0 else -1)
        y = k * b / abs(a)
        di = math.floor(y)
        f = y - di
        kind = "pt" if f == 0.0 else ("mid_r" if f == 0.5 else "lerp_r")
    else:  # row lines: exact row, interpolate between columns
        di = k * (1 if b > 0 else -1)
        x = k * a / abs(b)
        dj = math.floor(x)
        f = x - dj
        kind = "pt" if f == 0.0 else ("mid_c" if f == 0.5 else "lerp_c")
    return _Candidate(kind, di, dj, f, inv)


def _march_candidates(a: int, b: int, radius: float, spacing: float,
                      wall_reach: float = math.inf) -> list[_Candidate]:
    """Points on the grid lines crossed by the ray ``t*(a, b)``, out to ``radius`` samples.

    ``a``, ``b`` are the direction in (cols, rows) sample units. Along an axis the march
    takes every half sample; otherwise it stops on every line of the major axis (<= sqrt(2)
    samples along the ray), and halfway between those lines, out to ``wall_reach`` samples,
    it takes the tops of the module walls it crosses.
    """
    if a == 0 or b == 0:
        return _axis_candidates(a, b, radius, spacing)
    out = []
    major = max(abs(a), abs(b))
    step = math.hypot(a, b) / major  # ray length per major-axis line
    k = 1
    while (k - 0.5) * step <= radius + 1e-12:
        inv = 1.0 / ((k - 0.5) * step * spacing)
        if not (k - 0.5) * step > wall_reach:
            out.append(_wall_candidate(a, b, k, inv))
        if k * step > radius + 1e-12:
            break
        inv = 1.0 / (k * step * spacing)
        out.append(_line_candidate(a, b, k, inv))
        k += 1
    return out


@dataclass(frozen=True)
class HorizonSlice:
    """A pair of opposite azimuths ``+-d`` with its angular quadrature weight."""

    cos_phi: float
    sin_phi: float
    weight: float
    """Angular width of the slice (the weights sum to pi)."""
    plus: tuple[_Candidate, ...]
    """Horizon candidates along ``+d``."""
    minus: tuple[_Candidate, ...]
    """Horizon candidates along ``-d``."""


@dataclass(frozen=True)
class AoSampling:
    """The ambient-occlusion slices of one Shader, built once by :func:`ao_sampling`."""

    radius_samples: float
    """How far horizons are searched, in samples."""
    slices: tuple[HorizonSlice, ...]
    pad: int
    """Edge padding (samples) that keeps every candidate offset inside the padded grid."""


def ao_sampling(config: ShadeConfig, grid: SampleGrid) -> AoSampling:
    """Slices (pairs of opposite lattice directions) and their candidates for ``config``.

    Parameters
    ----------
    config : ShadeConfig
        ``ao_directions`` and ``ao_radius_modules`` are used.
    grid : SampleGrid

    Returns
    -------
    AoSampling
    """
    s = grid.samples_per_module
    radius = max(0.0, float(config.ao_radius_modules)) * s  # samples
    dirs = _lattice_directions(int(config.ao_directions))
    half = [d for d in dirs if math.atan2(d[1], d[0]) % (2 * math.pi) < math.pi - 1e-12]
    phis = np.array([math.atan2(b, a) % math.pi for a, b in half])
    order = np.argsort(phis)
    half = [half[i] for i in order]
    phis = phis[order]
    nxt = np.roll(phis, -1)
    nxt[-1] += math.pi
    prv = np.roll(phis, 1)
    prv[0] -= math.pi
    weights = 0.5 * (nxt - prv)  # sums to pi
    slices = []
    for (a, b), phi, w in zip(half, phis, weights):
        slices.append(HorizonSlice(
            math.cos(phi), math.sin(phi), float(w),
            tuple(_march_candidates(a, b, radius, grid.spacing_mm, _WALL_REACH_MODULES * s)),
            tuple(_march_candidates(-a, -b, radius, grid.spacing_mm, _WALL_REACH_MODULES * s)),
        ))
    cands = [c for sl in slices for c in sl.plus + sl.minus]
    reach = [max([abs(c.di) + 1 for c in cands] + [0]),
             max([abs(c.dj) + 1 for c in cands] + [0])]
    return AoSampling(radius, tuple(slices), max(reach) + 1)


# -- the horizon search -------------------------------------------------------------------


def _wall_pairs(h: np.ndarray, grid: SampleGrid) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) bool masks: the pair (j, j + 1) / (i, i + 1) straddles a module wall."""
    s = grid.samples_per_module
    H, W = h.shape
    wall_c = np.zeros((H, W), dtype=bool)
    wall_r = np.zeros((H, W), dtype=bool)
    if W > s:
        wall_c[:, s - 1:W - 1:s] = ~np.repeat(grid.column_continuity(h), s, axis=0)
    if H > s:
        wall_r[s - 1:H - 1:s, :] = ~np.repeat(grid.column_continuity(h.T), s, axis=0).T
    return wall_c, wall_r


class _HorizonSurface:
    """The padded float32 horizon surface, raveled so a shift (di, dj) is a 1-D offset.

    The grid's rows with their pad columns form one contiguous band of ``H * Wp`` values; the
    pad columns carry garbage that is cut away at the end. Between two samples the surface is
    linear, except across a wall, where each side is a flat cell top and the wall top (the
    higher side) stands on the border.
    """

    def __init__(self, hp: np.ndarray, H: int, W: int, P: int,
                 wall_c: np.ndarray, wall_r: np.ndarray):
        self.hp, self.H, self.W, self.P = hp, H, W, P
        self.Wp = W + 2 * P
        self.flat = hp.ravel()
        self.band = H * self.Wp
        self.base = P * self.Wp
        self.hb = self.flat[self.base:self.base + self.band]
        self.buf = np.empty(self.band, np.float32)
        self.buf2 = np.empty(self.band, np.float32)
        self.wall_c, self.wall_r = wall_c, wall_r
        self.any_walls = bool(wall_c.any() or wall_r.any())
        self._padded_walls = {}
        self._cache = {}

    def wall_mask(self, along_rows: bool) -> np.ndarray:
        if along_rows not in self._padded_walls:
            self._padded_walls[along_rows] = np.pad(
                self.wall_r if along_rows else self.wall_c, self.P, mode="edge")
        return self._padded_walls[along_rows]

    def pair_arrays(self, along_rows: bool):
        """(midpoints, continuous differences) of neighbour pairs, padded and raveled."""
        key = ("pair", along_rows)
        if key not in self._cache:
            hp = self.hp
            a1 = np.concatenate([hp[1:], hp[-1:]], 0) if along_rows else \
                np.concatenate([hp[:, 1:], hp[:, -1:]], 1)
            midp = np.float32(0.5) * (hp + a1)
            diff = a1 - hp
            if self.any_walls:
                wall = self.wall_mask(along_rows)
                midp = np.where(wall, np.maximum(hp, a1), midp)
                diff = np.where(wall, np.float32(0.0), diff)
            self._cache[key] = (midp.ravel(), diff.ravel())
        return self._cache[key]

    def wall_tops(self, kind: str) -> np.ndarray:
        """Raveled padded wall tops on pair lines / cell corners, -inf off the walls."""
        if kind not in self._cache:
            hp, ninf = self.hp, np.float32(-np.inf)
            if kind == "wall_x":
                wc, wr = self.wall_mask(False), self.wall_mask(True)
                any_wall = wc[:-1, :-1] | wc[1:, :-1] | wr[:-1, :-1] | wr[:-1, 1:]
                top = np.maximum(np.maximum(hp[:-1, :-1], hp[:-1, 1:]),
                                 np.maximum(hp[1:, :-1], hp[1:, 1:]))
                out = np.full(hp.shape, ninf, np.float32)
                out[:-1, :-1] = np.where(any_wall, top, ninf)
            else:
                along_rows = kind == "wall_r"
                midp = self.pair_arrays(along_rows)[0].reshape(hp.shape)
                out = np.where(self.wall_mask(along_rows), midp, ninf)
            self._cache[kind] = out.ravel()
        return self._cache[kind]

    def _rise(self, c: _Candidate, o: int) -> bool:
        """Candidate height minus the sample's into ``buf``; False if there is none."""
        flat, hb, buf, buf2, band = self.flat, self.hb, self.buf, self.buf2, self.band
        kind = c.kind
        if kind == "pt":
            np.subtract(flat[o:o + band], hb, out=buf)
        elif kind == "mid_r" or kind == "mid_c":
            np.subtract(self.pair_arrays(kind == "mid_r")[0][o:o + band], hb, out=buf)
        elif kind.startswith("wall"):
            if not self.any_walls:
                return False
            np.subtract(self.wall_tops(kind)[o:o + band], hb, out=buf)
        else:
            along_rows = kind == "lerp_r"
            diff = self.pair_arrays(along_rows)[1][o:o + band]
            if c.frac < 0.5:  # from the first sample's side
                np.multiply(diff, np.float32(c.frac), out=buf2)
                np.add(buf2, flat[o:o + band], out=buf2)
            else:  # from the second sample's side
                o1 = o + (self.Wp if along_rows else 1)
                np.multiply(diff, np.float32(c.frac - 1.0), out=buf2)
                np.add(buf2, flat[o1:o1 + band], out=buf2)
            np.subtract(buf2, hb, out=buf)
        return True

    def horizon(self, cands) -> np.ndarray:
        """Tangent of the horizon elevation over the band (-inf if nothing)."""
        best = np.full(self.band, np.float32(-np.inf), np.float32)
        buf = self.buf
        for c in cands:
            o = self.base + c.di * self.Wp + c.dj
            if not self._rise(c, o):
                continue
            np.multiply(buf, np.float32(c.inv_dist_mm), out=buf)
            np.maximum(best, buf, out=best)
        return best

    def banded(self, x: np.ndarray) -> np.ndarray:
        """(H, W) -> (H * Wp,) float32, pad columns 0."""
        out = np.zeros((self.H, self.Wp), np.float32)
        out[:, self.P:self.P + self.W] = x
        return out.ravel()


def _integrate_slices(surface: _HorizonSurface, n: np.ndarray, slices):
    """Sums over the slices of ``w A`` (visible arc) and ``w A^open`` (open sky), banded.

    Per slice, with horizon tangents ``T+-`` clamped to the normal's hemisphere and
    ``q = 1 / (1 + T^2)``: ``A = 1/2 [n_z (q+ + q-) + n_d (T- q- - T+ q+ + e- - e+)]`` and
    ``A^open = n_z + n_d g`` with ``tan g = n_d / n_z``.
    """
    f32 = np.float32
    band = surface.band
    nx, ny = surface.banded(n[..., 0]), surface.banded(n[..., 1])
    nz = surface.banded(n[..., 2])
    P, W = surface.P, surface.W
    nz.reshape(surface.H, surface.Wp)[:, :P] = 1.0
    nz.reshape(surface.H, surface.Wp)[:, P + W:] = 1.0
    num = np.zeros(band, f32)
    den = np.zeros(band, f32)
    nd = np.empty(band, f32)
    ratio = np.empty(band, f32)
    qp = np.empty(band, f32)
    qm = np.empty(band, f32)
    for sl in slices:
        np.multiply(nx, f32(sl.cos_phi), out=nd)
        nd += ny * f32(sl.sin_phi)  # normal component along +d (|n_p| sin g)
        np.divide(nd, nz, out=ratio)  # tan g
        tp = surface.horizon(sl.plus)
        np.maximum(tp, -ratio, out=tp)  # clamp to the normal's hemisphere
        tm = surface.horizon(sl.minus)
        np.maximum(tm, ratio, out=tm)
        # with q = 1 / (1 + T^2) = cos^2 e:  cos 2e + 1 = 2q,  sin 2e = 2 T q
        np.multiply(tp, tp, out=qp)
        qp += f32(1.0)
        np.reciprocal(qp, out=qp)
        np.multiply(tm, tm, out=qm)
        qm += f32(1.0)
        np.reciprocal(qm, out=qm)
        vis = np.arctan(tm)
        vis -= np.arctan(tp)
        vis += tm * qm
        vis -= tp * qp
        vis *= nd
        qp += qm
        qp *= nz
        vis += qp
        vis *= f32(0.5 * sl.weight)
        num += vis
        g = np.arctan(ratio)
        g *= nd
        g += nz
        g *= f32(sl.weight)
        den += g
    return num, den


def ambient_occlusion(h: np.ndarray, n: np.ndarray, grid: SampleGrid,
                      sampling: AoSampling) -> np.ndarray:
    """Ambient occlusion ``O_a`` (eq. 1): ``sum_k w_k A_k / sum_k w_k A_k^open`` over slices.

    Parameters
    ----------
    h : (H, W) ndarray of float
        Checked heights (mm).
    n : (H, W, 3) ndarray of float
        Unit normals.
    grid : SampleGrid
    sampling : AoSampling
        From :func:`ao_sampling`.

    Returns
    -------
    (H, W) float64 in [0, 1]; exactly 1 on a plane facing ``N``.
    """
    H, W = h.shape
    P = sampling.pad
    # float32 because the search is memory-bound; heights relative to their mid-range keep
    # ~1e-6 mm resolution, and equal heights stay equal (a flat plane gives exactly 1).
    mid = 0.5 * (float(h.max()) + float(h.min()))
    hp = np.pad((h - mid).astype(np.float32), P, mode="edge")
    surface = _HorizonSurface(hp, H, W, P, *_wall_pairs(h, grid))
    num, den = _integrate_slices(surface, n, sampling.slices)
    Wp = surface.Wp
    num = num.reshape(H, Wp)[:, P:P + W].astype(np.float64)
    den = den.reshape(H, Wp)[:, P:P + W].astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        ao = np.where(den > 0, num / den, 1.0)
    return np.clip(ao, 0.0, 1.0)
