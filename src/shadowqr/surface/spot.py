"""The spot-and-light stage: where the code sits, how it is turned, and the light it needs.

``locate`` is the one place this is decided, for ``embed`` and for the placement search alike:
the region normal (§4.1), the light azimuth needing the lowest elevation, the code's frame, the
surface patch under the region and its refined normal, the sampled heights, the minimal and the
design elevation, and the check that the rest of the model neither hides nor shadows the code.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ..datatypes import Frame, Heightfield, Light, ModuleGrid
from ..errors import PlacementError
from . import light, orient, sampling

#: Azimuth candidates tried when the light azimuth is automatic: a ring this many degrees
#: apart, then the two half-way neighbours of the best one.
AZIMUTH_STEP_DEG = 30.0
#: Samples a module side while searching the azimuth (coarse, fast).
SEARCH_SAMPLES = 3
#: Azimuths within this many degrees of elevation of the best count as a tie; a tie goes to the
#: light from the reference up (90°), the direction a person expects.
AZIMUTH_TIE_DEG = 0.25


@dataclass(frozen=True, eq=False)
class Region:
    """The code's square on the surface: its frame and the faces under it."""

    frame: Frame
    normal: np.ndarray
    """(3,) the region's mean normal the frame was built from."""
    light_axis: int
    """Side of the code grid the light comes from (``CarvePlan.light_axis``)."""
    patch: sampling.SurfacePatch
    azimuth_deg: float
    candidates: tuple = ()
    """(azimuth, minimal elevation) pairs of the azimuth search (empty when it was given)."""


@dataclass(frozen=True, eq=False)
class Spot:
    """A located code: its region, the sampled heights and the white samples that must be lit."""

    region: Region
    field: Heightfield
    white: np.ndarray
    """(N*s, N*s) bool: the samples that must see the light (``light.lit_targets``)."""

    @property
    def frame(self) -> Frame:
        return self.region.frame

    @property
    def patch(self) -> sampling.SurfacePatch:
        return self.region.patch


def patch_margin_mm(options) -> float:
    """How far beyond the region the replaced faces must reach (keeps the seam clear)."""
    return max(0.05, 0.25 * options.module_size_mm / options.samples_per_module)


def locate(model, origin, seed_face: int, grid: ModuleGrid, rotate: float, options, *,
           mesh=None, topology=None, azimuth: float | None = None,
           samples: int | None = None, refine_normal: bool = True, lattice: bool = True,
           check_region: Callable[[Region], None] | None = None,
           visible: bool = True, faces: np.ndarray | None = None) -> tuple[Spot, Light]:
    """The spot and light for ``grid`` turned ``rotate``° at the surface point ``origin``.

    ``mesh``/``topology`` default to the whole model (a ``LocalMesh`` holding the faces near
    the spot answers the same, faster; ``faces`` then maps its faces to the model's).
    ``azimuth`` given skips the azimuth search; ``samples`` a module side default to
    ``options.samples_per_module``; ``lattice`` samples the carving lattice too;
    ``check_region`` may refuse the region before it is lit; ``visible`` checks that the rest
    of the model neither hides nor shadows it. Raises PlacementError where any step refuses.
    """
    whole = mesh is None
    mesh = model.mesh if whole else mesh
    topology = model.topology if topology is None else topology
    region = orient_region(mesh, topology, origin, seed_face, grid, rotate, options,
                           azimuth=azimuth, refine_normal=refine_normal,
                           model=model if whole else None)
    if check_region is not None:
        check_region(region)
    spot, lamp = light_region(region, grid, options, samples=samples, lattice=lattice)
    if visible:
        patch_faces = region.patch.faces if faces is None else faces[region.patch.faces]
        check_visibility(model, spot, patch_faces, lamp.direction, options)
    return spot, lamp


