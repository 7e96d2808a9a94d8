"""Light simulation on a height field (paper §4.2, eqs. 1-4).

The simulator works in image space: a uniform grid of samples with heights ``h[row, col]``
(mm, along the frame's outward normal ``N``), spacing ``dx`` mm in both directions, rows along
the frame's ``v`` axis and columns along ``u`` (see :mod:`shadowqr.datatypes`). Modules are blocks
of ``s x s`` samples, ``s = samples_per_module``; the grid is ``(kr*s, kc*s)``.

Vectors (normals, the light) are given in FRAME coordinates ``(x, y, z)`` = components along
``(u, v, N)``; the light vector points from the surface toward the light, ``z > 0``.

Surface model
-------------
The geometry we simulate is piecewise smooth within each module, with vertical walls (steps of
a few tenths of a mm up to ~2 mm) between modules. Accordingly:

* **Normals** come from the height gradient taken *within each module block only*
  (``np.gradient`` per block: central differences inside, one-sided at the block border), so
  a sample next to a step is not tilted by the neighbour's wall.
* **Occlusion surface** (directional visibility): inside a module the surface is the bilinear
  interpolant of the module's own samples. At a module border where the two modules meet in a
  step (their surfaces, extrapolated linearly to the border, disagree by more than
  ``wall_threshold_mm``, default 0.05 mm) there is a vertical wall and each border sample is a
  flat cell top out to the border, so the wall top is the higher border sample -- for heights
  constant per module this is exactly "every sample is a flat cell top". Where they agree
  (a smooth surface crossing the border) both modules are continued linearly to the border,
  so a smooth slope facing the light casts no staircase self-shadows. Outside the grid nothing
  occludes. A sample is shadowed when the surface rises more than ``1e-9`` mm above its ray,
  so a floor lying exactly on the ray through an edge is lit (grazing), 0.01 mm below it is not.
* **Ambient occlusion** horizons are searched on the same kind of surface: linear between
  neighbouring samples, except across a wall, where the samples are flat cell tops and the
  wall top stands on the border (found exactly along the axes, and within one module of the
  sample in the other directions). Beyond the grid the surface continues flat at the edge
  height.

* **Inner reflections**: eq. 3 has no inter-reflection term, but a module wall facing the
  light bounces light onto the lower floor in front of it (a black module on the light's side
  of a raised occluder reads grey in the physically based check). :meth:`Shader.wall_bounce`
  adds one diffuse bounce off the lit part of each wall, with the view factor of a wall one
  module wide, to the directional term (``ShadeConfig.wall_bounce``); ``Images.directional``
  stays eq. 2 alone.

Exposure (eq. 4)
----------------
The paper applies ``G = I ** gamma`` to a luminance "normalised to [0, 1]" without saying how.
We normalise by the illumination of a flat, unoccluded surface facing ``N`` under the same
lights: ``I_ref = I_a rho pi + I_d rho sin(elevation)`` with a light (``sin(elevation) = l_z``)
and ``I_ref = I_a rho pi`` without one, then ``G = clip(I / I_ref, 0, 1) ** gamma``. So a flat
uncarved code renders white (1.0) in U, Q_a and Q_ad, and samples tilted toward the light
saturate at 1.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..datatypes import Images, ShadeConfig

__all__ = ["Shader", "simulate", "SHADOW_TOLERANCE_MM"]

SHADOW_TOLERANCE_MM = 1e-9
"""A sample is shadowed when the surface rises more than this above its light ray."""

_AXIS_EPS = 1e-12
"""Relative size of an in-plane light component below which the light is along a grid axis."""

_CORNER_EPS = 1e-9
"""In sample units: a ray point this close to a module border counts as on it (both sides)."""

_EVENT_BLOCK = 4
"""Ray events in the first vectorised step of the general visibility march (then doubling)."""

_WALL_REACH_MODULES = 1.0
"""AO rays off the axes also look for wall tops between grid lines out to this many modules
(farther out, missing a wall by half a step changes the horizon little)."""


# -- ambient-occlusion directions ----------------------------------------------------------


def _lattice_directions(count: int) -> list[tuple[int, int]]:
    """Primitive integer directions ``(a, b)`` = (cols, rows), at least ``count`` of them.

    The set is all primitive vectors with ``max(|a|, |b|) <= M`` for the smallest ``M`` that
    gives ``count`` directions (8 for M = 1, 16 for M = 2, 32 for M = 3, ...); ``count <= 4``
    gives the 4 axes. Marching along lattice lines needs no 2-D interpolation, and the set is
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


def _march_candidates(a: int, b: int, radius: float, spacing: float,
                      wall_reach: float = math.inf) -> list[_Candidate]:
    """Points on the grid lines crossed by the ray ``t*(a, b)``, out to ``radius`` samples.

    ``a``, ``b`` are the direction in (cols, rows) sample units. Along an axis the march
    takes every half sample (sample centres and the midpoints between them, where module
    walls stand); otherwise it stops on every line of the major axis (<= sqrt(2) samples
    along the ray), interpolating the minor coordinate between the two samples there, and
    halfway between those lines it takes the tops of the module walls it crosses.
    """
    out = []
    if a == 0 or b == 0:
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
    major = max(abs(a), abs(b))
    step = math.hypot(a, b) / major  # ray length per major-axis line
    k = 1
    while (k - 0.5) * step <= radius + 1e-12:
        # halfway from the previous major line: a line between two samples, where a module
        # wall may stand -- only wall tops are taken there (the nearest sample along the
        # other axis, as a flat cell top; at a cell corner the corner's cells)
        inv = 1.0 / ((k - 0.5) * step * spacing)
        if (k - 0.5) * step > wall_reach:
            pass
        elif abs(a) >= abs(b):
            dj = k - 1 if a > 0 else -k
            y = (k - 0.5) * b / abs(a)
            if y - math.floor(y) == 0.5:
                out.append(_Candidate("wall_x", math.floor(y), dj, 0.0, inv))
            else:
                out.append(_Candidate("wall_c", round(y), dj, 0.0, inv))
        else:
            di = k - 1 if b > 0 else -k
            x = (k - 0.5) * a / abs(b)
            if x - math.floor(x) == 0.5:
                out.append(_Candidate("wall_x", di, math.floor(x), 0.0, inv))
            else:
                out.append(_Candidate("wall_r", di, round(x), 0.0, inv))
        if k * step > radius + 1e-12:
            break
        inv = 1.0 / (k * step * spacing)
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
        out.append(_Candidate(kind, di, dj, f, inv))
        k += 1
    return out


