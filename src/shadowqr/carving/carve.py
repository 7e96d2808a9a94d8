"""Carving (paper §4.1 and eq. 8): heights that put every black module in cast shadow.

Work happens in a *canonical* orientation in which the light comes from row 0 (``np.rot90`` by
the plan's ``light_axis``), where every column of modules is independent. The same formula is
evaluated on the shading grid and on the mesh lattice, so what is simulated is what is built;
``docs/method/optimization.md`` describes the subregions, the shadow line and the ramps.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import turned_rays
from ..surface.sampling import SurfacePatch
from ..datatypes import Carving, CarvePlan, Heightfield, canonical, uncanonical


@dataclass(frozen=True)
class Subregions:
    """The carving subregions of a module matrix in canonical orientation.

    Arrays are (N, N) over the full symbol (quiet zone included), canonical orientation.
    """

    run_start: np.ndarray
    """int: for a black module, the row of the first black module of its run; -1 otherwise."""
    run_end: np.ndarray
    """int: for a black module, the row of the last black module of its run; -1 otherwise."""
    occluder_run_length: np.ndarray
    """int: for a white module, the length of the black run right behind it (0 if none)."""


#: Steepest outward ramp on a white occluder, as a multiple of the light's slope tan(theta): a
#: ramp costs less than a level step of the same height, and a steeper one outshines the other
#: white modules (the choice is discussed in docs/method/optimization.md).
MAX_RAMP_SLOPE = 0.6


def subregions(dark_canonical: np.ndarray) -> Subregions:
    """Partition a canonical module matrix into carving subregions (§5.3)."""
    dark = np.asarray(dark_canonical, dtype=bool)
    n_rows, n_cols = dark.shape
    run_start = np.full(dark.shape, -1, dtype=np.int64)
    run_end = np.full(dark.shape, -1, dtype=np.int64)
    occluder = np.zeros(dark.shape, dtype=np.int64)
    rows = np.arange(n_rows)[:, None]
    # Start of each run: last white row above, + 1 (running maximum of white row indices).
    white_rows = np.where(~dark, rows, -1)
    last_white = np.maximum.accumulate(white_rows, axis=0)
    run_start[dark] = (last_white + 1)[dark]
    # End of each run: next white row below, - 1.
    white_rows_rev = np.where(~dark, rows, n_rows)
    next_white = np.minimum.accumulate(white_rows_rev[::-1], axis=0)[::-1]
    run_end[dark] = (next_white - 1)[dark]
    # The occluder of a run is the white module right above its start.
    starts = dark & ~np.vstack([np.zeros((1, n_cols), dtype=bool), dark[:-1]])
    r, c = np.nonzero(starts)
    if np.any(r == 0):
        raise ValueError("a black run starts at the light-side border: the quiet zone is missing")
    occluder[r - 1, c] = run_end[r, c] - r + 1
    return Subregions(run_start=run_start, run_end=run_end, occluder_run_length=occluder)


def carve(field: Heightfield, patch: SurfacePatch, plan: CarvePlan, tan_elevation: float
          ) -> Carving:
    """Carved heights on the shading grid and the mesh lattice.

    Parameters
    ----------
    field : Heightfield
    patch : SurfacePatch
        Answers original-surface heights at the reference points ``k``.
    plan : CarvePlan
    tan_elevation : float
        Slope of the light ray relative to the frame's tangent plane (lz / |l_xy|).
    """
    sample_h = _carve_lattice(field, patch, plan, tan_elevation, field.sample_x_mm,
                              field.heights_mm, field.samples_per_module)
    vertex_h = _carve_lattice(field, patch, plan, tan_elevation, field.vertex_x_mm,
                              field.vertex_heights_mm, field.samples_per_module + 1)
    return Carving(sample_heights_mm=sample_h, vertex_heights_mm=vertex_h)


class SampledSurface:
    """Original-surface heights interpolated from the shading grid: a fast stand-in for
    ``SurfacePatch.heights_at`` while the optimizer evaluates many trial carvings (the final
    carving always queries the exact surface)."""

    def __init__(self, field: Heightfield):
        from scipy.interpolate import RegularGridInterpolator
        self._interp = RegularGridInterpolator((field.sample_y_mm, field.sample_x_mm),
                                               field.heights_mm, method="linear",
                                               bounds_error=False, fill_value=None)

    def heights_at(self, x_mm: np.ndarray, y_mm: np.ndarray) -> np.ndarray:
        return self._interp(np.stack([np.ravel(y_mm), np.ravel(x_mm)], axis=1))


def carve_samples(field: Heightfield, patch, plan: CarvePlan,
                  tan_elevation: float) -> np.ndarray:
    """(H, W) carved heights on the shading grid only (what the optimizer evaluates).

    ``patch`` is anything with ``heights_at(x, y)``: a ``SurfacePatch`` or a ``SampledSurface``.
    """
    return _carve_lattice(field, patch, plan, tan_elevation, field.sample_x_mm,
                          field.heights_mm, field.samples_per_module)


def _frame_points(cx: np.ndarray, cy: np.ndarray, light_axis: int):
    """Canonical (col, row) coordinates -> frame (x, y), matching ``uncanonical`` on arrays.

    ``np.rot90(A, k)`` moves element ``[i, j]`` as k quarter turns counter-clockwise; lattices
    are symmetric about the centre, so index reversal is coordinate negation.
    """
    if light_axis == 0:
        return cx, cy
    if light_axis == 1:
        return -cy, cx
    if light_axis == 2:
        return -cx, -cy
    return cy, -cx


def _carve_lattice(field: Heightfield, patch: SurfacePatch, plan: CarvePlan, tan_e: float,
                   coords: np.ndarray, heights: np.ndarray, per_module: int) -> np.ndarray:
    """Carve one lattice (grid coordinates ``coords`` on both axes, ``per_module`` a module)."""
    k = plan.light_axis
    m = field.module_size_mm
    n = field.total_modules
    half = 0.5 * n * m
    dark = canonical(plan.dark, k)
    rates = canonical(plan.rates, k)
    sub = subregions(dark)
    h = canonical(heights, k).copy()
    # Canonical coordinates are the same symmetric array on both axes (lattices are symmetric
    # about the centre), so the canonical row/col coordinates are ``coords`` again.
    ys = coords
    xs = coords
    module_of = np.arange(len(coords)) // per_module
    row_mod = module_of[:, None]
    col_mod = module_of[None, :]
    is_dark = dark[row_mod, col_mod]
    # -- black samples: lowered below the shadow line ---------------------------------------
    start = sub.run_start[row_mod, col_mod]
    end = sub.run_end[row_mod, col_mod]
    safe_start = np.where(is_dark, start, 1)
    t = np.where(is_dark, rates[np.maximum(safe_start - 1, 0), np.broadcast_to(col_mod, h.shape)],
                 0.0)
    y_t = safe_start * m - half                                  # white module's back edge
    y_b = (np.where(is_dark, end, 0) + 1) * m - half             # end of the black run
    y_k = y_t + t * (y_b - y_t)
    # -- white occluders: ramp up to the line at the back edge -------------------------------
    run_len = sub.occluder_run_length[row_mod, col_mod]
    is_occluder = (~is_dark) & (run_len > 0)
    r_idx = np.broadcast_to(row_mod, h.shape)
    c_idx = np.broadcast_to(col_mod, h.shape)
    t_occ = np.where(is_occluder, rates[r_idx, c_idx], 0.0)
    y_t_occ = (r_idx + 1) * m - half
    y_b_occ = (r_idx + run_len + 1) * m - half
    y_k_occ = y_t_occ + t_occ * (y_b_occ - y_t_occ)
    need_dark = is_dark
    need_occ = is_occluder & (t_occ > 0)
    h_k_dark, h_k_occ, h_t_occ = _heights_at_references(
        patch, xs, k, [(y_k, need_dark), (y_k_occ, need_occ), (y_t_occ, need_occ)])
    y_grid = np.broadcast_to(ys[:, None], h.shape)
    line = h_k_dark - (y_grid[need_dark] - y_k[need_dark]) * tan_e - plan.shadow_margin_mm
    h[need_dark] = np.minimum(h[need_dark], line)
    h[need_occ] = h[need_occ] + _occluder_rise(
        h_k_occ, h_t_occ, y_k_occ[need_occ], y_t_occ[need_occ], y_grid[need_occ], tan_e,
        plan.shadow_margin_mm, field.sample_spacing_mm)
    if plan.tilts is not None:
        # Brightness compensation (§5.4): white modules turned toward the light about their
        # front edge (the light's side), which keeps its height: lowering it would drop the
        # module's front into the shadow of the module before it.
        tilts = canonical(plan.tilts, k)[row_mod, col_mod]
        front = r_idx * m - half
        h = h + np.where(is_dark, 0.0, tilts * (y_grid - front))
    if plan.azimuth_tolerance_deg > 0:
        h = _cut_for_turned_lights(h, is_dark, plan, (row_mod, col_mod), coords, tan_e, sub)
    return uncanonical(h, k)


def _heights_at_references(patch, xs: np.ndarray, light_axis: int, queries) -> list:
    """Original heights at each query's reference points ``(y, where)`` (canonical; x is the
    point's column coordinate), in one surface query for all of them."""
    x_grid = np.broadcast_to(xs[None, :], queries[0][1].shape)
    qy = np.concatenate([y[where] for y, where in queries])
    qx = np.concatenate([x_grid[where] for _, where in queries])
    fx, fy = _frame_points(qx, qy, light_axis)
    q = patch.heights_at(fx, fy) if len(qx) else np.zeros(0)
    return np.split(q, np.cumsum([int(where.sum()) for _, where in queries])[:-1])


