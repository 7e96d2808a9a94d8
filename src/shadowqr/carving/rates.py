"""The carving-rate objective (paper §5.3, eqs. 5, 6 and 9) and its two solvers: rounds on a
grid of rates under a separable surrogate, then a vectorised golden-section refinement.

``docs/method/optimization.md`` derives the surrogate.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from . import carve as carving_stage
from ..datatypes import CarvePlan, Heightfield, canonical, uncanonical
from .carve import subregions

GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0
#: Weight of carving past a thin wall's reserve (per module of excess) in the rate objective:
#: far above anything eq. 5 can gain.
WALL_PENALTY = 1e3


# -- the subregions and their rate bounds -----------------------------------------------------


def subregion_ids(dark: np.ndarray, light_axis: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, N) int id of the carving subregion each module belongs to (-1 none), and (N, N) bool
    marking its occluder (the white module whose rate sets the subregion's carving).

    Occluders in the quiet zone count too: a raised quiet-zone module stays light to a decoder,
    and without it the long runs of the finder patterns on the light's side could only be
    carved inward, the deepest carving of the code."""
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


def rate_caps(plan: CarvePlan, ids: np.ndarray, occluder: np.ndarray, count: int,
              samples_per_module: int, tan_elevation: float, tan_low: float | None,
              no_front_steps: bool, height_room: float | None = None) -> np.ndarray:
    """(count,) largest rate of each subregion.

    A raised occluder lengthens its shadow when the light is lower than designed: with
    ``tan_low`` the module after the run stays lit from its front edge down to that slope.
    The edge is raised by ``t L m tan`` and the ray falls at ``tan_low``, so ``t < tan_low /
    tan`` (less 0.05). With ``no_front_steps`` the :func:`front_step_caps` apply as well.
    With ``height_room`` (``--max-height`` less the shadow margin, in module sizes) the raise
    ``t L m tan`` stays below ``--max-height`` on a flat surface; the objective's height
    penalty covers what curvature adds.
    """
    cap = 1.0 if tan_low is None else float(np.clip(tan_low / tan_elevation - 0.05, 0.0, 1.0))
    t_cap = np.full(count, cap)
    if no_front_steps:
        t_cap = np.minimum(t_cap, front_step_caps(plan, ids, occluder, count,
                                                  samples_per_module))
    if height_room is not None:
        k = plan.light_axis
        run_len = subregions(canonical(plan.dark, k)).occluder_run_length
        lengths = np.zeros(count)
        sid = canonical(ids, k)
        hit = canonical(occluder, k)
        np.maximum.at(lengths, sid[hit], run_len[hit])
        t_cap = np.minimum(t_cap, max(height_room, 0.0) / (np.maximum(lengths, 1) *
                                                           tan_elevation))
    return t_cap


def dilated_membership(ids: np.ndarray, count: int):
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


# -- trial carvings ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Trial:
    """One trial carving of the rate optimization, per subregion (and for the region)."""

    rates: np.ndarray
    """(count,) the subregion rates asked for (the carving caps them)."""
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
    eq5: float = math.nan
    """Eq. 5 relative to the initial carving (set by :meth:`RateObjective.score`)."""
    objective: float = math.nan
    """``eq5`` plus the thin-wall penalties: what the solvers must lower."""

    def mean_depth(self) -> float:
        """D̄ of eq. 6 over the whole region."""
        return float(self.depth.sum()) / max(float(self.carved.sum()), 1.0)


