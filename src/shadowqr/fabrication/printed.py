"""The surface as printed: a carved height field quantised to a printer's layers.

A layer printer builds the solid as slabs ``layer_mm`` thick stacked along the up vector U;
each slab is the slice of the solid at its mid-height, extruded along U. Where the surface is
oblique to the layers it becomes a staircase (treads across U, risers along it, the risers
passing through the true surface at mid-layer); within a layer, the outline is traced by an
extrusion line ``line_mm`` wide, so steps across a layer are rounded to it.

Everything here works in the height-field picture of ``datatypes.Heightfield``: heights ``h``
along the frame normal N over the frame's (x, y) sample grid, U given in frame components
(U.u, U.v, U.N). The result is ``h_p(x, y)``, the top of the printed solid along each sample's
column. A point of the column lies in the printed solid iff its projection along U onto its
layer's mid-plane lies in the solid; within the ±layer/2 of that projection (at most 0.1 mm at
0.2 mm layers, below a sample) the surface is taken as linear, which makes the top of each
layer on each column a closed form: three candidate layers, all vectorised.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..datatypes import Frame
from .printers import PrintProfile

#: A profile with layers and lines at most this fine (mm) is shaded as the ideal mesh: resin's
#: 0.05 mm steps are a fifth of the 0.24-0.3 mm samples of 1.2-1.5 mm modules (their shadow at
#: 21 deg is half a sample), below what the grid resolves. Fixed in mm, not per spot, so a
#: resin carving never depends on it.
IDEAL_LAYER_MM = 0.05
IDEAL_LINE_MM = 0.1
#: The Gaussian standing for a line's rounding has sigma = line / 4: the bead that turns a
#: step is a half-round of diameter ``line``, and +-2 sigma spans it.
LINE_SIGMA_SHARE = 0.25
#: Columns this close to lying in the layers (|U.N| below it) are treated as on a wall.
_FLAT_UN = 1e-9


@dataclass(frozen=True)
class Printing:
    """How one code is printed: the up vector in the code's frame and the printer's steps."""

    up_frame: np.ndarray
    """(3,) float64 unit: U's (u, v, N) components."""
    layer_mm: float
    line_mm: float
    phase_mm: float = 0.0
    """Height along U of a layer boundary, measured from the frame's origin (0: the code's
    centre lies on one, as a flat top of a whole number of layers does)."""


def is_ideal(profile: PrintProfile) -> bool:
    """True when ``profile``'s steps are below what the sample grid resolves."""
    return profile.layer_mm <= IDEAL_LAYER_MM + 1e-12 and profile.line_mm <= IDEAL_LINE_MM + 1e-12


def printing(frame: Frame, up_model: np.ndarray, profile: PrintProfile,
             phase_mm: float = 0.0) -> Printing:
    """The ``Printing`` of a code in ``frame`` printed with ``up_model`` (model axes) up."""
    up = np.asarray(up_model, dtype=np.float64)
    up = frame.direction_in_frame(up / np.linalg.norm(up))
    return Printing(up_frame=up, layer_mm=float(profile.layer_mm),
                    line_mm=float(profile.line_mm), phase_mm=float(phase_mm))


def printed_heights(heights_mm: np.ndarray, x_mm: np.ndarray, y_mm: np.ndarray,
                    how: Printing) -> np.ndarray:
    """(H, W) the printed heights along N of the surface ``heights_mm`` (rows along ``y_mm``,
    columns along ``x_mm``, uniformly spaced)."""
    h = np.asarray(heights_mm, dtype=np.float64)
    spacing = float(x_mm[1] - x_mm[0])
    rounded = round_lines(h, spacing, how)
    return quantise(rounded, np.asarray(x_mm, dtype=np.float64),
                    np.asarray(y_mm, dtype=np.float64), how)


