"""Automatic placement: where on a model a code carves shallowest and reads best.

``find_spots`` searches the whole surface in three tiers, each cheaper per spot than the next:

1. **Candidates** (all of them, vectorised): ``candidates`` points spread evenly over the surface
   (``trimesh.sample.sample_surface_even``, fixed seed, so the search is reproducible). Each
   gets the area-weighted mean normal of the faces within the region's half size and its
   *normal spread* ``1 - |sum a n| / sum a`` (0 on a plane). Hard filters: ``prefer_side``
   (normal within 60° of it), ``avoid`` boxes (the region's circumscribed ball must not touch
   them), no faces turned away from the mean normal inside the ball (a fold or a thin edge).
   The flattest survivors (lowest spread) go on, at most ``4 * count + 20`` of them.
2. **Coarse evaluation** (the survivors): the pipeline's own region normal
   (``place.region_normal``) and one ``sample.SurfacePatch`` under the region's circumscribed
   square (a valid fold-free, hole-free height field); the light azimuth is searched like
   ``pipeline._choose_azimuth`` but with one height sample a module; then the minimal elevation
   (``light.minimal_elevation_deg``), the design elevation, the predicted mean depth of the
   paper's initial carving (``carve.carve_samples`` on that coarse field, with the pipeline's
   rotation and elevation tolerance), visibility (rays along N and toward the light must leave
   the model without meeting anything but the region, as ``pipeline._check_visibility``
   demands), the height-field range and the wall thickness behind the region (rays along -N
   from nine points to the next surface).
3. **Exact check** (the best few, after spreading them apart): the pipeline's own place and
   sample stages as ``embed`` runs them (snap, region normal, ``_choose_azimuth``, rotation,
   refined normal, patch, the 5 x 5 sample field, minimal elevation, ``_choose_elevation``,
   ``_check_visibility``) and the initial carving on the full field. The numbers returned are
   from this tier: what ``embed`` will see at that spot, up to the readability check.

Score (lower is better), a lexicographic-ish weighted sum::

    score = min_elevation_deg                          # first: the lowest light needed
          + DEPTH_WEIGHT * predicted_mean_depth_mm      # then: shallow carving (10 / mm)
          + WALL_WEIGHT * max(0, WALL_COMFORT_MM - wall_mm)   # then: thin walls (0.5 / mm)
          - SIDE_WEIGHT * (normal . prefer_side)        # a small bonus toward prefer_side

One degree of minimal elevation weighs as much as 0.1 mm of mean depth; walls thinner than the
deepest predicted cut plus ``MIN_WALL_MM`` are refused outright (the carving would break
through or leave an unprintable skin).
"""
from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import trimesh

from . import carve, light, pipeline, place, qr, sample
from .config import Options
from .errors import OptionError, PlacementError, UserError
from .meshfile import load_mesh
from .types import CarvePlan, Heightfield

#: Score weights (see the module docstring).
DEPTH_WEIGHT = 10.0
WALL_WEIGHT = 0.5
WALL_COMFORT_MM = 5.0
SIDE_WEIGHT = 2.0
#: Thinnest wall left behind the deepest cut (mm): thinner walls are refused.
MIN_WALL_MM = 0.8
#: ``prefer_side``: region normals farther than this from it are refused.
SIDE_LIMIT_DEG = 60.0
#: Coarse tier from the pipeline's own region normal and SurfacePatch (True, slower) or from
#: the cheap top-surface raster (False).
COARSE_PATCH = False
#: Samples a module side in the coarse tier.
COARSE_SAMPLES = 1
#: Resampling step of the coarse tier's height grid, in modules: 1 / GRID_STEPS.
GRID_STEPS = 2.0
#: Local search around the best spot (see ``_Search._refine``).
REFINE_PROBES = 6
REFINE_STEP = 0.15
REFINE_EXACT = 2
#: Spots closer than this fraction of the region's side to a better one are dropped.
SPACING = 0.5

