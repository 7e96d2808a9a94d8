"""The pipeline: ``embed`` composes the stages (code, surface, carving, simulate, build,
report); the CLI only parses arguments and calls it."""
from __future__ import annotations

import copy
import time
from dataclasses import dataclass, replace
from typing import Callable, Generator

import numpy as np

from . import placement, report
from .carving import build, choice, mark, methods, printability
from .carving.layouts import choose_layouts
from .carving.judge import Judge
from .code import qr
from .config import IDEAL_SHADOW_MARGIN_MM, Options, is_auto, options_with, parse_point
from .datatypes import EmbedResult, Heightfield, ModuleGrid
from .errors import (FacesLayersError, OptionError, PlacementError, ShadowQRError,
                     UnreadableError, UserError, WallError)
from .fabrication import orientation
from .fabrication.printed import is_ideal
from .simulate import readability
from .surface import fit, orient, sampling, shell, spot
from .surface.model import Model, prepare


class _Timer:
    def __init__(self, progress: Callable[[str], None] | None, times: dict | None = None):
        self.times: dict[str, float] = dict(times or {})
        self.progress = progress
        self._t0 = time.perf_counter()

    def stage(self, name: str):
        timer = self

        class _Stage:
            def __enter__(self_inner):
                if timer.progress:
                    timer.progress(name)
                self_inner.t = time.perf_counter()

            def __exit__(self_inner, *exc):
                timer.times[name] = timer.times.get(name, 0.0) + time.perf_counter() - self_inner.t
                return False

        return _Stage()

    def total(self) -> float:
        return time.perf_counter() - self._t0


def embed(mesh, text: str, at, options: Options | None = None,
          progress: Callable[[str], None] | None = None, **overrides) -> EmbedResult:
    """Carve a QR code holding ``text`` into ``mesh`` at the surface point nearest ``at``.

    Parameters
    ----------
    mesh : str, os.PathLike, trimesh.Trimesh or Model
        The model, in millimetres after ``scale`` (a prepared ``Model`` is used as it is).
    text : str
        The payload (a URL, a serial number...).
    at : (3,) float or 'auto'
        A point on (or within one module of) the surface, in scaled mesh coordinates; 'auto'
        searches the surface for the best spot (``placement.resolve_auto``).
    options : Options, optional
        All settings; keyword ``overrides`` replace single fields (``module_size_mm=1.2``).
        ``module_size_mm``, ``light_elevation_deg``, ``light_azimuth_deg`` and ``rotate_deg``
        may be 'auto'.
    progress : callable, optional
        Called with each stage's name as it starts (again for every layout tried: with the
        optimized method and the turn automatic, a symbol whose optimized carving fails its
        check gives way to the other quarter turns', see ``choose_layouts``).

    Returns
    -------
    EmbedResult
        ``mesh`` (carved trimesh.Trimesh), ``report`` (dict, the report.json contract),
        ``images`` ('U', 'Qa', 'Qad', 'depth' arrays over the region's sample grid) and
        ``model`` (the prepared input).

    Raises
    ------
    UserError
        Bad input (file, option, placement, payload) or, without ``write_unreadable``, a
        result that would not decode.

    Examples
    --------
    >>> import shadowqr, trimesh
    >>> box = trimesh.creation.box((80, 80, 20))
    >>> result = shadowqr.embed(box, "hello", at=(0, 0, 10), version=2)
    >>> result.report["metrics"]["decoded"]
    True
    >>> auto = shadowqr.embed(box, "hello", at="auto", module_size_mm="auto")
    >>> auto.report["qr"]["module_size_mm"] >= 1.2
    True
    """
    options = options_with(options, overrides)
    _check_text(text)
    timer = _Timer(progress)
    with timer.stage("qr"):
        first = qr.encode(text, version=options.version, ecc=options.ecc, mask=options.mask)
    request = resolve(mesh, text, at, options, progress=progress)
    timer.times.update(request.times)
    with timer.stage("place"):
        carver = Embedder(request.model, request.at, request.options)
    result = carver.carve(text, first, timer)
    note_auto(result.report, request)
    return result