def orient_region(mesh, topology, origin, seed_face: int, grid: ModuleGrid, rotate: float,
                  options, *, azimuth: float | None = None, refine_normal: bool = True,
                  model=None) -> Region:
    """The region's normal, light azimuth, frame and patch (§4.1: the mean normal of the
    region, refined once the region's faces are known). ``model`` given (``mesh`` is then
    its whole mesh), the first normal is found on the faces near the spot only."""
    half = 0.5 * grid.total_modules * options.module_size_mm
    margin = patch_margin_mm(options)
    if model is None:
        normal = orient.region_normal(mesh, origin, seed_face, radius_mm=half)
    else:
        normal = model.region_normal(origin, seed_face, half)
    candidates: tuple = ()
    if azimuth is None:
        azimuth, candidates = choose_azimuth(mesh, topology, origin, normal, seed_face, grid,
                                             rotate, options)
    frame, axis = orient.make_frame(origin, normal, azimuth, rotate)
    patch = sampling.SurfacePatch(mesh, frame, half, seed_face, margin_mm=margin,
                                  topology=topology)
    if refine_normal:
        normal = orient.area_weighted_normal(mesh, patch.faces, normal)
        frame, axis = orient.make_frame(origin, normal, azimuth, rotate)
        patch = sampling.SurfacePatch(mesh, frame, half, seed_face, margin_mm=margin,
                                      topology=topology)
    return Region(frame=frame, normal=normal, light_axis=axis, patch=patch,
                  azimuth_deg=float(azimuth),
                  candidates=tuple(candidates))


def sample_region(region: Region, total_modules: int, options, *, samples: int | None = None,
                  lattice: bool = True) -> Heightfield:
    """The region's heights on the sample grid of a code ``total_modules`` wide (quiet zone
    included), and with ``lattice`` on the carving lattice: the same for every payload."""
    s = int(samples or options.samples_per_module)
    m = options.module_size_mm
    if lattice:
        return sampling.sample(region.patch, total_modules, m, s, options.wall_mm)
    return sampling.sample_grid(region.patch, total_modules, m, s)


def light_region(region: Region, grid: ModuleGrid, options, *, samples: int | None = None,
                 lattice: bool = True, field: Heightfield | None = None) -> tuple[Spot, Light]:
    """Sample the region and find the light: the minimal elevation lighting every white
    module, the design elevation, the direction. ``field`` given (``sample_region``'s, which a
    batch shares between payloads) is used instead of sampling again."""
    s = int(samples or options.samples_per_module)
    if field is None:
        field = sample_region(region, grid.total_modules, options, samples=s, lattice=lattice)
    white = light.lit_targets(grid.padded_dark(), s)
    min_elevation = light.minimal_elevation_deg(field.heights_mm, white,
                                                field.sample_spacing_mm, region.light_axis)
    elevation = light.design_elevation(min_elevation, options)
    direction = orient.light_vector(region.frame.normal, region.azimuth_deg, elevation)
    lamp = Light(direction=direction, elevation_deg=elevation, azimuth_deg=region.azimuth_deg,
                 min_elevation_deg=min_elevation, candidates=region.candidates)
    return Spot(region=region, field=field, white=white), lamp


def search_azimuth(evaluate: Callable[[Sequence[float]], list[tuple[float, float]]]):
    """The light azimuth needing the lowest elevation: a ring ``AZIMUTH_STEP_DEG`` apart, then
    the best one's half-way neighbours; near-ties go to the light from the reference up (90°).

    ``evaluate(azimuths)`` returns ``(azimuth, minimal elevation)`` for those it could judge.
    Returns ``(azimuth, candidates sorted by azimuth)``, or None when nothing was judged.
    """
    step = AZIMUTH_STEP_DEG
    searched = list(evaluate([float(a) for a in np.arange(0.0, 360.0, step)]))
    if not searched:
        return None
    coarse_best = min(searched, key=lambda item: item[1])[0]
    searched += evaluate([(coarse_best - 0.5 * step) % 360.0,
                          (coarse_best + 0.5 * step) % 360.0])
    searched.sort()
    best = min(t for _, t in searched)
    near = [(abs(((a - 90.0) + 180.0) % 360.0 - 180.0), a) for a, t in searched
            if t <= best + AZIMUTH_TIE_DEG]
    return min(near)[1], searched


