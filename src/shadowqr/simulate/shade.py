"""Light simulation on a height field (paper §4.2, eqs. 1-4): the front of the simulator.

:class:`Shader` is built once per sample grid and combines ambient occlusion
(:mod:`.occlusion`), cast shadows (:mod:`.visibility`) and the walls' bounce (:mod:`.bounce`)
into illumination and tone-mapped images. Heights ``h[row, col]`` are mm along the frame's
normal ``N``; rows run along ``v``, columns along ``u``, and vectors are in frame coordinates
``(u, v, N)``. The model is described in docs/method/shading.md.
"""
from __future__ import annotations

import math

import numpy as np

from ..datatypes import Images, ShadeConfig
from . import bounce, occlusion, visibility
from .heightfield import SampleGrid, check_heights, module_normals, unit_light
from .visibility import SHADOW_TOLERANCE_MM

__all__ = ["Shader", "simulate", "SHADOW_TOLERANCE_MM"]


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
        this is a vertical wall; otherwise the surface continues smoothly across it (see
        :meth:`border_continuity`).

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
        self.grid = SampleGrid(spacing_mm, s, self.wall_threshold_mm)
        self._ao_sampling = occlusion.ao_sampling(config, self.grid)
        self.ao_radius_samples = self._ao_sampling.radius_samples
        self._cache_key: np.ndarray | None = None
        self._cache_value: np.ndarray | None = None
        # The last carved surface's normals and AO: the window walks shade one surface under
        # many lights, and neither depends on the light.
        self._carved_key: np.ndarray | None = None
        self._carved_value: tuple[np.ndarray, np.ndarray] | None = None

    def _check(self, heights_mm) -> np.ndarray:
        return check_heights(heights_mm, self.samples_per_module)

    @staticmethod
    def _light(light_frame) -> np.ndarray:
        return unit_light(light_frame)

    # -- the surface ------------------------------------------------------------------------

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
        return module_normals(self._check(heights_mm), self.grid)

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
        return self.grid.column_continuity(h), self.grid.column_continuity(h.T).T

    # -- the three light terms ----------------------------------------------------------------

    def ambient_occlusion(self, heights_mm, normals=None) -> np.ndarray:
        """Ambient occlusion ``O_a = (1/pi) int_Omega V(p, w) (n . w) dw`` (eq. 1).

        Horizon-based with ``N`` as the slice axis: for each pair of opposite lattice
        directions (``ShadeConfig.ao_directions``, rounded up to a full lattice set) the
        horizons are searched out to ``ao_radius_modules`` on the occlusion surface (linear
        between samples, flat cell tops and a wall top at a step, flat beyond the grid), and
        the visible cosine-weighted arc is integrated analytically; the result is normalised
        by the same sum with an open sky, so a plane gives exactly 1.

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
        return occlusion.ambient_occlusion(h, n, self.grid, self._ao_sampling)

    def visibility(self, heights_mm, light_frame, method: str = "auto") -> np.ndarray:
        """Directional visibility ``V(p, l)``: True where the sample sees the light.

        A ray leaves each sample centre (at its height) toward the light, rising by
        ``l_z / |(l_x, l_y)|`` per mm travelled in the plane; the sample is shadowed when the
        occlusion surface (linear within modules, a vertical wall with flat cell tops at a
        module border that is a step, the linear continuation at one that is not) rises more
        than ``SHADOW_TOLERANCE_MM`` above the ray anywhere inside the grid. Outside the grid
        nothing occludes; a light straight overhead shadows nothing.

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
        return visibility.visibility(h, l, self.grid, method)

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

    def wall_bounce(self, heights_mm, light_frame) -> np.ndarray:
        """One diffuse bounce off the lit module walls, per unit ``I_d`` and wall albedo.

        A module wall faces the light where the module on its far side stands higher than the
        one on the light's side. The part of it above the shadow line there is lit with
        irradiance ``I_d (n_w . l)``; as a Lambertian strip it lights the lower samples in
        front of it, out to ``ShadeConfig.bounce_reach_modules``, with the view factor of one
        module's width of wall (:func:`shadowqr.simulate.bounce.wall_view`; a sample behind a
        higher one sees no wall). These are the inner reflections of paper §5.4.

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
        return bounce.wall_bounce(h, l, self.grid, self.config.bounce_reach_modules)

    def lit_term(self, heights_mm, light_frame, normals=None, directional=None) -> np.ndarray:
        """``O_d`` (eq. 2) plus, if ``ShadeConfig.wall_bounce``, the walls' bounce times the
        albedo: what multiplies ``I_d rho`` in the illumination. ``directional`` is ``O_d``
        when the caller has it already."""
        od = self.directional(heights_mm, light_frame, normals) if directional is None \
            else directional
        if not self.config.wall_bounce:
            return od
        return od + self.config.albedo * self.wall_bounce(heights_mm, light_frame)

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
        ``I_a rho pi`` when ``light_frame`` is None: our choice of the normalisation the paper
        leaves open. A flat uncarved code renders white (1.0).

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

    def grey_in_room(self, ambient_occlusion, lit_term, light_frame,
                     ambient_scale: float) -> np.ndarray:
        """``Q_ad`` with the room's light ``ambient_scale`` times ``ShadeConfig.ambient_lux``
        (the lamp unchanged), from the carved surface's ``O_a`` and :meth:`lit_term`: the grey
        image in a brighter (or darker) room, without shading the surface again."""
        c = self.config
        scaled = c.ambient_lux * float(ambient_scale)
        illum = scaled * c.albedo * math.pi * np.asarray(ambient_occlusion) \
            + c.directional_lux * c.albedo * np.asarray(lit_term)
        reference = scaled * c.albedo * math.pi + c.directional_lux * c.albedo * \
            self._light(light_frame)[2]
        return np.clip(illum / reference, 0.0, 1.0) ** c.gamma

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
        n, ao = self._normals_and_ao(carved)
        od = self.directional(carved, light_frame, n)
        Qa = self.tone_map(self._combine(ao, None), None)
        lit = self.lit_term(carved, light_frame, directional=od)
        Qad = self.tone_map(self._combine(ao, lit), light_frame)
        return Images(U=U.copy(), Qa=Qa, Qad=Qad, ambient_occlusion=ao, directional=od)

    def _normals_and_ao(self, carved: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The normals and ambient occlusion of ``carved``, kept for the last surface seen
        (compared by value; copies, so a caller's edits cannot reach the kept ones)."""
        if (self._carved_key is None or self._carved_key.shape != carved.shape
                or not np.array_equal(self._carved_key, carved)):
            n = self.normals(carved)
            self._carved_value = (n, self.ambient_occlusion(carved, n))
            self._carved_key = carved.copy()
        n, ao = self._carved_value
        return n.copy(), ao.copy()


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