@dataclass(frozen=True, eq=False)
class Request:
    """A request with everything automatic about where and how large settled: what every
    face (``embed``, ``batch``, the browser app's jobs) carves from."""

    model: Model
    """The prepared input, in millimetres."""
    at: tuple
    """(3,) the surface point the code is centred at (scaled mesh coordinates)."""
    options: Options
    """With ``module_size_mm`` in millimetres."""
    placement: dict | None = None
    """What ``at='auto'`` chose (the spot's score, normal, light...), else None."""
    module_size: dict | None = None
    """What ``module_size_mm='auto'`` chose, else None."""
    times: dict | None = None
    """Seconds spent loading (``load``) and searching (``search``)."""


def resolve(mesh, text: str, at, options: Options | None = None,
            progress: Callable[[str], None] | None = None, **overrides) -> Request:
    """Prepare ``mesh`` and settle ``at='auto'`` and ``module_size_mm='auto'`` for ``text``:
    the spot and size the placement search chooses (``placement.resolve_auto``). A point and
    a size in mm are kept as given (the point checked)."""
    options = options_with(options, overrides)
    _check_text(text)
    if at is None:
        raise OptionError("--at is missing: give a surface point X,Y,Z in mm, or 'auto'")
    timer = _Timer(progress)
    point = None if is_auto(at) else parse_point(at)
    with timer.stage("load"):
        model = prepare(mesh, options.scale)
    if point is not None and not options.module_size_auto:
        return Request(model, point, options, times=timer.times)
    with timer.stage("search"):
        at, chosen, found, size = placement.resolve_auto(
            model, text, options, point, module_size_auto=options.module_size_auto)
    return Request(model, parse_point(at), chosen, found, size, timer.times)