def _occluder_rise(h_k, h_t, y_k, y_t, y, tan_e: float, margin: float,
                   spacing: float) -> np.ndarray:
    """How far an occluder's points rise: its back edge (``y_t``, height ``h_t``) must reach
    the shadow line through ``k`` plus the margin, so the black samples just before k are
    strictly in shadow. The top rises toward its back edge with a slope of at most
    MAX_RAMP_SLOPE * tan(theta) (a steeper ramp faces the light and outshines every other
    white module, which spoils a camera's auto-exposure); any rise beyond that is a step at
    the front edge. The last half sample is level, so the image-space simulator, which
    treats each sample as a flat cell, sees the edge height the mesh has."""
    raise_at_edge = np.maximum(0.0, h_k + (y_k - y_t) * tan_e + margin - h_t)
    back = y_t - 0.5 * spacing
    slope = MAX_RAMP_SLOPE * tan_e
    return np.clip(raise_at_edge - slope * np.maximum(back - y, 0.0), 0.0, None)


def _cut_for_turned_lights(h, is_dark, plan: CarvePlan, canonical_modules, coords, tan_e,
                           sub: Subregions) -> np.ndarray:
    """``h`` (canonical) with the dark points of ``plan.turned_light_modules`` lowered below
    the turned lights' rays (walked back a little beyond the longest black run)."""
    row_mod, col_mod = canonical_modules
    targets = is_dark
    if plan.turned_light_modules is not None:
        targets = is_dark & canonical(plan.turned_light_modules, plan.light_axis)[row_mod, col_mod]
    per_module = len(coords) // plan.dark.shape[0]
    reach = (int(np.max(sub.run_end - sub.run_start)) + 3) * per_module
    bound = turned_light_bound(h, is_dark, targets, coords, tan_e, plan.azimuth_tolerance_deg,
                               reach)
    return np.where(targets, np.minimum(h, bound - plan.shadow_margin_mm), h)


