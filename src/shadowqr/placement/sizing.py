"""``--module-size auto``: the largest module size whose code still fits at a spot, and the
spot and size chosen together for ``--at auto --module-size auto``."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..config import AUTO_MIN_MODULE_MM, Options
from ..errors import OptionError, PlacementError
from ..surface import fit, orient
from ..surface.fit import SMALLEST_MODULE_MM
from ..surface.model import prepare
from .find import resolve_auto_at
from .search import make_search

#: ``--module-size auto`` (``largest_module_size``): the sizes tried, the resolution, and the
#: paper's recommendation for the minimal light elevation a region may need. Sizes from
#: ``AUTO_MIN_MODULE_MM`` (the paper's readability floor) up are tried first; only where none
#: fits do the sizes below it, down to ``SMALLEST_MODULE_MM``, come in (the report warns).
AUTO_MAX_MODULE_MM = 4.0
AUTO_STEP_MM = 0.1
AUTO_MAX_ELEVATION_DEG = 20.0
#: Index (in ``AUTO_STEP_MM`` steps above ``SMALLEST_MODULE_MM``) of the readability floor.
_FLOOR_INDEX = int(round((AUTO_MIN_MODULE_MM - SMALLEST_MODULE_MM) / AUTO_STEP_MM))


def largest_module_size(mesh, text: str, at, options: Options | None = None, *,
                        max_module_size_mm: float = AUTO_MAX_MODULE_MM,
                        max_elevation_deg: float = AUTO_MAX_ELEVATION_DEG) -> tuple[float, dict]:
    """``--module-size auto``: the largest module size (in ``AUTO_STEP_MM`` steps, at most
    ``max_module_size_mm``) whose code still fits at ``at``.

    A size fits when the exact tier (``check_spots``: the pipeline's place and sample stages,
    the azimuth search, the edge margin and the wall) accepts the spot and its minimal light
    elevation stays at most ``max_elevation_deg`` (the paper recommends regions needing at most
    20°) or, where even the smallest code needs more, at most what the smallest needs: a larger
    code never asks for a steeper light than the smallest one would. The code's version is
    ``options.version`` or the smallest holding ``text``, whatever the size.

    ``AUTO_MIN_MODULE_MM`` is tried first. If it fits, the search gallops up by 1, 2, 4, ...
    steps to the first refusal, then bisects below it: the size returned was checked, the next
    one up was refused (or is the cap). If not, the sizes below are tried, largest first, down
    to ``smallest_auto_size``; the first that fits is returned.

    Returns
    -------
    module_size_mm : float
    info : dict
        ``module_size_mm``, ``limit`` (``'cap'``, or why the next size up was refused: the
        pipeline's refusal or the elevation it would need), ``max_elevation_deg`` (the limit
        applied), ``tried`` ([size, min elevation or None] in the order tried) and ``spot``
        (``check_spots``' entry at the chosen size).

    Raises
    ------
    PlacementError
        Not even the smallest size fits at ``at``.
    """
    options = options or Options()
    at = np.asarray(at, dtype=np.float64)
    hi_index = int(round((max_module_size_mm - SMALLEST_MODULE_MM) / AUTO_STEP_MM))
    if hi_index < _FLOOR_INDEX:
        raise OptionError(f"the largest module size must be at least {AUTO_MIN_MODULE_MM} mm, "
                          f"got {max_module_size_mm}")
    base = replace(options, module_size_mm=AUTO_MIN_MODULE_MM)
    trials = _SizeTrials(make_search(prepare(mesh, options.scale), text, base, None, None,
                                     anywhere=False), at)
    lo_index, smallest = _FLOOR_INDEX, smallest_auto_size(options)
    best = trials.attempt(lo_index)
    while best is None and _size(lo_index - 1) >= smallest:
        lo_index -= 1
        best = trials.attempt(lo_index)
    if best is None:
        raise PlacementError(f"even {_size(lo_index):g} mm modules do not fit at "
                             f"{tuple(round(float(c), 2) for c in at)}: "
                             f"{trials.refusals[lo_index]}; choose another --at (or --at auto)"
                             f"{_units_hint(trials.search, lo_index, at)}")
    trials.limit_deg = max(float(max_elevation_deg), best["min_elevation_deg"])
    if lo_index == _FLOOR_INDEX:
        lo_index, best, refused = _largest_accepted(trials.attempt, lo_index, best, hi_index)
    else:
        refused = lo_index + 1
    size = _size(lo_index)
    return size, {"module_size_mm": size,
                  "limit": "cap" if refused is None else trials.refusals[refused],
                  "max_elevation_deg": round(trials.limit_deg, 3), "tried": trials.tried,
                  "spot": best}


def _units_hint(search, index: int, at) -> str:
    """``fit.units_hint`` for the code of size ``index`` at ``at`` (refused there)."""
    grid, model = search.grid, search.model
    code = fit.Code(grid.version, grid.ecc, _size(index), grid.quiet_zone)
    try:
        origin, face = orient.snap_to_surface(model.flat, at, _size(index))
    except PlacementError:
        return ""       # not near the surface at all: units are not what is wrong
    normal = model.topology.face_normals[face]
    return fit.units_hint(model.mesh, code, model.scale, origin, normal, int(search.options.seed))


def smallest_auto_size(options: Options) -> float:
    """The smallest module size ``--module-size auto`` may choose: ``SMALLEST_MODULE_MM``, or
    more where ``--min-feature`` asks for it (a module must hold its smallest feature)."""
    for index in range(_FLOOR_INDEX + 1):
        try:
            replace(options, module_size_mm=_size(index))
        except OptionError:
            continue
        return _size(index)
    return AUTO_MIN_MODULE_MM


def _size(index: int) -> float:
    return round(SMALLEST_MODULE_MM + index * AUTO_STEP_MM, 4)


class _SizeTrials:
    """The exact tier at one point for one module size after another, remembering each
    size's minimal elevation (``tried``) and why a size was refused (``refusals``)."""

    def __init__(self, search, at):
        self.search, self.at = search, at
        self.limit_deg: float | None = None
        self.tried: list[list] = []
        self.refusals: dict[int, str] = {}

    def attempt(self, index: int) -> dict | None:
        """The spot at size ``index``, or None (refused, or needing more than
        ``limit_deg`` of light elevation)."""
        size = _size(index)
        try:
            spot = self.search.resized(size).check(self.at, 0)
        except PlacementError as exc:
            self.tried.append([size, None])
            self.refusals[index] = str(exc)
            return None
        elevation = spot["min_elevation_deg"]
        self.tried.append([size, elevation])
        if self.limit_deg is not None and elevation > self.limit_deg:
            self.refusals[index] = (f"{size:g} mm modules would need {elevation:.1f}° "
                                    f"of light elevation, above {self.limit_deg:.1f}°")
            return None
        return spot


def _largest_accepted(attempt, lo_index: int, best, hi_index: int):
    """Gallop up from ``lo_index`` (accepted: ``best``) by 1, 2, 4, ... steps to the first
    refusal, then bisect below it: ``(largest accepted index, its result, the refused index
    above it or None when the cap was accepted)``. Most spots stop within a few steps, and
    refused sizes are the expensive ones."""
    base, refused, probe = lo_index, None, lo_index + 1
    while probe <= hi_index:
        found = attempt(probe)
        if found is None:
            refused = probe
            break
        lo_index, best = probe, found
        probe = hi_index + 1 if probe == hi_index else min(base + 2 * (probe - base), hi_index)
    while refused is not None and refused - lo_index > 1:
        middle = (lo_index + refused) // 2
        found = attempt(middle)
        if found is None:
            refused = middle
        else:
            lo_index, best = middle, found
    return lo_index, best, refused


def resolve_auto(mesh, text: str, options: Options | None = None, at=None, *,
                 module_size_auto: bool = False, prefer_side=None, avoid=None):
    """``--at auto`` and ``--module-size auto``, together or apart: the spot and module size
    for ``embed(mesh, text, at, options)``.

    ``at=None`` searches the surface (``resolve_auto_at``); ``module_size_auto`` grows the code
    at the spot (``largest_module_size``). With both, the search runs again at the size found
    (a spot chosen for a small code may sit too near an edge for a larger one) and the size
    grows again, as long as that gives a larger size (three searches at most). The search
    looks for a spot holding ``AUTO_MIN_MODULE_MM`` modules first; only where there is none
    does it look again for the smallest size (``smallest_auto_size``, below the readability
    floor), whose PlacementError is the one raised when that finds none either.

    Returns
    -------
    at : tuple of 3 float
    options : Options
        ``options`` with the chosen ``module_size_mm`` (its ``scale`` unchanged).
    spot : dict or None
        ``resolve_auto_at``'s entry at the returned spot and size (when ``at`` was None).
    size : dict or None
        ``largest_module_size``'s info, its spot left out (when ``module_size_auto``).
    """
    options = options or Options()
    model = prepare(mesh, options.scale)
    if not module_size_auto:
        return _resolve(model, text, options, at, None, prefer_side, avoid)
    try:
        return _resolve(model, text, options, at, AUTO_MIN_MODULE_MM, prefer_side, avoid)
    except PlacementError:
        smallest = smallest_auto_size(options)
        if at is not None or smallest >= AUTO_MIN_MODULE_MM:
            raise       # largest_module_size has already tried the smaller sizes at ``at``
    return _resolve(model, text, options, None, smallest, prefer_side, avoid)


def _resolve(model, text: str, options: Options, at, start_mm: float | None, prefer_side,
             avoid):
    """``resolve_auto`` with the spot search (at None) starting at ``start_mm`` modules (None:
    the size of ``options``, not automatic)."""
    module_size_auto = start_mm is not None
    chosen = replace(options, module_size_mm=start_mm) if module_size_auto else options
    spot = info = None
    for _ in range(3 if at is None and module_size_auto else 1):
        if at is None or spot is not None:
            try:
                here, here_spot = resolve_auto_at(model, text, chosen,
                                                  prefer_side=prefer_side, avoid=avoid)
            except PlacementError:
                if spot is None:
                    raise
                break       # no spot for the larger code: keep the last one
        else:
            here, here_spot = at, None
        if not module_size_auto:
            at, spot = here, here_spot
            break
        size, here_info = largest_module_size(model, text, here, chosen)
        if info is not None and size <= info["module_size_mm"]:
            break
        at, spot, info = here, here_spot, here_info
        chosen = replace(chosen, module_size_mm=size)
    if info is not None:
        if spot is not None:
            # The spot as embed will see it at the chosen size.
            spot = {**spot, **{k: v for k, v in info["spot"].items() if k != "rank"}}
        info = {k: v for k, v in info.items() if k != "spot"}
    return tuple(float(c) for c in at), chosen, spot, info