class Embedder:
    """Carves payloads at one spot of one model, with the work that does not depend on the
    payload done once: the prepared Model, the point snapped to the surface, the room check of
    each QR version and, when the light azimuth is given, each symbol size and turn's oriented
    region, sampled heights and inward limit (an automatic azimuth is searched on the white
    modules, so it is the payload's own). ``shadowqr.embed`` is one call of it: a part carved
    by a shared Embedder is the part ``embed`` makes with the same spot and options.

    Parameters
    ----------
    mesh : str, os.PathLike, trimesh.Trimesh or Model
    at : (3,) float
        A surface point, in scaled mesh coordinates ('auto' is resolved by ``embed`` and
        ``shadowqr.batch``, which then pass the point they chose).
    options : Options, optional
        With ``module_size_mm`` in mm; keyword ``overrides`` replace single fields.

    Examples
    --------
    >>> import trimesh
    >>> from shadowqr.pipeline import Embedder
    >>> carver = Embedder(trimesh.creation.box((80, 80, 20)), (0, 0, 10), version=2,
    ...                   light_azimuth_deg=90, rotate_deg=0)
    >>> [carver.embed(text).report["metrics"]["decoded"] for text in ("A-1", "A-2")]
    [True, True]
    """

    def __init__(self, mesh, at, options: Options | None = None, **overrides):
        self.options = options = options_with(options, overrides)
        if options.module_size_auto or is_auto(at):
            raise OptionError("an Embedder needs a surface point and a module size in mm; "
                              "pipeline.resolve settles 'auto' first")
        self.model = prepare(mesh, options.scale)
        self.at = parse_point(at)
        self.snapped = orient.snap_to_surface(self.model.mesh, np.asarray(self.at),
                                              max_distance_mm=options.module_size_mm)
        # On a wall of a layered print the lamp comes from above, across the layers.
        self.options = options = orientation.lamp_across_layers(
            options, self.model.mesh.face_normals[self.snapped[1]], orient.reference_axes)
        self._fits: set = set()
        self._shared: dict = {}

    def embed(self, text: str, progress: Callable[[str], None] | None = None) -> EmbedResult:
        """Carve ``text`` here: the result ``shadowqr.embed(model, text, at, options)`` gives."""
        _check_text(text)
        timer = _Timer(progress)
        with timer.stage("qr"):
            first = qr.encode(text, version=self.options.version, ecc=self.options.ecc,
                              mask=self.options.mask)
        return self.carve(text, first, timer)

    def _as_printed_hint(self, error: UnreadableError) -> UnreadableError:
        """``error`` with what would work when it was judged on a layered print's surface."""
        profile = self.options.print_profile
        if is_ideal(profile) or isinstance(error, FacesLayersError):
            return error
        up = "at the orientation --print-up auto chose" if self.options.up_model is None \
            else "with the --print-up given"
        return UnreadableError(
            f"{error}; judged as printed on {profile.words}, {up}: a resin printer "
            f"(--printer resin), larger modules, a flatter spot or a darker --material may "
            f"read (white filament is the hardest: docs/materials.md)")

    def carve(self, text: str, first: ModuleGrid, timer: _Timer) -> EmbedResult:
        """``embed`` after the payload's first encoding ``first`` (timed by ``timer``)."""
        try:
            return self._carve(text, first, timer)
        except FacesLayersError:
            raise
        except (WallError, UnreadableError) as exc:
            result = self._paper_margin(text, first, timer, exc)
            if result is None and isinstance(exc, UnreadableError):
                result = self._steeper(text, first, timer, exc)
            if result is None:
                raise (self._as_printed_hint(exc) if isinstance(exc, UnreadableError)
                       else exc) from None
            return result

    def _twin(self, **changes) -> "Embedder":
        """A copy with ``changes`` to the options; the caches it shares depend on none."""
        twin = copy.copy(self)
        twin.options = replace(self.options, **changes)
        return twin

    def _carve_with(self, text: str, first: ModuleGrid, timer: _Timer,
                    **changes) -> EmbedResult | None:
        """``_carve`` with ``changes`` to the options, or None where that is refused too."""
        try:
            return self._twin(**changes)._carve(text, first, timer)
        except UserError:
            return None

    def _paper_margin(self, text: str, first: ModuleGrid, timer: _Timer,
                      why: UserError) -> EmbedResult | None:
        """``carve`` with the paper's shadow margin where a layered print's default one (a
        layer) is refused: a thin wall or a small module may not hold the deeper pits. With a
        warning, since the printed rims may then sit lower than the carving assumes."""
        options = self.options
        if options.shadow_margin_mm is not None or \
                options.shadow_margin <= IDEAL_SHADOW_MARGIN_MM:
            return None
        result = self._carve_with(text, first, timer, shadow_margin_mm=IDEAL_SHADOW_MARGIN_MM)
        if result is None:
            return None
        result.report["warnings"].insert(
            0, f"no carving passed with the layered print's {options.shadow_margin:g} mm shadow "
               f"margin ({str(why).split(';')[0]}); carved with the paper's "
               f"{IDEAL_SHADOW_MARGIN_MM:g} mm, whose printed rims may cast shorter shadows: "
               f"check it with shadowqr verify --printed")
        return result

    def _steeper(self, text: str, first: ModuleGrid, timer: _Timer,
                 why: UnreadableError) -> EmbedResult | None:
        """With the elevation automatic, ``carve`` for a lamp ``CLIMB_STEPS_DEG`` steeper
        (the first that reads, with a warning), or None. Why: a steeper lamp asks deeper pits
        of the same width, which bounce less of the lit surface back out
        (docs/method/printed_surface.md). A steeper try refused for any reason is passed over:
        the refusal told is the lowest lamp's."""
        if self.options.light_elevation_deg is not None:
            return None
        for step in CLIMB_STEPS_DEG:
            result = self._carve_with(
                text, first, timer,
                elevation_margin_deg=self.options.elevation_margin_deg + step,
                elevation_floor_deg=self.options.elevation_floor_deg + step)
            if result is None:
                continue
            elevation = result.report["light"]["elevation_deg"]
            result.report["warnings"].insert(
                0, f"no carving read with the lamp at the lowest automatic elevation "
                   f"({elevation - step:.1f}°: {str(why).split(';')[0]}); carved for a lamp "
                   f"{step:g}° steeper, at {elevation:.1f}°")
            return result
        return None

    def _carve(self, text: str, first: ModuleGrid, timer: _Timer) -> EmbedResult:
        with timer.stage("place"):
            self._check_fits(first, text)
        with timer.stage("qr"):
            layouts = choose_layouts(text, self.options)
        attempts = [self._layout(timer, grid, rotate) for grid, rotate in layouts]
        try:
            chosen, warning = choice.first_that_reads(layouts, attempts)
        except FacesLayersError:
            raise
        except (WallError, UnreadableError) as exc:
            if self.options.azimuth_tolerance_deg == 0:
                raise
            return self._untolerant(text, first, timer, exc)
        result = _finish(chosen)
        if warning is not None:
            result.report["warnings"].insert(0, warning)
        return result

    def _untolerant(self, text: str, first: ModuleGrid, timer: _Timer,
                    why: UserError) -> EmbedResult:
        """``carve`` without the azimuth tolerance (where the wall or the error correction
        cannot pay for the deeper finder patterns), with a warning saying so."""
        result = self._twin(azimuth_tolerance_deg=0.0)._carve(text, first, timer)
        turn = self.options.azimuth_tolerance_deg
        window = result.report["light"]["predicted_azimuth_window_deg"] or [0.0, 0.0]
        result.report["warnings"].insert(
            0, f"no carving here reads with the lamp turned ±{turn:g}° ({why}); carved for a "
               f"lamp aimed along the design azimuth instead, which reads turned "
               f"{window[0]:+g}° to {window[1]:+g}°")
        return result

    def _check_fits(self, first: ModuleGrid, text: str) -> None:
        """Room for the code at the spot, checked once per symbol (the payload only words the
        refusal's advice)."""
        key = (first.version, first.ecc)
        if key in self._fits:
            return
        model, (origin, seed_face) = self.model, self.snapped
        code = fit.Code(first.version, first.ecc, self.options.module_size_mm, first.quiet_zone)
        fit.check_fits_at(model.mesh, origin, _rough_normal(model, origin, seed_face, code),
                          code, text, self.options.scale)
        self._fits.add(key)

    def warm(self, text: str) -> None:
        """Compute now what every later payload of ``text``'s symbol size shares (the room
        check; with the azimuth given, the region, samples and inward limit of its first
        layout's turn): a batch does it once before sending the Embedder to its workers."""
        grid, rotate = choose_layouts(text, self.options)[0]
        self._check_fits(grid, text)
        self.share(grid, rotate)

    def share(self, grid: ModuleGrid, rotate: float, timer: _Timer | None = None) -> "_Shared":
        """The region of ``grid``'s size turned ``rotate``°, its samples and inward limit;
        kept for every later payload when the light azimuth is given (an automatic one is
        searched on ``grid``'s own white modules)."""
        key = (grid.total_modules, float(rotate))
        if key in self._shared:
            return self._shared[key]
        model, options = self.model, self.options
        timer = timer or _Timer(None)
        with timer.stage("place"):
            region = spot.orient_region(model.mesh, model.topology, *self.snapped, grid,
                                        rotate, options, model=model)
        with timer.stage("sample"):
            field = spot.sample_region(region, grid.total_modules, options)
            bound = shell.WallBound.measure(model.mesh, region.frame, field,
                                            options.min_wall_mm, options.print_profile)
        shared = _Shared(region, field, bound)
        if options.light_azimuth_deg is not None:
            self._shared[key] = shared
        return shared

    def _layout(self, timer: _Timer, grid: ModuleGrid,
                rotate: float) -> Generator[str, None, "choice.Carved"]:
        """The carving of one symbol and turn, as a generator returning the checked
        ``choice.Carved``: it pauses, yielding why, when the full optimized plan fails its
        check, and carves the fallback ladder's plan only when resumed (``embed`` tries the
        other turns in between)."""
        model, options = self.model, self.options
        shared = self.share(grid, rotate, timer)
        with timer.stage("sample"):
            located, lamp = spot.light_region(shared.region, grid, options, field=shared.field)
            spot.check_visibility(model, located, shared.region.patch.faces, lamp.direction,
                                  options)
            if options.mark != "none":
                # Refused now, not after the carving: the mark's room is the surface's.
                mark.check_room(model.mesh, model.topology, located, lamp, options)
        judge = Judge(located, lamp, grid, options, timer, shared.bound)
        outcome = yield from methods.carve_layout(judge)
        return choice.checked(choice.Carved(model, judge, outcome, rotate))


