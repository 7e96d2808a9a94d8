"""Unobtrusive carving (paper §5): module optimization, carving optimization, post-processing.

* ``optimize_modules`` (§5.2, eq. 7): greedy black-module suppression. Each step flips the
  data/EC module whose flip shortens the black runs along the light the most (flips inside an
  already corrupted codeword first, as they are free; otherwise in the codeword whose modules
  together gain most); the depth a run
  needs grows with its length (§4.1), so its cost is the run's carved-depth integral, which is
  proportional to ``L**2`` for a run of ``L`` modules. The readability loss of eq. 7 is replaced
  by a hard budget: at most ``ecc_budget`` of each Reed-Solomon block's correction capacity may
  be spent (a flipped codeword costs one; more flips in the same codeword are free), so a real
  camera keeps the rest. Function patterns, format and version information are never flipped.
* ``optimize_rates`` (§5.3, eqs. 8-9): one carving rate ``t`` per carving subregion, all
  subregions solved together: the separable objective is evaluated for every subregion at once
  on a grid of rates, then refined by a vectorised golden-section search. The occlusion of every
  black module is kept by construction (``carve``), so readability is not part of this step.
* ``compensate_brightness`` (§5.4, eq. 10): white modules that curvature darkens below the
  binarisation threshold are turned toward the light about their front edge.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from . import carve as carving_stage
from .carve import canonical, subregions, uncanonical
from ..datatypes import CarvePlan, Heightfield, ModuleGrid

GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0
#: Weight of carving past a thin wall's reserve (per module of excess) in the rate objective:
#: far above anything eq. 5 can gain.
WALL_PENALTY = 1e3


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
    rows = np.arange(n)[:, None]
    while True:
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
            score = np.where(cheap, gain, -1)
        else:
            new = (gain > 0) & has_budget
            if not new.any():
                break
            totals = np.bincount(codeword[new], weights=gain[new])
            chosen = int(np.argmax(totals))   # first maximum: deterministic
            score = np.where(new & (codeword == chosen), gain, -1)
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
    rates: np.ndarray
    """(N, N) float64 carving rates (frame orientation)."""
    history: list
    """[{iteration, objective, mean_depth_mm, visual_disparity}] one entry per evaluation round."""
    subregions: int
    raised_quiet_zone_modules: int = 0
    """Quiet-zone occluders raised (outward carving just outside the symbol)."""


def subregion_ids(dark: np.ndarray, light_axis: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, N) int id of the carving subregion each module belongs to (-1 none), and (N, N) bool
    marking its occluder (the white module whose rate sets the subregion's carving).

    Occluders in the quiet zone count too: a raised quiet-zone module stays light to a decoder,
    and without it the long runs of the finder patterns on the light's side (7 modules) could
    only be carved inward, the deepest carving of the code."""
    n = dark.shape[0]
    dk = canonical(dark, light_axis)
    sub = subregions(dk)
    occluder = (~dk) & (sub.occluder_run_length > 0)
    ids = -np.ones((n, n), dtype=np.int64)
    occ_index = -np.ones((n, n), dtype=np.int64)
    occ_index[occluder] = np.arange(int(occluder.sum()))
    ids[occluder] = occ_index[occluder]
    cols = np.broadcast_to(np.arange(n)[None, :], (n, n))
    black = dk & (sub.run_start > 0)
    ids[black] = occ_index[sub.run_start[black] - 1, cols[black]]
    return uncanonical(ids, light_axis), uncanonical(occluder, light_axis)