# -- the shader -------------------------------------------------------------------------------


class Shader:
    """Light model of paper §4.2 on a height field; build once, evaluate many times.

    Parameters
    ----------
    spacing_mm : float
        Sample spacing ``dx`` (mm), the same along rows and columns.
    samples_per_module : int
        ``s``: modules are ``s x s`` sample blocks; height grids must be multiples of ``s``.
    config : ShadeConfig
        Albedo, light intensities, gamma and the ambient-occlusion sampling.
    wall_threshold_mm : float
        A module border whose two sides, extrapolated linearly to it, disagree by more than
        this is a vertical wall for directional occlusion; otherwise the surface continues
        smoothly across it (see :meth:`border_continuity`).

    Notes
    -----
    All methods take ``heights_mm`` as an ``(H, W)`` float array (mm along ``N``) with
    ``H`` and ``W`` multiples of ``s`` and a light as a length-3 vector in frame coordinates
    (components along ``u, v, N``, pointing toward the light, ``z > 0``; it is normalised).
    Results are deterministic (pure numpy, no randomness).
    """

    def __init__(self, spacing_mm: float, samples_per_module: int,
                 config: ShadeConfig = ShadeConfig(), wall_threshold_mm: float = 0.05):
        spacing_mm = float(spacing_mm)
        if not (spacing_mm > 0 and math.isfinite(spacing_mm)):
            raise ValueError(f"spacing_mm must be positive, got {spacing_mm}")
        s = int(samples_per_module)
        if s < 1 or s != samples_per_module:
            raise ValueError(f"samples_per_module must be a positive int, got {samples_per_module}")
        self.spacing_mm = spacing_mm
        self.samples_per_module = s
        self.config = config
        self.wall_threshold_mm = float(wall_threshold_mm)

        # AO: slices (pairs of opposite lattice directions) with angular quadrature weights.
        radius = max(0.0, float(config.ao_radius_modules)) * s  # samples
        self.ao_radius_samples = radius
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
        self._ao_slices = []
        for (a, b), phi, w in zip(half, phis, weights):
            self._ao_slices.append((
                math.cos(phi), math.sin(phi), float(w),
                _march_candidates(a, b, radius, spacing_mm, _WALL_REACH_MODULES * s),
                _march_candidates(-a, -b, radius, spacing_mm, _WALL_REACH_MODULES * s),
            ))
        reach = [max([abs(c.di) + 1 for sl in self._ao_slices for c in sl[3] + sl[4]] + [0]),
                 max([abs(c.dj) + 1 for sl in self._ao_slices for c in sl[3] + sl[4]] + [0])]
        self._ao_pad = max(reach) + 1
        self._cache_key: np.ndarray | None = None
        self._cache_value: np.ndarray | None = None

    # -- helpers --------------------------------------------------------------------------

    def _check(self, heights_mm) -> np.ndarray:
        h = np.asarray(heights_mm, dtype=np.float64)
        s = self.samples_per_module
        if h.ndim != 2 or h.shape[0] == 0 or h.shape[1] == 0:
            raise ValueError(f"heights must be a non-empty 2-D array, got shape {h.shape}")
        if h.shape[0] % s or h.shape[1] % s:
            raise ValueError(f"heights shape {h.shape} is not a multiple of "
                             f"samples_per_module={s}")
        if not np.all(np.isfinite(h)):
            raise ValueError("heights contain NaN or infinity")
        return h

    @staticmethod
    def _light(light_frame) -> np.ndarray:
        l = np.asarray(light_frame, dtype=np.float64).reshape(3)
        n = float(np.linalg.norm(l))
        if not (n > 0 and math.isfinite(n)):
            raise ValueError(f"light direction must be a non-zero vector, got {light_frame}")
        if abs(n - 1.0) > 1e-12:  # (a unit vector is used as given, bit for bit)
            l = l / n
        if not l[2] > 0:
            raise ValueError(f"light must come from above the surface (z > 0), got {light_frame}")
        return l

    # -- normals ----------------------------------------------------------------------------

    def normals(self, heights_mm) -> np.ndarray:
        """Unit surface normals from the height gradient within each module.

        Parameters
        ----------
        heights_mm : (H, W) array_like of float
            Heights along ``N`` (mm).

        Returns
        -------
        (H, W, 3) float64
            Unit normals ``(-dh/dx, -dh/dy, 1) / norm`` in frame coordinates (u, v, N). The
            gradient is ``np.gradient`` per ``s x s`` block (one-sided at block borders), so
            steps between modules do not tilt their border samples. ``s = 1`` gives ``N``.
        """
        h = self._check(heights_mm)
        H, W = h.shape
        s = self.samples_per_module
        if s == 1:
            gx = np.zeros_like(h)
            gy = np.zeros_like(h)
        else:
            blocks = h.reshape(H // s, s, W // s, s)
            gy, gx = np.gradient(blocks, self.spacing_mm, axis=(1, 3))
            gx = gx.reshape(H, W)
            gy = gy.reshape(H, W)
        n = np.empty((H, W, 3))
        inv = 1.0 / np.sqrt(1.0 + gx * gx + gy * gy)
        n[..., 0] = -gx * inv
        n[..., 1] = -gy * inv
        n[..., 2] = inv
        return n

    # -- ambient occlusion (eq. 1) ----------------------------------------------------------

    def ambient_occlusion(self, heights_mm, normals=None) -> np.ndarray:
        """Ambient occlusion ``O_a = (1/pi) int_Omega V(p, w) (n . w) dw`` (eq. 1).

        Horizon-based, as in ground-truth AO (Jimenez et al. 2016) with ``N`` as the slice
        axis. The azimuths are integer lattice directions -- all primitive ``(a, b)`` with
        ``max(|a|, |b|) <= M``, ``ShadeConfig.ao_directions`` rounded up to such a set
        (4 axes; 8; 16 for M = 2, the default; 32; ...) -- so rays run along lattice lines.
        For each slice (a pair of opposite directions ``+-d``) the horizon elevations ``e+``,
        ``e-`` are the maxima of ``atan(dh / dist)`` over points on the grid lines the ray
        crosses (every half sample along an axis, every major-axis line -- at most sqrt(2)
        samples apart -- otherwise), out to ``ao_radius_modules * s`` samples. Between two
        samples the surface is linear, except across a module wall (:meth:`border_continuity`)
        where the samples are flat cell tops and the wall top stands on the border (also
        sought between the major lines within one module of the sample). Beyond the grid the
        surface continues flat at the edge height. The horizons are clamped to the normal's
        hemisphere and the visible, cosine-weighted arc is integrated analytically::

            A(slice) = |n_p| / 4 * [ cos(2 e+ + g) + cos(2 e- - g) + 2 cos g
                                      + (2 e- - 2 e+) sin g ]
                     = 1/2 [ n_z (q+ + q-) + n_d (T- q- - T+ q+ + e- - e+) ]

        with ``n_p`` the normal projected into the slice plane, ``g`` its angle from ``N``
        toward ``+d``, ``n_d = |n_p| sin g`` and ``n_z = |n_p| cos g`` the normal's components
        along ``+d`` and ``N``, ``T = tan e`` and ``q = 1 / (1 + T^2)``. Then
        ``O_a = sum_k w_k A_k / sum_k w_k A_k^open``, where ``A^open = |n_p| (cos g + g sin g)``
        is the same integral with nothing above the tangent plane and ``w_k`` the angular
        width of slice ``k``: the ratio tends to eq. 1 as slices are added, and makes a plane
        exactly 1 (a tilted one to float32 rounding, away from the grid edges).

        Parameters
        ----------
        heights_mm : (H, W) array_like of float
            Heights (mm).
        normals : (H, W, 3) array_like of float, optional
            Unit normals as from :meth:`normals` (computed if omitted).

        Returns
        -------
        (H, W) float64 in [0, 1].
        """
        h = self._check(heights_mm)
        n = self.normals(h) if normals is None else np.asarray(normals, dtype=np.float64)
        H, W = h.shape
        P = self._ao_pad
        s = self.samples_per_module
        f32 = np.float32
        ninf = f32(-np.inf)
        # Everything runs in float32 (the horizon search is memory-bound); heights are taken
        # relative to their mid-range (~1e-6 mm resolution). Equal heights stay exactly equal,
        # so a flat plane still gives exactly 1.
        mid = 0.5 * (float(h.max()) + float(h.min()))
        hp = np.pad((h - mid).astype(f32), P, mode="edge")
        # Work on the padded grids raveled: the grid's rows with their pad columns form one
        # contiguous band of H * Wp values, and a shift (di, dj) is a 1-D offset into it. The
        # pad columns carry garbage that is cut away at the end.
        Wp = W + 2 * P
        flat = hp.ravel()
        band = H * Wp
        base = P * Wp
        hb = flat[base:base + band]
        buf = np.empty(band, f32)
        buf2 = np.empty(band, f32)

        # Between two samples on a grid line the surface is linear, except across a module
        # wall (see border_continuity): there each side is a flat cell top, and the wall top
        # (the higher side) stands on the border.
        wall_c = np.zeros((H, W), dtype=bool)  # pair (j, j + 1) straddles a wall
        wall_r = np.zeros((H, W), dtype=bool)  # pair (i, i + 1) straddles a wall
        if W > s:
            wall_c[:, s - 1:W - 1:s] = ~np.repeat(self._xcont(h), s, axis=0)
        if H > s:
            wall_r[s - 1:H - 1:s, :] = ~np.repeat(self._xcont(h.T), s, axis=0).T
        any_walls = bool(wall_c.any() or wall_r.any())
        padded_walls = {}
        cache = {}

        def wall_mask(along_rows: bool):
            if along_rows not in padded_walls:
                padded_walls[along_rows] = np.pad(wall_r if along_rows else wall_c, P,
                                                  mode="edge")
            return padded_walls[along_rows]

        def pair_arrays(along_rows: bool):
            """(midpoints, continuous differences) of neighbour pairs, padded and raveled."""
            key = ("pair", along_rows)
            if key not in cache:
                a1 = np.concatenate([hp[1:], hp[-1:]], 0) if along_rows else \
                    np.concatenate([hp[:, 1:], hp[:, -1:]], 1)
                midp = f32(0.5) * (hp + a1)
                diff = a1 - hp
                if any_walls:
                    wall = wall_mask(along_rows)
                    midp = np.where(wall, np.maximum(hp, a1), midp)
                    diff = np.where(wall, f32(0.0), diff)
                cache[key] = (midp.ravel(), diff.ravel())
            return cache[key]

        def wall_tops(kind: str):
            """Raveled padded wall tops on pair lines / cell corners, -inf off the walls."""
            if kind not in cache:
                if kind == "wall_x":
                    wc, wr = wall_mask(False), wall_mask(True)
                    any_wall = wc[:-1, :-1] | wc[1:, :-1] | wr[:-1, :-1] | wr[:-1, 1:]
                    top = np.maximum(np.maximum(hp[:-1, :-1], hp[:-1, 1:]),
                                     np.maximum(hp[1:, :-1], hp[1:, 1:]))
                    out = np.full(hp.shape, ninf, f32)
                    out[:-1, :-1] = np.where(any_wall, top, ninf)
                else:
                    along_rows = kind == "wall_r"
                    midp = pair_arrays(along_rows)[0].reshape(hp.shape)
                    out = np.where(wall_mask(along_rows), midp, ninf)
                cache[kind] = out.ravel()
            return cache[kind]

        def horizon(cands):
            """Tangent of the horizon elevation over the band (-inf if nothing)."""
            best = np.full(band, ninf, f32)
            for c in cands:
                o = base + c.di * Wp + c.dj
                kind = c.kind
                if kind == "pt":
                    np.subtract(flat[o:o + band], hb, out=buf)
                elif kind == "mid_r" or kind == "mid_c":
                    np.subtract(pair_arrays(kind == "mid_r")[0][o:o + band], hb, out=buf)
                elif kind.startswith("wall"):
                    if not any_walls:
                        continue
                    np.subtract(wall_tops(kind)[o:o + band], hb, out=buf)
                else:
                    along_rows = kind == "lerp_r"
                    diff = pair_arrays(along_rows)[1][o:o + band]
                    if c.frac < 0.5:  # from the first sample's side
                        np.multiply(diff, f32(c.frac), out=buf2)
                        np.add(buf2, flat[o:o + band], out=buf2)
                    else:  # from the second sample's side
                        o1 = o + (Wp if along_rows else 1)
                        np.multiply(diff, f32(c.frac - 1.0), out=buf2)
                        np.add(buf2, flat[o1:o1 + band], out=buf2)
                    np.subtract(buf2, hb, out=buf)
                np.multiply(buf, f32(c.inv_dist_mm), out=buf)
                np.maximum(best, buf, out=best)
            return best

        def banded(x):  # (H, W) -> (H * Wp,) float32, pad columns = fill
            out = np.zeros((H, Wp), f32)
            out[:, P:P + W] = x
            return out.ravel()

        nx, ny = banded(n[..., 0]), banded(n[..., 1])
        nz = banded(n[..., 2])
        nz.reshape(H, Wp)[:, :P] = 1.0
        nz.reshape(H, Wp)[:, P + W:] = 1.0
        num = np.zeros(band, f32)
        den = np.zeros(band, f32)
        nd = np.empty(band, f32)
        ratio = np.empty(band, f32)
        qp = np.empty(band, f32)
        qm = np.empty(band, f32)
        for ca, sa, w, plus, minus in self._ao_slices:
            np.multiply(nx, f32(ca), out=nd)
            nd += ny * f32(sa)  # normal component along +d (|n_p| sin g)
            np.divide(nd, nz, out=ratio)  # tan g
            tp = horizon(plus)
            np.maximum(tp, -ratio, out=tp)  # clamp to the normal's hemisphere
            tm = horizon(minus)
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
            vis *= f32(0.5 * w)
            num += vis
            g = np.arctan(ratio)
            g *= nd
            g += nz
            g *= f32(w)
            den += g
        num = num.reshape(H, Wp)[:, P:P + W].astype(np.float64)
        den = den.reshape(H, Wp)[:, P:P + W].astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            ao = np.where(den > 0, num / den, 1.0)
        return np.clip(ao, 0.0, 1.0)

    # -- directional occlusion (eq. 2) ------------------------------------------------------

    def visibility(self, heights_mm, light_frame, method: str = "auto") -> np.ndarray:
        """Directional visibility ``V(p, l)``: True where the sample sees the light.

        A ray leaves each sample centre (at its height) toward the light, rising by
        ``l_z / |(l_x, l_y)|`` per mm travelled in the plane; the sample is shadowed when the
        occlusion surface (see the module docstring: linear within modules, a vertical wall
        with flat cell tops at a module border that is a step, the linear continuation at one
        that is not) rises more than ``SHADOW_TOLERANCE_MM`` above the ray anywhere inside the
        grid. Outside the grid nothing occludes; a light straight overhead shadows nothing.

        Parameters
        ----------
        heights_mm : (H, W) array_like of float
            Heights (mm).
        light_frame : (3,) array_like of float
            Toward the light, frame coordinates, ``z > 0``.
        method : {'auto', 'axis', 'march'}
            'axis': the exact fast path for a light along a grid axis (a running maximum
            along rows or columns; raises ValueError otherwise). 'march': the general ray
            march for any in-plane direction -- exact at every sample-centre line and module
            border the ray crosses, the bilinear interior of a cell being taken at its
            borders (exact where the surface is planar per module). 'auto' picks 'axis'
            when it applies. Both give the same result for a light along an axis.

        Returns
        -------
        (H, W) bool
        """
        h = self._check(heights_mm)
        l = self._light(light_frame)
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
                return self._visibility_axis(h, slope, reverse=lx < 0)
            if along_rows:
                return self._visibility_axis(h.T, slope, reverse=ly < 0).T
            raise ValueError("method='axis' needs a light along a grid axis")
        if method == "march":
            return self._visibility_march(h, lx / horiz, ly / horiz, slope)
        raise ValueError(f"unknown method {method!r}")

    def border_continuity(self, heights_mm) -> tuple[np.ndarray, np.ndarray]:
        """Which module borders are smooth continuations rather than steps (walls).

        The surface of each module is extrapolated linearly from its two outermost samples to
        the border (the same one-sided slope the normals use); a border is *continuous* when
        the two modules' extrapolated edges agree within ``wall_threshold_mm`` all along it.
        A continuous border carries the linear continuation of both modules; any other is a
        vertical wall whose top is the higher border sample (flat cell tops).

        Parameters
        ----------
        heights_mm : (H, W) array_like of float

        Returns
        -------
        across_cols : (kr, kc - 1) bool
            Border between modules ``(i, j)`` and ``(i, j + 1)``.
        across_rows : (kr - 1, kc) bool
            Border between modules ``(i, j)`` and ``(i + 1, j)``.
        """
        h = self._check(heights_mm)
        return self._xcont(h), self._xcont(h.T).T

    def wall_bounce(self, heights_mm, light_frame) -> np.ndarray:
        """One diffuse bounce off the lit module walls, per unit ``I_d`` and wall albedo.

        A module wall faces the light where the module on its far side stands higher than the
        one on the light's side. The part of it above the shadow line there (the cast shadow of
        everything toward the light) is lit with irradiance ``I_d (n_w . l)``; as a Lambertian
        strip it lights the lower samples in front of it, out to ``ShadeConfig.bounce_reach_modules``,
        with the view factor of a floor point at distance ``x`` to one module's width of wall
        spanning heights ``a..b`` above it (:func:`_wall_view`; a sample behind a higher one
        sees no wall). This is the inner reflection of paper §5.4
        (Fig. 14a) that brightens a black module lying in front of a raised occluder: eq. 2
        alone misses it, the physically based render does not.

        Parameters
        ----------
        heights_mm : (H, W) array_like of float
        light_frame : (3,) array_like of float
            Toward the light, frame coordinates, ``z > 0``.

        Returns
        -------
        (H, W) float64 ``sum_walls (n_w . l) F`` (0 on a surface without walls facing the light).
        """
        h = self._check(heights_mm)
        l = self._light(light_frame)
        s = self.samples_per_module
        dx = self.spacing_mm
        reach = int(round(self.config.bounce_reach_modules * s))
        half_width = 0.5 * s * dx          # one module's wall, seen from its middle
        out = np.zeros_like(h)
        if reach < 1:
            return out
        across_cols, across_rows = self.border_continuity(h)
        for axis, comp in ((0, float(l[0])), (1, float(l[1]))):
            if abs(comp) < 1e-9:
                continue
            # Work on rows with the light arriving from the high-index side.
            g = h if axis == 0 else h.T
            smooth = np.repeat(across_cols if axis == 0 else across_rows.T, s, axis=0)
            if comp < 0:
                g, smooth = g[:, ::-1], smooth[:, ::-1]
            slope = float(l[2]) / abs(comp)
            width = g.shape[1]
            # Shadow line height at border b: max over samples j >= b of h_j - (j + 0.5 - b) dx slope.
            reduced = g - (np.arange(width) + 0.5) * dx * slope
            ahead = np.maximum.accumulate(reduced[:, ::-1], axis=1)[:, ::-1]
            borders = np.arange(s, width, s)
            top = g[:, borders - 1]
            bottom = np.maximum(g[:, borders], ahead[:, borders] + borders * dx * slope)
            lit = (top > bottom + self.wall_threshold_mm) & ~smooth[:, borders // s - 1]
            acc = np.zeros_like(g)
            blocked = np.zeros_like(lit)
            for k in range(reach):
                # Walls whose k-th sample in front still lies on the grid (distinct columns).
                inside = borders + k < width
                if not inside.any():
                    break
                cols = borders[inside] + k
                floor = g[:, cols]
                blocked[:, inside] |= floor >= top[:, inside]
                x = (k + 0.5) * dx
                a = np.maximum(bottom[:, inside] - floor, 0.0)
                b = np.maximum(top[:, inside] - floor, 0.0)
                view = _wall_view(x, b, half_width) - _wall_view(x, a, half_width)
                seen = lit[:, inside] & ~blocked[:, inside]
                acc[:, cols] += np.where(seen, view, 0.0) * abs(comp)
            if comp < 0:
                acc = acc[:, ::-1]
            out += acc if axis == 0 else acc.T
        return out

    def lit_term(self, heights_mm, light_frame, normals=None, directional=None) -> np.ndarray:
        """``O_d`` (eq. 2) plus, if ``ShadeConfig.wall_bounce``, the walls' bounce times the
        albedo: what multiplies ``I_d rho`` in the illumination. ``directional`` is ``O_d``
        when the caller has it already."""
        od = self.directional(heights_mm, light_frame, normals) if directional is None \
            else directional
        if not self.config.wall_bounce:
            return od
        return od + self.config.albedo * self.wall_bounce(heights_mm, light_frame)

    def _xcont(self, h: np.ndarray) -> np.ndarray:
        """(H/s, W/s - 1) bool: continuity of the borders between column-modules of ``h``."""
        s = self.samples_per_module
        H, W = h.shape
        b = np.arange(s, W, s)
        if s < 2 or b.size == 0:
            return np.zeros((H // s, b.size), dtype=bool)
        e_left = 1.5 * h[:, b - 1] - 0.5 * h[:, b - 2]
        e_right = 1.5 * h[:, b] - 0.5 * h[:, b + 1]
        mismatch = np.abs(e_left - e_right).reshape(H // s, s, b.size).max(axis=1)
        return mismatch <= self.wall_threshold_mm

    def _visibility_axis(self, h: np.ndarray, slope: float, reverse: bool) -> np.ndarray:
        """Light along +columns (``reverse``: -columns). ``h`` (H, W); returns (H, W) bool.

        Candidates for sample ``i`` are the centres ``j > i`` (height ``h_j`` at ``j - i``
        samples) and the tops of the module borders ``b > i`` at ``b - 1/2 - i``: the far
        module's first sample at a wall, the higher extrapolated edge at a continuous border
        (everything in between is linear along the ray). Shadowed iff
        ``max_{j>i} C_j > h_i - i dx tan + tol`` with ``C_j = height_j - pos_j dx tan``: a
        suffix running maximum (``np.maximum.accumulate``).
        """
        if reverse:
            h = h[:, ::-1]
        H, W = h.shape
        s = self.samples_per_module
        g = self.spacing_mm * slope
        pos = np.arange(W, dtype=np.float64)
        C = h - pos * g
        b = np.arange(s, W, s)
        if b.size:
            top = h[:, b]
            if s >= 2:
                cont = np.repeat(self._xcont(h), s, axis=0)
                e_left = 1.5 * h[:, b - 1] - 0.5 * h[:, b - 2]
                e_right = 1.5 * top - 0.5 * h[:, b + 1]
                top = np.where(cont, np.maximum(e_left, e_right), top)
            C[:, b] = np.maximum(C[:, b], top - (b - 0.5) * g)
        suffix = np.maximum.accumulate(C[:, ::-1], axis=1)[:, ::-1]
        ahead = np.full((H, W), -np.inf)
        ahead[:, :-1] = suffix[:, 1:]
        vis = ~(ahead > h - pos * g + SHADOW_TOLERANCE_MM)
        return vis[:, ::-1] if reverse else vis

    # general march ------------------------------------------------------------------------
    #
    # A "line grid" g (L lines x N positions) is h.T for crossings of column lines (X events:
    # lines = columns, positions along the rows) and h for row lines (Y events). `along_p`
    # (kL, kN + 1), raveled, is 0.5 where the border before position-module m of line-module
    # lm is continuous (0 at the grid's edges), else 0; `cross_p` (kN, kL + 1), raveled, the
    # same for the borders between line-modules, by position-module and border number.

    def _module_interp(self, gf, N, along_p, li, lm, c, m):
        """Height on line ``li`` (module ``lm``) at position ``c`` inside position-module ``m``.

        Linear between the module's samples; in the half-sample band next to a border it is
        extrapolated if the border is continuous, else clamped flat (the cell top).
        """
        s = self.samples_per_module
        lo = m * s
        if s == 1:
            return gf[li * N + lo]
        k = lm * (N // s + 1) + m  # along_p raveled, as half-sample extensions
        yy = np.minimum(np.maximum(c - 0.5, lo - along_p[k]), (lo + (s - 1)) + along_p[k + 1])
        r0 = np.minimum(np.maximum(yy.astype(np.int64), lo), lo + (s - 2))  # yy >= -0.5
        at = li * N + r0
        v0 = gf[at]
        return v0 + (yy - r0) * (gf[at + 1] - v0)

    def _side_interp(self, gf, shape, along_p, li, c, m, side):
        """:meth:`_module_interp`, continued across a line border if ``side`` says so."""
        L, N = shape
        s = self.samples_per_module
        lm = li // s
        v = self._module_interp(gf, N, along_p, li, lm, c, m)
        if side is not None and s >= 2:
            cross_p, inner, jb = side
            cont = cross_p[m * (L // s + 1) + jb] > 0
            if cont.any():
                vi = self._module_interp(gf, N, along_p, np.minimum(np.maximum(inner, 0), L - 1),
                                         lm, c, m)
                v = np.where(cont, v + 0.5 * (v - vi), v)
        return v

    def _line_values(self, gf, shape, along_p, line, coord, side=None):
        """Occlusion surface on grid lines (see above), -inf off the grid.

        ``line``: integer line index; ``coord``: continuous position along the line in sample
        units (grid border at 0 and ``N``; sample ``i`` centred at ``i + 1/2``). ``side``:
        None on a sample-centre line; for one side of a line border, ``(cross_p, inner,
        border)``: the inner neighbour line (same module) and the border number, so the value
        is extrapolated to the border when it is continuous. On a position border (within
        ``_CORNER_EPS``) both position-modules count -- the wall top.
        """
        L, N = shape
        s = self.samples_per_module
        kN = N // s
        valid = (line >= 0) & (line < L) & (coord >= 0.0) & (coord <= N)
        li = np.minimum(np.maximum(line, 0), L - 1)
        c = np.minimum(np.maximum(coord, 0.0), float(N))
        b = np.rint(c / s)  # nearest position border
        m = np.minimum(np.floor(c / s), kN - 1).astype(np.int64)
        val = self._side_interp(gf, shape, along_p, li, c, m, side)
        near = (np.abs(c - b * s) < _CORNER_EPS) & (b > 0) & (b < kN)
        if near.any():
            idx = np.nonzero(near)
            bi = b[idx].astype(np.int64)
            m2 = np.where(m[idx] == bi, bi - 1, bi)
            side2 = None if side is None else (side[0], side[1][idx], side[2][idx])
            val[idx] = np.maximum(
                val[idx], self._side_interp(gf, shape, along_p, li[idx], c[idx], m2, side2))
        val[~valid] = -np.inf
        return val

    def _visibility_march(self, h: np.ndarray, dX: float, dY: float, slope: float) -> np.ndarray:
        """General in-plane direction ``(dX, dY)`` (unit, cols/rows). Returns (H, W) bool.

        All samples with the same phase inside their module (row % s, col % s) meet the same
        sequence of events -- crossings of sample-centre lines and module borders -- at the
        same distances and relative line offsets, so the events are tabulated per phase. The
        samples then march together, a block of events at a time, each event evaluated
        exactly (linear along the line, walls as the higher side); a sample leaves the march
        once shadowed, above the highest sample, or off the grid.
        """
        H, W = h.shape
        s = self.samples_per_module
        g = self.spacing_mm * slope  # ray rise per sample unit travelled
        hmax = float(h.max())
        xa = self._xcont(h)  # (kr, kc-1): borders between column-modules
        xb = self._xcont(h.T)  # (kc, kr-1): borders between row-modules

        def pad_cols(a):  # False at the grid's edges; raveled, as half-sample extensions
            return 0.5 * np.pad(a, ((0, 0), (1, 1)), constant_values=False).ravel()

        hT = np.ascontiguousarray(h.T)
        grids = (
            # X events: lines = columns (grid h.T); along = row-module borders per col-module
            (hT.ravel(), hT.shape, pad_cols(xb), pad_cols(xa)),
            # Y events: lines = rows (grid h)
            (np.ascontiguousarray(h).ravel(), h.shape, pad_cols(xa), pad_cols(xb)),
        )
        use_x = abs(dX) > _AXIS_EPS
        use_y = abs(dY) > _AXIS_EPS
        t_lim = min(math.hypot(H, W) + 2.0, (hmax - float(h.min())) / g + 1.0)
        pa = list(range(s)) if use_y else [None]
        pb = list(range(s)) if use_x else [None]
        tables = [self._events(dX, dY, a, b, t_lim, use_x, use_y) for a in pa for b in pb]
        L = max(tb[0].size for tb in tables)
        T_tab = np.full((len(tables), L), np.inf)
        K_tab = np.full((len(tables), L), -1, dtype=np.int64)
        O1_tab = np.zeros((len(tables), L), dtype=np.int64)
        O2_tab = np.zeros((len(tables), L), dtype=np.int64)
        for i, (t, kind, o1, o2) in enumerate(tables):
            T_tab[i, :t.size], K_tab[i, :t.size] = t, kind
            O1_tab[i, :t.size], O2_tab[i, :t.size] = o1, o2

        R0, C0 = np.divmod(np.arange(H * W), W)
        phase = (R0 % s if use_y else 0) * len(pb) + (C0 % s if use_x else 0)
        h0 = h.ravel()
        Y0 = R0 + 0.5
        X0 = C0 + 0.5
        ahead = self._ahead_bound(h, dX, dY, use_x, use_y)

        def done(idx, t_end):
            """The ray at ``t_end`` is above anything left ahead of it, or off the grid."""
            with np.errstate(invalid="ignore"):
                xe = X0[idx] + t_end * dX
                ye = Y0[idx] + t_end * dY
                off = ~((xe >= 0) & (xe <= W) & (ye >= 0) & (ye <= H))
            # the samples the surface can use from there on: rows/cols from one before the
            # one containing the point (interpolation, a wall's two sides), onward
            if use_y:
                ye = np.nan_to_num(ye, nan=0.0, posinf=H, neginf=0.0)
                rr = np.floor(ye) - (1 if dY > 0 else -1)
                rr = np.clip(rr, 0, H - 1).astype(np.int64)
            else:
                rr = R0[idx]
            if use_x:
                xe = np.nan_to_num(xe, nan=0.0, posinf=W, neginf=0.0)
                cc = np.floor(xe) - (1 if dX > 0 else -1)
                cc = np.clip(cc, 0, W - 1).astype(np.int64)
            else:
                cc = C0[idx]
            with np.errstate(invalid="ignore"):
                above = h0[idx] + t_end * g > ahead[rr, cc] + SHADOW_TOLERANCE_MM
            return off | above

        shadow = np.zeros(H * W, dtype=bool)
        active = np.arange(H * W)
        active = active[~done(active, np.zeros(active.size))]
        e0, block = 0, _EVENT_BLOCK
        while e0 < L and active.size:
            ph = phase[active]
            e1 = min(L, e0 + block)
            t = T_tab[ph, e0:e1]
            kind = K_tab[ph, e0:e1]
            o1 = O1_tab[ph, e0:e1]
            o2 = O2_tab[ph, e0:e1]
            e0, block = e1, 2 * block  # most rays end early: start small, then grow
            hit = np.zeros(active.size, dtype=bool)
            for kd, lines0, pos0, dpos in ((0, C0, Y0, dY), (1, R0, X0, dX)):
                gf, gshape, along_p, cross_p = grids[kd]
                for wall in (False, True):
                    sel = (kind == kd) & ((o1 != o2) if wall else (o1 == o2))
                    si, ei = np.nonzero(sel)
                    if si.size == 0:
                        continue
                    smp = active[si]
                    tt = t[si, ei]
                    z = h0[smp] + tt * g + SHADOW_TOLERANCE_MM
                    coord = pos0[smp] + tt * dpos
                    near = lines0[smp] + o1[si, ei]
                    if not wall:
                        v = self._line_values(gf, gshape, along_p, near, coord)
                    else:
                        far = lines0[smp] + o2[si, ei]
                        step = np.sign(far - near)
                        jb = np.clip(np.maximum(near, far) // s, 0, gshape[0] // s)
                        v = np.maximum(
                            self._line_values(gf, gshape, along_p, near, coord,
                                              (cross_p, near - step, jb)),
                            self._line_values(gf, gshape, along_p, far, coord,
                                              (cross_p, far + step, jb)))
                    hit[si[v > z]] = True
            shadow[active[hit]] = True
            active = active[~hit]
            if active.size:
                active = active[~done(active, t[~hit, -1])]
        return ~shadow.reshape(H, W)

    def _ahead_bound(self, h, dX, dY, use_x, use_y) -> np.ndarray:
        """(H, W): an upper bound of the occlusion surface over the samples at and beyond each
        sample in the ray's direction (a quadrant; the sample's own row or column for a ray
        along an axis).

        Within a module, the surface (interpolated, or extrapolated to a continuous border)
        never exceeds ``max + 1.5 (max - min)`` of the module's samples (the most negative
        bilinear extrapolation weights sum to -1.5).
        """
        s = self.samples_per_module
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

    def _events(self, dX, dY, a, b, t_lim, use_x, use_y):
        """Sorted events ``(t, kind, o1, o2)`` for one phase; kind 0 = X line, 1 = Y line.

        For an X-line event the occluder is on column(s) ``c0 + o1`` and ``c0 + o2`` (equal for
        a sample-centre line; the near and far side of a module border); similarly for Y with
        rows. ``t`` is the in-plane distance in samples.
        """
        s = self.samples_per_module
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

    def directional(self, heights_mm, light_frame, normals=None) -> np.ndarray:
        """Directional occlusion ``O_d = V(p, l) * max(0, n . l)`` (eq. 2).

        Parameters
        ----------
        heights_mm : (H, W) array_like of float
            Heights (mm).
        light_frame : (3,) array_like of float
            Toward the light, frame coordinates, ``z > 0`` (normalised here).
        normals : (H, W, 3) array_like of float, optional
            Unit normals (computed by :meth:`normals` if omitted).

        Returns
        -------
        (H, W) float64 in [0, 1]; a flat lit surface gives ``l_z = sin(elevation)``.
        """
        h = self._check(heights_mm)
        l = self._light(light_frame)
        n = self.normals(h) if normals is None else np.asarray(normals, dtype=np.float64)
        cosine = np.maximum(0.0, n @ l)
        return np.where(self.visibility(h, l), cosine, 0.0)

    # -- illumination and tone mapping (eqs. 3, 4) ------------------------------------------

    def _reference(self, light) -> float:
        c = self.config
        ref = c.ambient_lux * c.albedo * math.pi
        if light is not None:
            ref += c.directional_lux * c.albedo * self._light(light)[2]
        return ref

    def _combine(self, ao: np.ndarray, od: np.ndarray | None) -> np.ndarray:
        c = self.config
        illum = c.ambient_lux * c.albedo * math.pi * ao
        if od is not None:
            illum = illum + c.directional_lux * c.albedo * od
        return illum

    def illumination(self, heights_mm, light_frame=None) -> np.ndarray:
        """Illumination ``I = I_a rho pi O_a + I_d rho O_d`` (eq. 3), lux; ``O_d`` here is
        :meth:`lit_term` (eq. 2 plus the walls' bounce unless ``ShadeConfig.wall_bounce`` is off).

        Parameters
        ----------
        heights_mm : (H, W) array_like of float
            Heights (mm).
        light_frame : (3,) array_like of float or None
            Toward the light (frame coordinates); None = ambient light only (``I_d`` term 0).

        Returns
        -------
        (H, W) float64, lux.
        """
        h = self._check(heights_mm)
        n = self.normals(h)
        ao = self.ambient_occlusion(h, n)
        od = None if light_frame is None else self.lit_term(h, light_frame, n)
        return self._combine(ao, od)

    def tone_map(self, illum, light_frame=None) -> np.ndarray:
        """Grey values ``G = clip(I / I_ref, 0, 1) ** gamma`` (eq. 4).

        ``I_ref = I_a rho pi + I_d rho sin(elevation)`` -- a flat, unoccluded surface facing
        ``N`` under the same lights (``sin(elevation) = l_z`` of the normalised light) -- or
        ``I_a rho pi`` when ``light_frame`` is None. This is our choice of the normalisation
        the paper leaves open.

        Parameters
        ----------
        illum : array_like of float
            Illumination (lux), any shape.
        light_frame : (3,) array_like of float or None
            The light the illumination was computed with (None = ambient only).

        Returns
        -------
        float64 array of ``illum``'s shape, in [0, 1].
        """
        x = np.asarray(illum, dtype=np.float64) / self._reference(light_frame)
        return np.clip(x, 0.0, 1.0) ** self.config.gamma

    def _ambient_image(self, h: np.ndarray, ao: np.ndarray | None = None) -> np.ndarray:
        if ao is None:
            ao = self.ambient_occlusion(h)
        return self.tone_map(self._combine(ao, None), None)

    def images(self, original_heights, carved_heights, light_frame) -> Images:
        """The three simulated images of §4.2 plus the carved surface's occlusion terms.

        Parameters
        ----------
        original_heights, carved_heights : (H, W) array_like of float
            Heights (mm) of the uncarved and carved surface on the same grid.
        light_frame : (3,) array_like of float
            The directional light (frame coordinates, toward the light, ``z > 0``).

        Returns
        -------
        Images
            ``U``: original under ambient light; ``Qa``: carved, ambient only; ``Qad``: carved,
            ambient + directional; ``ambient_occlusion`` (O_a) and ``directional`` (O_d) of the
            carved surface. All (H, W) float64. ``U`` of the last original seen is cached
            (it is compared by value), so repeated calls with one original cost one AO.
        """
        orig = self._check(original_heights)
        carved = self._check(carved_heights)
        if orig.shape != carved.shape:
            raise ValueError(f"original {orig.shape} and carved {carved.shape} grids differ")
        if (self._cache_key is not None and self._cache_key.shape == orig.shape
                and np.array_equal(self._cache_key, orig)):
            U = self._cache_value
        else:
            U = self._ambient_image(orig)
            self._cache_key = orig.copy()
            self._cache_value = U
        n = self.normals(carved)
        ao = self.ambient_occlusion(carved, n)
        od = self.directional(carved, light_frame, n)
        Qa = self.tone_map(self._combine(ao, None), None)
        lit = self.lit_term(carved, light_frame, directional=od)
        Qad = self.tone_map(self._combine(ao, lit), light_frame)
        return Images(U=U.copy(), Qa=Qa, Qad=Qad, ambient_occlusion=ao, directional=od)


def _wall_view(x: float, h, half_width: float):
    """View factor from a floor point to a vertical rectangle in front of it: distance ``x``,
    height ``0..h`` above the point, ``half_width`` to each side (the classic differential-
    area-to-rectangle factor, twice the one-sided one); ``(1 - x / sqrt(x^2 + h^2)) / 2`` for
    an infinitely wide wall."""
    r = np.sqrt(x * x + h * h)
    return (np.arctan(half_width / x) - x / r * np.arctan(half_width / r)) / np.pi


def simulate(original_heights, carved_heights, spacing_mm: float, samples_per_module: int,
             light_frame, config: ShadeConfig = ShadeConfig()) -> Images:
    """One-shot :meth:`Shader.images`: build a :class:`Shader` and render U, Q_a, Q_ad.

    Parameters
    ----------
    original_heights, carved_heights : (H, W) array_like of float
        Heights (mm) along ``N``; ``H``, ``W`` multiples of ``samples_per_module``.
    spacing_mm : float
        Sample spacing (mm).
    samples_per_module : int
        Samples per module side.
    light_frame : (3,) array_like of float
        Toward the light, frame coordinates (u, v, N), ``z > 0``.
    config : ShadeConfig

    Returns
    -------
    Images
    """
    return Shader(spacing_mm, samples_per_module, config).images(
        original_heights, carved_heights, light_frame)