def choose_azimuth(mesh, topology, origin, normal, seed_face: int, grid: ModuleGrid,
                   rotate: float, options) -> tuple[float, list]:
    """``(azimuth, candidates)`` for the light, with the code turned ``rotate`` degrees on the
    surface (which modules are white where), judged on the patch under the region."""
    if options.light_azimuth_deg is not None:
        return float(options.light_azimuth_deg) % 360.0, []
    m, total = options.module_size_mm, grid.total_modules
    half = 0.5 * total * m
    white = light.lit_targets(grid.padded_dark(), SEARCH_SAMPLES)
    xs = sampling.sample_centres(total, m, SEARCH_SAMPLES)
    heights_in = _turned_heights(mesh, topology, origin, normal, seed_face, half, xs, options)
    errors: list[PlacementError] = []

    def evaluate(azimuths):
        out = []
        for azimuth in azimuths:
            frame, axis = orient.make_frame(origin, normal, azimuth, rotate)
            try:
                heights = heights_in(frame)
            except PlacementError as exc:
                errors.append(exc)
                continue
            out.append((float(azimuth), light.minimal_elevation_deg(
                heights, white, m / SEARCH_SAMPLES, axis)))
        return out

    found = search_azimuth(evaluate)
    if found is None:
        raise errors[0]
    return found


def _turned_heights(mesh, topology, origin, normal, seed_face, half, xs, options):
    """``heights(frame)`` on the grid ``xs`` of a frame turned about ``normal``: one patch
    under the square's circumscribed square serves every turn; where that larger patch is not
    a valid height field, each turn builds its own."""
    gx, gy = np.meshgrid(xs, xs)
    margin = patch_margin_mm(options)
    try:
        base, _ = orient.make_frame(origin, normal, 90.0, 0.0)
        shared = sampling.SurfacePatch(mesh, base, half * np.sqrt(2.0), seed_face,
                                       margin_mm=margin, topology=topology)
    except PlacementError:
        shared = None

    def heights(frame):
        if shared is None:
            patch = sampling.SurfacePatch(mesh, frame, half, seed_face, margin_mm=margin,
                                          topology=topology)
            return patch.grid_heights(xs, xs)
        points = frame.origin + gx.ravel()[:, None] * frame.u + gy.ravel()[:, None] * frame.v
        local = shared.frame.to_frame(points)
        return shared.heights_at(local[:, 0], local[:, 1]).reshape(gx.shape)

    return heights


def check_visibility(model, spot: Spot, patch_faces: np.ndarray, direction: np.ndarray,
                     options) -> None:
    """The rest of the model must neither hide the code from the scanner nor shadow it."""
    frame, field = spot.frame, spot.field
    step = max(1, field.samples_per_module // 2)
    gx, gy = np.meshgrid(field.sample_x_mm[::step], field.sample_y_mm[::step])
    gh = field.heights_mm[::step, ::step]
    points = frame.to_mesh(np.stack([gx.ravel(), gy.ravel(), gh.ravel()], axis=1))
    mesh = model.mesh
    lift = model.lift_mm
    own = np.zeros(len(mesh.faces), dtype=bool)
    own[patch_faces] = True
    for label, ray_dir, mask in (
            ("hides the code from the scanner", frame.normal, None),
            ("casts a shadow on the code under this light", direction,
             spot.white[::step, ::step].ravel())):
        origins = points + lift * ray_dir if mask is None else (points + lift * ray_dir)[mask]
        if len(origins) == 0:
            continue
        hit = mesh.ray.intersects_first(origins, np.repeat(ray_dir[None], len(origins), 0))
        blocked = (hit >= 0) & ~own[np.maximum(hit, 0)]
        if np.any(blocked):
            where = mesh.triangles_center[hit[np.flatnonzero(blocked)[0]]]
            near = ", ".join(f"{c:.1f}" for c in where)
            raise PlacementError(f"another part of the model (near {near}) {label}; choose "
                                 "another spot, --light-azimuth or --light-elevation")