#: The turned lights a carving with an azimuth tolerance is cut for, as shares of it.
TURN_SHARES = (-1.0, 1.0)


def turned_light_bound(h: np.ndarray, is_dark: np.ndarray, targets: np.ndarray,
                       coords: np.ndarray, tan_e: float, tolerance_deg: float,
                       reach: int) -> np.ndarray:
    """(n, n) highest height each ``targets`` lattice point may have so that the light, turned by
    each of ``TURN_SHARES`` x ``tolerance_deg`` about the normal, is blocked by a white cell on
    its way in (+inf where no white cell lies within ``reach`` rows, and off ``targets``).

    Canonical orientation (light from row 0). Each lattice point owns the cell between the
    midpoints to its neighbours, flat at its height, as the image-space simulator sees it; a
    ray walking toward row 0 crosses one row boundary per step and at most one column
    boundary in between (turns below 45°). White cells occlude; dark ones never do (their own
    depth is what is being bounded).
    """
    edges = np.concatenate([[coords[0] - 0.5 * (coords[1] - coords[0])],
                            0.5 * (coords[1:] + coords[:-1]),
                            [coords[-1] + 0.5 * (coords[-1] - coords[-2])]])
    white = np.where(is_dark, -np.inf, h)
    rows, cols = np.nonzero(targets)
    bound = turned_rays.highest_blocked(white, rows, cols, coords, edges,
                                        np.radians(tolerance_deg * np.asarray(TURN_SHARES)),
                                        tan_e, reach)
    out = np.full(h.shape, np.inf)
    out[rows, cols] = np.where(np.isfinite(bound), bound, np.inf).min(axis=0)
    return out
