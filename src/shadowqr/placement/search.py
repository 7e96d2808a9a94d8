"""Automatic placement: where on a model a code needs the lowest light and carves shallowest.

``find_spots`` searches the whole surface in four steps, each more exact and more expensive per
spot than the one before:

1. **Candidates** (all at once, vectorised): ``candidates`` points spread evenly over the
   surface (``trimesh.sample.sample_surface_even`` with the seed: the search is reproducible).
   Each gets the area-weighted mean normal of the faces within the region's half side and its
   *normal spread* ``1 - |sum a n| / sum a`` (0 on a plane). Hard filters: ``prefer_side``
   (normal within 60° of it), ``avoid`` boxes (the region's circumscribed ball must not touch
   them), no faces turned away from the mean normal in the ball (a fold, an edge, the far side
   of a thin part). The flattest go on, until ``4 * count + 20`` pass the next tier.
2. **Coarse tier** (those): heights from rays cast along -N onto a grid over the disc every
   turned region lies in, read back bilinearly at one sample a module; the light azimuth searched
   as ``pipeline._choose_azimuth`` does (30° ring, the best one's half-way neighbours, near-ties
   to the light from above); the minimal elevation (``light.minimal_elevation_deg``), the design
   elevation (``pipeline._choose_elevation``), the predicted mean depth of the paper's initial
   carving (``carve.carve_samples``, with the pipeline's rotation and elevation tolerance),
   visibility (rays along N and toward the light must leave the model), the wall behind the
   region (rays along -N from nine points) and the height range.
3. **Exact tier** (the best, spread at least half a region side apart, until ``count`` pass):
   the pipeline's own place and sample stages as ``embed`` runs them with the coarse azimuth
   (snap, ``orient.region_normal``, rotation, ``sampling.SurfacePatch`` and the refined normal, the
   5 x 5 sample field, minimal elevation, ``_choose_elevation``, ``_check_visibility``), the
   initial carving on that field, the pipeline's wall check (``shell``) on it at the module
   centres, and a margin: the surface must go on for a module around the region (a code whose
   corners touch a rim is fragile). The numbers returned come from this tier.
4. **Local search** around the best spot (``_Search._refine``), a pattern search judged by the
   exact tier at 3 samples a module: the minimal elevation of a scanned surface changes by
   degrees over a few millimetres, which neither the candidate spacing nor the coarse tier
   resolves (on the bunny it lowers the best spot's minimal elevation by 1-3°).

``embed(mesh, text, spot["at"], options)`` finds the spot's ``min_elevation_deg`` again (and,
as its initial stage, ``predicted_mean_depth_mm``) when its own azimuth search picks the same
azimuth, as it did for 11 of 12 bunny spots checked; ``resolve_auto_at`` re-checks its spot
with the pipeline's azimuth search on the whole mesh, so its numbers are exactly ``embed``'s.

Score (lower is better), a lexicographic-ish weighted sum::

    score = min_elevation_deg                                # first: the lowest light needed
          + DEPTH_WEIGHT * predicted_mean_depth_mm            # then: shallow carving (10 / mm)
          + WALL_WEIGHT * max(0, WALL_COMFORT_MM - wall_mm)   # then: thin walls (0.5 / mm)
          - SIDE_WEIGHT * (normal . prefer_side)              # a small bonus toward the side

One degree of minimal elevation weighs as much as 0.1 mm of mean depth. A carving that would
leave less than ``options.min_wall_mm`` behind it is refused outright.
"""
from __future__ import annotations

import copy
import io
import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import trimesh

from ..carving import carve
from ..surface import fit, light, orient, sampling
from .. import pipeline
from ..code import qr
from ..config import AUTO_MIN_MODULE_MM, Options
from ..errors import OptionError, PlacementError
from ..io.meshes import atomic_write_bytes, load_mesh
from ..datatypes import CarvePlan, Heightfield

#: Score weights (see the module docstring).
DEPTH_WEIGHT = 10.0
WALL_WEIGHT = 0.5
WALL_COMFORT_MM = 5.0
SIDE_WEIGHT = 2.0
#: Thinnest wall left behind the deepest cut (mm) when the options have no ``min_wall_mm``.
MIN_WALL_MM = 0.8
#: ``prefer_side``: region normals farther than this from it are refused.
SIDE_LIMIT_DEG = 60.0
#: Surface that must continue beyond the region's edge (modules), checked by the exact tier.
EDGE_MARGIN_MODULES = 1.0
#: Candidates kept after the first tier: ``KEEP_PER_SPOT * count + KEEP_EXTRA``.
KEEP_PER_SPOT = 4
KEEP_EXTRA = 20
#: Surface samples behind the first tier's neighbourhood statistics, and the fewest a
#: neighbourhood must hold.
NEIGHBOURHOOD_SAMPLES = 20000
MIN_SAMPLES = 8
#: The first tier's neighbourhood is the sheet within this many half sides of the tangent plane;
#: surface in it facing away from its mean normal by more than acos(-FOLD_COS) is a fold.
NEAR_SHEET = 0.3
FOLD_COS = 0.2
#: Steps (height jumps between neighbouring coarse cells steeper by this slope than the faces
#: hit there) enclose features the coarse tier fills, as the pipeline fills them.
STEP_SLOPE = 1.0
#: Samples a module side in the coarse tier, and its height grid's step (1 / GRID_STEPS
#: modules).
COARSE_SAMPLES = 1
GRID_STEPS = 2.0
#: Spots closer than this many region sides to a better one are dropped.
SPACING = 0.5
#: Local search around the best spot (see ``_Search._refine``).
REFINE_PROBES = 6
REFINE_STEPS = (0.12, 0.06)
REFINE_MOVES = 2
REFINE_GAIN = 0.1
REFINE_EXACT = 3
#: Minimal elevations below this (degrees) count as flat: nothing to refine.
FLAT_DEG = 0.5
#: ``--module-size auto`` (``largest_module_size``): the sizes tried, the resolution, and the
#: paper's recommendation for the minimal light elevation a region may need.
AUTO_MAX_MODULE_MM = 4.0
AUTO_STEP_MM = 0.1
AUTO_MAX_ELEVATION_DEG = 20.0

_AXES = {"x": 0, "y": 1, "z": 2}
#: Rank colours of the preview (rank 1 first).
_COLOURS = [(230, 25, 75), (245, 130, 48), (255, 200, 0), (60, 180, 75), (0, 130, 200),
            (145, 30, 180), (70, 240, 240), (240, 50, 230), (128, 128, 0), (0, 128, 128)]


# -- public API ---------------------------------------------------------------------------------


def parse_side(side) -> np.ndarray | None:
    """``'-z'``, ``'+x'``, ``'y'``, ``'0,0,-1'`` or a 3-vector -> unit vector; None stays None."""
    if side is None:
        return None
    if isinstance(side, str):
        text = side.strip().lower().replace(" ", "")
        name = text.lstrip("+-")
        if name in _AXES and len(text) - len(name) <= 1:
            vector = np.zeros(3)
            vector[_AXES[name]] = -1.0 if text.startswith("-") else 1.0
            return vector
    vector = _numbers(side)
    if vector.shape != (3,) or not np.all(np.isfinite(vector)) or np.linalg.norm(vector) == 0:
        raise OptionError(f"--prefer-side must be an axis such as -z or +x, or three numbers "
                          f"X,Y,Z, got {side!r}")
    return vector / np.linalg.norm(vector)


def _numbers(value) -> np.ndarray:
    """``'1, 2, 3'`` or a sequence of numbers -> flat float64 array (empty if unreadable)."""
    if isinstance(value, str):
        try:
            value = [float(p) for p in value.replace(" ", "").split(",")]
        except ValueError:
            return np.zeros(0)
    try:
        return np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        return np.zeros(0)