def optimize_rates(field: Heightfield, plan: CarvePlan, tan_elevation: float, shader,
                   alpha: float, beta: float, grid_points: int = 9, refine_steps: int = 4,
                   tan_low: float | None = None, inward_limit: np.ndarray | None = None,
                   rounds: int = 6, refine_passes: int = 2,
                   no_front_steps: bool = False) -> RateResult:
    """Carving rates minimising eq. 5 over the rates (eq. 9), every subregion at once.

    The objective is ``alpha * Disp(t) / Disp(0) + beta * (D(t) / D(0))**2``: ``Disp`` the
    squared ambient difference ``||Q_a - U||**2`` over the region and ``D`` the mean depth over
    the carved samples (eq. 6), both normalised by their initial values (§5.5). Per subregion,
    ``disp_i`` sums the squared difference over its modules grown by one (carving one changes
    its neighbours' ambient occlusion).

    ``D = S / C`` (summed depth over carved count) is not a sum over subregions, but its square
    is, to first order, about the present ``D``: ``d(D**2) = 2 D (dS - D dC) / C``. Each round
    therefore minimises the separable surrogate ``alpha * disp_i / Disp(0) + beta * 2 D (S_i -
    D C_i) / (C D(0)**2)`` for every subregion at once on a grid of rates (evaluated once, for
    all subregions together), updates ``D`` from the result, and stops when the rates settle
    or the true objective stops falling (for the depth alone this is Dinkelbach's method for
    a ratio); a vectorised golden-section search then refines every rate at once.

    With ``no_front_steps`` an occluder that has a black module on its light side is raised
    no more than its top ramp absorbs (:func:`front_step_caps`): no lit step stands above the
    surface next to that black module to bounce light onto it (the pipeline's first fallback).
    """
    s = field.samples_per_module
    n = field.total_modules
    ids, occluder = subregion_ids(plan.dark, plan.light_axis)
    count = int(ids.max()) + 1 if ids.size and ids.max() >= 0 else 0
    sample_ids = np.repeat(np.repeat(ids, s, axis=0), s, axis=1).ravel()
    inside = sample_ids >= 0
    sid = sample_ids[inside]
    if count == 0:
        return RateResult(rates=np.zeros((n, n)), history=[], subregions=count)
    # A raised occluder lengthens its shadow when the light is lower than designed: cap t so the
    # module after the run stays lit from its front edge down to the slope tan_low. With the
    # edge raised by t*L*m*tan and the ray at tan_low, that is t < tan_low / tan (less 0.05).
    cap = 1.0 if tan_low is None else float(np.clip(tan_low / tan_elevation - 0.05, 0.0, 1.0))
    t_cap = np.full(count, cap)
    if no_front_steps:
        t_cap = np.minimum(t_cap, front_step_caps(plan, ids, occluder, count, s))
    U = shader.tone_map(shader.illumination(field.heights_mm, None), None)
    occ_ids = ids[occluder]                       # subregion id of each occluder

    surface = carving_stage.SampledSurface(field)
    # Raising or lowering a subregion changes the ambient occlusion of its neighbours too, so
    # its disparity is summed over its modules grown by one module in every direction.
    footprint = _dilated_membership(ids, count)

    def evaluate(t_sub: np.ndarray) -> _Trial:
        """The carving with rates t_sub (count,), summarised per subregion."""
        t_sub = np.minimum(t_sub, t_cap)
        trial = replace(plan, rates=_rates(n, occluder, occ_ids, t_sub))
        heights = carving_stage.carve_samples(field, surface, trial, tan_elevation)
        Qa = shader.tone_map(shader.illumination(heights, None), None)
        diff2 = (Qa - U) ** 2
        module_diff2 = diff2.reshape(n, s, n, s).sum(axis=(1, 3)).ravel()
        depth = np.abs(heights - field.heights_mm).ravel()[inside]
        worst = np.zeros(count)
        if inward_limit is not None:
            # Thin shells: carving past the wall reserve (in modules) is penalised, whatever
            # alpha and beta, so the search prefers the rate that moves the carving outward
            # (the pipeline checks the result afterwards).
            excess = np.maximum(0.0, -(heights - field.heights_mm) - np.maximum(inward_limit, 0.0))
            np.maximum.at(worst, sid, excess.ravel()[inside])
        return _Trial(disp=footprint @ module_diff2,
                      depth=np.bincount(sid, weights=depth, minlength=count),
                      carved=np.bincount(sid, weights=(depth > 1e-9).astype(np.float64),
                                         minlength=count),
                      rms=float(np.sqrt(diff2.mean())),
                      wall=WALL_PENALTY * worst / field.module_size_mm)

    state = evaluate(np.zeros(count))
    norm_disp = max(float(state.disp.sum()), 1e-12)
    mean0 = max(state.mean_depth(), 1e-12)
    rms0 = max(state.rms, 1e-12)

    def eq5(st: _Trial) -> float:
        """Eq. 5 itself: the region's squared ambient difference and the squared mean depth,
        both relative to the initial carving."""
        return alpha * (st.rms / rms0) ** 2 + beta * (st.mean_depth() / mean0) ** 2

    def true_objective(st: _Trial) -> float:
        return eq5(st) + float(st.wall.sum())

    history = []

    def record(st: _Trial):
        history.append({"iteration": len(history),
                        "objective": round(eq5(st), 6),
                        "mean_depth_mm": round(st.mean_depth(), 5),
                        "visual_disparity": round(st.rms, 5)})

    def surrogate_for(st: _Trial):
        """The separable surrogate about ``st`` (see above): a function of a _Trial, giving
        one value per subregion."""
        mean = st.mean_depth()
        weight = beta * 2.0 * mean / (max(float(st.carved.sum()), 1.0) * mean0 ** 2)
        return lambda tr: alpha * tr.disp / norm_disp + weight * (tr.depth - mean * tr.carved) \
            + tr.wall

    t_now = np.zeros(count)
    f_now = true_objective(state)

    def accept(t_new: np.ndarray) -> bool:
        """Move to rates t_new if the whole objective goes down (the subregions interact a
        little: shared ambient occlusion, the global mean)."""
        nonlocal t_now, state, f_now
        new_state = evaluate(t_new)
        f_new = true_objective(new_state)
        if f_new >= f_now - 1e-12:
            return False
        t_now, state, f_now = t_new, new_state, f_new
        record(state)
        return True

    record(state)
    grid_t = np.linspace(0.0, 1.0, grid_points)
    cached = [evaluate(np.full(count, t)) for t in grid_t]
    # Rounds on the grid of rates (its evaluations are cached): each moves every subregion to
    # its best grid rate for the present surrogate, until the rates settle or stop helping.
    for _ in range(rounds):
        surrogate = surrogate_for(state)
        values = np.stack([surrogate(c) for c in cached])
        t_next = np.minimum(grid_t[np.argmin(values, axis=0)], t_cap)
        if np.array_equal(t_next, t_now) or not accept(t_next):
            break
    # Golden-section refinement of every subregion's rate inside the bracket around its grid
    # rate, for the surrogate about the present state; a second pass searches the same
    # brackets with the surrogate about the refined state.
    step = 1.0 / (grid_points - 1)
    centre = t_now.copy()
    for _ in range(refine_passes):
        surrogate = surrogate_for(state)
        lo = np.clip(centre - step, 0, 1)
        hi = np.clip(centre + step, 0, 1)
        x1 = hi - GOLDEN * (hi - lo)
        x2 = lo + GOLDEN * (hi - lo)
        f1 = surrogate(evaluate(x1))
        f2 = surrogate(evaluate(x2))
        for _ in range(refine_steps):
            left = f1 < f2
            hi = np.where(left, x2, hi)
            lo = np.where(left, lo, x1)
            new_x1 = np.where(left, hi - GOLDEN * (hi - lo), x2)
            new_x2 = np.where(left, x1, lo + GOLDEN * (hi - lo))
            f_new = surrogate(evaluate(np.where(left, new_x1, new_x2)))
            f1, f2 = np.where(left, f_new, f2), np.where(left, f1, f_new)
            x1, x2 = new_x1, new_x2
        # Keep a subregion's rate where the refinement did not improve on it.
        better = np.minimum(f1, f2) < surrogate(state)
        t_refined = np.minimum(np.where(better, np.where(f1 < f2, x1, x2), t_now), t_cap)
        if not accept(t_refined):
            break
    if len(history) == 1:
        record(state)
    rates = _rates(n, occluder, occ_ids, t_now)
    q = _quiet_zone(n, plan)
    border = np.ones((n, n), dtype=bool)
    border[q:n - q, q:n - q] = False
    return RateResult(rates=rates, history=history, subregions=count,
                      raised_quiet_zone_modules=int(np.count_nonzero(border & (rates > 0))))


