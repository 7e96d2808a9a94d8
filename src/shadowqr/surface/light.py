"""The light (paper §4.1): the smallest elevation at which every white module is lit.

A white sample ``p`` at distance ``d`` behind an upstream sample ``q`` (toward the light) sees
the light when ``h_q - h_p < d * tan(elevation)`` for every such ``q``; the facing condition
``n . l > 0`` is the limit of that inequality for the nearest ``q``. The minimal elevation is the
largest such slope over all white samples.
"""
from __future__ import annotations

import numpy as np

from ..datatypes import canonical
from ..errors import PlacementError


def minimal_elevation_deg(heights_mm: np.ndarray, white: np.ndarray, spacing_mm: float,
                          light_axis: int) -> float:
    """Smallest light elevation (degrees above the frame plane) lighting all ``white`` samples.

    Parameters
    ----------
    heights_mm : (H, W) float64
        Original surface heights on the sample grid.
    white : (H, W) bool
        Samples that must be lit.
    spacing_mm : float
        Sample spacing.
    light_axis : int
        Side the light comes from (see ``CarvePlan.light_axis``).
    """
    h = canonical(np.asarray(heights_mm, dtype=np.float64), light_axis)
    w = canonical(np.asarray(white, dtype=bool), light_axis)
    best = -np.inf
    if not w.any():
        return 0.0
    # No rise exceeds the highest sample over the lowest white one: once that rise over the
    # distance cannot beat the best slope, no farther row can (exact, rounding is monotonic).
    reach = float(h.max() - h[w].min())
    # Row q lies upstream of row p = q + d (toward the light): the light must clear the slope
    # (h_q - h_p) / (d * spacing) for every d. Scaling the largest rise gives the largest slope.
    for d in range(1, h.shape[0]):
        inv = 1.0 / (d * spacing_mm)
        if best > 0.0 and reach * inv <= best:
            break
        lit = w[d:]
        if not lit.any():
            continue
        rise = np.max(h[:-d] - h[d:], where=lit, initial=-np.inf)
        best = max(best, float(rise * inv))
    if not np.isfinite(best):
        return 0.0
    return float(np.degrees(np.arctan(max(best, 0.0))))


def lit_targets(dark: np.ndarray, s: int) -> np.ndarray:
    """(N*s, N*s) bool: the central samples (middle third) of white modules, where a decoder
    reads them; these must see the light."""
    lo = s // 3
    centre = np.zeros(s, dtype=bool)
    centre[lo:s - lo] = True
    within = np.tile(centre, dark.shape[0])
    white = np.repeat(np.repeat(~dark, s, axis=0), s, axis=1)
    return white & within[:, None] & within[None, :]


def design_elevation(min_elevation: float, options) -> float:
    """The elevation the code is designed for: ``options.light_elevation_deg`` (at least the
    spot's ``min_elevation``), or automatic: the minimum plus the margin, at least the floor."""
    if options.light_elevation_deg is None:
        elevation = max(min_elevation + options.elevation_margin_deg, options.elevation_floor_deg)
        if elevation >= 89.0:
            raise PlacementError(
                f"this spot is too curved for the code: a light would need {min_elevation:.0f}° "
                "elevation to reach every white module; choose a flatter spot or a smaller code "
                "(--module-size, --version)")
        return float(elevation)
    elevation = float(options.light_elevation_deg)
    if elevation < min_elevation and not options.write_unreadable:
        raise PlacementError(
            f"at --light-elevation {elevation:g}° some white modules would be in shadow: this "
            f"spot needs at least {min_elevation:.1f}°; use a higher elevation or 'auto'")
    return elevation
