"""Unobtrusive carving (paper §5): module flips (§5.2), carving rates (§5.3; the objective and
its solvers are in ``rates``) and brightness compensation (§5.4).

The method, with the paper's equations, is in ``docs/method/optimization.md``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..datatypes import CarvePlan, Heightfield, ModuleGrid, canonical, uncanonical
from .carve import subregions
from .rates import RateObjective, TrialCarving, descend_on_grid, refine_by_golden_section


@dataclass(frozen=True)
class ModulePlan:
    """Result of the module optimization."""

    dark: np.ndarray
    """(N, N) bool: the colours to carve (quiet zone included)."""
    flipped: list
    """[(row, col)] symbol coordinates (no quiet zone) of the flipped modules, in flip order."""
    budget_used: np.ndarray
    """(b,) int: codewords flipped per Reed-Solomon block."""
    budget_allowed: np.ndarray
    """(b,) int: floor(ecc_budget * capacity) per block."""


def optimize_modules(grid: ModuleGrid, light_axis: int, ecc_budget: float,
                     min_run: int = 2) -> ModulePlan:
    """Greedy black-module suppression (§5.2) within the Reed-Solomon budget.

    Parameters
    ----------
    grid : ModuleGrid
    light_axis : int
        Side the light comes from (``CarvePlan.light_axis``).
    ecc_budget : float
        Share of each block's correction capacity the flips may use.
    min_run : int
        Only runs at least this long are broken (flipping a lone black module saves little).
    """
    q = grid.quiet_zone
    dark = canonical(grid.padded_dark(), light_axis).copy()
    flippable = canonical(~grid.padded_function(), light_axis)
    codeword = canonical(np.pad(grid.codeword_index, q, constant_values=-1), light_axis)
    block = canonical(np.pad(grid.block_index, q, constant_values=-1), light_axis)
    flippable = flippable & (codeword >= 0)
    allowed = np.floor(ecc_budget * grid.block_capacity).astype(np.int64)
    used = np.zeros_like(allowed)
    touched: set[int] = set()
    flipped = []
    n = dark.shape[0]
    while True:
        score = _flip_scores(dark, flippable, codeword, block, used, allowed, touched, min_run)
        if score is None:
            break
        best = int(np.argmax(score))          # first maximum in row-major order: deterministic
        r, c = divmod(best, n)
        dark[r, c] = False
        cw = int(codeword[r, c])
        if cw not in touched:
            touched.add(cw)
            used[block[r, c]] += 1
        flipped.append((r, c))
    # Report flips in flip order, in symbol coordinates of the code as read: ``position`` holds
    # each canonical element's flat index in the unrotated matrix.
    position = canonical(np.arange(n * n).reshape(n, n), light_axis)
    symbol = [divmod(int(position[r, c]), n) for r, c in flipped]
    return ModulePlan(dark=uncanonical(dark, light_axis),
                      flipped=[(r - q, c - q) for r, c in symbol],
                      budget_used=used, budget_allowed=allowed)


def _flip_scores(dark: np.ndarray, flippable: np.ndarray, codeword: np.ndarray,
                 block: np.ndarray, used: np.ndarray, allowed: np.ndarray, touched: set,
                 min_run: int) -> np.ndarray | None:
    """(N, N) canonical gain of each module allowed to flip next (-1 or 0 elsewhere), None when
    no flip is left: how much its flip shortens the ``L**2`` cost of its run."""
    rows = np.arange(dark.shape[0])[:, None]
    sub = subregions(dark)
    start, end = sub.run_start, sub.run_end
    length = end - start + 1
    a = rows - start
    b = end - rows
    gain = np.where(dark & flippable & (length >= min_run),
                    length ** 2 - a ** 2 - b ** 2, 0)
    free = np.isin(codeword, list(touched)) if touched else np.zeros_like(dark)
    has_budget = np.zeros_like(dark)
    valid_block = block >= 0
    has_budget[valid_block] = used[block[valid_block]] < allowed[block[valid_block]]
    # Flips inside an already corrupted codeword cost no budget: take those first. Else
    # spend one codeword of budget where it buys the most: the codeword whose flippable
    # modules together gain most, starting with its best module.
    cheap = (gain > 0) & free
    if cheap.any():
        return np.where(cheap, gain, -1)
    new = (gain > 0) & has_budget
    if not new.any():
        return None
    totals = np.bincount(codeword[new], weights=gain[new])
    chosen = int(np.argmax(totals))   # first maximum: deterministic
    return np.where(new & (codeword == chosen), gain, -1)


def run_cost(dark: np.ndarray, light_axis: int) -> float:
    """Carving cost of a padded module matrix with the light from ``light_axis``: the sum of
    ``L**2`` over its black runs along the light (a run's carved-depth integral, §4.1)."""
    runs = subregions(canonical(dark, light_axis)).occluder_run_length
    return float((runs.astype(np.float64) ** 2).sum())


def layout_order(grids: list, turns: list[int], ecc_budget: float | None,
                 shortlist: int = 8) -> list[tuple[int, int]]:
    """(grid index, quarter turn) candidates: the one whose black runs along the light are
    cheapest to carve first, then the cheapest of every other turn, cheapest first (the layouts
    to try when the first one's carving fails its check on the spot).

    Every mask pattern of a QR symbol is as standard as the next (a reader tries the one the
    format information names), and the mask moves every data module: it is the module
    optimization's largest lever. Each candidate is costed by ``run_cost``; with
    ``ecc_budget`` (the optimized method) the ``shortlist`` cheapest are costed again after
    ``optimize_modules``, which is what will be carved. Ties keep the earlier candidate (list
    the preferred grid first: segno's ISO 18004 choice). Turning the code moves its three
    finder patterns to other corners of the spot and its black runs onto other ground; another
    mask moves neither. A turn outside the shortlist is costed by its two cheapest candidates.
    """
    candidates = [(i, k) for i, _ in enumerate(grids) for k in turns]
    raw = [run_cost(grids[i].padded_dark(), k) for i, k in candidates]
    order = sorted(range(len(candidates)), key=lambda j: (raw[j], j))
    cost = {}

    def costed(js):
        """``js`` in candidate order, each costed (after the module optimization if budgeted)."""
        js = sorted(js)
        for j in js:
            if j not in cost:
                i, k = candidates[j]
                cost[j] = raw[j] if ecc_budget is None else \
                    run_cost(optimize_modules(grids[i], k, ecc_budget).dark, k)
        return js

    def cheapest(js):
        pick = None
        for j in js:
            if pick is None or cost[j] < cost[pick] - 1e-9:
                pick = j
        return pick

    short = costed(order if ecc_budget is None else order[:shortlist])
    first = cheapest(short)
    others = []
    for turn in dict.fromkeys(k for _, k in candidates):
        if turn == candidates[first][1]:
            continue
        pool = [j for j in short if candidates[j][1] == turn] or \
            costed([j for j in order if candidates[j][1] == turn][:2])
        others.append(cheapest(pool))
    rest = sorted(others, key=lambda j: (cost[j], j))
    return [candidates[first]] + [candidates[j] for j in rest]


@dataclass(frozen=True)
class RateResult:
    """Result of the carving-rate optimization."""

    rates: np.ndarray
    """(N, N) float64 carving rates (frame orientation)."""
    history: list
    """[{iteration, objective, mean_depth_mm, visual_disparity}] one entry per evaluation round."""
    subregions: int
    raised_quiet_zone_modules: int = 0
    """Quiet-zone occluders raised (outward carving just outside the symbol)."""


def optimize_rates(field: Heightfield, plan: CarvePlan, tan_elevation: float, shader,
                   alpha: float, beta: float, *, grid_points: int = 9, refine_steps: int = 4,
                   tan_low: float | None = None, inward_limit: np.ndarray | None = None,
                   rounds: int = 6, refine_passes: int = 2,
                   no_front_steps: bool = False,
                   max_height_mm: float | None = None) -> RateResult:
    """Carving rates minimising eq. 5 over the rates (eq. 9), every subregion at once.

    The objective is ``alpha * Disp(t) / Disp(0) + beta * (D(t) / D(0))**2`` plus a penalty
    for carving past ``inward_limit`` (:class:`~shadowqr.carving.rates.RateObjective`). Up to
    ``rounds`` rounds move every subregion to its best rate on a grid of ``grid_points``
    rates under the separable surrogate; ``refine_passes`` golden-section passes of
    ``refine_steps`` steps then refine every rate at once. With ``tan_low`` a raised occluder
    keeps the next module lit down to that light slope; with ``no_front_steps`` no lit step
    stands in front of a black module (:func:`~shadowqr.carving.rates.front_step_caps`);
    with ``max_height_mm`` no occluder rises higher than that.
    """
    n = field.total_modules
    carving = TrialCarving.build(field, plan, tan_elevation, shader, tan_low=tan_low,
                                 inward_limit=inward_limit, no_front_steps=no_front_steps,
                                 max_height_mm=max_height_mm)
    if carving is None:
        return RateResult(rates=np.zeros((n, n)), history=[], subregions=0)
    objective, start = RateObjective.build(carving, alpha, beta)
    path = descend_on_grid(objective, start, grid_points, rounds)
    path += refine_by_golden_section(objective, path[-1], 1.0 / (grid_points - 1),
                                     refine_passes, refine_steps)
    if len(path) == 1:
        path.append(path[0])
    history = [{"iteration": i, "objective": round(trial.eq5, 6),
                "mean_depth_mm": round(trial.mean_depth(), 5),
                "visual_disparity": round(trial.rms, 5)} for i, trial in enumerate(path)]
    rates = carving.module_rates(path[-1].rates)
    return RateResult(rates=rates, history=history, subregions=carving.count,
                      raised_quiet_zone_modules=raised_quiet_zone_modules(rates, plan))


def raised_quiet_zone_modules(rates: np.ndarray, plan: CarvePlan) -> int:
    """Modules of the quiet zone with a carving rate (raised occluders next to the symbol)."""
    n = rates.shape[0]
    q = _quiet_zone(n, plan)
    border = np.ones((n, n), dtype=bool)
    border[q:n - q, q:n - q] = False
    return int(np.count_nonzero(border & (rates > 0)))


def _quiet_zone(total_modules: int, plan: CarvePlan) -> int:
    """The quiet zone is the light border of the padded matrix (4 modules, ISO 18004 6.3.8)."""
    dark = plan.dark
    q = 0
    while q < total_modules // 2 and not dark[q].any() and not dark[:, q].any() \
            and not dark[-1 - q].any() and not dark[:, -1 - q].any():
        q += 1
    return min(q, 4)


def compensate_brightness(field: Heightfield, plan: CarvePlan, images, threshold: float,
                          light_frame: np.ndarray, shade_config, quiet_zone: int,
                          margin: float = 0.03) -> tuple[np.ndarray, int]:
    """Tilts (N, N) for white modules that read darker than ``threshold + margin`` (eq. 10).

    For a white module with ambient occlusion ``Oa`` and current slope ``g`` along the light
    (rising away from it), the lit grey value is ``G = ((Ia rho pi Oa + Id rho n.l) / I_ref)**gamma``
    with ``n.l = (g cos(theta) + sin(theta)) / sqrt(1 + g**2)``; the smallest extra slope that
    lifts ``G`` to the threshold is found by bisection, for all dark white modules at once. The
    module turns about its front edge (see :func:`_tilt_caps` for the cap).
    """
    s = field.samples_per_module
    n = field.total_modules
    cfg = shade_config
    lz = float(light_frame[2])
    theta = np.arcsin(lz)
    tan_e = np.tan(theta)
    i_ref = cfg.ambient_lux * cfg.albedo * np.pi + cfg.directional_lux * cfg.albedo * lz
    need = (threshold + margin) ** (1.0 / cfg.gamma) * i_ref
    value = module_centres(images.Qad, n, s)
    oa = module_centres(images.ambient_occlusion, n, s)
    target = dim_white_modules(plan.dark, images.Qad, s, threshold, quiet_zone, margin)
    tilts = np.zeros((n, n)) if plan.tilts is None else plan.tilts.copy()
    if not target.any():
        return tilts, 0
    required_nl = np.clip((need - cfg.ambient_lux * cfg.albedo * np.pi * oa)
                          / (cfg.directional_lux * cfg.albedo), -1.0, 1.0)
    # Present n.l of the module from its lit value (inverting eq. 3 and 4).
    present = ((value ** (1.0 / cfg.gamma)) * i_ref - cfg.ambient_lux * cfg.albedo * np.pi * oa) \
        / (cfg.directional_lux * cfg.albedo)
    present = np.clip(present, -1.0, 1.0)
    # Slope equivalent of the present n.l, then bisection on the added slope.
    cap = _tilt_caps(field, plan, tan_e)

    def nl(g):
        return (g * np.cos(theta) + np.sin(theta)) / np.sqrt(1.0 + g * g)

    g0 = _slope_for(present, theta)
    lo = np.zeros((n, n))
    hi = cap.copy()
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        ok = nl(g0 + mid) >= required_nl
        hi = np.where(ok, mid, hi)
        lo = np.where(ok, lo, mid)
    add = np.where(target, hi, 0.0)
    # Tilts rise away from the light (``carve`` applies them in canonical orientation); like
    # every (N, N) array of a plan they are stored in the code's own orientation.
    tilts = tilts + add
    return tilts, int(target.sum())


def _tilt_caps(field: Heightfield, plan: CarvePlan, tan_e: float) -> np.ndarray:
    """(N, N) largest compensation tilt of each module (frame orientation).

    A module turned about its front edge raises its back edge by ``g m``, which shadows
    ``g m / (tan(theta) + g_b)`` of the module behind it, ``g_b`` that module's slope along the
    light (rising away from it; a surface falling away lengthens the shadow). Before a white
    module the shadow must stay short of its centre third's first sample (a quarter module):
    ``g <= 0.25 (tan(theta) + g_b)``; before a black module only ``0.6 tan(theta)``.
    """
    k = plan.light_axis
    s = field.samples_per_module
    n = field.total_modules
    dark = canonical(plan.dark, k)
    rise = np.gradient(canonical(field.heights_mm, k), field.sample_spacing_mm, axis=0)
    slope = rise.reshape(n, s, n, s).mean(axis=(1, 3))
    # Canonical orientation: the light comes from row 0, so the module behind is row + 1.
    black_behind = np.zeros_like(dark)
    black_behind[:-1] = dark[1:]
    slope_behind = np.zeros_like(slope)
    slope_behind[:-1] = slope[1:]
    white_cap = np.clip(0.25 * (tan_e + slope_behind), 0.0, 0.6 * tan_e)
    return uncanonical(np.where(black_behind, 0.6 * tan_e, white_cap), k)


def module_centres(image: np.ndarray, n: int, s: int) -> np.ndarray:
    """(N, N) mean of each module's central third (where a decoder samples it)."""
    lo3 = s // 3
    return image.reshape(n, s, n, s)[:, lo3:s - lo3, :, lo3:s - lo3].mean(axis=(1, 3))


def dim_white_modules(dark: np.ndarray, lit: np.ndarray, s: int, threshold: float,
                      quiet_zone: int, margin: float = 0.03) -> np.ndarray:
    """(N, N) bool: symbol modules meant to be white whose lit centre reads darker than
    ``threshold + margin`` (what brightness compensation lifts)."""
    n = dark.shape[0]
    inner = np.zeros((n, n), dtype=bool)
    inner[quiet_zone:n - quiet_zone, quiet_zone:n - quiet_zone] = True
    return ~dark & inner & (module_centres(lit, n, s) < threshold + margin)


def _slope_for(nl_value: np.ndarray, theta: float) -> np.ndarray:
    """Slope g along the light (rising away from it) with n.l = nl_value, on [-cot, cot]."""
    lo = np.full(nl_value.shape, -1.0 / np.tan(theta) * 0.999)
    hi = np.full(nl_value.shape, 1.0 / np.tan(theta))
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        val = (mid * np.cos(theta) + np.sin(theta)) / np.sqrt(1.0 + mid * mid)
        lo = np.where(val < nl_value, mid, lo)
        hi = np.where(val < nl_value, hi, mid)
    return 0.5 * (lo + hi)