_AXES = {"x": 0, "y": 1, "z": 2}


# -- public API ---------------------------------------------------------------------------------


def parse_side(side) -> np.ndarray | None:
    """``'-z'``, ``'+x'``, ``'y'`` or three numbers -> unit vector (None stays None)."""
    if side is None:
        return None
    if isinstance(side, str):
        text = side.strip().lower().replace(" ", "")
        sign = -1.0 if text.startswith("-") else 1.0
        name = text.lstrip("+-")
        if name in _AXES:
            vector = np.zeros(3)
            vector[_AXES[name]] = sign
            return vector
        try:
            side = [float(p) for p in text.split(",")]
        except ValueError:
            side = []
    vector = np.asarray(side, dtype=np.float64).ravel()
    if vector.shape != (3,) or not np.all(np.isfinite(vector)) or np.linalg.norm(vector) == 0:
        raise OptionError(f"--prefer-side must be an axis such as -z or +x, or three numbers "
                          f"X,Y,Z, got {side!r}")
    return vector / np.linalg.norm(vector)


def parse_box(box) -> tuple[np.ndarray, np.ndarray]:
    """``'X0,Y0,Z0,X1,Y1,Z1'`` or ``((x0, y0, z0), (x1, y1, z1))`` -> (lower, upper) corners."""
    if isinstance(box, str):
        try:
            values = [float(p) for p in box.replace(" ", "").split(",")]
        except ValueError:
            values = []
    else:
        values = list(np.asarray(box, dtype=np.float64).ravel())
    values = np.asarray(values, dtype=np.float64)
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
        As for ``embed``. Ignored when ``options`` is given (its fields are used instead, also
        the light, rotation and margin settings).
    prefer_side : str or (3,) float, optional
        ``'-z'``, ``'+x'``, ... or a vector: the region normal must lie within 60° of it, and
        spots facing it squarely score a little better.
    avoid : list of boxes, optional
        Axis-aligned boxes ``((x0, y0, z0), (x1, y1, z1))`` (or ``'x0,y0,z0,x1,y1,z1'``) the
        region (its circumscribed ball) must not touch.
    count : int
        Spots returned (fewer when the model has fewer valid ones). Spots are at least half a
        region side apart.
    seed : int
        Seed of the candidate sampling; the result is deterministic for a seed.
    candidates : int
        Surface points considered.
    refine : bool
        Search a little around the best spot (about a second more).

    Returns
    -------
    list of dict
        ``at`` (surface point, give it to ``embed``), ``normal``, ``u``, ``v`` (the code's
        frame), ``min_elevation_deg``, ``elevation_deg`` (the auto design elevation),
        ``azimuth_deg``, ``rotate_deg``, ``predicted_mean_depth_mm`` (initial carving),
        ``predicted_max_depth_mm``, ``wall_mm`` (material behind the region along -N, ``None``
        if no surface there), ``height_range_mm``, ``normal_spread`` , ``region_size_mm``,
        ``score``, ``rank`` (1 = best).

    Raises
    ------
    PlacementError
        No candidate passes (too small or too curved a model for this code, or every spot
        filtered out by ``prefer_side`` / ``avoid``).
    """
    if options is None:
        options = Options(module_size_mm=module_size_mm, ecc=ecc, version=version, scale=scale,
                          seed=seed)
    options = options.validate()
    if not isinstance(text, str) or text == "":
        raise OptionError("--text must be a non-empty string")
    if int(count) < 1:
        raise OptionError(f"--count must be at least 1, got {count}")
    if int(candidates) < 1:
        raise OptionError(f"candidates must be at least 1, got {candidates}")
    grid = qr.encode(text, version=options.version, ecc=options.ecc, mask=options.mask)
    model = load_mesh(mesh, scale=options.scale)
    search = _Search(model, grid, options, parse_side(prefer_side),
                     [parse_box(b) for b in (avoid or [])])
    return search.run(int(count), int(seed), int(candidates), refine=refine)


def resolve_auto_at(mesh, text: str, options: Options | None = None, *, prefer_side=None,
                    avoid=None, candidates: int = 300):
    """``--at auto``: the best spot for ``embed(mesh, text, at, options)``.

    Returns
    -------
    at : (3,) tuple of float
        The spot's surface point (scaled mesh coordinates, as ``embed`` expects).
    spot : dict
        Its entry from ``find_spots`` (for the report: ``spot["score"]`` etc.).

    The spot has passed the pipeline's own placement, sampling, elevation and visibility
    checks; only the readability check (carving, shading, decoding) is left to ``embed``.
    """
    options = options or Options()
    spots = find_spots(mesh, text, options=options, prefer_side=prefer_side, avoid=avoid,
                       count=1, seed=options.seed, candidates=candidates)
    spot = spots[0]
    return tuple(float(c) for c in spot["at"]), spot


# -- the search -----------------------------------------------------------------------------------


class _Search:
    def __init__(self, model: trimesh.Trimesh, grid, options: Options, side, boxes):
        self.model = model
        self.grid = grid
        self.options = options
        self.side = side
        self.boxes = boxes
        self.m = options.module_size_mm
        self.total = grid.total_modules
        self.half = 0.5 * self.total * self.m
        self.dark = grid.padded_dark()
        self.topology = sample.MeshTopology(model)
        self.rotate = pipeline._choose_rotation(grid, options) if options.rotate_deg is None \
            else float(options.rotate_deg)
        self.search_rotate = options.rotate_deg or 0.0
        self.lift = 1e-3 * max(1.0, float(np.abs(model.bounds).max()))
        # Plain copies: trimesh re-hashes its arrays on every cached-property access.
        self.arrays = SimpleNamespace(
            faces=np.array(model.faces), vertices=np.array(model.vertices),
            face_adjacency=np.array(model.face_adjacency), area_faces=np.array(model.area_faces),
            edges_unique=np.array(model.edges_unique))

    # Tier 0 ------------------------------------------------------------------------------------

    def run(self, count: int, seed: int, n_candidates: int, refine: bool = True
            ) -> list[dict]:
        points, faces = trimesh.sample.sample_surface_even(self.model, n_candidates, seed=seed)
        if len(points) == 0:
            raise PlacementError("the model has no surface to place a code on")
        normals, spread, folded = self._neighbourhoods(points)
        keep = ~folded & (np.linalg.norm(normals, axis=1) > 0)
        if self.side is not None:
            keep &= normals @ self.side >= math.cos(math.radians(SIDE_LIMIT_DEG))
        keep &= self._clear_of_boxes(points)
        order = np.flatnonzero(keep)
        if len(order) == 0:
            raise PlacementError(self._nothing_left("no surface point"))
        order = order[np.argsort(spread[order], kind="stable")]
        order = order[:4 * count + 20]
        # Tier 1.
        coarse = []
        first_error = None
        for i in order:
            try:
                coarse.append(self._coarse(int(i), points[i], int(faces[i]), float(spread[i]),
                                            normals[i]))
            except PlacementError as exc:
                first_error = first_error or exc
        if not coarse:
            raise PlacementError(self._nothing_left("no candidate", first_error))
        coarse.sort(key=lambda s: (s["score"], s["_index"]))
        coarse = _spread_apart(coarse, SPACING * 2.0 * self.half)
        # Tier 2: exact checks, best first, until ``count`` pass (at most 2 * count + 3 tried).
        spots = []
        for item in coarse[:2 * count + 3]:
            try:
                spots.append(self._exact(item))
            except PlacementError as exc:
                first_error = first_error or exc
            if len(spots) >= count + 2:
                break
        if not spots:
            raise PlacementError(self._nothing_left("no candidate", first_error))
        spots.sort(key=lambda s: (s["score"], s["_index"]))
        if refine:
            spots[0] = self._refine(spots[0], len(points))
            spots.sort(key=lambda s: (s["score"], s["_index"]))
        spots = _spread_apart(spots, SPACING * 2.0 * self.half)[:count]
        out = []
        for rank, spot in enumerate(spots, 1):
            spot = {k: v for k, v in spot.items() if not k.startswith("_")}
            spot["rank"] = rank
            out.append(spot)
        return out

    def _clear_of_boxes(self, points: np.ndarray) -> np.ndarray:
        """(k,) bool: the region's circumscribed ball around each point misses every box."""
        keep = np.ones(len(points), dtype=bool)
        for lower, upper in self.boxes:
            keep &= _box_distance(points, lower, upper) > self.half * math.sqrt(2.0)
        return keep

    def _refine(self, best: dict, first_index: int) -> dict:
        """One round of local search around the best spot: ``REFINE_PROBES`` points on a ring
        ``REFINE_STEP`` region sides away are ranked by the coarse tier, the best
        ``REFINE_EXACT`` of them checked exactly; the best of all wins. (The minimal elevation
        changes a lot over a few millimetres on a scanned surface, so the even candidate
        spacing alone leaves a degree or two on the table.)"""
        centre = np.asarray(best["at"])
        normal = np.asarray(best["normal"])
        u, v = place.reference_axes(normal)
        radius = REFINE_STEP * 2.0 * self.half
        probes = []
        for k in range(REFINE_PROBES):
            a = 2.0 * math.pi * k / REFINE_PROBES
            target = centre + radius * (math.cos(a) * u + math.sin(a) * v)
            try:
                point, face = place.snap_to_surface(self.model, target,
                                                    max_distance_mm=radius)
            except PlacementError:
                continue
            if not self._clear_of_boxes(point[None])[0]:
                continue
            try:
                probes.append(self._coarse(first_index + k, point, face, best["normal_spread"],
                                           normal))
            except PlacementError:
                continue
        probes.sort(key=lambda s: (s["score"], s["_index"]))
        winner = best
        for item in probes[:REFINE_EXACT]:
            try:
                spot = self._exact(item)
            except PlacementError:
                continue
            if spot["score"] < winner["score"]:
                winner = spot
        return winner

    def _nothing_left(self, what: str, error: Exception | None = None) -> str:
        size = 2 * self.half
        filters = []
        if self.side is not None:
            filters.append("--prefer-side")
        if self.boxes:
            filters.append("--avoid")
        text = (f"{what} on this model can hold a {size:.1f} mm code (version "
                f"{self.grid.version}-{self.grid.ecc}, {self.m:g} mm modules)")
        if filters:
            text += f" within {' and '.join(filters)}"
        text += "; try a smaller --module-size or --version, or a larger --scale"
        if error is not None:
            text += f" (the last spot tried: {error})"
        return text

    def _neighbourhoods(self, points: np.ndarray):
        """Mean normal, normal spread and fold flag of the faces within ``half`` of each point."""
        from scipy.spatial import cKDTree

        tree = self._tree_of_centres()
        areas = self.arrays.area_faces
        normals = self.topology.face_normals
        lists = tree.query_ball_point(points, r=self.half)
        counts = np.array([len(x) for x in lists])
        flat = np.concatenate([np.asarray(x, dtype=np.int64) for x in lists]) if counts.sum() \
            else np.zeros(0, dtype=np.int64)
        owner = np.repeat(np.arange(len(points)), counts)
        weighted = np.zeros((len(points), 3))
        np.add.at(weighted, owner, normals[flat] * areas[flat, None])
        total = np.bincount(owner, weights=areas[flat], minlength=len(points))
        length = np.linalg.norm(weighted, axis=1)
        mean = weighted / np.maximum(length, 1e-300)[:, None]
        spread = 1.0 - length / np.maximum(total, 1e-300)
        facing = np.einsum("ij,ij->i", normals[flat], mean[owner])
        # Faces turned away from the mean inside the ball: a fold, an edge, the far side of a
        # thin part; such spots rarely make a valid height field and never a good one.
        away = np.bincount(owner, weights=areas[flat] * (facing < 0), minlength=len(points))
        folded = away > 0.02 * np.maximum(total, 1e-300)
        return mean, spread, folded

    # Tier 1 ------------------------------------------------------------------------------------

    def _coarse(self, index: int, point, face: int, spread: float, normal0) -> dict:
        options = self.options
        if COARSE_PATCH:
            normal, surface, mine = self._patch_surface(point, face)
        else:
            normal, surface, mine = self._light_surface(point, normal0)
        if self.side is not None and normal @ self.side < math.cos(math.radians(SIDE_LIMIT_DEG)):
            raise PlacementError("the region faces away from --prefer-side")
        s = COARSE_SAMPLES
        xs = sample.sample_centres(self.total, self.m, s)
        gx, gy = np.meshgrid(xs, xs)
        white = pipeline._lit_targets(self.dark, s)
        spacing = self.m / s

        def thetas(azimuths, rotate):
            frames = [place.make_frame(point, normal, a, rotate) for a in azimuths]
            heights = _FramePatch(surface, None).many(frames, gx, gy)
            return [light.minimal_elevation_deg(h, white, spacing, axis)
                    for h, (_, axis) in zip(heights, frames)]

        if options.light_azimuth_deg is not None:
            azimuth = float(options.light_azimuth_deg) % 360.0
        else:
            step = pipeline.AZIMUTH_STEP_DEG
            ring = [float(a) for a in np.arange(0.0, 360.0, step)]
            searched = list(zip(ring, thetas(ring, self.search_rotate)))
            best_a = min(searched, key=lambda item: item[1])[0]
            extra = [(best_a - 0.5 * step) % 360.0, (best_a + 0.5 * step) % 360.0]
            searched += list(zip(extra, thetas(extra, self.search_rotate)))
            best = min(t for _, t in searched)
            near = [(abs(((a - 90.0) + 180.0) % 360.0 - 180.0), a) for a, t in searched
                    if t <= best + 0.25]
            azimuth = min(near)[1]
        frame, axis = place.make_frame(point, normal, azimuth, self.rotate)
        adapter = _FramePatch(surface, frame)
        heights = adapter.heights_at(gx.ravel(), gy.ravel()).reshape(gx.shape)
        min_elevation = light.minimal_elevation_deg(heights, white, spacing, axis)
        elevation = pipeline._choose_elevation(min_elevation, options)
        direction = place.light_vector(normal, azimuth, elevation)
        field = _field(self.m, s, self.total, xs, heights, mine)
        mean_depth, max_depth = self._initial_depth(field, adapter, axis, elevation)
        self._visible(frame, xs, heights, mine, direction, white)
        wall = self._wall(frame, adapter)
        item = self._finish(point, normal, frame, azimuth, min_elevation, elevation, mean_depth,
                            max_depth, wall, heights, spread)
        item["_index"] = index
        return item

    def _patch_surface(self, point, face: int):
        """Region normal and heights from the pipeline's own code on the faces near the
        point: ``place.region_normal`` and a ``sample.SurfacePatch`` under the region's
        circumscribed square."""
        local = self._local(point)
        normal = place.region_normal(local.mesh, point, local.index(face), radius_mm=self.half)
        base, _ = place.make_frame(point, normal, 90.0, 0.0)
        shared = sample.SurfacePatch(local.mesh, base, self.half * math.sqrt(2.0),
                                     local.index(face), margin_mm=pipeline._margin(self.options),
                                     topology=local.topology)
        surface = _GridSurface(shared, self.half * math.sqrt(2.0), self.m / GRID_STEPS)
        return normal, surface, local.faces[shared.faces]

    def _light_surface(self, point, normal):
        """Region normal and heights, cheaply: the area-weighted normal of the faces facing it
        within the region's cylinder (twice), then the top surface of the faces facing it over
        the circumscribed square, rasterised on a grid (no connectivity or topology checks:
        the exact tier does those)."""
        tree = self._tree_of_centres()
        topo = self.topology
        reach = self.half * math.sqrt(2.0) + pipeline._margin(self.options)
        # Every turned region lies in the disc of radius half * sqrt(2) around the point.
        disc = self.half * math.sqrt(2.0) + self.m
        faces = np.asarray(tree.query_ball_point(point, r=1.3 * disc + self._max_radius),
                           dtype=np.int64)
        centres = topo.centers[faces]
        fn = topo.face_normals[faces]
        areas = self.arrays.area_faces[faces]
        normal = np.asarray(normal, dtype=np.float64)
        for _ in range(2):
            offset = centres - point
            along = offset @ normal
            lateral = np.linalg.norm(offset - along[:, None] * normal, axis=1)
            pick = (lateral <= self.half) & (np.abs(along) <= self.half) & \
                (fn @ normal > place.FACING_FOR_NORMAL)
            weighted = (fn[pick] * areas[pick, None]).sum(axis=0)
            if np.linalg.norm(weighted) < 1e-12:
                raise PlacementError("no common facing direction")
            normal = weighted / np.linalg.norm(weighted)
        base, _ = place.make_frame(point, normal, 90.0, 0.0)
        tri = base.to_frame(topo.triangles[faces].reshape(-1, 3)).reshape(-1, 3, 3)
        lo = tri[:, :, :2].min(axis=1)
        hi = tri[:, :, :2].max(axis=1)
        front = np.all((hi > -disc) & (lo < disc), axis=1) & (fn @ normal > 1e-9)
        if not front.any():
            raise PlacementError("no surface under the region")
        surface = _GridSurface.from_triangles(base, tri[front], disc, self.m / GRID_STEPS)
        return normal, surface, faces[front]

    def _tree_of_centres(self):
        if not hasattr(self, "_tree"):
            from scipy.spatial import cKDTree
            self._tree = cKDTree(self.topology.centers)
            self._max_radius = float(self.topology.radii.max())
        return self._tree

    def _local(self, point) -> "_LocalMesh":
        """The faces that any patch of the coarse tier around ``point`` can use."""
        tree = self._tree_of_centres()
        reach = self.half * math.sqrt(2.0) + pipeline._margin(self.options)
        radius = reach * math.sqrt(2.0) * 1.5 + self._max_radius
        faces = np.sort(np.asarray(tree.query_ball_point(point, r=radius), dtype=np.int64))
        return _LocalMesh(self.arrays, self.topology, faces)

    # Tier 2 ------------------------------------------------------------------------------------

    def _exact(self, item: dict) -> dict:
        """The pipeline's place and sample stages at the spot, as ``embed`` runs them."""
        model, options, grid = self.model, self.options, self.grid
        m, total, half = self.m, self.total, self.half
        origin, seed_face = place.snap_to_surface(model, item["at"], max_distance_mm=m)
        topology = self.topology
        normal = place.region_normal(model, origin, seed_face, radius_mm=half)
        azimuth, _, _ = pipeline._choose_azimuth(model, origin, normal, seed_face, grid, options,
                                                 topology)
        rotate = self.rotate
        frame, _ = place.make_frame(origin, normal, azimuth, rotate)
        margin = pipeline._margin(options)
        patch = sample.SurfacePatch(model, frame, half, seed_face, margin_mm=margin,
                                    topology=topology)
        normal = pipeline._area_weighted_normal(model, patch.faces, normal)
        if self.side is not None and normal @ self.side < math.cos(math.radians(SIDE_LIMIT_DEG)):
            raise PlacementError("the region faces away from --prefer-side")
        frame, axis = place.make_frame(origin, normal, azimuth, rotate)
        patch = sample.SurfacePatch(model, frame, half, seed_face, margin_mm=margin,
                                    topology=topology)
        s = options.samples_per_module
        xs = sample.sample_centres(total, m, s)
        heights = patch.grid_heights(xs, xs)
        field = _field(m, s, total, xs, heights, patch.faces)
        white = pipeline._lit_targets(self.dark, s)
        min_elevation = light.minimal_elevation_deg(heights, white, field.sample_spacing_mm, axis)
        elevation = pipeline._choose_elevation(min_elevation, options)
        direction = place.light_vector(frame.normal, azimuth, elevation)
        pipeline._check_visibility(model, frame, field, patch, direction, white, options)
        mean_depth, max_depth = self._initial_depth(field, patch, axis, elevation)
        wall = self._wall(frame, patch)
        spot = self._finish(origin, normal, frame, azimuth, min_elevation, elevation, mean_depth,
                            max_depth, wall, heights, item["normal_spread"])
        spot["_index"] = item["_index"]
        return spot

    # Shared pieces -------------------------------------------------------------------------------

    def _initial_depth(self, field, patch, axis: int, elevation: float) -> tuple[float, float]:
        """Mean and deepest cut (mm) of the paper's initial carving at this elevation."""
        options = self.options
        plan = CarvePlan(dark=self.dark, rates=np.zeros(self.dark.shape), light_axis=axis,
                         shadow_margin_mm=options.shadow_margin_mm)
        tan_e = math.tan(math.radians(min(elevation + options.elevation_tolerance_deg, 89.0)))
        carved = carve.carve_samples(field, patch, plan, tan_e)
        d = carved - field.heights_mm
        cut = np.abs(d) > 1e-9
        mean = float(np.abs(d[cut]).mean()) if cut.any() else 0.0
        return mean, float(max(0.0, -d.min()))

    def _visible(self, frame, xs, heights, patch_faces, direction, white) -> None:
        """Rays along N (the scanner) and toward the light leave the model unobstructed."""
        model = self.model
        gx, gy = np.meshgrid(xs, xs)
        points = frame.to_mesh(np.stack([gx.ravel(), gy.ravel(), heights.ravel()], axis=1))
        mine = np.zeros(len(model.faces), dtype=bool)
        mine[patch_faces] = True
        for ray_dir, mask in ((frame.normal, None), (direction, white.ravel())):
            origins = points + self.lift * ray_dir
            if mask is not None:
                origins = origins[mask]
            if len(origins) == 0:
                continue
            hit = model.ray.intersects_first(origins, np.repeat(ray_dir[None], len(origins), 0))
            if np.any((hit >= 0) & ~mine[np.maximum(hit, 0)]):
                raise PlacementError("another part of the model hides or shadows the region")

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
        distance = np.linalg.norm(locations - points[rays], axis=1)
        return float(distance.min())

    def _finish(self, point, normal, frame, azimuth, min_elevation, elevation, mean_depth,
                max_depth, wall, heights, spread) -> dict:
        if wall is not None and wall < max_depth + MIN_WALL_MM:
            raise PlacementError(f"the wall behind the region is {wall:.1f} mm thin; the carving "
                                 f"cuts {max_depth:.1f} mm deep")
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


