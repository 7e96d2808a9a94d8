"""The pipeline: composes the stages (qr, place, sample, light, carve, shade, check, build).

``embed`` is the library's front door; the CLI only parses arguments and calls it. No stage
imports another stage's internals through here: each gets plain data and returns plain data.
"""
from __future__ import annotations

import hashlib
import os
import time
from dataclasses import fields, replace
from typing import Callable, Generator

import numpy as np
import trimesh

from . import __version__
from .carving import baselines, build, carve, optimize, printability
from .simulate import readability, shade
from .surface import fit, light, orient, sampling, shell
from .code import qr
from .config import Options, is_auto
from .errors import OptionError, PlacementError, ShadowQRError, UnreadableError, UserError
from .io.meshes import load_mesh
from .datatypes import CarvePlan, EmbedResult, Frame, Heightfield, ModuleGrid

#: Azimuth candidates tried when the light azimuth is automatic: a coarse ring, then the two
#: half-way neighbours of the best one.
AZIMUTH_STEP_DEG = 30.0
#: Samples a module side used while searching the azimuth (coarse, fast).
SEARCH_SAMPLES = 3
#: The decode window the simulator predicts (report: light.predicted_window_deg) is found in
#: steps of this many degrees, at most this far from the design elevation.
WINDOW_STEP_DEG = 0.5
WINDOW_REACH_DEG = 15.0
#: An optimized carving is kept only if the simulated code also reads with the light this much
#: lower and higher (the physically based verification's ±2.5°) ...
ROBUST_OFFSETS_DEG = (-2.5, 2.5)
#: ... with this share of every Reed-Solomon block's correction capacity still unused there
#: (the simulator is a little brighter than a photo; a camera adds its own errors) ...
ROBUST_ECC_RESERVE = 0.25
#: ... otherwise these scales of its carving rates are tried in turn (0 = the module flips alone).
FALLBACK_RATE_SCALES = (0.75, 0.5, 0.35, 0.25, 0.15, 0.0)


