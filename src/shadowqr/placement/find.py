"""The placement search's front: the best spots on a model, the best one for ``--at auto``,
and the spot ``embed`` would make at given points."""
from __future__ import annotations

import numpy as np

from ..config import Options
from ..errors import OptionError, PlacementError
from .search import make_search


class Spots(list):
    """``find_spots``'s list of spots, with ``left_out``: the one line saying which face the
    search left out and why (the face the part stands on), or None."""

    left_out: str | None = None


def find_spots(mesh, text: str, *, module_size_mm: float = 1.5, ecc: str = "M",
               version: int | None = None, prefer_side=None, avoid=None, count: int = 5,
               seed: int = 0, candidates: int = 300, scale: float = 1.0,
               options: Options | None = None, refine: bool = True) -> list[dict]:
    """The ``count`` best spots for a code holding ``text``, best first.

    Parameters
    ----------
    mesh : str, os.PathLike or trimesh.Trimesh
        The model (millimetres after ``scale``).
    text : str
        The payload; with ``ecc`` and ``version`` it fixes the code's size.
    module_size_mm, ecc, version, scale
        As for ``embed``. Ignored when ``options`` is given: then its fields are used (also the
        mask, method, light, rotation and margin settings, as ``embed`` would use them).
    prefer_side : str or (3,) float, optional
        ``'-z'``, ``'+x'``, ... or a vector: the region normal must lie within 60° of it, and
        spots facing it squarely score a little better.
    avoid : list of boxes, optional
        Axis-aligned boxes ``((x0, y0, z0), (x1, y1, z1))`` (or ``'x0,y0,z0,x1,y1,z1'``) the
        region (its circumscribed ball) must not touch.
    count : int
        Spots returned (fewer when the model has fewer valid ones), at least half a region side
        apart.
    seed : int
        Seed of the candidate sampling; the result is deterministic for a seed.
    candidates : int
        Surface points considered.
    refine : bool
        Run the local search around the best spot (``placement.refine``; see
        ``docs/placement.md`` for what it costs and gains).

    Returns
    -------
    Spots (a list of dict)
        ``at`` (surface point, mm: give it to ``embed``), ``normal``, ``u``, ``v`` (the code's
        frame as ``embed`` builds it), ``min_elevation_deg``, ``elevation_deg`` (the automatic
        design elevation), ``azimuth_deg``, ``rotate_deg``, ``predicted_mean_depth_mm`` and
        ``predicted_max_depth_mm`` (the initial carving), ``wall_mm`` (material behind the
        region along -N; None where no surface is met), ``height_range_mm``,
        ``normal_spread``, ``region_size_mm``, ``score`` (lower is better) and ``rank``.

    Raises
    ------
    PlacementError
        No spot passes (a model too small or too curved for this code, or everything filtered
        out by ``prefer_side`` / ``avoid``).
    """
    search = make_search(mesh, text, options or Options(
        module_size_mm=module_size_mm, ecc=ecc, version=version, scale=scale, seed=seed),
        prefer_side, avoid)
    spots = Spots(search.run(_positive("count", count), int(seed),
                             _positive("candidates", candidates), refine=refine))
    spots.left_out = None if search.bed is None else search.bed.note()
    return spots


def resolve_auto_at(mesh, text: str, options: Options | None = None, *, prefer_side=None,
                    avoid=None, candidates: int = 300):
    """``--at auto``: the best spot for ``embed(mesh, text, at, options)``.

    Returns
    -------
    at : tuple of 3 float
        The spot's surface point (scaled mesh coordinates, as ``embed`` expects them).
    spot : dict
        Its entry as ``find_spots`` returns it, its numbers from the pipeline's own place and
        sample stages on the whole mesh (azimuth search included), so they are what ``embed``
        will find, up to the readability check which only ``embed`` runs.

    Raises
    ------
    PlacementError
        No spot on the model can hold this code.
    """
    options = options or Options()
    search = make_search(mesh, text, options, prefer_side, avoid)
    spots = search.run(3, int(options.seed), _positive("candidates", candidates), refine=True,
                       keep_internal=True)
    error = None
    for spot in spots:
        try:
            checked = search.exact(spot, full=True,
                                    search_azimuth=options.light_azimuth_deg is None)
        except PlacementError as exc:
            error = error or exc
            continue
        checked = {k: v for k, v in checked.items() if not k.startswith("_")}
        checked["rank"] = 1
        return tuple(float(c) for c in checked["at"]), checked
    raise PlacementError(search.nothing_left("no spot", error))


def check_spots(mesh, text: str, points, options: Options | None = None) -> list[dict | None]:
    """The exact tier at given surface points: for each, the spot ``embed(mesh, text, point,
    options)`` would make (its numbers from the pipeline's own place and sample stages, the
    azimuth searched as ``embed`` searches it, run on the faces near the point), or None where
    the pipeline (or this module's extra checks: an edge within a module of the region, a thin
    wall) refuses the point. Scores are comparable with ``find_spots``'s; ``rank`` is 0."""
    options = options or Options()
    search = make_search(mesh, text, options, None, None, anywhere=False)
    out = []
    for i, point in enumerate(np.asarray(points, dtype=np.float64).reshape(-1, 3)):
        try:
            out.append(search.check(point, i))
        except PlacementError:
            out.append(None)
    return out


def _positive(name: str, value) -> int:
    if int(value) < 1:
        raise OptionError(f"--{name} must be at least 1, got {value}")
    return int(value)