@dataclass(frozen=True, eq=False)
class _Shared:
    """What every payload of one symbol size and turn shares at an Embedder's spot."""

    region: spot.Region
    field: Heightfield
    bound: shell.WallBound
    """The wall behind the region and the reserve the carving leaves (measured once)."""


def _check_text(text) -> None:
    if not isinstance(text, str) or text == "":
        raise OptionError("--text must be a non-empty string")


def note_auto(report_: dict, request: Request) -> None:
    """What the automatic spot and size search of ``request`` chose, in the report."""
    if request.placement is not None:
        report_["placement"] = {"auto": True, **placement_summary(request.placement)}
    if request.module_size is not None:
        report_["qr"]["module_size_auto"] = request.module_size


def placement_summary(found: dict) -> dict:
    """The plain values of a placement search's spot (what a report or manifest can hold)."""
    return {k: v for k, v in found.items() if isinstance(v, (int, float, str, list))}


def _rough_normal(model: Model, origin, seed_face: int, code: "fit.Code") -> np.ndarray:
    """The surface's facing around the spot, for the quick fit test (a few modules around it:
    a too-large region may not have a common facing at all)."""
    radius = min(0.5 * code.side_mm, 10.0 * code.module_size_mm)
    try:
        return model.region_normal(origin, seed_face, radius)
    except PlacementError:
        return np.asarray(model.mesh.face_normals[seed_face], dtype=np.float64)