class _FramePatch:
    """Heights of a surface in another frame with the same origin and normal (a turned
    square): the height along N of a point does not depend on the in-plane axes."""

    def __init__(self, surface, frame):
        self.surface = surface
        self.frame = frame

    def heights_at(self, x_mm, y_mm):
        x = np.asarray(x_mm, dtype=np.float64).ravel()
        y = np.asarray(y_mm, dtype=np.float64).ravel()
        pts = self.frame.origin + x[:, None] * self.frame.u + y[:, None] * self.frame.v
        local = self.surface.frame.to_frame(pts)
        return self.surface.heights_at(local[:, 0], local[:, 1])

    def many(self, frames, gx, gy) -> list[np.ndarray]:
        """Heights on the grid ``gx, gy`` of each of ``frames`` ((frame, axis) pairs), in one
        query."""
        x, y = gx.ravel(), gy.ravel()
        pts = np.concatenate([f.origin + x[:, None] * f.u + y[:, None] * f.v for f, _ in frames])
        local = self.surface.frame.to_frame(pts)
        h = self.surface.heights_at(local[:, 0], local[:, 1])
        return [part.reshape(gx.shape) for part in np.split(h, len(frames))]


class _GridSurface:
    """A patch's heights resampled once on a regular grid, then interpolated bilinearly (the
    coarse tier asks for many turned grids of one patch)."""

    def __init__(self, patch, half_mm: float, step_mm: float, grid=None):
        self.frame = patch.frame
        self.coords = self.coordinates(half_mm, step_mm)
        self.step = self.coords[1] - self.coords[0]
        self.grid = patch.grid_heights(self.coords, self.coords) if grid is None else grid

    @staticmethod
    def coordinates(half_mm: float, step_mm: float) -> np.ndarray:
        n = int(math.ceil(2.0 * half_mm / step_mm)) + 1
        return np.linspace(-half_mm, half_mm, n)

    @classmethod
    def from_triangles(cls, frame, triangles, half_mm: float, step_mm: float):
        """The top surface of ``triangles`` (frame coordinates); PlacementError where the
        square has no surface."""
        coords = cls.coordinates(half_mm, step_mm)
        gx, gy = np.meshgrid(coords, coords)
        h = sample._rasterize(triangles, gx.ravel(), gy.ravel(), allow_overlap=True,
                              allow_missing=True).reshape(gx.shape)
        missing = np.isnan(h)
        if np.any(missing & (np.hypot(gx, gy) <= half_mm)):
            raise PlacementError("the surface has a gap under the region")
        # Outside the disc nothing is asked for; fill for the interpolation's sake.
        h[missing] = np.nanmin(h) if np.isfinite(h).any() else 0.0
        return cls(SimpleNamespace(frame=frame), half_mm, step_mm, grid=h)

    def heights_at(self, x_mm, y_mm):
        from scipy.ndimage import map_coordinates
        x = (np.asarray(x_mm, dtype=np.float64).ravel() - self.coords[0]) / self.step
        y = (np.asarray(y_mm, dtype=np.float64).ravel() - self.coords[0]) / self.step
        return map_coordinates(self.grid, [y, x], order=1, mode="nearest")