def front_step_caps(plan: CarvePlan, ids: np.ndarray, occluder: np.ndarray, count: int,
                    samples_per_module: int) -> np.ndarray:
    """(count,) upper bounds of the subregions' rates that leave no step at the front edge of
    an occluder with a black module on its light side.

    The occluder's back edge is raised by about ``t L m tan`` (``L`` the black run behind it)
    and its top ramps down toward the light with slope ``MAX_RAMP_SLOPE tan`` over the module
    less its level half sample; a larger raise ends in a step at the front edge, a wall facing
    the light that bounces light onto the black module in front (paper §5.4, inner
    reflections). So ``t <= MAX_RAMP_SLOPE (1 - 1 / (2 s)) / L`` there, 1 elsewhere.

    Parameters
    ----------
    plan : CarvePlan (``dark``, ``light_axis``)
    ids, occluder : from :func:`subregion_ids`
    count : number of subregions
    samples_per_module : s
    """
    k = plan.light_axis
    dark = canonical(plan.dark, k)
    sid = canonical(ids, k)
    run_len = subregions(dark).occluder_run_length
    # In canonical orientation the light comes from row 0: the light side is row - 1.
    black_in_front = np.zeros_like(dark)
    black_in_front[1:] = dark[:-1]
    hit = canonical(occluder, k) & black_in_front & (run_len > 0)
    ramp = carving_stage.MAX_RAMP_SLOPE * (1.0 - 0.5 / samples_per_module)
    caps = np.ones(count)
    np.minimum.at(caps, sid[hit], np.minimum(1.0, ramp / run_len[hit]))
    return caps