#: How much steeper than the automatic elevation ``Embedder.carve`` tries, in turn, when no
#: carving reads there.
CLIMB_STEPS_DEG = (5.0, 10.0)


def _finish(chosen: choice.Carved) -> EmbedResult:
    """The chosen layout's windows, mesh and report."""
    model, judge, outcome, rotate = chosen.model, chosen.judge, chosen.outcome, chosen.rotate
    options, grid, timer = judge.options, judge.grid, judge.timer
    with timer.stage("check"):
        ambient = readability.readability(outcome.images.Qa, grid, options.samples_per_module)
    windows = None
    if options.method != "pit" and chosen.reads:
        with timer.stage("window"):
            windows = judge.windows(outcome.plan, outcome.carving)
    with timer.stage("build"):
        carved, mesh_check, warnings, marked = _build_checked(
            model, judge.spot, outcome.carving, grid, options, judge.lamp, rotate)
    thinnest = judge.bound.thinnest_mm(options.min_wall_mm)
    reads_in = judge.materials_read(outcome.plan, outcome.carving)
    result = report.LayoutResult(
        model=model, grid=grid, rotate=rotate, options=options, spot=judge.spot,
        lamp=judge.lamp, outcome=outcome, judge=judge, ambient=ambient, windows=windows,
        carved=carved, mesh_check=mesh_check, warnings=warnings, thinnest_mm=thinnest)
    built = report.build(result, timer.times, timer.total())
    built["material"]["predicted_reads_in"] = reads_in
    if marked is not None:
        built["mark"] = marked.report
    return EmbedResult(mesh=carved, report=built, images=report.images(result), model=model)