class _Timer:
    def __init__(self, progress: Callable[[str], None] | None):
        self.times: dict[str, float] = {}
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
    mesh : str, os.PathLike or trimesh.Trimesh
        The model, in millimetres after ``scale``.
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
        ``mesh`` (carved trimesh.Trimesh), ``report`` (dict, the report.json contract) and
        ``images`` ('U', 'Qa', 'Qad', 'depth' arrays over the region's sample grid).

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
    options = _options(options, overrides)
    if not isinstance(text, str) or text == "":
        raise OptionError("--text must be a non-empty string")
    timer = _Timer(progress)
    with timer.stage("qr"):
        first = qr.encode(text, version=options.version, ecc=options.ecc, mask=options.mask)
    with timer.stage("load"):
        model = load_mesh(mesh, scale=options.scale)
        source = _describe_source(mesh)
    auto = None
    if at is None:
        raise OptionError("--at is missing: give a surface point X,Y,Z in mm, or 'auto'")
    if is_auto(at) or options.module_size_auto:
        with timer.stage("search"):
            at, options, auto = _resolve_auto(model, text, at, options)
    with timer.stage("place"):
        # What every layout shares: the spot on the surface and the mesh's adjacency.
        origin, seed_face = orient.snap_to_surface(model, _point(at),
                                                  max_distance_mm=options.module_size_mm)
        code = fit.Code(first.version, first.ecc, options.module_size_mm, first.quiet_zone)
        fit.check_fits_at(model, origin, _rough_normal(model, origin, seed_face, code), code,
                          text)
    with timer.stage("qr"):
        layouts = choose_layouts(text, options)
    with timer.stage("place"):
        topology = sampling.MeshTopology(model)
    attempts = [_embed_layout(model, source, (origin, seed_face), topology, options, timer,
                              grid, rotate) for grid, rotate in layouts]
    result = _first_that_reads(layouts, attempts)
    if auto is not None:
        placement_info, size_info = auto
        if placement_info is not None:
            result.report["placement"] = {"auto": True, **{
                k: v for k, v in placement_info.items()
                if isinstance(v, (int, float, str, list))}}
        if size_info is not None:
            result.report["qr"]["module_size_auto"] = size_info
    return result


def _options(options: Options | None, overrides: dict) -> Options:
    """``options`` with ``overrides`` applied, validated; an unknown keyword is a user error."""
    if options is not None and not isinstance(options, Options):
        raise OptionError(f"options must be a shadowqr.Options, got {type(options).__name__}; "
                          "or pass the settings as keywords")
    try:
        return replace(options or Options(), **overrides).validate()
    except TypeError as exc:
        known = ", ".join(f.name for f in fields(Options))
        raise OptionError(f"{exc}; the options are: {known}") from None


def _point(at) -> np.ndarray:
    """``at`` as a (3,) float array; OptionError for anything else."""
    try:
        point = np.asarray(at, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise OptionError(f"--at must be three numbers X,Y,Z in mm or 'auto', got {at!r}") \
            from None
    if not np.all(np.isfinite(point)):
        raise OptionError(f"--at must be three finite numbers X,Y,Z in mm, got {at!r}")
    return point


def _resolve_auto(model, text: str, at, options: Options):
    """``at='auto'`` and/or ``module_size_mm='auto'``: the spot and size the placement search
    chooses (on the model already scaled)."""
    from . import placement

    unscaled = replace(options, scale=1.0)
    point = None if is_auto(at) else tuple(_point(at))
    at, chosen, spot, size = placement.resolve_auto(
        model, text, unscaled, point, module_size_auto=options.module_size_auto)
    return at, replace(chosen, scale=options.scale).validate(), (spot, size)


def _rough_normal(model, origin, seed_face: int, code: "fit.Code") -> np.ndarray:
    """The surface's facing around the spot, for the quick fit test (a few modules around it:
    a too-large region may not have a common facing at all)."""
    radius = min(0.5 * code.side_mm, 10.0 * code.module_size_mm)
    try:
        return orient.region_normal(model, origin, seed_face, radius_mm=radius)
    except PlacementError:
        return np.asarray(model.face_normals[seed_face], dtype=np.float64)


def _first_that_reads(layouts, attempts) -> EmbedResult:
    """Run the layouts in order: the first whose full optimized plan reads wins; if none does,
    every layout's fallback ladder runs and the shallowest plan that reads wins (the first
    layout on a tie, the §4.1 carving only if no ladder found a plan). One warning says what
    was carved instead and why."""
    result, reason = _until_fallback(attempts[0])
    if result is not None:
        return result
    first, turn = layouts[0]
    failed = f"the optimized carving of mask {first.mask} turned {turn:g}° failed its check " \
             f"({reason})" if len(layouts) > 1 else \
             f"the optimized carving failed its check ({reason})"
    paused = [0]
    for k in range(1, len(layouts)):
        try:
            result, _ = _until_fallback(attempts[k])
        except UserError:
            continue
        grid, rotate = layouts[k]
        if result is not None:
            result.report["warnings"].insert(
                0, f"{failed}; turned the code {rotate:g}° (mask {grid.mask}) instead, whose "
                   "optimized carving reads")
            return result
        paused.append(k)
    done, error = [], None
    for k in paused:
        try:
            done.append((k, _resume(attempts[k])))
        except UserError as exc:
            error = error or exc
    if not done:
        raise error
    usable = [d for d in done if d[1].report["metrics"]["method"] != "initial (fallback)"] or done
    k, result = min(usable, key=lambda d: d[1].report["metrics"]["mean_depth_mm"])
    instead = result.report["metrics"]["fallback_plan"]
    why = ""
    if len(paused) > 1:
        grid, rotate = layouts[k]
        failed += ", and so did every other turn's"
        instead += f" of mask {grid.mask} turned {rotate:g}°"
        why = " (of the plans that read, the shallowest)" if len(usable) > 1 else ""
    result.report["warnings"].insert(0, f"{failed}; carved {instead} instead{why}")
    return result


def _until_fallback(attempt) -> tuple[EmbedResult | None, str | None]:
    """Run an ``_embed_layout`` attempt: ``(result, None)`` if it finished, ``(None, why)`` if its
    full optimized plan failed and it paused before the fallback ladder."""
    try:
        return None, next(attempt)
    except StopIteration as finished:
        return finished.value, None


def _resume(attempt) -> EmbedResult:
    """Finish a paused ``_embed_layout`` attempt (its fallback ladder)."""
    try:
        next(attempt)
    except StopIteration as finished:
        return finished.value
    raise AssertionError("an embed attempt paused twice")


def _embed_layout(model: trimesh.Trimesh, source: tuple[str, str | None], spot,
                  topology: sampling.MeshTopology, options: Options, timer: _Timer,
                  grid: ModuleGrid, rotate: float) -> Generator[str, None, EmbedResult]:
    """``embed`` for one symbol and turn, as a generator returning the ``EmbedResult``: it
    pauses, yielding why, when the full optimized plan fails its check, and carves the
    fallback ladder's plan only when resumed (``embed`` tries the other turns in between)."""
    source_name, digest = source
    origin, seed_face = spot
    with timer.stage("place"):
        m = options.module_size_mm
        total = grid.total_modules
        half = 0.5 * total * m
        normal = orient.region_normal(model, origin, seed_face, radius_mm=half)
        azimuth, min_elevation, searched = _choose_azimuth(model, origin, normal, seed_face, grid,
                                                           rotate, options, topology)
        frame, light_axis = orient.make_frame(origin, normal, azimuth, rotate)
        # Refine N over the actual square region (§4.1: mean normal of the region).
        patch = sampling.SurfacePatch(model, frame, half, seed_face, margin_mm=_margin(options),
                                    topology=topology)
        normal = _area_weighted_normal(model, patch.faces, normal)
        frame, light_axis = orient.make_frame(origin, normal, azimuth, rotate)
    with timer.stage("sample"):
        patch = sampling.SurfacePatch(model, frame, half, seed_face, margin_mm=_margin(options),
                                    topology=topology)
        field = sampling.sample(patch, total, m, options.samples_per_module, options.wall_mm)
        dark = grid.padded_dark()
        white_samples = _lit_targets(dark, options.samples_per_module)
        min_elevation = light.minimal_elevation_deg(field.heights_mm, white_samples,
                                                    field.sample_spacing_mm, light_axis)
        elevation = _choose_elevation(min_elevation, options)
        direction = orient.light_vector(frame.normal, azimuth, elevation)
        _check_visibility(model, frame, field, patch, direction, white_samples, options)
        inward_limit = shell.inward_limit_mm(model, frame, field, options.min_wall_mm)
        thinnest = float(np.min(inward_limit)) + options.min_wall_mm
    plan = CarvePlan(dark=dark, rates=np.zeros(dark.shape), light_axis=light_axis,
                     shadow_margin_mm=options.shadow_margin_mm)
    # The shadow lines are cut for a light a little steeper than designed, so black modules stay
    # dark when the user's lamp is a few degrees off (§4.1 with a tolerance instead of Delta).
    tan_e = np.tan(np.radians(min(elevation + options.elevation_tolerance_deg, 89.0)))
    tan_low = np.tan(np.radians(max(elevation - options.low_light_tolerance_deg, 0.5)))
    light_frame = np.array([direction @ frame.u, direction @ frame.v, direction @ frame.normal])
    shader = shade.Shader(field.sample_spacing_mm, options.samples_per_module, options.shade)
    q = grid.quiet_zone
    stages: dict[str, dict] = {}
    depths: dict[str, np.ndarray] = {}

    def evaluate(trial: CarvePlan, label: str):
        # Each stage's own timer (modules, carve, post) wraps its optimization; carving and
        # shading a finished plan are timed as 'initial_carve' / 'shade'.
        with timer.stage("initial_carve" if label == "initial" else f"{label}_eval"):
            result = carve.carve(field, patch, trial, tan_e)
        with timer.stage("shade"):
            lit = shader.images(field.heights_mm, result.sample_heights_mm, light_frame)
        d = result.displacement(field)
        phi, psi = readability.contrast_and_threshold(lit.Qad)
        stages[label] = _depth_metrics(d, lit, phi)
        # White modules a decoder would read as black (what brightness compensation lifts).
        stages[label]["white_below_threshold"] = int(optimize.dim_white_modules(
            trial.dark, lit.Qad, options.samples_per_module, psi, q, margin=0.0).sum())
        depths[label] = d
        return result, lit

    def readable_check(trial: CarvePlan, lit):
        with timer.stage("check"):
            return readability.readability(lit.Qad, grid, options.samples_per_module,
                                     intended_dark=trial.dark[q:-q, q:-q])

    def failure_at(trial: CarvePlan, carved, e: float, reserve: float = 0.0) -> str | None:
        """Why the simulated code of ``carved`` would not read with the light at ``e``°
        (or would use more than ``1 - reserve`` of a block's correction capacity)."""
        d = orient.light_vector(frame.normal, azimuth, e)
        lit = shader.images(field.heights_mm, carved.sample_heights_mm,
                            np.array([d @ frame.u, d @ frame.v, d @ frame.normal]))
        readable_e = readable_check(trial, lit)
        return readability.failure_reason(readable_e) or \
            readability.reserve_problem(readable_e, grid.block_capacity, reserve)

    def robustness_problem(trial: CarvePlan, carved) -> str | None:
        """Why the simulated code would not read (with ROBUST_ECC_RESERVE to spare) with the
        light ROBUST_OFFSETS_DEG off."""
        for offset in ROBUST_OFFSETS_DEG:
            with timer.stage("robustness"):
                why = failure_at(trial, carved, float(np.clip(elevation + offset, 0.5, 89.0)),
                                 ROBUST_ECC_RESERVE)
            if why is not None:
                return f"{why} with the light {offset:+g}°"
        return None

    carving, images = evaluate(plan, "initial")
    baseline_info = None
    if options.method in ("engrave", "pit"):
        # Baselines (benchmarks): replace the carving; checks, report and build are shared.
        with timer.stage("carve"):
            if options.method == "engrave":
                carving = baselines.engrave(field, dark, options.depth_mm)
                baseline_info = {"depth_mm": float(options.depth_mm)}
            else:
                carving, baseline_info = baselines.pit(field, dark, grid.padded_function(),
                                                       shader)
        with timer.stage("shade"):
            images = shader.images(field.heights_mm, carving.sample_heights_mm, light_frame)
        d = carving.displacement(field)
        stages[options.method] = _depth_metrics(
            d, images, readability.contrast_and_threshold(images.Qad)[0])
        depths[options.method] = d
    module_plan = None
    fallback = None
    history: list = []
    fallback_plan = None
    raised_quiet = 0
    if options.method == "optimized":
        with timer.stage("modules"):
            module_plan = optimize.optimize_modules(grid, light_axis, options.ecc_budget)
        flipped_plan = replace(plan, dark=module_plan.dark)
        evaluate(flipped_plan, "modules")
        with timer.stage("carve"):
            limit = inward_limit if np.isfinite(inward_limit).any() else None
            rates = optimize.optimize_rates(field, flipped_plan, tan_e, shader,
                                            options.alpha, options.beta, tan_low=tan_low,
                                            inward_limit=limit)
        history = rates.history
        raised_quiet = rates.raised_quiet_zone_modules
        rated = replace(flipped_plan, rates=rates.rates)
        carving_opt, images_opt = evaluate(rated, "carve")

        def post_process(trial, carved, lit, label):
            """Brightness compensation (§5.4, eq. 10), twice: a tilt changes the neighbours'
            ambient occlusion."""
            with timer.stage("post"):
                for _ in range(2):
                    _, psi = readability.contrast_and_threshold(lit.Qad)
                    tilts, count = optimize.compensate_brightness(
                        field, trial, lit, psi, light_frame, options.shade, q)
                    if count == 0:
                        break
                    trial = replace(trial, tilts=tilts)
                    carved, lit = evaluate(trial, label)
            return trial, carved, lit

        def problem(trial, carved, readable_now):
            return readability.failure_reason(readable_now) or \
                _wall_problem(carved, field, inward_limit, frame, options) or \
                robustness_problem(trial, carved)

        final_plan, carving_opt, images_opt = post_process(rated, carving_opt, images_opt, "post")
        if "post" not in stages:
            stages["post"] = stages["carve"]
            depths["post"] = depths["carve"]
        readable = readable_check(final_plan, images_opt)
        reason = problem(final_plan, carving_opt, readable)
        if reason is None:
            plan, carving, images = final_plan, carving_opt, images_opt
        else:
            yield reason
            # Graded fallback, shallowest first: the rates optimized again without lit steps
            # in front of black modules (their bounce greys those modules), then the optimized
            # rates scaled down step by step (less outward carving, whose tall occluders can
            # spoil a finder pattern on steep, curved spots, or shadow the next module when the
            # light is lower), then the module flips alone, then rates optimized for the
            # unflipped code (the flips' share of the error correction back for the light's
            # errors; all post-processed), then the initial carving.
            def candidates():
                """(colours, rates, scale, method label, what the note says) in order."""
                with timer.stage("carve"):
                    stepless = optimize.optimize_rates(
                        field, flipped_plan, tan_e, shader, options.alpha, options.beta,
                        tan_low=tan_low, inward_limit=limit, no_front_steps=True)
                yield flipped_plan, stepless, 1.0, "no lit steps", \
                    "the optimized carving with no lit steps in front of black modules"
                for f in FALLBACK_RATE_SCALES:
                    if f:
                        yield flipped_plan, rates, f, f"rates x{f:g}", \
                            f"the optimized carving with its rates scaled by {f:g}"
                    else:
                        yield flipped_plan, rates, 0.0, "flips only", \
                            "the module flips alone (no carving rates)"
                for no_steps in (False, True):
                    with timer.stage("carve"):
                        unflipped = optimize.optimize_rates(
                            field, plan, tan_e, shader, options.alpha, options.beta,
                            tan_low=tan_low, inward_limit=limit, no_front_steps=no_steps)
                    yield plan, unflipped, 1.0, \
                        "no flips, no lit steps" if no_steps else "no flips", \
                        "the carving optimized for the code without module flips" + (
                            " or lit steps in front of black modules" if no_steps else "")

            for base, source, scale, label, what in candidates():
                trial = replace(base, rates=scale * source.rates)
                trial, carving_try, images_try = post_process(
                    trial, *evaluate(trial, "fallback"), "fallback")
                readable_try = readable_check(trial, images_try)
                if problem(trial, carving_try, readable_try) is None:
                    fallback = f"optimized ({label})"
                    if base is plan:
                        module_plan = optimize.ModulePlan(
                            dark=plan.dark, flipped=[],
                            budget_used=np.zeros_like(module_plan.budget_used),
                            budget_allowed=module_plan.budget_allowed)
                    if source is not rates:
                        history = source.history
                    raised_quiet = source.raised_quiet_zone_modules if scale else 0
                    fallback_plan = what
                    plan, carving, images, readable = trial, carving_try, images_try, \
                        readable_try
                    break
            else:
                fallback_plan = "the §4.1 initial carving"
                module_plan = None
                readable = readable_check(plan, images)
    elif options.method == "pit":
        # The self-shadow method is designed to read under ambient light: judge it there.
        readable = readability.readability(images.Qa, grid, options.samples_per_module)
    else:
        readable = readable_check(plan, images)
    wall = _wall_problem(carving, field, inward_limit, frame, options)
    if wall is not None and not options.write_unreadable:
        raise PlacementError(wall)
    with timer.stage("check"):
        ambient = readability.readability(images.Qa, grid, options.samples_per_module)
    reason = readability.failure_reason(readable)
    if reason is not None and not options.write_unreadable:
        raise UnreadableError(f"the carved code would not decode: {reason}; try a larger "
                              "--module-size, a flatter spot, or --write-unreadable to write it anyway")
    window = None
    if options.method != "pit" and reason is None:
        with timer.stage("window"):
            window = _decode_window(lambda e: failure_at(plan, carving, e) is None, elevation)
    warnings: list[str] = []
    with timer.stage("build"):
        carved = build.build(model, frame, field, carving.vertex_heights_mm, patch.boundary_loop())
        # Self-intersections can only come from the edit: test the faces around the region
        # (everything the carving could reach), not the whole model.
        reach = np.sqrt(2.0) * half + float(np.abs(carving.displacement(field)).max()) + 2 * m
        watertight_in = bool(model.is_watertight)
        mesh_check = printability.check_mesh(
            carved, watertight_in, crossing_faces=sampling.faces_near(carved.triangles, origin, reach))
        if mesh_check["self_intersections"]:
            # Scanned models may cross themselves there already: only added crossings count.
            before = printability.self_intersections(
                model.vertices, model.faces[topology.faces_near(origin, reach)])
            mesh_check["input_self_intersections"] = int(before)
            mesh_check["ok"] = printability.is_ok(mesh_check, watertight_in, before)
            if mesh_check["ok"]:
                warnings.append(f"the input mesh already intersects itself near the code "
                                f"({before} crossing edges); the carving adds none")
        if not mesh_check["ok"]:
            raise ShadowQRError(f"internal error: the carved mesh failed its validity check "
                                f"({_check_summary(mesh_check)}); nothing was written; please "
                                "report this model and --at")
    displacement = carving.displacement(field)
    warnings = _warnings(model, options, ambient, elevation, min_elevation) + warnings
    report = _report(source_name, digest, grid, options, frame, direction, elevation, azimuth,
                     min_elevation, searched, displacement, images, readable, ambient, timer,
                     model, carved, patch.filled_faces, rotate)
    report["light"]["margin_deg"] = round(float(elevation - min_elevation), 4) \
        if np.isfinite(min_elevation) else None
    report["light"]["predicted_window_deg"] = window
    report["warnings"] = warnings
    metrics = report["metrics"]
    metrics["fallback_plan"] = fallback_plan
    metrics["method"] = fallback or (
        options.method if module_plan is not None or options.method != "optimized"
        else "initial (fallback)")
    metrics["flipped_modules"] = len(module_plan.flipped) if module_plan is not None else 0
    # Modules brightness compensation tilted in the plan carved (none for a fallback to §4.1).
    tilted = np.zeros(plan.dark.shape, dtype=bool) if plan.tilts is None else plan.tilts > 0
    metrics["compensated_modules"] = int(np.count_nonzero(tilted))
    metrics["raised_quiet_zone_modules"] = raised_quiet if module_plan is not None else 0
    metrics["min_wall_angle_deg"] = _min_wall_angle(carving.vertex_heights_mm, field)
    metrics["stages"] = stages
    feature = printability.min_feature_mm(carving.vertex_heights_mm, field.vertex_x_mm,
                                          field.vertex_y_mm, field.vertex_heights_mm)
    metrics["min_feature_mm"] = None if feature["min_feature_mm"] is None else \
        round(float(feature["min_feature_mm"]), 4)
    metrics["max_overhang_deg"] = round(float(feature["max_overhang_deg"]), 3)
    if feature["min_feature_mm"] is not None and \
            feature["min_feature_mm"] < options.min_feature_mm - 1e-9:
        warnings.append(f"the smallest carved feature is {feature['min_feature_mm']:.2f} mm, "
                        f"below --min-feature {options.min_feature_mm} mm")
    metrics["mesh_check"] = _jsonable(mesh_check)
    metrics["thinnest_wall_behind_mm"] = round(thinnest, 4) if np.isfinite(thinnest) else None
    metrics["min_wall_mm"] = options.min_wall_mm
    if baseline_info is not None:
        report["baseline"] = _jsonable(baseline_info)
    report["optimization"] = {
        "history": history,
        "flipped": [list(rc) for rc in module_plan.flipped] if module_plan else [],
        "budget_used_per_block": module_plan.budget_used.tolist() if module_plan else [],
        "budget_allowed_per_block": module_plan.budget_allowed.tolist() if module_plan else [],
        "block_capacity": grid.block_capacity.tolist(),
    }
    images_out = {"U": images.U, "Qa": images.Qa, "Qad": images.Qad, "depth": displacement,
                  "compensated": tilted, "profile": _profile(field, carving, plan, tilted,
                                                             elevation)}
    for label, d in depths.items():
        images_out[f"depth_{label}"] = d
    return EmbedResult(mesh=carved, report=report, images=images_out)


# -- helpers ------------------------------------------------------------------------------------


def _decode_window(decodes_at: Callable[[float], bool], elevation: float,
                   step: float = WINDOW_STEP_DEG, reach: float = WINDOW_REACH_DEG) -> list[float]:
    """[low, high]: the light elevations (degrees, ``step`` apart, at most ``reach`` from the
    design ``elevation``, which decodes) around the design elevation at which ``decodes_at``
    still holds, walking outward until the first failure each way."""
    bounds = []
    for sign in (-1.0, 1.0):
        last = elevation
        for k in range(1, int(round(reach / step)) + 1):
            e = elevation + sign * k * step
            if not 0.5 <= e <= 89.0 or not decodes_at(e):
                break
            last = e
        bounds.append(round(float(last), 4))
    return bounds


def _check_summary(result: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in result.items() if k not in ("ok", "volume_mm3"))


def _wall_problem(carving, field, limit, frame, options) -> str | None:
    """A message when the carving cuts into the wall reserve (samples or mesh lattice)."""
    message = shell.check_inward(carving.displacement(field), limit, frame, field,
                                 options.min_wall_mm)
    if message is None:
        message = shell.check_inward(carving.vertex_heights_mm - field.vertex_heights_mm,
                                     shell.limit_on_lattice(limit, field), frame, field,
                                     options.min_wall_mm)
    return message


def _depth_metrics(displacement: np.ndarray, images, contrast: float) -> dict:
    carved = np.abs(displacement) > 1e-9
    return {"mean_depth_mm": round(float(np.abs(displacement[carved]).mean()) if carved.any()
                                   else 0.0, 5),
            "max_inward_mm": round(float(max(0.0, -displacement.min())), 5),
            "max_outward_mm": round(float(max(0.0, displacement.max())), 5),
            "visual_disparity": round(float(np.sqrt(np.mean((images.Qa - images.U) ** 2))), 5),
            "symbol_contrast": round(float(contrast), 5)}


def _profile(field: Heightfield, carving, plan: CarvePlan, compensated: np.ndarray,
             elevation: float) -> dict:
    """A cut through the region along the light (the paper's 1D views): the module column
    with the most brightness-compensated modules (``compensated``, (N, N) bool), else the one
    carved most."""
    k = plan.light_axis
    s = field.samples_per_module
    n = field.total_modules
    dark = carve.canonical(plan.dark, k)
    tilted = carve.canonical(compensated, k)
    original = carve.canonical(field.vertex_heights_mm, k)
    carved = carve.canonical(carving.vertex_heights_mm, k)
    per = s + 1                                   # lattice vertices a module (walls)
    carving_per_column = np.abs(carved - original).sum(axis=0)
    per_module = carving_per_column.reshape(n, per).sum(axis=1)
    column = int(np.argmax(tilted.sum(axis=0))) if tilted.any() else int(np.argmax(per_module))
    line = column * per + per // 2
    return {"position_mm": field.vertex_x_mm - field.vertex_x_mm[0],
            "original_mm": original[:, line], "carved_mm": carved[:, line],
            "dark": dark[:, column], "compensated": tilted[:, column],
            "module_size_mm": field.module_size_mm, "elevation_deg": float(elevation),
            "column": column}


def _min_wall_angle(vertex_heights: np.ndarray, field) -> float:
    """Steepest-first: the least steep wall between modules, in degrees from the plane (the
    reflection elimination of §5.4 wants walls at tau = 90°, so lit walls send light out)."""
    step = field.samples_per_module + 1
    rise = []
    for axis in (0, 1):
        h = np.moveaxis(vertex_heights, axis, 0)
        a = h[step - 1:-1:step]
        b = h[step::step]
        rise.append(np.abs(a - b).ravel())
    rise = np.concatenate(rise)
    walls = rise[rise > 0.05]
    if len(walls) == 0:
        return 90.0
    return round(float(np.degrees(np.arctan(walls.min() / field.wall_mm))), 3)


def _warnings(model, options: Options, ambient, elevation: float,
              min_elevation: float) -> list[str]:
    """Things the user should know although the code was made."""
    out = []
    low = -min(ROBUST_OFFSETS_DEG)
    if np.isfinite(min_elevation) and elevation - min_elevation < low:
        out.append(f"the light is only {elevation - min_elevation:.1f}° above the "
                   f"{min_elevation:.1f}° this spot needs: a lamp {low:g}° lower puts white "
                   f"modules in shadow; use --light-elevation {min_elevation + low:.1f} or more "
                   "(or auto) for a code that tolerates an imprecise lamp")
    if not model.is_watertight:
        out.append("the input mesh is not watertight (open or non-manifold); the region itself "
                   "is sound, but the output is only as closed as the input")
    if options.module_size_mm < 1.2:
        out.append(f"module size {options.module_size_mm} mm is below 1.2 mm, where printed codes "
                   "read reliably (paper, Figure 19)")
    if ambient.decoded and options.method in ("optimized", "initial"):
        out.append(f"the code also reads under ambient light alone in the simulation (the light "
                   f"needs {elevation:.0f}° and the carving is deep): it will be visible; try a "
                   "flatter spot or a smaller code")
    return out


def choose_symbol(text: str, options: Options) -> tuple[ModuleGrid, float]:
    """The QR symbol to carve and its quarter turn on the surface (``rotate_deg``).

    segno encodes ``text`` and picks the mask by the ISO 18004 penalty rules. With the optimized
    method and no ``mask`` given, the eight masks of the same version and level compete too:
    the mask and turn whose black runs along the light, after the module optimization, are
    cheapest to carve win (segno's mask on a tie). ``rotate_deg`` given keeps the turn.
    """
    return choose_layouts(text, options)[0]


def choose_layouts(text: str, options: Options) -> list[tuple[ModuleGrid, float]]:
    """``choose_symbol``'s choice, then (optimized method, automatic turn) the cheapest symbol of
    each other quarter turn: what ``embed`` tries when the first one's optimized carving fails
    its check (the turn moves the finder patterns to other corners of the spot)."""
    base = qr.encode(text, version=options.version, ecc=options.ecc, mask=options.mask)
    grids = [base]
    if options.method == "optimized" and options.mask is None:
        grids += [qr.encode(text, version=base.version, ecc=base.ecc, mask=m)
                  for m in range(8) if m != base.mask]
    if options.rotate_deg is None:
        turns = [0, 1, 2, 3]
    else:
        turns = [int(round(options.rotate_deg / 90.0)) % 4]
    budget = options.ecc_budget if options.method == "optimized" else None
    layouts = optimize.layout_order(grids, turns, budget)
    if options.method != "optimized":
        layouts = layouts[:1]
    return [(grids[index], 90.0 * turn if options.rotate_deg is None
             else float(options.rotate_deg)) for index, turn in layouts]


def _margin(options: Options) -> float:
    """How far beyond the region the replaced faces must reach (keeps the seam clear)."""
    return max(0.05, 0.25 * options.module_size_mm / options.samples_per_module)


def _expand(modules: np.ndarray, s: int) -> np.ndarray:
    return np.repeat(np.repeat(modules, s, axis=0), s, axis=1)


def _lit_targets(dark: np.ndarray, s: int) -> np.ndarray:
    """(N*s, N*s) bool: the central samples (middle third) of white modules, where a decoder
    reads them; these must see the light."""
    lo = s // 3
    centre = np.zeros(s, dtype=bool)
    centre[lo:s - lo] = True
    within = np.tile(centre, dark.shape[0])
    return _expand(~dark, s) & within[:, None] & within[None, :]


def _area_weighted_normal(model: trimesh.Trimesh, faces: np.ndarray, current) -> np.ndarray:
    faces = faces[model.face_normals[faces] @ current > orient.FACING_FOR_NORMAL]
    weighted = (model.face_normals[faces] * model.area_faces[faces, None]).sum(axis=0)
    return weighted / np.linalg.norm(weighted)


def _describe_source(mesh) -> tuple[str, str | None]:
    if isinstance(mesh, trimesh.Trimesh):
        data = np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes() + \
            np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes()
        return "<trimesh.Trimesh>", hashlib.sha256(data).hexdigest()
    from pathlib import Path
    path = Path(mesh)
    try:
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        digest = None
    return path.name, digest


def _choose_azimuth(model, origin, normal, seed_face, grid: ModuleGrid, rotate: float,
                    options: Options, topology):
    """(azimuth, minimal elevation there, searched candidates) for the light, with the code
    turned ``rotate`` degrees on the surface (which modules are white where)."""
    m = options.module_size_mm
    total = grid.total_modules
    half = 0.5 * total * m
    dark = grid.padded_dark()
    if options.light_azimuth_deg is not None:
        return float(options.light_azimuth_deg) % 360.0, float("nan"), []
    candidates = np.arange(0.0, 360.0, AZIMUTH_STEP_DEG)
    searched = []
    white = _lit_targets(dark, SEARCH_SAMPLES)
    xs = sampling.sample_centres(total, m, SEARCH_SAMPLES)
    gx, gy = np.meshgrid(xs, xs)
    # One patch under the square's circumscribed square serves every rotation of the region;
    # where that larger patch is not a valid height field, each azimuth builds its own.
    shared = None
    try:
        base, _ = orient.make_frame(origin, normal, 90.0, 0.0)  # any frame: the square is shared
        shared = sampling.SurfacePatch(model, base, half * np.sqrt(2.0), seed_face,
                                     margin_mm=_margin(options), topology=topology)
    except PlacementError:
        shared = None
    first_error = None

    def evaluate(azimuth):
        nonlocal first_error
        frame, axis = orient.make_frame(origin, normal, azimuth, rotate)
        try:
            if shared is not None:
                # Grid points of this frame expressed in the shared patch's frame.
                points = frame.origin + gx.ravel()[:, None] * frame.u + gy.ravel()[:, None] * frame.v
                local = shared.frame.to_frame(points)
                heights = shared.heights_at(local[:, 0], local[:, 1]).reshape(gx.shape)
            else:
                patch = sampling.SurfacePatch(model, frame, half, seed_face,
                                            margin_mm=_margin(options), topology=topology)
                heights = patch.grid_heights(xs, xs)
        except PlacementError as exc:
            first_error = first_error or exc
            return
        theta = light.minimal_elevation_deg(heights, white, m / SEARCH_SAMPLES, axis)
        searched.append((float(azimuth), theta))

    for azimuth in candidates:
        evaluate(float(azimuth))
    if not searched:
        raise first_error
    coarse_best = min(searched, key=lambda item: item[1])[0]
    for azimuth in (coarse_best - 0.5 * AZIMUTH_STEP_DEG, coarse_best + 0.5 * AZIMUTH_STEP_DEG):
        evaluate(azimuth % 360.0)
    searched.sort()
    # Lowest elevation wins; near-ties go to the light from the reference up (90°).
    best = min(t for _, t in searched)
    near = [(abs(((a - 90.0) + 180.0) % 360.0 - 180.0), a) for a, t in searched if t <= best + 0.25]
    azimuth = min(near)[1]
    return azimuth, best, searched


def _choose_elevation(min_elevation: float, options: Options) -> float:
    if options.light_elevation_deg is None:
        elevation = max(min_elevation + options.elevation_margin_deg, options.elevation_floor_deg)
        if elevation >= 89.0:
            raise PlacementError(
                f"this spot is too curved for the code: a light would need {min_elevation:.0f}° "
                "elevation to reach every white module; choose a flatter spot or a smaller code "
                "(--module-size, --version)")
        return float(elevation)
    elevation = float(options.light_elevation_deg)
    if elevation < min_elevation and not options.write_unreadable:
        raise PlacementError(
            f"at --light-elevation {elevation:g}° some white modules would be in shadow: this "
            f"spot needs at least {min_elevation:.1f}°; use a higher elevation or 'auto'")
    return elevation


def _check_visibility(model, frame: Frame, field, patch, direction, white_samples, options):
    """The rest of the model must neither hide the code from the scanner nor shadow it."""
    s = options.samples_per_module
    step = max(1, s // 2)
    gx, gy = np.meshgrid(field.sample_x_mm[::step], field.sample_y_mm[::step])
    gh = field.heights_mm[::step, ::step]
    points = frame.to_mesh(np.stack([gx.ravel(), gy.ravel(), gh.ravel()], axis=1))
    lift = 1e-3 * max(1.0, float(np.abs(model.bounds).max()))
    patch_set = np.zeros(len(model.faces), dtype=bool)
    patch_set[patch.faces] = True
    for label, ray_dir, mask in (
            ("hides the code from the scanner", frame.normal, None),
            ("casts a shadow on the code under this light", direction,
             white_samples[::step, ::step].ravel())):
        origins = points + lift * ray_dir if mask is None else (points + lift * ray_dir)[mask]
        if len(origins) == 0:
            continue
        hit = model.ray.intersects_first(origins, np.repeat(ray_dir[None], len(origins), 0))
        blocked = (hit >= 0) & ~patch_set[np.maximum(hit, 0)]
        if np.any(blocked):
            where = model.triangles_center[hit[np.flatnonzero(blocked)[0]]]
            spot = ", ".join(f"{c:.1f}" for c in where)
            raise PlacementError(f"another part of the model (near {spot}) {label}; choose "
                                 "another spot, --light-azimuth or --light-elevation")


def _report(source_name, digest, grid: ModuleGrid, options: Options, frame: Frame, direction,
            elevation, azimuth, min_elevation, searched, displacement, images, readable,
            ambient, timer: _Timer, model, carved, filled_faces: int, rotate: float) -> dict:
    carved_mask = np.abs(displacement) > 1e-9
    mean_depth = float(np.abs(displacement[carved_mask]).mean()) if carved_mask.any() else 0.0
    disparity = float(np.sqrt(np.mean((images.Qa - images.U) ** 2)))
    timings = {k: round(v, 4) for k, v in timer.times.items()}
    timings["total"] = round(timer.total(), 4)
    if os.environ.get("SOURCE_DATE_EPOCH"):
        # Reproducible-builds convention: with SOURCE_DATE_EPOCH set, nothing that depends on
        # the run (wall-clock timings) goes into the report, so it is byte-identical too.
        timings = {k: None for k in timings}
    return {
        "tool": {"name": "shadowqr", "version": __version__},
        "input": {"mesh": source_name, "sha256": digest, "scale": options.scale,
                  "faces": int(len(model.faces)), "watertight": bool(model.is_watertight)},
        "payload": grid.payload,
        "qr": {"version": grid.version, "ecc": grid.ecc, "mask": grid.mask,
               "modules": grid.size, "module_size_mm": options.module_size_mm,
               "quiet_zone_modules": grid.quiet_zone,
               "region_size_mm": grid.total_modules * options.module_size_mm,
               "block_capacity": grid.block_capacity.tolist()},
        "frame": {"origin": _list(frame.origin), "normal": _list(frame.normal),
                  "u": _list(frame.u), "v": _list(frame.v)},
        "light": {"direction": _list(direction), "elevation_deg": round(float(elevation), 4),
                  "azimuth_deg": round(float(azimuth), 4),
                  "min_elevation_deg": round(float(min_elevation), 4),
                  "elevation_auto": options.light_elevation_deg is None,
                  "azimuth_auto": options.light_azimuth_deg is None,
                  "azimuth_candidates": [{"azimuth_deg": a, "min_elevation_deg": round(t, 3)}
                                         for a, t in searched]},
        "metrics": {
            "method": options.method,
            "mean_depth_mm": round(mean_depth, 5),
            "max_inward_mm": round(float(max(0.0, -displacement.min())), 5),
            "max_outward_mm": round(float(max(0.0, displacement.max())), 5),
            "carved_fraction": round(float(carved_mask.mean()), 5),
            "visual_disparity": round(disparity, 5),
            "symbol_contrast": round(readable.symbol_contrast, 5),
            "threshold": round(readable.threshold, 5),
            "module_errors": readable.module_errors,
            "finder_errors": readable.finder_errors,
            "block_errors": readable.block_errors.tolist(),
            "rs_decoded": readable.rs_decoded,
            "flipped_modules": 0,
            "decoded": bool(readable.decoded),
            "ambient_decoded": bool(ambient.decoded),
            "ambient_symbol_contrast": round(ambient.symbol_contrast, 5),
            "filled_feature_faces": int(filled_faces),
            "volume_change_mm3": round(float(carved.volume - model.volume), 4)
            if model.is_watertight else None,
        },
        "timings_s": timings,
        "outputs": {},
        "options": _jsonable(options.to_dict()),
        "rotate_deg": float(rotate),
    }


def _list(vector) -> list[float]:
    return [round(float(c), 9) for c in np.asarray(vector)]


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value