@dataclass(frozen=True)
class TrialCarving:
    """Trial carvings of one plan, one rate a subregion, summarised per subregion.

    Build with :meth:`build`; :meth:`carve` evaluates a (count,) vector of rates.
    """

    field: Heightfield
    plan: CarvePlan
    tan_elevation: float
    shader: object
    inward_limit: np.ndarray | None
    max_height_mm: float | None
    """Outward carving above this is penalised like carving past the wall."""
    occluder: np.ndarray
    """(N, N) bool: the occluders (their rates are the unknowns)."""
    occ_ids: np.ndarray
    """Subregion id of each occluder, in ``occluder``'s order."""
    sample_ids: np.ndarray
    """Subregion id of each shading sample inside a subregion (flat, ``inside`` order)."""
    inside: np.ndarray
    """(H*W,) bool: shading samples inside a subregion."""
    count: int
    caps: np.ndarray
    """(count,) largest rate of each subregion (:func:`rate_caps`)."""
    reference: np.ndarray
    """``U``: the ambient image of the uncarved surface."""
    surface: carving_stage.SampledSurface
    footprint: object
    """:func:`dilated_membership` of the subregions."""

    @classmethod
    def build(cls, field: Heightfield, plan: CarvePlan, tan_elevation: float, shader, *,
              tan_low: float | None, inward_limit: np.ndarray | None,
              no_front_steps: bool, max_height_mm: float | None = None
              ) -> TrialCarving | None:
        """The trial carvings of ``plan``; None when it has no carving subregion."""
        s = field.samples_per_module
        ids, occluder = subregion_ids(plan.dark, plan.light_axis)
        count = int(ids.max()) + 1 if ids.size and ids.max() >= 0 else 0
        sample_ids = np.repeat(np.repeat(ids, s, axis=0), s, axis=1).ravel()
        inside = sample_ids >= 0
        if count == 0:
            return None
        room = None if max_height_mm is None else \
            (max_height_mm - plan.shadow_margin_mm) / field.module_size_mm
        caps = rate_caps(plan, ids, occluder, count, s, tan_elevation, tan_low, no_front_steps,
                         room)
        reference = shader.tone_map(shader.illumination(field.heights_mm, None), None)
        return cls(field=field, plan=plan, tan_elevation=tan_elevation, shader=shader,
                   inward_limit=inward_limit, max_height_mm=max_height_mm,
                   occluder=occluder, occ_ids=ids[occluder],
                   sample_ids=sample_ids[inside], inside=inside, count=count, caps=caps,
                   reference=reference, surface=carving_stage.SampledSurface(field),
                   # Raising or lowering a subregion changes the ambient occlusion of its
                   # neighbours too, so its disparity is summed over its modules grown by one.
                   footprint=dilated_membership(ids, count))

    def module_rates(self, t_sub: np.ndarray) -> np.ndarray:
        """(N, N) rates with each occluder holding its subregion's rate."""
        n = self.field.total_modules
        rates = np.zeros((n, n))
        rates[self.occluder] = t_sub[self.occ_ids]
        return rates

    def carve(self, t_sub: np.ndarray) -> Trial:
        """The carving with rates ``t_sub`` (count,), capped, summarised per subregion."""
        field, sid, inside, count = self.field, self.sample_ids, self.inside, self.count
        s = field.samples_per_module
        n = field.total_modules
        asked = t_sub
        t_sub = np.minimum(t_sub, self.caps)
        trial = replace(self.plan, rates=self.module_rates(t_sub))
        heights = carving_stage.carve_samples(field, self.surface, trial, self.tan_elevation)
        Qa = self.shader.tone_map(self.shader.illumination(heights, None), None)
        diff2 = (Qa - self.reference) ** 2
        module_diff2 = diff2.reshape(n, s, n, s).sum(axis=(1, 3)).ravel()
        displacement = heights - field.heights_mm
        depth = np.abs(displacement).ravel()[inside]
        worst = np.zeros(count)
        if self.inward_limit is not None:
            # Thin shells: carving past the wall reserve is penalised whatever alpha and beta,
            # so the search prefers moving the carving outward (checked again afterwards).
            excess = np.maximum(0.0, -displacement - np.maximum(self.inward_limit, 0.0))
            np.maximum.at(worst, sid, excess.ravel()[inside])
        if self.max_height_mm is not None:
            excess = np.maximum(0.0, displacement - self.max_height_mm)
            np.maximum.at(worst, sid, excess.ravel()[inside])
        return Trial(rates=asked, disp=self.footprint @ module_diff2,
                     depth=np.bincount(sid, weights=depth, minlength=count),
                     carved=np.bincount(sid, weights=(depth > 1e-9).astype(np.float64),
                                        minlength=count),
                     rms=float(np.sqrt(diff2.mean())),
                     wall=WALL_PENALTY * worst / field.module_size_mm)


# -- the objective ----------------------------------------------------------------------------


