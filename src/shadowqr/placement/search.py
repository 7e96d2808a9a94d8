"""The spot search: where on a model a code needs the lowest light and carves shallowest.

Four tiers, each more exact and more expensive per spot than the one before: candidates spread
evenly over the surface with cheap filters, a coarse tier on ray-cast heights, the exact tier
(``surface.spot.locate``, as ``embed`` runs it) and a local search around the best spot
(``refine``). ``docs/placement.md`` explains the tiers and the score.
"""
from __future__ import annotations

import copy
import math
from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from ..carving import carve, layouts
from ..carving.judge import initial_plan
from ..code import qr
from ..config import IDEAL_SHADOW_MARGIN_MM, Options
from ..errors import OptionError, PlacementError
from ..fabrication.orientation import FACES_LAYERS_DEG
from ..fabrication.printed import is_ideal
from ..surface import fit, light, orient, sampling, shell, spot as locating
from ..surface.fit import SMALLEST_MODULE_MM
from ..surface.model import LocalMesh, prepare
from . import bed as bedface
from .coarse import FramePatch, GridSurface
from .filters import SIDE_LIMIT_DEG, box_distance, distinct, parse_box, parse_side
from .refine import MAX_PROBES, rank_key, refine as refine_best

#: Score weights (see the module docstring).
DEPTH_WEIGHT = 10.0
WALL_WEIGHT = 0.5
WALL_COMFORT_MM = 5.0
SIDE_WEIGHT = 2.0
#: Thinnest wall left behind the deepest cut (mm) when the options have no ``min_wall_mm``.
MIN_WALL_MM = 0.8
#: Surface that must continue beyond the region's edge (modules), checked by the exact tier.
EDGE_MARGIN_MODULES = 1.0
#: Candidates kept after the first tier: ``KEEP_PER_SPOT * depth + KEEP_EXTRA``, where the
#: depth is at least ``SEARCH_DEPTH`` spots, so that asking for fewer (``--at auto`` asks
#: for 3, ``place`` lists 5) finds the same best spot.
KEEP_PER_SPOT = 4
KEEP_EXTRA = 20
SEARCH_DEPTH = 5
#: The best this many exact spots get the local search: a runner-up may refine past the best.
REFINED = 3
MIN_SAMPLES = 8
#: The first tier's neighbourhood is the sheet within this many half sides of the tangent plane;
#: surface in it facing away from its mean normal by more than acos(-FOLD_COS) is a fold.
NEAR_SHEET = 0.3
FOLD_COS = 0.2
#: A sample facing away with surface facing the sheet's way above it within this many sample
#: spacings across the sheet is the far side of a wall (``SpotSearch._behind``).
BEHIND_SPACINGS = 2.0
#: Samples a module side in the coarse tier, and its height grid's step (1 / GRID_STEPS
#: modules).
COARSE_SAMPLES = 1
GRID_STEPS = 2.0
#: Spots closer than this many region sides to a better one are dropped.
SPACING = 0.5
#: Flat room around a spot (``SpotSearch._room``): surface tilted more than ROOM_TILT_DEG or
#: off the tangent plane by ROOM_STEP modules (up to ROOM_BAND) ends it; it scores up to ROOM_CAP half sides,
#: ROOM_WEIGHT a half side (a larger face holds larger modules, and shows better).
ROOM_TILT_DEG = 10.0
ROOM_STEP = 0.5
ROOM_BAND = 2.0
ROOM_CAP = 3.0
ROOM_WEIGHT = 1.0
#: The listing keeps a second spot on one flat face only where the face has room for this many
#: codes side by side (``filters.distinct``).
ROOM_FOR_MORE = 3.0