def round_lines(heights_mm: np.ndarray, spacing_mm: float, how: Printing) -> np.ndarray:
    """``heights_mm`` smoothed within the layers only (a Gaussian of sigma line/4 along the
    in-layer directions), so the staircase the layers then make keeps its sharp risers."""
    sigma = LINE_SIGMA_SHARE * how.line_mm
    ux, uy, un = how.up_frame
    s = float(np.hypot(ux, uy))
    # In xy, the in-layer directions are w (across the stacking direction, full sigma) and the
    # stacking direction t, foreshortened by |U.N| (a wall's layers are lines along w).
    t = np.array([ux, uy]) / s if s > 1e-9 else np.array([1.0, 0.0])
    w = np.array([-t[1], t[0]])
    sigma_t = sigma * (abs(un) if s > 1e-9 else 1.0)
    cov = sigma ** 2 * np.outer(w, w) + sigma_t ** 2 * np.outer(t, t)
    cov += (1e-3 * spacing_mm) ** 2 * np.eye(2)
    reach = max(1, int(np.ceil(3.0 * sigma / spacing_mm)))
    offsets = np.arange(-reach, reach + 1) * spacing_mm
    dx, dy = np.meshgrid(offsets, offsets)            # kernel[row=dy, col=dx]
    d = np.stack([dx, dy], axis=-1)
    kernel = np.exp(-0.5 * np.einsum("...i,ij,...j->...", d, np.linalg.inv(cov), d))
    kernel /= kernel.sum()
    return ndimage.convolve(heights_mm, kernel, mode="nearest")


def quantise(heights_mm: np.ndarray, x_mm: np.ndarray, y_mm: np.ndarray,
             how: Printing) -> np.ndarray:
    """The top of the layered solid on each sample's column (see the module's docstring)."""
    t = how.layer_mm
    ux, uy, un = (float(c) for c in how.up_frame)
    if abs(un) < _FLAT_UN:
        un = _FLAT_UN
    h = heights_mm
    base = ux * x_mm[None, :] + uy * y_mm[:, None] - how.phase_mm   # height along U at h = 0
    k0 = np.floor((base + un * h) / t)
    best = np.full(h.shape, -np.inf)
    # A column point at h' is shifted lambda = A - un * h' along U onto its layer's mid-plane
    # (A: the mid-plane's height along U above the column's base). The lower half of a layer
    # (lambda > 0) meets the surface on the side U's xy part points to, the upper half the
    # other: each takes that side's one-sided slope a, as the sample grid's linear
    # interpolation would. Inside then reads h' * g <= h + A * (a - un).
    for a, half in ((_slope(h, x_mm, y_mm, ux, uy, +1), (-0.5 * t, 0.0)),
                    (_slope(h, x_mm, y_mm, ux, uy, -1), (0.0, 0.5 * t))):
        g = (ux * ux + uy * uy) + un * a
        for dk in (-1.0, 0.0, 1.0):
            A = (k0 + dk + 0.5) * t - base
            rhs = h + A * (a - un)
            ends = ((A + half[0]) / un, (A + half[1]) / un)
            top, bottom = np.maximum(*ends), np.minimum(*ends)
            full = top * g <= rhs
            with np.errstate(divide="ignore", invalid="ignore"):
                cut = np.where(g > 0, rhs / g, -np.inf)
            part = np.where(cut >= bottom, np.minimum(cut, top), -np.inf)
            best = np.maximum(best, np.where(full, top, part))
    # Every column meets a layer within one of its own (the slab reaches +-t/2 along U).
    return np.where(np.isfinite(best), best, h)


def _slope(h: np.ndarray, x_mm, y_mm, ux: float, uy: float, side: int) -> np.ndarray:
    """dh per unit shift along (ux, uy), one-sided: toward +(ux, uy) for ``side`` +1, away
    from it for -1 (the grid's edges repeat their last difference)."""
    slope = np.zeros_like(h)
    for axis, c, coords in ((1, ux, x_mm), (0, uy, y_mm)):
        if c == 0.0 or h.shape[axis] < 2:
            continue
        diff = np.diff(h, axis=axis) / float(coords[1] - coords[0])
        forward = np.concatenate([diff, np.take(diff, [-1], axis=axis)], axis=axis)
        backward = np.concatenate([np.take(diff, [0], axis=axis), diff], axis=axis)
        slope += c * (forward if c * side > 0 else backward)
    return slope