def _build_checked(model: Model, located, carving, grid: ModuleGrid, options: Options, lamp,
                   rotate: float):
    """The carved mesh (with the alignment mark when asked: the ``mark.Mark``, else None),
    its printability check (and a warning when the input already crossed itself where it was
    carved); an invalid mesh is an internal error naming the ``embed`` flags that carve it
    again (``rotate``: the code's turn): nothing is written."""
    field, frame = located.field, located.frame
    m = options.module_size_mm
    carved = build.build(model.mesh, frame, field, carving.vertex_heights_mm,
                         located.patch.boundary_loop())
    marked = None if options.mark == "none" else mark.carve_mark(carved, located, lamp, options)
    # Self-intersections can only come from the edit: test the faces around the region
    # (everything the carving could reach), not the whole model.
    half = 0.5 * grid.total_modules * m
    reach = np.sqrt(2.0) * half + float(np.abs(carving.displacement(field)).max()) + 2 * m
    watertight_in = model.watertight
    if marked is None:
        crossing = _faces_near_edit(model, carved, field, frame.origin, reach)
    else:
        carved, crossing = marked.mesh, marked.faces_near_edits(frame.origin, reach)
    mesh_check = printability.check_mesh(carved, watertight_in, crossing_faces=crossing)
    warnings = []
    if mesh_check["self_intersections"]:
        # Scanned models may cross themselves there already: only added crossings count, the
        # input's counted on the same faces (those the edit replaced for the new ones).
        crossings = printability.edit_crossings(model.mesh, carved, crossing)
        mesh_check["input_self_intersections"] = crossings["inherited"]
        mesh_check["ok"] = printability.is_ok(mesh_check, watertight_in, crossings["inherited"])
        if mesh_check["ok"] and crossings["in_edit"]:
            # (Crossings of faces the carving left alone are the input's, wherever they are.)
            warnings.append(
                f"the input mesh already crosses itself where the code is carved "
                f"({crossings['in_edit']} crossing edges there, all the input's: the carving "
                "adds none); nothing to do if the uncarved model prints well, else repair the "
                "input there (e.g. a union of its overlapping parts) and carve again")
    if not mesh_check["ok"]:
        x, y, z = frame.origin
        flags = (f"--at {x:.2f},{y:.2f},{z:.2f} --module-size {m:g} --version {grid.version} "
                 f"--ecc {grid.ecc} --mask {grid.mask} --rotate {rotate:g} --light-elevation "
                 f"{lamp.elevation_deg:.2f} --light-azimuth {lamp.azimuth_deg:.2f} --method "
                 f"{options.method}")
        usual = Options()
        for flag, name in (("scale", "scale"), ("mark", "mark"),
                           ("azimuth-tolerance", "azimuth_tolerance_deg")):
            if getattr(options, name) != getattr(usual, name):
                flags += f" --{flag} {getattr(options, name)}"
        raise ShadowQRError(f"internal error: the carved mesh failed its validity check "
                            f"({_check_summary(mesh_check)}); nothing was written; please "
                            f"report this model with the flags that carve it again: {flags}")
    return carved, mesh_check, warnings, marked


def _faces_near_edit(model: Model, carved, field, origin, reach: float) -> np.ndarray:
    """The carved mesh's faces that may come within ``reach`` of ``origin``. ``build`` keeps
    the untouched faces first, in order and in place, so their bounds are the model's."""
    keep = np.ones(len(model.mesh.faces), dtype=bool)
    keep[field.patch_faces] = False
    kept = int(np.count_nonzero(keep))
    old = np.flatnonzero(model.topology.faces_near(origin, reach)[keep])
    new = sampling.faces_near(np.asarray(carved.triangles)[kept:], origin, reach)
    return np.concatenate([old, kept + new])


def _check_summary(result: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in result.items() if k not in ("ok", "volume_mm3"))