def parse_box(box) -> tuple[np.ndarray, np.ndarray]:
    """``'X0,Y0,Z0,X1,Y1,Z1'`` or ``((x0, y0, z0), (x1, y1, z1))`` -> (lower, upper) corners."""
    values = _numbers(box)
    if values.shape != (6,) or not np.all(np.isfinite(values)):
        raise OptionError(f"--avoid must be six numbers X0,Y0,Z0,X1,Y1,Z1 (two opposite corners "
                          f"of a box, mm), got {box!r}")
    a, b = values[:3], values[3:]
    return np.minimum(a, b), np.maximum(a, b)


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
        Surface points considered (about one per 330 mm² of a 200 mm bunny with 300).
    refine : bool
        Run the local search around the best spot (step 4 of the module docstring; about
        half of the search time on the bunny, worth 1-3° of minimal elevation there).

    Returns
    -------
    list of dict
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
    search = _make_search(mesh, text, options or Options(
        module_size_mm=module_size_mm, ecc=ecc, version=version, scale=scale, seed=seed),
        prefer_side, avoid)
    return search.run(_positive("count", count), int(seed), _positive("candidates", candidates),
                      refine=refine)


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
    options = (options or Options()).validate()
    search = _make_search(mesh, text, options, prefer_side, avoid)
    spots = search.run(3, int(options.seed), _positive("candidates", candidates), refine=True,
                       keep_internal=True)
    error = None
    for spot in spots:
        try:
            checked = search._exact(spot, full=True,
                                    search_azimuth=options.light_azimuth_deg is None)
        except PlacementError as exc:
            error = error or exc
            continue
        checked = {k: v for k, v in checked.items() if not k.startswith("_")}
        checked["rank"] = 1
        return tuple(float(c) for c in checked["at"]), checked
    raise PlacementError(search._nothing_left("no spot", error))


def check_spots(mesh, text: str, points, options: Options | None = None) -> list[dict | None]:
    """The exact tier at given surface points: for each, the spot ``embed(mesh, text, point,
    options)`` would make (its numbers from the pipeline's own place and sample stages, the
    azimuth searched as ``embed`` searches it, run on the faces near the point), or None where
    the pipeline (or this module's extra checks: an edge within a module of the region, a thin
    wall) refuses the point. Scores are comparable with ``find_spots``'s; ``rank`` is 0."""
    options = (options or Options()).validate()
    search = _make_search(mesh, text, options, None, None, anywhere=False)
    out = []
    for i, point in enumerate(np.asarray(points, dtype=np.float64).reshape(-1, 3)):
        try:
            out.append(search.check(point, i))
        except PlacementError:
            out.append(None)
    return out