@dataclass(frozen=True)
class _Trial:
    """One trial carving of the rate optimization, per subregion (and for the region)."""

    disp: np.ndarray
    """Squared ambient difference over the subregion's modules grown by one."""
    depth: np.ndarray
    """Summed |displacement| over the subregion's samples."""
    carved: np.ndarray
    """Samples of the subregion that are carved."""
    rms: float
    """RMS visual disparity of the whole region."""
    wall: np.ndarray
    """Thin-wall penalty."""

    def mean_depth(self) -> float:
        """D̄ of eq. 6 over the whole region."""
        return float(self.depth.sum()) / max(float(self.carved.sum()), 1.0)


def _rates(n: int, occluder: np.ndarray, occ_ids: np.ndarray, t_sub: np.ndarray) -> np.ndarray:
    """(N, N) rates with each occluder holding its subregion's rate."""
    rates = np.zeros((n, n))
    rates[occluder] = t_sub[occ_ids]
    return rates


def _dilated_membership(ids: np.ndarray, count: int):
    """(count, N*N) sparse 0/1 matrix: the modules of each subregion grown by one module."""
    import scipy.sparse

    n = ids.shape[0]
    rows, cols = [], []
    for offset_r in (-1, 0, 1):
        for offset_c in (-1, 0, 1):
            shifted = np.full((n + 2, n + 2), -1, dtype=np.int64)
            shifted[1 + offset_r:1 + offset_r + n, 1 + offset_c:1 + offset_c + n] = ids
            view = shifted[1:n + 1, 1:n + 1].ravel()
            keep = view >= 0
            rows.append(view[keep])
            cols.append(np.flatnonzero(keep))
    rows = np.concatenate(rows)
    cols = np.concatenate(cols)
    matrix = scipy.sparse.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(count, n * n))
    matrix = matrix.tocsr()
    matrix.data[:] = 1.0          # duplicates (a module reached twice) count once
    return matrix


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
    ``g <= 0.25 (tan(theta) + g_b)``; before a black module only ``0.6 tan(theta)`` (as before).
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