class _LocalMesh:
    """The faces ``faces`` of a mesh, with what ``place.region_normal`` and
    ``sample.SurfacePatch`` read from a mesh and its topology (vertex and edge ids stay
    global). Both give the same answers as on the whole mesh as long as the faces they would
    use are all here; only a patch with holes may differ (far pieces count as enclosed), which
    makes the coarse tier refuse a spot the exact tier might accept."""

    def __init__(self, model, topology, faces: np.ndarray):
        self.faces = faces
        lookup = -np.ones(len(model.faces), dtype=np.int64)
        lookup[faces] = np.arange(len(faces))
        self._lookup = lookup
        pairs = lookup[model.face_adjacency]
        pairs = pairs[(pairs >= 0).all(axis=1)]
        self.mesh = SimpleNamespace(
            faces=model.faces[faces], vertices=model.vertices, face_adjacency=pairs,
            triangles_center=topology.centers[faces], area_faces=model.area_faces[faces],
            face_normals=topology.face_normals[faces], triangles=topology.triangles[faces],
            edges_unique=model.edges_unique)
        topo = object.__new__(sample.MeshTopology)
        topo.mesh = self.mesh
        topo.face_edges = topology.face_edges[faces]
        topo.open_edge = topology.open_edge
        topo.nonmanifold_edge = topology.nonmanifold_edge
        topo.triangles = topology.triangles[faces]
        topo.face_normals = topology.face_normals[faces]
        topo.centers = topology.centers[faces]
        topo.radii = topology.radii[faces]
        self.topology = topo

    def index(self, face: int) -> int:
        return int(self._lookup[face])


def _field(m, s, total, xs, heights, faces) -> Heightfield:
    """A Heightfield with the sample grid only (the carving of samples needs no lattice)."""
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