def largest_module_size(mesh, text: str, at, options: Options | None = None, *,
                        max_module_size_mm: float = AUTO_MAX_MODULE_MM,
                        max_elevation_deg: float = AUTO_MAX_ELEVATION_DEG) -> tuple[float, dict]:
    """``--module-size auto``: the largest module size (at least ``AUTO_MIN_MODULE_MM``, in
    ``AUTO_STEP_MM`` steps, at most ``max_module_size_mm``) whose code still fits at ``at``.

    A size fits when the exact tier (``check_spots``: the pipeline's place and sample stages,
    the azimuth search, the edge margin and the wall) accepts the spot and its minimal light
    elevation stays at most ``max_elevation_deg`` (the paper recommends regions needing at most
    20°) or, where even the smallest code needs more, at most what the smallest needs: a larger
    code never asks for a steeper light than the smallest one would. The code's version is
    ``options.version`` or the smallest holding ``text``, whatever the size. The search gallops
    up from the smallest size (which must fit) by 1, 2, 4, ... steps to the first refusal, then
    bisects below it: the size returned was checked, the next one up was refused (or is the cap).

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
    options = (options or Options()).validate()
    model = load_mesh(mesh, scale=options.scale)
    at = np.asarray(at, dtype=np.float64)
    base = replace(options, scale=1.0, module_size_mm=AUTO_MIN_MODULE_MM)
    step = AUTO_STEP_MM
    lo_index, hi_index = 0, int(round((max_module_size_mm - AUTO_MIN_MODULE_MM) / step))
    if hi_index < 0:
        raise OptionError(f"the largest module size must be at least {AUTO_MIN_MODULE_MM} mm, "
                          f"got {max_module_size_mm}")
    tried: list[list] = []
    refusals: dict[int, str] = {}

    search = _make_search(model, text, base, None, None, anywhere=False)

    def attempt(index: int, limit_deg: float | None):
        size = round(AUTO_MIN_MODULE_MM + index * step, 4)
        try:
            spot = search.resized(size).check(at, 0)
        except PlacementError as exc:
            tried.append([size, None])
            refusals[index] = str(exc)
            return None
        tried.append([size, spot["min_elevation_deg"]])
        if limit_deg is not None and spot["min_elevation_deg"] > limit_deg:
            refusals[index] = (f"{size:g} mm modules would need {spot['min_elevation_deg']:.1f}° "
                               f"of light elevation, above {limit_deg:.1f}°")
            return None
        return spot

    best = attempt(0, None)
    if best is None:
        raise PlacementError(f"even {AUTO_MIN_MODULE_MM} mm modules do not fit at "
                             f"{tuple(round(float(c), 2) for c in at)}: {refusals[0]}; choose "
                             "another --at (or --at auto)")
    limit_deg = max(float(max_elevation_deg), best["min_elevation_deg"])
    # Galloping: 1, 2, 4, ... steps up until a size is refused (most spots stop within a few
    # steps, and refused sizes are the expensive ones), then bisection below it.
    refused, probe = None, 1
    while probe <= hi_index:
        spot = attempt(probe, limit_deg)
        if spot is None:
            refused = probe
            break
        lo_index, best = probe, spot
        probe = hi_index + 1 if probe == hi_index else min(2 * probe, hi_index)
    if refused is None:
        limit = "cap"
    else:
        while refused - lo_index > 1:
            middle = (lo_index + refused) // 2
            spot = attempt(middle, limit_deg)
            if spot is None:
                refused = middle
            else:
                lo_index, best = middle, spot
        limit = refusals[refused]
    size = round(AUTO_MIN_MODULE_MM + lo_index * step, 4)
    return size, {"module_size_mm": size, "limit": limit,
                  "max_elevation_deg": round(limit_deg, 3), "tried": tried, "spot": best}


def resolve_auto(mesh, text: str, options: Options | None = None, at=None, *,
                 module_size_auto: bool = False, prefer_side=None, avoid=None):
    """``--at auto`` and ``--module-size auto``, together or apart: the spot and module size
    for ``embed(mesh, text, at, options)``.

    ``at=None`` searches the surface (``resolve_auto_at``); ``module_size_auto`` grows the code
    at the spot (``largest_module_size``). With both, the search runs again at the size found
    (a spot chosen for a small code may sit too near an edge for a larger one) and the size
    grows again, as long as that gives a larger size (three searches at most).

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
    options = (options or Options()).validate()
    model = load_mesh(mesh, scale=options.scale)
    unscaled = replace(options, scale=1.0)
    if module_size_auto:
        unscaled = replace(unscaled, module_size_mm=AUTO_MIN_MODULE_MM).validate()
    spot = info = None
    for _ in range(3 if at is None and module_size_auto else 1):
        if at is None or spot is not None:
            try:
                here, here_spot = resolve_auto_at(model, text, unscaled,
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
        size, here_info = largest_module_size(model, text, here, unscaled)
        if info is not None and size <= info["module_size_mm"]:
            break
        at, spot, info = here, here_spot, here_info
        unscaled = replace(unscaled, module_size_mm=size)
    if info is not None:
        if spot is not None:
            # The spot as embed will see it at the chosen size.
            spot = {**spot, **{k: v for k, v in info["spot"].items() if k != "rank"}}
        info = {k: v for k, v in info.items() if k != "spot"}
    return (tuple(float(c) for c in at), replace(unscaled, scale=options.scale), spot, info)


def preview_spots(mesh, spots: list[dict], path, *, scale: float = 1.0, views=None,
                  pixels: int = 420) -> list[str]:
    """Write a PNG of the model from two or three sides with the spots' regions marked.

    Each region is tinted in its rank's colour with a bold outline, on the surface itself (hidden
    parts stay hidden), and numbered by rank at its centre. Views are picked among the six axis
    directions so that every spot faces at least one of them where possible (``views`` forces
    them: names like ``'-y'``, the direction the camera looks from).

    Returns the names of the views drawn.
    """
    from PIL import Image, ImageDraw

    model = load_mesh(mesh, scale=scale)
    chosen = _choose_views(spots, views)
    font = _font(max(14, pixels // 18))
    small = _font(max(11, pixels // 30))
    panels = []
    for name in chosen:
        image, centres = _render_view(model, spots, _view_direction(name), pixels)
        panel = Image.fromarray(image)
        draw = ImageDraw.Draw(panel)
        for rank, (x, y) in centres.items():
            colour = _COLOURS[(rank - 1) % len(_COLOURS)]
            r = max(10, pixels // 28)
            draw.ellipse((x - r, y - r, x + r, y + r), fill=(255, 255, 255), outline=colour,
                         width=3)
            draw.text((x, y), str(rank), fill=(0, 0, 0), font=font, anchor="mm")
        panels.append((name, panel))
    legend_rows = max(1, len(spots))
    line = max(16, pixels // 22)
    title = max(16, pixels // 24)
    width = sum(p.width for _, p in panels) + 10 * (len(panels) + 1)
    tallest = max(p.height for _, p in panels)
    height = 10 + title + tallest + 20 + line * (legend_rows + 1)
    sheet = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    x = 10
    for name, panel in panels:
        draw.text((x, 8), f"seen from {name}", fill=(30, 30, 30), font=small)
        sheet.paste(panel, (x, 10 + title))
        x += panel.width + 10
    y = 10 + title + tallest + 20
    legend = _font(max(12, pixels // 28))
    draw.text((10, y), "rank: centre (mm), facing, min light elevation, predicted mean depth "
                       "(initial carving), score (lower is better)", fill=(0, 0, 0), font=legend)
    for i, spot in enumerate(spots):
        rank = spot.get("rank", i + 1)
        colour = _COLOURS[(rank - 1) % len(_COLOURS)]
        yy = y + line * (i + 1)
        draw.rectangle((10, yy + 2, 10 + line - 4, yy + line - 2), fill=colour)
        at = ", ".join(f"{c:.1f}" for c in spot["at"])
        normal = ", ".join(f"{c:+.2f}" for c in spot["normal"])
        draw.text((10 + line + 4, yy), f"{rank}: ({at})  N ({normal})  "
                  f"{spot.get('min_elevation_deg', float('nan')):.1f}°  "
                  f"{spot.get('predicted_mean_depth_mm', float('nan')):.2f} mm  "
                  f"score {spot.get('score', float('nan')):.1f}", fill=(0, 0, 0), font=legend)
    buffer = io.BytesIO()
    sheet.save(buffer, format="PNG")
    atomic_write_bytes(path, buffer.getvalue())
    return chosen


# -- the search -----------------------------------------------------------------------------------


def _positive(name: str, value) -> int:
    if int(value) < 1:
        raise OptionError(f"--{name} must be at least 1, got {value}")
    return int(value)


def _make_search(mesh, text, options: Options, prefer_side, avoid,
                 anywhere: bool = True) -> "_Search":
    options = options.validate()
    if not isinstance(text, str) or text == "":
        raise OptionError("--text must be a non-empty string")
    side = parse_side(prefer_side)
    if avoid is not None and (isinstance(avoid, str) or np.ndim(avoid) == 2):
        avoid = [avoid]          # one box given without the list around it
    boxes = [parse_box(b) for b in (avoid or [])]
    model = load_mesh(mesh, scale=options.scale)
    if anywhere:
        # Before the layout search (minutes for the largest versions): is there room anywhere?
        first = qr.encode(text, version=options.version, ecc=options.ecc, mask=options.mask)
        code = fit.Code(first.version, first.ecc, options.module_size_mm, first.quiet_zone)
        fit.check_fits_somewhere(model, code, text, seed=options.seed)
    grid, rotate = pipeline.choose_symbol(text, options)
    return _Search(model, grid, rotate, options, side, boxes)


class _Search:
    def __init__(self, model: trimesh.Trimesh, grid, rotate: float, options: Options, side,
                 boxes):
        self.model = model
        self.grid = grid
        self.options = options
        self.side = side
        self.boxes = boxes
        self.m = options.module_size_mm
        self.total = grid.total_modules
        self.half = 0.5 * self.total * self.m
        self.dark = grid.padded_dark()
        self.topology = sampling.MeshTopology(model)
        self.rotate = float(rotate)
        # The pipeline searches the azimuth with the code unrotated unless a turn is given.
        self.search_rotate = options.rotate_deg or 0.0
        self.lift = 1e-3 * max(1.0, float(np.abs(model.bounds).max()))
        # Plain copies: trimesh re-hashes its arrays on every cached-property access.
        self.arrays = SimpleNamespace(
            faces=np.array(model.faces), vertices=np.array(model.vertices),
            face_adjacency=np.array(model.face_adjacency), area_faces=np.array(model.area_faces),
            edges_unique=np.array(model.edges_unique))
        # What orient.snap_to_surface reads, without trimesh's caches.
        self.flat = SimpleNamespace(triangles=self.topology.triangles,
                                    vertices=self.arrays.vertices)
        from scipy.spatial import cKDTree
        self.tree = cKDTree(self.topology.centers)
        # The first tier's statistics come from random surface samples (uniform by area, so a
        # plain mean is the area-weighted one), which suit coarse CAD meshes with huge faces
        # and fine scans alike.
        samples, sample_faces = trimesh.sample.sample_surface(model, NEIGHBOURHOOD_SAMPLES,
                                                              seed=0)
        self.sample_points = np.asarray(samples, dtype=np.float64)
        self.sample_tree = cKDTree(self.sample_points)
        self.sample_normals = self.topology.face_normals[sample_faces]
        self.max_radius = float(self.topology.radii.max())

    def run(self, count: int, seed: int, n_candidates: int, refine: bool = True,
            keep_internal: bool = False) -> list[dict]:
        # Tier 0: even candidates, cheap filters, the flattest go on.
        points, faces = trimesh.sample.sample_surface_even(self.model, n_candidates, seed=seed)
        if len(points) == 0:
            raise PlacementError("the model has no surface to place a code on")
        normals, spread, folded = self._neighbourhoods(points,
                                                       self.topology.face_normals[faces])
        keep = ~folded & self._allowed(points, normals)
        order = np.flatnonzero(keep)
        if len(order) == 0:
            raise PlacementError(self._nothing_left("no surface point"))
        order = order[np.argsort(spread[order], kind="stable")]
        # Tier 1: coarse evaluation of the flattest, until `keep` pass (a model with much
        # lettering or many edges refuses many of its flattest points; at most 3 * keep tried).
        keep = KEEP_PER_SPOT * count + KEEP_EXTRA
        coarse = []
        first_error = None
        for tried, i in enumerate(order):
            if len(coarse) >= keep or tried >= 3 * keep:
                break
            try:
                coarse.append(self._coarse(int(i), points[i], normals[i], float(spread[i])))
            except PlacementError as exc:
                first_error = first_error or exc
        if not coarse:
            raise PlacementError(self._nothing_left("no candidate", first_error))
        coarse.sort(key=_rank_key)
        # Tier 2: exact checks, best first, skipping candidates near a spot already accepted
        # (not near a refused one: its neighbours may well pass), until count pass (at most
        # 4 * count + 10 tried).
        spacing = SPACING * 2.0 * self.half
        spots, tries = [], 0
        for item in coarse:
            if len(spots) >= count or tries >= 4 * count + 10:
                break
            if any(np.linalg.norm(np.subtract(item["at"], s["at"])) < spacing for s in spots):
                continue
            tries += 1
            try:
                spots.append(self._exact(item))
            except PlacementError as exc:
                first_error = first_error or exc
        if not spots:
            raise PlacementError(self._nothing_left("no candidate", first_error))
        spots.sort(key=_rank_key)
        if refine:
            spots[0] = self._refine(spots[0], len(points))
            spots.sort(key=_rank_key)
        spots = _spread_apart(spots, spacing)[:count]
        out = []
        for rank, spot in enumerate(spots, 1):
            if not keep_internal:
                spot = {k: v for k, v in spot.items() if not k.startswith("_")}
            spot["rank"] = rank
            out.append(spot)
        return out

    def resized(self, module_size_mm: float) -> "_Search":
        """This search for modules of another size (the model's preparation is shared)."""
        other = copy.copy(self)
        other.options = replace(self.options, module_size_mm=module_size_mm).validate()
        other.m = other.options.module_size_mm
        other.half = 0.5 * other.total * other.m
        return other

    def check(self, point, index: int) -> dict:
        """``check_spots`` at one point: its spot, or PlacementError."""
        point, face = orient.snap_to_surface(self.flat, point, self.m)
        _, spread, _ = self._neighbourhoods(point[None], self.topology.face_normals[face])
        item = {"at": point, "azimuth_deg": 0.0, "normal_spread": float(spread[0]),
                "_index": index}
        spot = self._exact(item, search_azimuth=True)
        spot = {k: v for k, v in spot.items() if not k.startswith("_")}
        spot["rank"] = 0
        return spot

    # Tier 0 ------------------------------------------------------------------------------------

    def _neighbourhoods(self, points: np.ndarray, seed_normals: np.ndarray):
        """Mean normal, normal spread and fold flag of the surface around each point, from the
        surface samples within ``half`` of it: the sheet the point is on (samples within
        ``NEAR_SHEET * half`` of its tangent plane, so the far side of a plate is no fold), its
        mean normal found from the samples facing the point's own face normal."""
        lists = self.sample_tree.query_ball_point(points, r=self.half)
        counts = np.array([len(x) for x in lists], dtype=np.int64)
        flat = np.concatenate([np.asarray(x, dtype=np.int64) for x in lists]) \
            if counts.sum() else np.zeros(0, dtype=np.int64)
        owner = np.repeat(np.arange(len(points)), counts)
        normals = self.sample_normals[flat]

        def mean_of(weights):
            summed = np.zeros((len(points), 3))
            np.add.at(summed, owner, normals * weights[:, None])
            length = np.linalg.norm(summed, axis=1)
            return summed / np.maximum(length, 1e-300)[:, None], length

        seeds = np.asarray(seed_normals, dtype=np.float64).reshape(-1, 3)
        first, _ = mean_of((np.einsum("ij,ij->i", normals, seeds[owner]) > 0).astype(float))
        height = np.einsum("ij,ij->i", self.sample_points[flat] - points[owner], first[owner])
        near = (np.abs(height) <= NEAR_SHEET * self.half).astype(np.float64)
        mean, length = mean_of(near)
        total = np.bincount(owner, weights=near, minlength=len(points))
        spread = 1.0 - length / np.maximum(total, 1.0)
        facing = np.einsum("ij,ij->i", normals, mean[owner])
        # Surface of this sheet turned away from its mean: a fold, an edge, a thin part's rim;
        # such spots rarely make a valid height field and never a good one. (Steps, such as the
        # walls of embossed lettering, stand at about 90° and are allowed.)
        away = np.bincount(owner, weights=near * (facing < -FOLD_COS), minlength=len(points))
        folded = (away > 0.02 * total) | (total < MIN_SAMPLES) | (length <= 0)
        return mean, spread, folded

    def _allowed(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """(k,) bool: facing ``prefer_side`` closely enough, and clear of the ``avoid`` boxes
        (the region's circumscribed ball around the point misses every box)."""
        keep = np.ones(len(points), dtype=bool)
        if self.side is not None:
            keep &= normals @ self.side >= math.cos(math.radians(SIDE_LIMIT_DEG))
        for lower, upper in self.boxes:
            keep &= _box_distance(points, lower, upper) > self.half * math.sqrt(2.0)
        return keep

    # Tier 1 ------------------------------------------------------------------------------------

    def _coarse(self, index: int, point, normal, spread: float) -> dict:
        """Coarse numbers at ``point`` with the neighbourhood normal ``normal``."""
        options = self.options
        normal = np.asarray(normal, dtype=np.float64)
        base, _ = orient.make_frame(point, normal, 90.0, 0.0)
        # The surface must reach EDGE_MARGIN_MODULES beyond the region (as the exact tier
        # demands); every turned square of that size lies within this disc around the point.
        outer = self.half + EDGE_MARGIN_MODULES * self.m
        surface = _GridSurface.from_rays(self.model, base, outer * math.sqrt(2.0) + self.m,
                                         self.m / GRID_STEPS)
        s = COARSE_SAMPLES
        xs = sampling.sample_centres(self.total, self.m, s)
        gx, gy = np.meshgrid(xs, xs)
        rim = np.linspace(-outer, outer, int(round(2.0 * outer / self.m)) + 1)
        rx, ry = np.meshgrid(rim, rim)
        white = pipeline._lit_targets(self.dark, s)
        spacing = self.m / s

        def covered(frame) -> bool:
            return bool(np.all(np.isfinite(_FramePatch(surface, frame).heights_at(rx, ry))))

        def thetas(azimuths):
            """(azimuth, minimal elevation) for the azimuths whose square has a surface."""
            frames = [orient.make_frame(point, normal, a, self.search_rotate) for a in azimuths]
            heights = _FramePatch.many(surface, [f for f, _ in frames], gx, gy)
            return [(a, light.minimal_elevation_deg(h, white, spacing, axis))
                    for a, h, (f, axis) in zip(azimuths, heights, frames)
                    if np.all(np.isfinite(h)) and covered(f)]

        if options.light_azimuth_deg is not None:
            azimuth = float(options.light_azimuth_deg) % 360.0
        else:
            # As pipeline._choose_azimuth: a 30° ring, the best one's half-way neighbours, the
            # lowest elevation wins and near-ties go to the light from above (90°).
            step = pipeline.AZIMUTH_STEP_DEG
            searched = thetas([float(a) for a in np.arange(0.0, 360.0, step)])
            if not searched:
                raise PlacementError("the surface has a gap under the region")
            best_a = min(searched, key=lambda item: item[1])[0]
            searched += thetas([(best_a - 0.5 * step) % 360.0, (best_a + 0.5 * step) % 360.0])
            best = min(t for _, t in searched)
            near = [(abs(((a - 90.0) + 180.0) % 360.0 - 180.0), a) for a, t in searched
                    if t <= best + 0.25]
            azimuth = min(near)[1]
        frame, axis = orient.make_frame(point, normal, azimuth, self.rotate)
        adapter = _FramePatch(surface, frame)
        heights = adapter.heights_at(gx.ravel(), gy.ravel()).reshape(gx.shape)
        if not (np.all(np.isfinite(heights)) and covered(frame)):
            raise PlacementError("the surface has a gap under the region")
        min_elevation = light.minimal_elevation_deg(heights, white, spacing, axis)
        elevation = pipeline._choose_elevation(min_elevation, options)
        direction = orient.light_vector(normal, azimuth, elevation)
        field = _field(self.m, s, self.total, xs, heights)
        mean_depth, max_depth = self._initial_depth(field, adapter, axis, elevation)
        self._visible(frame, xs, heights, direction, white, surface.top)
        wall = self._wall(frame, adapter)
        # The exact tier checks the wall against the carving sample by sample; here a wall
        # thinner than the minimum is refused and a thin one only scored.
        if wall is not None and wall < float(getattr(options, "min_wall_mm", MIN_WALL_MM)):
            raise PlacementError(f"the wall behind the region is {wall:.1f} mm thin")
        item = self._finish(point if surface.seed is None else surface.seed, normal, frame,
                            azimuth, min_elevation, elevation, mean_depth, max_depth, wall,
                            heights, spread, check_wall=False)
        item["_index"] = index
        return item

    def _visible(self, frame, xs, heights, direction, white, top: float) -> None:
        """Rays along N (the scanner) and toward the light leave the model unobstructed.

        The coarse heights came from rays cast down from ``top`` above the frame's plane, so
        nothing is between the surface and that height: the rays along N start there. Rays
        toward the light start on the (interpolated) surface, which may lie a little inside a
        step; only hits outside the region's cylinder count (nearer ones are the region's own
        relief, which the minimal elevation accounts for)."""
        gx, gy = np.meshgrid(xs, xs)
        above = frame.to_mesh(np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, top)], axis=1))
        points = frame.to_mesh(np.stack([gx.ravel(), gy.ravel(), heights.ravel()], axis=1))
        for ray_dir, origins in ((frame.normal, above),
                                 (direction, points[white.ravel()] + self.lift * direction)):
            if len(origins) == 0:
                continue
            _, rays, where = self.model.ray.intersects_id(
                origins, np.repeat(ray_dir[None], len(origins), 0), multiple_hits=False,
                return_locations=True)
            if len(rays) == 0:
                continue
            if ray_dir is frame.normal:
                blocked = np.ones(len(rays), dtype=bool)
            else:
                offset = where - frame.origin
                along = offset @ frame.normal
                lateral = np.linalg.norm(offset - along[:, None] * frame.normal, axis=1)
                blocked = lateral > self.half * math.sqrt(2.0) + self.m
            if np.any(blocked):
                raise PlacementError("another part of the model hides or shadows the region")

    # Tier 2 ------------------------------------------------------------------------------------

    def _exact(self, item: dict, full: bool = False, search_azimuth: bool = False,
               fine: bool = False, local: "_LocalMesh | None" = None) -> dict:
        """The pipeline's place and sample stages at the spot, as ``embed`` runs them with
        ``light_azimuth_deg`` set to the coarse azimuth (with ``search_azimuth``: with the
        pipeline's own azimuth search, about three times the work).

        With ``full`` on the whole mesh; otherwise on the faces near the spot (``_LocalMesh``:
        the same answers without trimesh's re-hashing and the whole-mesh graph searches).
        ``fine``: half the work for the local search, its numbers only comparable among
        themselves: 3 samples a module (as the pipeline's azimuth search), the region normal
        not refined over the square, no edge, visibility or wall checks; ``local`` the faces
        to work on (shared by the local search's probes)."""
        options, grid = self.options, self.grid
        m, total, half = self.m, self.total, self.half
        margin = pipeline._margin(options)
        if full:
            model, topology, faces = self.model, self.topology, None
        else:
            if local is None:
                local = self._local(np.asarray(item["at"]),
                                    self._reach(search_azimuth, fine) + m)
            model, topology, faces = local.mesh, local.topology, local.faces
        origin, seed_face = orient.snap_to_surface(model, item["at"], max_distance_mm=m)
        normal = orient.region_normal(model, origin, seed_face, radius_mm=half)
        if search_azimuth:
            azimuth, _, _ = pipeline._choose_azimuth(model, origin, normal, seed_face, grid,
                                                     self.rotate, options, topology)
        else:
            azimuth = float(item["azimuth_deg"])
        frame, axis = orient.make_frame(origin, normal, azimuth, self.rotate)
        patch = sampling.SurfacePatch(model, frame, half, seed_face, margin_mm=margin,
                                    topology=topology)
        if not fine:
            normal = pipeline._area_weighted_normal(model, patch.faces, normal)
            frame, axis = orient.make_frame(origin, normal, azimuth, self.rotate)
            patch = sampling.SurfacePatch(model, frame, half, seed_face, margin_mm=margin,
                                        topology=topology)
        if self.side is not None and normal @ self.side < math.cos(math.radians(SIDE_LIMIT_DEG)):
            raise PlacementError("the region faces away from --prefer-side")
        # The surface must go on smoothly for EDGE_MARGIN_MODULES around the region: a code
        # whose corners touch a rim or an edge is fragile (and the seam there is tight).
        if not fine:
            try:
                outer = half + EDGE_MARGIN_MODULES * m
                grown = sampling.SurfacePatch(model, frame, outer, seed_face, margin_mm=margin,
                                            topology=topology)
                # Its footprint must cover the grown square (a rim's vertical faces have none).
                ring = np.linspace(-outer, outer, total + 3)
                grown.grid_heights(ring, ring)
            except PlacementError as exc:
                raise PlacementError(f"the region comes within {EDGE_MARGIN_MODULES:g} module "
                                     f"of an edge or fold ({exc})") from None
        s = pipeline.SEARCH_SAMPLES if fine else options.samples_per_module
        xs = sampling.sample_centres(total, m, s)
        heights = patch.grid_heights(xs, xs)
        field = _field(m, s, total, xs, heights)
        white = pipeline._lit_targets(self.dark, s)
        min_elevation = light.minimal_elevation_deg(heights, white, field.sample_spacing_mm, axis)
        elevation = pipeline._choose_elevation(min_elevation, options)
        direction = orient.light_vector(frame.normal, azimuth, elevation)
        patch_faces = patch.faces if faces is None else faces[patch.faces]
        if not fine:
            pipeline._check_visibility(self.model, frame, field,
                                       SimpleNamespace(faces=patch_faces), direction, white,
                                       options)
        mean_depth, max_depth, displacement = self._initial_depth(field, patch, axis, elevation,
                                                                  with_map=True)
        wall = None if fine else self._wall_reserve(frame, xs, heights, displacement,
                                                    patch_faces)
        spot = self._finish(origin, normal, frame, azimuth, min_elevation, elevation, mean_depth,
                            max_depth, wall, heights, item["normal_spread"], check_wall=False)
        spot["_index"] = item["_index"]
        spot["_azimuth"] = azimuth
        return spot

    def _reach(self, search_azimuth: bool, fine: bool) -> float:
        """Radius around a spot holding every face the exact tier may look at there.

        SurfacePatch looks within 1.5 * sqrt(2) * (its reach) of the origin; the azimuth
        search's shared patch reaches half * sqrt(2) + margin. The fine mode takes only what a
        region rising or falling by less than about its half side can use (a steeper one is no
        candidate anyway)."""
        reach = (self.half * math.sqrt(2.0) if search_azimuth else self.half) + \
            pipeline._margin(self.options)
        return (1.15 if fine else 1.5) * math.sqrt(2.0) * reach

    def _local(self, point, radius: float) -> "_LocalMesh":
        faces = np.sort(np.asarray(self.tree.query_ball_point(point, r=radius + self.max_radius),
                                   dtype=np.int64))
        return _LocalMesh(self.arrays, self.topology, faces)

    def _refine(self, best: dict, first_index: int) -> dict:
        """Local pattern search around the best spot: ``REFINE_PROBES`` points on a ring
        ``step`` region sides away, for each step of ``REFINE_STEPS``, judged by the exact tier
        in its ``fine`` mode; the search moves to the best probe while it improves the score by
        ``REFINE_GAIN``, at most ``REFINE_MOVES`` times a step, and stops when the first ring
        brings nothing (a uniform surface: a sphere, a plane). The spots it moved through are
        then checked exactly, best first, until one beats ``best`` (at most
        ``REFINE_EXACT``). A spot needing no elevation at all is kept as it is.

        On a scanned surface the minimal elevation changes by degrees over a few millimetres,
        which neither the candidate spacing nor the coarse tier resolves."""
        if best["min_elevation_deg"] < FLAT_DEG:
            return best
        # Probes stay within this of the start: one set of faces serves them all.
        wander = 2.0 * self.half * sum(REFINE_MOVES * step for step in REFINE_STEPS)
        local = self._local(np.asarray(best["at"]),
                            self._reach(False, True) + wander + 2.0 * self.m)
        try:
            current = self._exact(best, fine=True, local=local)
        except PlacementError:
            return best
        visited = []
        index = first_index
        for level, step in enumerate(REFINE_STEPS):
            radius = step * 2.0 * self.half
            moves = 0
            for _ in range(REFINE_MOVES):
                centre = np.asarray(current["at"])
                u, v = orient.reference_axes(np.asarray(current["normal"]))
                # Finer rings are turned half a probe, so they look between the coarser ones.
                angles = 2.0 * math.pi * (np.arange(REFINE_PROBES) + 0.5 * (level % 2)) \
                    / REFINE_PROBES
                moved = None
                for a in angles:
                    index += 1
                    spot = self._probe(centre + radius * (math.cos(a) * u + math.sin(a) * v),
                                       radius, index, local)
                    if spot is not None and spot["score"] < current["score"] - REFINE_GAIN and \
                            (moved is None or _rank_key(spot) < _rank_key(moved)):
                        moved = spot
                if moved is None:
                    break
                current = moved
                visited.append(moved)
                moves += 1
            if level == 0 and moves == 0:
                break
        winner = best
        for item in sorted(visited, key=_rank_key)[:REFINE_EXACT]:
            try:
                spot = self._exact(dict(item, azimuth_deg=item["_azimuth"]))
            except PlacementError:
                continue
            if _rank_key(spot) < _rank_key(winner):
                winner = spot
                break
        return winner

    def _probe(self, target, radius: float, index: int, local) -> dict | None:
        """The exact tier (fine mode) at the surface point nearest ``target``; None where it
        fails."""
        try:
            point, face = orient.snap_to_surface(self.flat, target, radius)
        except PlacementError:
            return None
        normals, spread, folded = self._neighbourhoods(point[None],
                                                       self.topology.face_normals[face])
        if folded[0] or not self._allowed(point[None], normals)[0]:
            return None
        try:
            return self._exact(self._coarse(index, point, normals[0], float(spread[0])),
                               fine=True, local=local)
        except PlacementError:
            return None

    # Shared pieces -------------------------------------------------------------------------------

    def _initial_depth(self, field, patch, axis: int, elevation: float, with_map=False):
        """Mean and deepest cut (mm) of the paper's initial carving at this elevation (and,
        ``with_map``, its displacement over the sample grid)."""
        options = self.options
        plan = CarvePlan(dark=self.dark, rates=np.zeros(self.dark.shape), light_axis=axis,
                         shadow_margin_mm=options.shadow_margin_mm)
        tan_e = math.tan(math.radians(min(elevation + options.elevation_tolerance_deg, 89.0)))
        carved = carve.carve_samples(field, patch, plan, tan_e)
        d = carved - field.heights_mm
        cut = np.abs(d) > 1e-9
        mean = float(np.abs(d[cut]).mean()) if cut.any() else 0.0
        if with_map:
            return mean, float(max(0.0, -d.min())), d
        return mean, float(max(0.0, -d.min()))

    def _wall_reserve(self, frame, xs, heights, displacement, patch_faces) -> float | None:
        """The pipeline's wall check (``shell``: the carving must leave ``min_wall_mm`` behind
        it along -N) for the initial carving at the module centres; returns the thinnest wall
        found there (None: nothing behind, an open mesh)."""
        from ..surface import shell

        s = self.options.samples_per_module
        pick = slice(s // 2, None, s)
        sub = _field(self.m, 1, self.total, xs[pick], heights[pick, pick], patch_faces)
        min_wall = float(getattr(self.options, "min_wall_mm", MIN_WALL_MM))
        thickness, _ = shell.wall_behind_mm(self.model, frame, sub)
        limit = shell.inward_limit_mm(self.model, frame, sub, min_wall)
        message = shell.check_inward(displacement[pick, pick], limit, frame, sub, min_wall)
        if message is not None:
            raise PlacementError(message)
        finite = thickness[np.isfinite(thickness)]
        return float(finite.min()) if len(finite) else None

    def _wall(self, frame, patch) -> float | None:
        """Material behind the region along -N: the least distance to the next surface from
        nine points (centre, edge midpoints and corners at 3/4 of the half side)."""
        r = 0.75 * self.half
        xy = np.array([(x, y) for y in (-r, 0.0, r) for x in (-r, 0.0, r)])
        try:
            h = patch.heights_at(xy[:, 0], xy[:, 1])
        except PlacementError:
            return None
        points = frame.to_mesh(np.column_stack([xy, h]))
        down = -frame.normal
        origins = points + self.lift * down
        _, rays, locations = self.model.ray.intersects_id(
            origins, np.repeat(down[None], len(origins), 0), multiple_hits=False,
            return_locations=True)
        if len(rays) == 0:
            return None
        return float(np.linalg.norm(locations - points[rays], axis=1).min())

    def _finish(self, point, normal, frame, azimuth, min_elevation, elevation, mean_depth,
                max_depth, wall, heights, spread, check_wall: bool = True) -> dict:
        min_wall = float(getattr(self.options, "min_wall_mm", MIN_WALL_MM))
        if check_wall and wall is not None and wall < max_depth + min_wall:
            raise PlacementError(f"the wall behind the region is {wall:.1f} mm thin and the "
                                 f"carving cuts up to {max_depth:.1f} mm deep")
        score = min_elevation + DEPTH_WEIGHT * mean_depth
        if wall is not None:
            score += WALL_WEIGHT * max(0.0, WALL_COMFORT_MM - wall)
        if self.side is not None:
            score -= SIDE_WEIGHT * float(normal @ self.side)
        return {
            "at": [round(float(c), 4) for c in point],
            "normal": [round(float(c), 6) for c in normal],
            "u": [round(float(c), 6) for c in frame.u],
            "v": [round(float(c), 6) for c in frame.v],
            "min_elevation_deg": round(float(min_elevation), 3),
            "elevation_deg": round(float(elevation), 3),
            "azimuth_deg": round(float(azimuth), 3),
            "rotate_deg": float(self.rotate),
            "predicted_mean_depth_mm": round(mean_depth, 4),
            "predicted_max_depth_mm": round(max_depth, 4),
            "wall_mm": None if wall is None else round(wall, 3),
            "height_range_mm": round(float(np.ptp(heights)), 4),
            "normal_spread": round(float(spread), 6),
            "region_size_mm": round(2 * self.half, 4),
            "score": round(float(score), 4),
        }

    def _nothing_left(self, what: str, error: Exception | None = None) -> str:
        filters = [name for name, used in (("--prefer-side", self.side is not None),
                                           ("--avoid", bool(self.boxes))) if used]
        text = (f"{what} on this model can hold a {2 * self.half:.1f} mm code (version "
                f"{self.grid.version}-{self.grid.ecc}, {self.m:g} mm modules)")
        if filters:
            text += f" within {' and '.join(filters)}"
        text += "; try a smaller --module-size or --version, or a larger --scale"
        if error is not None:
            text += f" (last refusal: {error})"
        return text


def _rank_key(spot: dict):
    return (spot["score"], spot["_index"])


class _FramePatch:
    """Heights of a surface in another frame with the same origin and normal (a turned
    square): a point's height along N does not depend on the in-plane axes."""

    def __init__(self, surface, frame):
        self.surface = surface
        self.frame = frame

    def heights_at(self, x_mm, y_mm):
        x = np.asarray(x_mm, dtype=np.float64).ravel()
        y = np.asarray(y_mm, dtype=np.float64).ravel()
        pts = self.frame.origin + x[:, None] * self.frame.u + y[:, None] * self.frame.v
        local = self.surface.frame.to_frame(pts)
        return self.surface.heights_at(local[:, 0], local[:, 1])

    @staticmethod
    def many(surface, frames, gx, gy) -> list[np.ndarray]:
        """Heights on the grid ``gx, gy`` of each of ``frames``, in one query."""
        x, y = gx.ravel(), gy.ravel()
        pts = np.concatenate([f.origin + x[:, None] * f.u + y[:, None] * f.v for f in frames])
        local = surface.frame.to_frame(pts)
        h = surface.heights_at(local[:, 0], local[:, 1])
        return [part.reshape(gx.shape) for part in np.split(h, len(frames))]


class _GridSurface:
    """Heights over a frame's plane sampled on a regular grid, read back bilinearly."""

    def __init__(self, frame, coords: np.ndarray, grid: np.ndarray, faces: np.ndarray):
        self.frame = frame
        self.coords = coords
        self.step = coords[1] - coords[0]
        self.grid = grid
        self.faces = faces

    @classmethod
    def from_rays(cls, model, frame, radius_mm: float, step_mm: float) -> "_GridSurface":
        """The first surface met along -N by rays from ``2 * radius_mm`` above the frame's
        plane, on a grid over the disc of ``radius_mm``; PlacementError where one misses."""
        n = int(math.ceil(2.0 * radius_mm / step_mm)) + 1
        coords = np.linspace(-radius_mm, radius_mm, n)
        gx, gy = np.meshgrid(coords, coords)
        inside = np.flatnonzero(np.hypot(gx, gy).ravel() <= radius_mm)
        starts = frame.to_mesh(np.stack([gx.ravel()[inside], gy.ravel()[inside],
                                         np.full(len(inside), 2.0 * radius_mm)], axis=1))
        down = np.repeat(-frame.normal[None], len(starts), axis=0)
        faces, rays, locations = model.ray.intersects_id(starts, down, multiple_hits=False,
                                                         return_locations=True)
        if len(rays) == 0:
            raise PlacementError("the surface has a gap under the region")
        # NaN where a ray misses (off the model's edge): heights read there are NaN, and the
        # azimuths whose square needs them are skipped, as the pipeline skips them.
        h = np.full(gx.size, np.nan)
        h[inside[rays]] = (locations - frame.origin) @ frame.normal
        # The slope each hit face allows (a jump beyond it between neighbours is a step).
        cosine = np.clip(np.abs(np.asarray(model.face_normals)[faces] @ frame.normal), 0.05, 1.0)
        slope = np.full(gx.size, np.inf)
        slope[inside[rays]] = np.sqrt(1.0 - cosine ** 2) / cosine
        h, plain = _fill_features(h.reshape(gx.shape), slope.reshape(gx.shape),
                                  coords[1] - coords[0])
        surface = cls(frame, coords, h, np.unique(faces))
        surface.top = 2.0 * radius_mm
        # Where the point sits in a filled feature (a letter's floor), the nearest cell of the
        # surface around it: a better seed (the pipeline grows its patch from the seed face).
        hits = np.full((gx.size, 3), np.nan)
        hits[inside[rays]] = locations
        centre = np.unravel_index(int(np.argmin(np.hypot(gx, gy))), gx.shape)
        surface.seed = None
        if not plain[centre] and plain.any():
            r, c = np.nonzero(plain)
            k = int(np.argmin((r - centre[0]) ** 2 + (c - centre[1]) ** 2))
            surface.seed = hits.reshape(gx.shape + (3,))[r[k], c[k]]
        return surface

    def heights_at(self, x_mm, y_mm):
        from scipy.ndimage import map_coordinates
        x = (np.asarray(x_mm, dtype=np.float64).ravel() - self.coords[0]) / self.step
        y = (np.asarray(y_mm, dtype=np.float64).ravel() - self.coords[0]) / self.step
        return map_coordinates(self.grid, [y, x], order=1, mode="nearest", prefilter=False)


def _fill_features(h: np.ndarray, slope: np.ndarray, step: float) -> np.ndarray:
    """Engraved or embossed features enclosed by steps (lettering on a face) replaced by the
    harmonic interpolation of the surface around them, as ``sampling.SurfacePatch`` fills them
    for the pipeline. A step is a jump between neighbouring heights that the faces hit there
    do not explain: more than ``(their slope + STEP_SLOPE) * step``; the surface is what the
    disc's rim reaches without crossing one. NaN (no surface) stays NaN. Returns the heights
    and the mask of that surface."""
    from scipy import ndimage

    finite = np.isfinite(h)
    with np.errstate(invalid="ignore"):
        allow_x = (np.maximum(slope[:, 1:], slope[:, :-1]) + STEP_SLOPE) * step
        allow_y = (np.maximum(slope[1:, :], slope[:-1, :]) + STEP_SLOPE) * step
        jump_x = np.abs(np.diff(h, axis=1)) > allow_x
        jump_y = np.abs(np.diff(h, axis=0)) > allow_y
    if not (jump_x.any() or jump_y.any()):
        return h, finite
    steps = np.zeros(h.shape, dtype=bool)
    steps[:, 1:] |= jump_x
    steps[:, :-1] |= jump_x
    steps[1:, :] |= jump_y
    steps[:-1, :] |= jump_y
    plain = finite & ~steps
    labels, _ = ndimage.label(plain)
    # The rim: plain cells next to no-surface (outside the disc, off the model) or the border.
    edge = ~ndimage.binary_erosion(finite, border_value=0)
    outer = np.unique(labels[edge & plain])
    surface = plain & np.isin(labels, outer[outer > 0])
    unknown = finite & ~surface
    if not unknown.any() or not surface.any():
        return h, surface
    # Laplace needs every neighbour finite: give the no-surface cells their nearest surface
    # value first (they stay NaN in the result).
    index = ndimage.distance_transform_edt(~surface, return_distances=False, return_indices=True)
    values = h[tuple(index)]
    values[unknown] = sampling._harmonic_fill(np.where(unknown, 0.0, values), unknown)
    return np.where(finite, values, np.nan), surface


class _LocalMesh:
    """The faces ``faces`` of a mesh, with what ``place`` and ``sampling.SurfacePatch`` read from
    a mesh and its topology (vertex and edge ids stay global, face ids are local).

    Both answer as on the whole mesh when every face they would look at is here
    (``SurfacePatch`` itself looks no farther than 1.5 * sqrt(2) times its reach). One caveat:
    when a patch's boundary has several loops (holes), pieces of this subset cut off from the
    rest count as enclosed, so such a patch may be refused here and accepted on the whole mesh
    (``resolve_auto_at`` re-checks its spot on the whole mesh)."""

    def __init__(self, arrays, topology, faces: np.ndarray):
        self.faces = faces
        lookup = -np.ones(len(arrays.faces), dtype=np.int64)
        lookup[faces] = np.arange(len(faces))
        pairs = lookup[arrays.face_adjacency]
        pairs = pairs[(pairs >= 0).all(axis=1)]
        self.mesh = SimpleNamespace(
            faces=arrays.faces[faces], vertices=arrays.vertices, face_adjacency=pairs,
            triangles_center=topology.centers[faces], area_faces=arrays.area_faces[faces],
            face_normals=topology.face_normals[faces], triangles=topology.triangles[faces],
            edges_unique=arrays.edges_unique)
        topo = object.__new__(sampling.MeshTopology)
        topo.mesh = self.mesh
        topo.face_edges = topology.face_edges[faces]
        topo.open_edge = topology.open_edge
        topo.nonmanifold_edge = topology.nonmanifold_edge
        topo.triangles = topology.triangles[faces]
        topo.face_normals = topology.face_normals[faces]
        topo.centers = topology.centers[faces]
        topo.radii = topology.radii[faces]
        self.topology = topo


def _field(m, s, total, xs, heights, patch_faces=None) -> Heightfield:
    """A Heightfield with the sample grid only (carving the samples needs no lattice)."""
    faces = np.zeros(0, dtype=np.int64) if patch_faces is None else np.asarray(patch_faces)
    return Heightfield(module_size_mm=float(m), samples_per_module=int(s),
                       total_modules=int(total), sample_x_mm=xs, sample_y_mm=xs.copy(),
                       heights_mm=heights, vertex_x_mm=xs, vertex_y_mm=xs.copy(),
                       vertex_heights_mm=heights, wall_mm=0.02, patch_faces=faces)


def _box_distance(points: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Euclidean distance from each point to an axis-aligned box (0 inside)."""
    gap = np.maximum(np.maximum(lower - points, points - upper), 0.0)
    return np.linalg.norm(gap, axis=1)


def _spread_apart(items: list[dict], distance: float) -> list[dict]:
    """Greedy non-maximum suppression: drop items within ``distance`` of a better one."""
    kept = []
    for item in items:
        at = np.asarray(item["at"])
        if all(np.linalg.norm(at - np.asarray(k["at"])) >= distance for k in kept):
            kept.append(item)
    return kept


# -- preview --------------------------------------------------------------------------------------

_VIEW_ORDER = ("-y", "+x", "+y", "-x", "+z", "-z")


def _view_direction(name: str) -> np.ndarray:
    """'-y' (the camera on the -y side) -> the direction it looks along (+y)."""
    return -parse_side(name)


def _choose_views(spots, views) -> list[str]:
    if views:
        return [str(v) for v in views]
    chosen = []
    uncovered = list(range(len(spots)))
    while uncovered and len(chosen) < 3:
        # The view that sees the uncovered spots most squarely (sum of their cosines).
        best, best_cover, best_sum = None, [], 0.0
        for name in _VIEW_ORDER:
            if name in chosen:
                continue
            d = _view_direction(name)
            facing = {i: -(np.asarray(spots[i]["normal"]) @ d) for i in uncovered}
            cover = [i for i, c in facing.items() if c > 0.35]
            total = sum(facing[i] for i in cover)
            if total > best_sum + 1e-9:
                best, best_cover, best_sum = name, cover, total
        if best is None:
            break
        chosen.append(best)
        uncovered = [i for i in uncovered if i not in best_cover]
    for name in _VIEW_ORDER:
        if len(chosen) >= 3:
            break
        if name not in chosen:
            chosen.append(name)
    # Side views read best left to right in the usual order.
    return sorted(chosen, key=_VIEW_ORDER.index)


def _render_view(model, spots, d, pixels: int):
    """(H, W, 3) uint8 orthographic ray-cast shading looking along ``d``, spots tinted; and
    {rank: (x, y)} pixel centres of the spots visible in this view."""
    up = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    right = np.cross(d, up)
    right /= np.linalg.norm(right)
    up = np.cross(right, d)
    corners = np.array([[x, y, z] for x in model.bounds[:, 0] for y in model.bounds[:, 1]
                        for z in model.bounds[:, 2]])
    pr, pu = corners @ right, corners @ up
    pad = 0.04 * max(np.ptp(pr), np.ptp(pu))
    r0, r1, u0, u1 = pr.min() - pad, pr.max() + pad, pu.min() - pad, pu.max() + pad
    size = max(r1 - r0, u1 - u0) / pixels
    w, h = int(math.ceil((r1 - r0) / size)), int(math.ceil((u1 - u0) / size))
    cols, rows = np.meshgrid(np.arange(w), np.arange(h))
    px = r0 + (cols.ravel() + 0.5) * size
    py = u1 - (rows.ravel() + 0.5) * size
    back = (corners @ d).min() - 1.0
    origins = px[:, None] * right + py[:, None] * up + back * d
    faces, rays, where = model.ray.intersects_id(origins, np.repeat(d[None], len(origins), 0),
                                                 multiple_hits=False, return_locations=True)
    image = np.full((h * w, 3), 255.0)
    normals = model.face_normals[faces]
    key = -d + 0.45 * up - 0.3 * right
    key /= np.linalg.norm(key)
    shade = 0.25 + 0.75 * np.clip(normals @ key, 0.0, 1.0)
    image[rays] = (shade[:, None] * np.array([205.0, 205.0, 210.0]))
    # Outlines where the depth jumps (silhouettes, steps such as lettering) make flat CAD
    # faces legible.
    depth = np.full(h * w, np.nan)
    depth[rays] = (where - origins[rays]) @ d
    depth = depth.reshape(h, w)
    # A jump is more than the surface's own slope explains (plus three pixels' worth).
    c = np.clip(np.abs(normals @ d), 0.05, 1.0)
    slope = np.zeros(h * w)
    slope[rays] = np.sqrt(1.0 - c ** 2) / c
    slope = slope.reshape(h, w)
    jump = np.zeros((h, w), dtype=bool)
    with np.errstate(invalid="ignore"):
        dx = ~(np.abs(np.diff(depth, axis=1))
               <= size * (np.maximum(slope[:, 1:], slope[:, :-1]) + 3.0))
        dy = ~(np.abs(np.diff(depth, axis=0))
               <= size * (np.maximum(slope[1:, :], slope[:-1, :]) + 3.0))
    hit = np.isfinite(depth)
    dx &= hit[:, 1:] | hit[:, :-1]
    dy &= hit[1:, :] | hit[:-1, :]
    jump[:, 1:] |= dx
    jump[1:, :] |= dy
    image.reshape(h, w, 3)[jump] *= 0.45
    centres = {}
    for i in reversed(range(len(spots))):      # rank 1 drawn last, on top
        spot = spots[i]
        rank = spot.get("rank", i + 1)
        colour = np.array(_COLOURS[(rank - 1) % len(_COLOURS)], dtype=np.float64)
        at = np.asarray(spot["at"], dtype=np.float64)
        n = np.asarray(spot["normal"], dtype=np.float64)
        if "u" in spot and "v" in spot:
            u, v = np.asarray(spot["u"]), np.asarray(spot["v"])
        else:
            u, v = orient.reference_axes(n)
        half = 0.5 * float(spot.get("region_size_mm", 40.0))
        offset = where - at
        x, y, z = offset @ u, offset @ v, offset @ n
        border = max(0.06 * half, 1.2 * size)
        near = (np.abs(z) <= max(0.4 * half, 3.0)) & (normals @ n > 0.0)
        inside = near & (np.maximum(np.abs(x), np.abs(y)) <= half)
        edge = inside & (np.maximum(np.abs(x), np.abs(y)) >= half - border)
        fill = inside & ~edge
        image[rays[fill]] = 0.55 * image[rays[fill]] + 0.45 * colour
        image[rays[edge]] = colour
        if -(n @ d) > 0.35 and inside.any():
            centre = rays[inside][np.argmin(np.hypot(x[inside], y[inside]))]
            centres[rank] = (int(centre % w), int(centre // w))
    return np.clip(image, 0, 255).astype(np.uint8).reshape(h, w, 3), centres


def _font(size: int):
    from PIL import ImageFont
    try:
        return ImageFont.load_default(size=size)
    except TypeError:          # Pillow < 10.1: a fixed bitmap font
        return ImageFont.load_default()