@dataclass(frozen=True)
class RateObjective:
    """Eq. 5 over the subregion rates, relative to the initial carving (§5.5), and its
    separable surrogate (eq. 9). Build with :meth:`build`."""

    carving: TrialCarving
    alpha: float
    beta: float
    norm_disp: float
    """Summed subregion disparity of the initial carving."""
    mean0: float
    """D̄ of the initial carving."""
    rms0: float
    """RMS disparity of the initial carving."""

    @classmethod
    def build(cls, carving: TrialCarving, alpha: float, beta: float
              ) -> tuple[RateObjective, Trial]:
        """The objective normalised by the initial carving (every rate 0), and that carving."""
        first = carving.carve(np.zeros(carving.count))
        objective = cls(carving=carving, alpha=alpha, beta=beta,
                        norm_disp=max(float(first.disp.sum()), 1e-12),
                        mean0=max(first.mean_depth(), 1e-12), rms0=max(first.rms, 1e-12))
        return objective, objective.score(first)

    def score(self, trial: Trial) -> Trial:
        """``trial`` with its eq. 5 value and true objective."""
        eq5 = self.alpha * (trial.rms / self.rms0) ** 2 \
            + self.beta * (trial.mean_depth() / self.mean0) ** 2
        return replace(trial, eq5=eq5, objective=eq5 + float(trial.wall.sum()))

    def evaluate(self, t_sub: np.ndarray) -> Trial:
        """The scored carving with subregion rates ``t_sub``."""
        return self.score(self.carving.carve(t_sub))

    def surrogate_about(self, state: Trial):
        """The separable surrogate about ``state``: a function of a Trial giving one value per
        subregion (``d(D**2) = 2 D (dS - D dC) / C`` to first order)."""
        alpha, norm_disp = self.alpha, self.norm_disp
        mean = state.mean_depth()
        weight = self.beta * 2.0 * mean / (max(float(state.carved.sum()), 1.0) * self.mean0 ** 2)
        return lambda tr: alpha * tr.disp / norm_disp + weight * (tr.depth - mean * tr.carved) \
            + tr.wall


def improves(new: Trial, old: Trial) -> bool:
    """Whether moving from ``old`` to ``new`` lowers the whole objective (the subregions
    interact a little: shared ambient occlusion, the global mean)."""
    return not new.objective >= old.objective - 1e-12


# -- the two solvers --------------------------------------------------------------------------


def descend_on_grid(objective: RateObjective, start: Trial, grid_points: int,
                    rounds: int) -> list[Trial]:
    """Surrogate rounds on a grid of rates: each moves every subregion to its best grid rate
    for the surrogate about the present state, until the rates settle or stop helping.

    Returns the accepted trials, ``start`` first. Each grid rate is carved once for all rounds.
    """
    caps = objective.carving.caps
    count = objective.carving.count
    grid_t = np.linspace(0.0, 1.0, grid_points)
    cached = [objective.carving.carve(np.full(count, t)) for t in grid_t]
    path = [start]
    for _ in range(rounds):
        state = path[-1]
        surrogate = objective.surrogate_about(state)
        values = np.stack([surrogate(c) for c in cached])
        t_next = np.minimum(grid_t[np.argmin(values, axis=0)], caps)
        if np.array_equal(t_next, state.rates):
            break
        candidate = objective.evaluate(t_next)
        if not improves(candidate, state):
            break
        path.append(candidate)
    return path


def refine_by_golden_section(objective: RateObjective, start: Trial, step: float,
                             passes: int, steps: int) -> list[Trial]:
    """Golden-section refinement of every subregion's rate at once inside ``±step`` of its
    rate in ``start``, for the surrogate about the present state; each further pass searches
    the same brackets with the surrogate about the refined state.

    Returns the accepted trials (not ``start``), in order.
    """
    caps = objective.carving.caps
    evaluate = objective.carving.carve
    centre = start.rates.copy()
    state = start
    path = []
    for _ in range(passes):
        surrogate = objective.surrogate_about(state)
        lo = np.clip(centre - step, 0, 1)
        hi = np.clip(centre + step, 0, 1)
        x1 = hi - GOLDEN * (hi - lo)
        x2 = lo + GOLDEN * (hi - lo)
        f1 = surrogate(evaluate(x1))
        f2 = surrogate(evaluate(x2))
        for _ in range(steps):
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
        t_refined = np.minimum(np.where(better, np.where(f1 < f2, x1, x2), state.rates), caps)
        candidate = objective.evaluate(t_refined)
        if not improves(candidate, state):
            break
        state = candidate
        path.append(candidate)
    return path