def make_search(mesh, text, options: Options, prefer_side, avoid,
                 anywhere: bool = True) -> "SpotSearch":
    if not isinstance(text, str) or text == "":
        raise OptionError("--text must be a non-empty string")
    side = parse_side(prefer_side)
    if avoid is not None and (isinstance(avoid, str) or np.ndim(avoid) == 2):
        avoid = [avoid]          # one box given without the list around it
    boxes = [parse_box(b) for b in (avoid or [])]
    model = prepare(mesh, options.scale)
    if anywhere:
        # Before the layout search (minutes for the largest versions): is there room anywhere?
        first = qr.encode(text, version=options.version, ecc=options.ecc, mask=options.mask)
        code = fit.Code(first.version, first.ecc, options.module_size_mm, first.quiet_zone)
        fit.check_fits_somewhere(model.mesh, code, text, seed=options.seed,
                                 scale=options.scale)
    grid, rotate = layouts.choose_symbol(text, options)
    return SpotSearch(model, grid, rotate, options, side, boxes)


class SpotSearch:
    def __init__(self, model, grid, rotate: float, options: Options, side, boxes):
        self.model = model
        self.mesh = model.mesh
        self.grid = grid
        self.options = options
        self.side = side
        self.boxes = boxes
        self.m = options.module_size_mm
        self.total = grid.total_modules
        self.half = 0.5 * self.total * self.m
        self.dark = grid.padded_dark()
        self.topology = model.topology
        self.rotate = float(rotate)
        self.lift = model.lift_mm
        self.flat = model.flat
        surface = model.surface_sample
        self.sample_points = surface.points
        self.sample_tree = surface.tree
        self.sample_normals = surface.normals
        # The face the part stands on takes no code; U also scores how a spot prints.
        self.bed = bedface.find_bed(model, options.up_model)
        self.up = None if self.bed is None else self.bed.up

    def run(self, count: int, seed: int, n_candidates: int, refine: bool = True,
            keep_internal: bool = False) -> list[dict]:
        # Tier 0: even candidates, cheap filters, the flattest go on.
        points, faces = fit.sample_surface_even(self.mesh, n_candidates, seed)
        if len(points) == 0:
            raise PlacementError("the model has no surface to place a code on")
        normals, spread, folded = self.neighbourhoods(points,
                                                       self.topology.face_normals[faces])
        keep = ~folded & self.allowed(points, normals)
        order = np.flatnonzero(keep)
        if len(order) == 0:
            raise PlacementError(self.nothing_left("no surface point"))
        order = order[np.argsort(spread[order], kind="stable")]
        # Tier 1: coarse evaluation of the flattest, until `keep` pass (a model with much
        # lettering or many edges refuses many of its flattest points; at most 3 * keep tried).
        depth = max(count, SEARCH_DEPTH)
        keep = KEEP_PER_SPOT * depth + KEEP_EXTRA
        coarse = []
        first_error = None
        for tried, i in enumerate(order):
            if len(coarse) >= keep or tried >= 3 * keep:
                break
            try:
                coarse.append(self.coarse(int(i), points[i], normals[i], float(spread[i])))
            except PlacementError as exc:
                first_error = first_error or exc
        if not coarse:
            raise PlacementError(self.nothing_left("no candidate", first_error))
        coarse.sort(key=rank_key)
        # Tier 2: exact checks, best first, skipping candidates near a spot already accepted
        # (not near a refused one: its neighbours may well pass), until `depth` pass (at most
        # 4 * depth + 10 tried).
        spacing = SPACING * 2.0 * self.half
        spots, tries = [], 0
        for item in coarse:
            if len(spots) >= depth or tries >= 4 * depth + 10:
                break
            if any(np.linalg.norm(np.subtract(item["at"], s["at"])) < spacing for s in spots):
                continue
            tries += 1
            try:
                spots.append(self.exact(item))
            except PlacementError as exc:
                first_error = first_error or exc
        if not spots:
            raise PlacementError(self.nothing_left("no candidate", first_error))
        spots.sort(key=rank_key)
        if refine:
            spots = self._refined(spots, len(points))
        spots = distinct(spots, 2.0 * self.half, ROOM_FOR_MORE)[:count]
        out = []
        for rank, spot in enumerate(spots, 1):
            if not keep_internal:
                spot = {k: v for k, v in spot.items() if not k.startswith("_")}
            spot["rank"] = rank
            out.append(spot)
        return out

    def _refined(self, spots: list[dict], first_index: int) -> list[dict]:
        """``spots`` (sorted) with the best ``REFINED`` moved by the local search, sorted
        again; each search numbers its probes from its own ``first_index``."""
        head = [refine_best(self, spot, first_index + MAX_PROBES * k)
                for k, spot in enumerate(spots[:REFINED])]
        return sorted(head + spots[REFINED:], key=rank_key)

    def resized(self, module_size_mm: float) -> "SpotSearch":
        """This search for modules of another size (the model's preparation is shared)."""
        other = copy.copy(self)
        other.options = replace(self.options, module_size_mm=module_size_mm)
        other.m = other.options.module_size_mm
        other.half = 0.5 * other.total * other.m
        return other

    def check(self, point, index: int) -> dict:
        """``check_spots`` at one point: its spot, or PlacementError."""
        point, face = orient.snap_to_surface(self.flat, point, self.m)
        _, spread, _ = self.neighbourhoods(point[None], self.topology.face_normals[face])
        item = {"at": point, "azimuth_deg": 0.0, "normal_spread": float(spread[0]),
                "_index": index}
        spot = self.exact(item, search_azimuth=True)
        spot = {k: v for k, v in spot.items() if not k.startswith("_")}
        spot["rank"] = 0
        return spot

    # Tier 0 ------------------------------------------------------------------------------------

    def neighbourhoods(self, points: np.ndarray, seed_normals: np.ndarray):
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
        offsets = self.sample_points[flat] - points[owner]
        height = np.einsum("ij,ij->i", offsets, first[owner])
        near = np.abs(height) <= NEAR_SHEET * self.half
        # The far side of a thin wall or plate is neither part of this sheet nor a fold.
        near &= ~self._behind(counts, offsets - height[:, None] * first[owner], height,
                              np.einsum("ij,ij->i", normals, first[owner]))
        near = near.astype(np.float64)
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

    def _behind(self, counts, lateral, height, facing) -> np.ndarray:
        """Over the concatenated neighbourhood samples (``counts`` a point): True where a
        sample faces away from the sheet and, within ``BEHIND_SPACINGS`` sample spacings
        across the sheet (``lateral``), surface facing the sheet's way lies above it: hidden
        behind the sheet from outside, as the other side of a shell is (a fold faces away
        where the scanner sees it)."""
        out = np.zeros(len(height), dtype=bool)
        radius = BEHIND_SPACINGS * math.sqrt(self.mesh.area / len(self.sample_points))
        stops = np.cumsum(counts)
        for start, stop in zip(stops - counts, stops):
            part = slice(int(start), int(stop))
            front = np.flatnonzero(facing[part] > FOLD_COS)
            away = np.flatnonzero(facing[part] < -FOLD_COS)
            if len(front) == 0 or len(away) == 0:
                continue
            tree = cKDTree(lateral[part][front])
            distance, nearest = tree.query(lateral[part][away], k=min(8, len(front)),
                                           distance_upper_bound=radius)
            distance, nearest = distance.reshape(len(away), -1), nearest.reshape(len(away), -1)
            above = np.where(np.isfinite(distance),
                             height[part][front][np.minimum(nearest, len(front) - 1)]
                             > height[part][away][:, None], False)
            out[int(start) + away[above.any(axis=1)]] = True
        return out

    def allowed(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """(k,) bool: off the bed face, not facing a given layer printer's layers, facing
        ``prefer_side`` closely enough, and clear of the ``avoid`` boxes (the region's
        circumscribed ball around the point misses every box)."""
        keep = np.ones(len(points), dtype=bool)
        if self.bed is not None:
            keep &= ~self.bed.on_bed(points, normals)
        up = self.options.up_model
        if up is not None and not is_ideal(self.options.print_profile):
            # A layer printer does not print a code that faces its layers readably.
            keep &= np.abs(normals @ up) <= math.cos(math.radians(FACES_LAYERS_DEG))
        if self.side is not None:
            keep &= normals @ self.side >= math.cos(math.radians(SIDE_LIMIT_DEG))
        for lower, upper in self.boxes:
            keep &= box_distance(points, lower, upper) > self.half * math.sqrt(2.0)
        return keep

    # Tier 1 ------------------------------------------------------------------------------------

    def coarse(self, index: int, point, normal, spread: float) -> dict:
        """Coarse numbers at ``point`` with the neighbourhood normal ``normal``."""
        options = self.options
        normal = np.asarray(normal, dtype=np.float64)
        base, _ = orient.make_frame(point, normal, 90.0, 0.0)
        # The surface must reach EDGE_MARGIN_MODULES beyond the region (as the exact tier
        # demands); every turned square of that size lies within this disc around the point.
        outer = self.half + EDGE_MARGIN_MODULES * self.m
        surface = GridSurface.from_rays(self.mesh, base, outer * math.sqrt(2.0) + self.m,
                                         self.m / GRID_STEPS)
        s = COARSE_SAMPLES
        xs = sampling.sample_centres(self.total, self.m, s)
        gx, gy = np.meshgrid(xs, xs)
        rim = np.linspace(-outer, outer, int(round(2.0 * outer / self.m)) + 1)
        rx, ry = np.meshgrid(rim, rim)
        white = light.lit_targets(self.dark, s)
        spacing = self.m / s

        def covered(frame) -> bool:
            return bool(np.all(np.isfinite(FramePatch(surface, frame).heights_at(rx, ry))))

        def thetas(azimuths):
            """(azimuth, minimal elevation) for the azimuths whose square has a surface."""
            frames = [orient.make_frame(point, normal, a, self.rotate) for a in azimuths]
            heights = FramePatch.many(surface, [f for f, _ in frames], gx, gy)
            return [(a, light.minimal_elevation_deg(h, white, spacing, axis))
                    for a, h, (f, axis) in zip(azimuths, heights, frames)
                    if np.all(np.isfinite(h)) and covered(f)]

        if options.light_azimuth_deg is not None:
            azimuth = float(options.light_azimuth_deg) % 360.0
        else:
            found = locating.search_azimuth(thetas)
            if found is None:
                raise PlacementError("the surface has a gap under the region")
            azimuth = found[0]
        frame, axis = orient.make_frame(point, normal, azimuth, self.rotate)
        adapter = FramePatch(surface, frame)
        heights = adapter.heights_at(gx.ravel(), gy.ravel()).reshape(gx.shape)
        if not (np.all(np.isfinite(heights)) and covered(frame)):
            raise PlacementError("the surface has a gap under the region")
        min_elevation = light.minimal_elevation_deg(heights, white, spacing, axis)
        elevation = light.design_elevation(min_elevation, options)
        direction = orient.light_vector(normal, azimuth, elevation)
        field = sampling.grid_field(self.m, s, self.total, xs, heights)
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
            _, rays, where = self.mesh.ray.intersects_id(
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

    def exact(self, item: dict, full: bool = False, search_azimuth: bool = False,
              fine: bool = False, local: "LocalMesh | None" = None) -> dict:
        """The spot-and-light stage (``surface.spot.locate``) at the spot, as ``embed`` runs
        it with ``light_azimuth_deg`` set to the coarse azimuth (with ``search_azimuth``: with
        its own azimuth search, about three times the work).

        With ``full`` on the whole mesh; otherwise on the faces near the spot (``LocalMesh``:
        the same answers without trimesh's re-hashing and the whole-mesh graph searches).
        ``fine``: half the work for the local search, its numbers only comparable among
        themselves: 3 samples a module (as the pipeline's azimuth search), the region normal
        not refined over the square, no edge, visibility or wall checks; ``local`` the faces
        to work on (shared by the local search's probes)."""
        options, m = self.options, self.m
        if full:
            mesh, topology, faces = self.mesh, self.topology, None
        else:
            if local is None:
                local = self.local(np.asarray(item["at"]),
                                    self.reach(search_azimuth, fine) + m)
            mesh, topology, faces = local.mesh, local.topology, local.faces
        origin, seed_face = orient.snap_to_surface(mesh, item["at"], max_distance_mm=m)
        located, lamp = locating.locate(
            self.model, origin, seed_face, self.grid, self.rotate, options, mesh=mesh,
            topology=topology, faces=faces, refine_normal=not fine, lattice=False,
            azimuth=None if search_azimuth else float(item["azimuth_deg"]),
            samples=locating.SEARCH_SAMPLES if fine else None,
            check_region=lambda region: self._check_region(region, mesh, topology, seed_face,
                                                            fine),
            visible=not fine)
        field, patch, frame = located.field, located.patch, located.frame
        axis, elevation = located.region.light_axis, lamp.elevation_deg
        xs, heights = field.sample_x_mm, field.heights_mm
        patch_faces = patch.faces if faces is None else faces[patch.faces]
        mean_depth, max_depth = self._initial_depth(field, patch, axis, elevation)
        wall = None
        if not fine:
            # Screened with the paper's margin: the embed clamps a layered print's extra margin
            # at a thin wall and judges it again, so a spot is not refused for it here.
            _, _, displacement = self._initial_depth(field, patch, axis, elevation,
                                                     with_map=True,
                                                     margin_mm=IDEAL_SHADOW_MARGIN_MM)
            wall = self._wall_reserve(frame, xs, heights, displacement, patch_faces)
        spot = self._finish(origin, located.region.normal, frame, lamp.azimuth_deg,
                            lamp.min_elevation_deg, elevation, mean_depth, max_depth, wall,
                            heights, item["normal_spread"], check_wall=False)
        spot["_index"] = item["_index"]
        spot["_azimuth"] = lamp.azimuth_deg
        return spot

    def _check_region(self, region, mesh, topology, seed_face: int, fine: bool) -> None:
        """The search's own demands on a region: it faces ``prefer_side``, and (but for the
        fine mode) the surface goes on smoothly for ``EDGE_MARGIN_MODULES`` around it: a code
        whose corners touch a rim or an edge is fragile (and the seam there is tight)."""
        if self.side is not None and \
                region.normal @ self.side < math.cos(math.radians(SIDE_LIMIT_DEG)):
            raise PlacementError("the region faces away from --prefer-side")
        if self.bed is not None and self.bed.overlaps(region.frame, self.half, self.m):
            raise PlacementError("the region lies on the face the part stands on "
                                 f"({bedface.direction_label(-self.bed.up)})")
        if fine:
            return
        try:
            outer = self.half + EDGE_MARGIN_MODULES * self.m
            grown = sampling.SurfacePatch(mesh, region.frame, outer, seed_face,
                                          margin_mm=locating.patch_margin_mm(self.options),
                                          topology=topology)
            # Its footprint must cover the grown square (a rim's vertical faces have none).
            ring = np.linspace(-outer, outer, self.total + 3)
            grown.grid_heights(ring, ring)
        except PlacementError as exc:
            raise PlacementError(f"the region comes within {EDGE_MARGIN_MODULES:g} module "
                                 f"of an edge or fold ({exc})") from None

    def reach(self, search_azimuth: bool, fine: bool) -> float:
        """Radius around a spot holding every face the exact tier may look at there.

        SurfacePatch looks within 1.5 * sqrt(2) * (its reach) of the origin; the azimuth
        search's shared patch reaches half * sqrt(2) + margin. The fine mode takes only what a
        region rising or falling by less than about its half side can use (a steeper one is no
        candidate anyway)."""
        reach = (self.half * math.sqrt(2.0) if search_azimuth else self.half) + \
            locating.patch_margin_mm(self.options)
        return (1.15 if fine else 1.5) * math.sqrt(2.0) * reach

    def local(self, point, radius: float) -> "LocalMesh":
        return self.model.near(point, radius)


    # Shared pieces -------------------------------------------------------------------------------

    def _initial_depth(self, field, patch, axis: int, elevation: float, with_map=False,
                       margin_mm: float | None = None):
        """Mean and deepest cut (mm) of the paper's initial carving at this elevation (and,
        ``with_map``, its displacement over the sample grid), with the options' shadow margin
        or ``margin_mm``."""
        options = self.options
        if margin_mm is not None:
            options = replace(options, shadow_margin_mm=margin_mm)
        plan = initial_plan(self.grid, axis, options)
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
        s = self.options.samples_per_module
        pick = slice(s // 2, None, s)
        sub = sampling.grid_field(self.m, 1, self.total, xs[pick], heights[pick, pick],
                                  patch_faces)
        min_wall = float(getattr(self.options, "min_wall_mm", MIN_WALL_MM))
        thickness, _ = shell.wall_behind_mm(self.mesh, frame, sub)
        limit = shell.inward_limit_mm(self.mesh, frame, sub, min_wall)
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
        _, rays, locations = self.mesh.ray.intersects_id(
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
        room = self._room(point, frame)
        score -= ROOM_WEIGHT * min(room / self.half, ROOM_CAP)
        if self.up is not None:
            score += bedface.print_penalty(normal, self.up)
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
            "_room_mm": room,
        }

    def _room(self, point, frame) -> float:
        """Half side (mm) of the square about ``point``, turned as ``frame``, that the surface
        fills flat: to the nearest surface sample tilted or stepped off the tangent plane
        (the far side of a wall or plate, facing away, does not count); at most ROOM_CAP
        half sides."""
        cap = ROOM_CAP * self.half
        near = self.sample_tree.query_ball_point(np.asarray(point, dtype=np.float64),
                                                 r=cap * math.sqrt(2.0))
        if not near:
            return 0.0
        offset = self.sample_points[near] - np.asarray(point, dtype=np.float64)
        facing = self.sample_normals[near] @ frame.normal
        height = offset @ frame.normal
        # Only surface near the tangent plane bounds the room: what lies far below it (a
        # column under a disc) or far above is no part of the face's rim.
        band = (facing > -FOLD_COS) & (np.abs(height) <= ROOM_BAND * self.m)
        off = band & ((facing < math.cos(math.radians(ROOM_TILT_DEG)))
                      | (np.abs(height) > ROOM_STEP * self.m))
        chebyshev = np.maximum(np.abs(offset @ frame.u), np.abs(offset @ frame.v))
        return float(min(cap, chebyshev[off].min(initial=cap)))

    def nothing_left(self, what: str, error: Exception | None = None) -> str:
        """The one line of a search that found no spot: the code's side, the roomiest surface
        on the model (``fit.roomiest``), the last refusal and what to change."""
        filters = [name for name, used in (("--prefer-side", self.side is not None),
                                           ("--avoid", bool(self.boxes))) if used]
        side = 2 * self.half
        text = (f"{what} on this model can hold the {side:.1f} mm code (version "
                f"{self.grid.version}-{self.grid.ecc}, {self.m:g} mm modules)")
        if filters:
            text += f" within {' and '.join(filters)}"
        limit = max(1.02 * side, float(np.max(self.mesh.extents)))
        room, near = fit.roomiest(self.mesh, limit, self.options.seed) or (0.0, np.zeros(3))
        where = ", ".join(f"{c:.1f}" for c in near)
        text += f"; the roomiest surface found, near ({where}), holds about a {room:.1f} mm square"
        if error is not None:
            text += f", but every spot tried was refused (last refusal: {error})" \
                if room >= side else f" (last refusal: {error})"
        smaller = "" if self.m <= SMALLEST_MODULE_MM + 1e-9 else "a smaller --module-size or "
        code = fit.Code(self.grid.version, self.grid.ecc, self.m, self.grid.quiet_zone)
        return text + f"; try {smaller}a lower --version or --ecc, or a larger --scale" + \
            fit.units_hint(self.mesh, code, self.options.scale, seed=self.options.seed)

