"""Judging carving plans for one located code: carve a plan, shade it, read it (simulated).

A ``Judge`` is built once per spot, light and symbol; every plan the methods and the fallback
ladder try goes through it, so each is carved, shaded and judged the same way.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from ..datatypes import Carving, CarvePlan, Light, ModuleGrid
from ..errors import (FacesLayersError, HeightError, UnreadableError, UserError,
                      WallError)
from ..fabrication import orientation, printed
from ..simulate import materials, readability, shade, view
from ..surface import orient, shell
from . import carve, optimize

#: A carving is kept only if the simulated code also reads with the light this much lower and
#: higher (the physically based verification's ±2.5°) ...
ROBUST_OFFSETS_DEG = (-2.5, 2.5)
#: ... with this share of every Reed-Solomon block's correction capacity still unused there
#: (the simulator is a little brighter than a photo; a camera adds its own errors).
ROBUST_ECC_RESERVE = 0.25
#: With the lamp turned by the azimuth tolerance (the edge of what is promised) the code must
#: read, with no capacity to spare: the carving cuts only the finder patterns for it.
TURNED_ECC_RESERVE = 0.0
#: The turns checked, as shares of the tolerance: the carving is cut for the two extremes only,
#: so the half-way turns (where a raised occluder's shadow has swung only partly aside) are
#: checked too.
TURN_CHECKS = (-1.0, 1.0, -0.5, 0.5)
#: The decode window the simulator predicts (report: light.predicted_window_deg) is found in
#: steps of this many degrees, at most this far from the design elevation.
WINDOW_STEP_DEG = 0.5
WINDOW_REACH_DEG = 15.0
#: The azimuth window (report: light.predicted_azimuth_window_deg) likewise.
AZIMUTH_STEP_DEG = 2.0
AZIMUTH_REACH_DEG = 20.0
#: The phone tilts the simulator reads at (report: scan.phone.tilt_window_deg), in steps of
#: this many degrees off the normal, at most this far.
TILT_STEP_DEG = 2.5
TILT_REACH_DEG = 20.0
#: Room light the simulator tries (report: scan.room), as multiples of the paper's ambient
#: (``ShadeConfig.ambient_lux``) with the lamp unchanged.
ROOM_SCALES = (1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0, 12.0, 16.0, 20.0)
#: The phone's sides, as :meth:`Judge.phone_side` names them.
PHONE_SIDES = ("toward_lamp", "away_from_lamp", "sideways")


@dataclass(frozen=True)
class ClampedCarving(Carving):
    """A carving whose inward cut was clamped at the wall bound: what is shaded,
    judged and built."""

    clamp: shell.Clamp | None = None
    """What the clamp changed (None: not clamped, e.g. a baseline's carving)."""
    unreadable: str | None = None
    """Why the clamped carving does not read under the design light (None: it reads, or the
    clamp changed nothing)."""


@dataclass(frozen=True)
class Windows:
    """What the simulator predicts of the chosen carving around the design conditions (the
    report's ``light.predicted_*``)."""

    elevation_deg: list[float]
    """[low, high] elevations at which it reads."""
    azimuth_deg: list[float]
    """[low, high] turns of the lamp about the normal, from the design azimuth."""
    tilt_deg: dict[str, float]
    """The largest phone tilt it reads at, for each of :data:`PHONE_SIDES`."""
    room_scale: float
    """The brightest room it reads in, times the paper's ambient light."""


class Judge:
    """Carves, shades and judges plans at one spot under one light (``stages`` and ``depths``
    keep each labelled plan's numbers and displacement for the report)."""

    def __init__(self, spot, lamp: Light, grid: ModuleGrid, options, timer,
                 bound: shell.WallBound):
        self.spot, self.lamp, self.grid, self.options, self.timer = \
            spot, lamp, grid, options, timer
        self.field, self.frame = spot.field, spot.frame
        # The wall behind the region and what the carving must leave of it (whole lines on an
        # FDM printer): measured once per spot and turn, shared by every payload and light.
        self.bound = bound
        elevation = lamp.elevation_deg
        # The shadow lines are cut for a light a little steeper than designed, so black modules
        # stay dark when the user's lamp is a few degrees off (§4.1 with a tolerance).
        self.tan_e = np.tan(np.radians(min(elevation + options.elevation_tolerance_deg, 89.0)))
        self.tan_low = np.tan(np.radians(max(elevation - options.low_light_tolerance_deg, 0.5)))
        self.light_frame = lamp.in_frame(spot.frame)
        self.shader = shade.Shader(self.field.sample_spacing_mm, options.samples_per_module,
                                   options.shade)
        self.stages: dict[str, dict] = {}
        self.depths: dict[str, np.ndarray] = {}
        self.printing: printed.Printing | None = None
        self._printed_original: np.ndarray | None = None
        self._initial_carving = None
        self.orientation = self._orient()

    def _orient(self) -> orientation.Orientation:
        """The print orientation (``--print-up``, or 'auto' judged on the initial carving) and,
        for a printer whose steps the samples resolve, ``printing``: every plan is then shaded
        as printed."""
        profile, up = self.options.print_profile, self.options.up_model
        normal, lamp = self.frame.normal, self.lamp.direction
        ideal = printed.is_ideal(profile)
        if up is not None:
            chosen = orientation.given(up, normal, lamp)
        elif ideal:
            chosen = orientation.facing_up(normal, lamp)
        else:
            with self.timer.stage("orient"):
                chosen = orientation.choose(normal, lamp, self._orientation_score)
        if not ideal:
            if orientation.faces_layers(chosen.up_model, normal) and \
                    not self.options.write_unreadable:
                raise FacesLayersError(faces_layers_refusal(chosen.up_model, normal, profile))
            self.set_printing(printed.printing(self.frame, chosen.up_model, profile))
        return chosen

    def set_printing(self, printing: printed.Printing | None) -> None:
        """Shade every later plan as printed by ``printing`` (None: the ideal mesh)."""
        self.printing = printing
        self._printed_original = None if printing is None else self.as_printed(
            self.field.heights_mm, original=False)

    def as_printed(self, heights_mm: np.ndarray, original: bool = False) -> np.ndarray:
        """``heights_mm`` (on the sample grid) as the printer makes them (unchanged for the
        ideal printer; ``original``: the uncarved surface's, computed once)."""
        if self.printing is None:
            return heights_mm
        if original and self._printed_original is not None:
            return self._printed_original
        return printed.printed_heights(heights_mm, self.field.sample_x_mm,
                                       self.field.sample_y_mm, self.printing)

    def _orientation_score(self, up: np.ndarray) -> tuple:
        """How well the initial carving reads printed with ``up`` up: (reads, -module errors,
        symbol contrast)."""
        trial = self.initial_plan()
        if self._initial_carving is None:
            self._initial_carving = self.carved(trial)
        self.set_printing(printed.printing(self.frame, up, self.options.print_profile))
        lit = self._design_images(self._initial_carving)
        found = self.readable(trial, lit)
        reads = readability.failure_reason(found) is None and \
            not orientation.faces_layers(up, self.frame.normal)
        return (float(reads), -float(found.module_errors), float(found.symbol_contrast))

    def initial_plan(self) -> CarvePlan:
        """The §4.1 plan: the symbol's own colours, no carving rates."""
        return initial_plan(self.grid, self.spot.region.light_axis, self.options)

    def evaluate(self, trial: CarvePlan, label: str):
        """Carve and shade ``trial``; its numbers are kept under ``label``."""
        # Each stage's own timer (modules, carve, post) wraps its optimization; carving and
        # shading a finished plan are timed as 'initial_carve' / 'shade'.
        with self.timer.stage("initial_carve" if label == "initial" else f"{label}_eval"):
            result = self.carved(trial)
        with self.timer.stage("shade"):
            lit = self._design_images(result)
        if result.clamp.samples or result.clamp.lattice_points:
            # A clamped carving is judged again as carved: if it does not read, the wall
            # (not the plan) is why, and the refusal says so with the numbers.
            why = readability.failure_reason(self.readable(trial, lit, always_decode=False))
            result = replace(result, unreadable=why)
        self.record(label, result, lit, trial.dark)
        return result, lit

    def carved(self, trial: CarvePlan) -> ClampedCarving:
        """``trial`` carved, its inward cut clamped at the wall bound (``shell.clamp_carving``):
        a plan that misses the bound by a little is judged as it would be built, not refused."""
        raw = carve.carve(self.field, self.spot.patch, trial, self.tan_e)
        samples, vertices, clamp = shell.clamp_carving(
            raw.sample_heights_mm, raw.vertex_heights_mm, self.bound, self.frame, self.field)
        return ClampedCarving(sample_heights_mm=samples, vertex_heights_mm=vertices, clamp=clamp)

    def record(self, label: str, carving, lit, dark=None) -> None:
        """Keep the depth metrics (and, given the plan's colours, the dim white modules)."""
        d = carving.displacement(self.field)
        phi, psi = readability.contrast_and_threshold(lit.Qad)
        self.stages[label] = depth_metrics(d, lit, phi)
        if dark is not None:
            # White modules a decoder would read as black (what brightness compensation lifts).
            self.stages[label]["white_below_threshold"] = int(optimize.dim_white_modules(
                dark, lit.Qad, self.options.samples_per_module, psi, self.grid.quiet_zone,
                margin=0.0).sum())
        self.depths[label] = d

    def tolerance_cost(self, trial: CarvePlan, carving) -> dict:
        """``metrics.tolerance_cost``: the mean depth of ``carving`` (``trial`` carved) and of
        the same plan carved without its turned-lamp cut, i.e. the depth the azimuth
        tolerance adds to this plan (the tilt tolerance only chooses between plans:
        benchmarks/results/tilt.md measures it)."""
        depth = mean_depth_mm(carving.displacement(self.field))
        turn = trial.azimuth_tolerance_deg
        without = depth if turn <= 0 else mean_depth_mm(
            self.carved(replace(trial, azimuth_tolerance_deg=0.0)).displacement(self.field))
        return {"azimuth": {"tolerance_deg": turn, "mean_depth_mm": depth,
                            "same_plan_uncut_mm": without,
                            "ratio": round(depth / without, 4) if without > 0 else None}}

    def materials_read(self, trial: CarvePlan, carving) -> list[str]:
        """The table's materials in which ``carving`` (as printed) is predicted to read under
        the design light: the report's ``material.predicted_reads_in``."""
        q = self.grid.quiet_zone
        with self.timer.stage("materials"):
            return materials.predicted_reads_in(
                self.as_printed(self.field.heights_mm, original=True),
                self.as_printed(carving.sample_heights_mm), self.field.sample_spacing_mm,
                self.options.samples_per_module, self.light_frame, self.grid,
                self.options.shade, trial.dark[q:-q, q:-q])

    def readable(self, trial: CarvePlan, lit, always_decode: bool = True):
        """The simulated decode of ``lit`` (the lit image) for the colours ``trial`` carves
        (``always_decode`` False: the decoders only where the cheaper checks pass)."""
        q = self.grid.quiet_zone
        with self.timer.stage("check"):
            return readability.readability(lit.Qad, self.grid, self.options.samples_per_module,
                                           intended_dark=trial.dark[q:-q, q:-q],
                                           always_decode=always_decode)

    def failure_at(self, trial: CarvePlan, carved, elevation: float,
                   reserve: float = 0.0, azimuth_offset: float = 0.0) -> str | None:
        """Why the simulated code of ``carved`` would not read with the light at
        ``elevation``° and turned ``azimuth_offset``° about the normal (or would use more than
        ``1 - reserve`` of a block's capacity)."""
        frame = self.frame
        d = orient.light_vector(frame.normal, self.lamp.azimuth_deg + azimuth_offset, elevation)
        lit = self.shader.images(self.as_printed(self.field.heights_mm, original=True),
                                 self.as_printed(carved.sample_heights_mm),
                                 frame.direction_in_frame(d))
        readable_e = self.readable(trial, lit, always_decode=False)
        return readability.failure_reason(readable_e) or \
            readability.reserve_problem(readable_e, self.grid.block_capacity, reserve)

    def robustness_problem(self, trial: CarvePlan, carved) -> str | None:
        """Why the simulated code would not read (with ``ROBUST_ECC_RESERVE`` to spare) with
        the light ``ROBUST_OFFSETS_DEG`` lower or higher, or turned by the azimuth tolerance
        either way."""
        design = self.lamp.elevation_deg
        turn = self.options.azimuth_tolerance_deg
        checks = [(float(np.clip(design + offset, 0.5, 89.0)), 0.0, f"with the light {offset:+g}°")
                  for offset in ROBUST_OFFSETS_DEG]
        if turn > 0:
            checks += [(design, share * turn, f"with the lamp turned {share * turn:+g}° about "
                        "the normal") for share in TURN_CHECKS]
        for elevation, azimuth, how in checks:
            with self.timer.stage("robustness"):
                why = self.failure_at(trial, carved, elevation,
                                      TURNED_ECC_RESERVE if azimuth else ROBUST_ECC_RESERVE,
                                      azimuth)
            if why is not None:
                return f"{why} {how}"
        return self.tilt_problem(trial, carved)

    def tilt_problem(self, trial: CarvePlan, carved) -> str | None:
        """Why the simulated code would not read with the phone tilted by the tilt tolerance
        toward the lamp, away from it or sideways (None: it reads at all of them)."""
        tilt = self.options.tilt_tolerance_deg
        if tilt <= 0:
            return None
        with self.timer.stage("robustness"):
            lit = self._design_images(carved)
            for side in PHONE_SIDES:
                why = self.tilt_failure(trial, carved, tilt, side, lit)
                if why is not None:
                    return f"{why} with the phone tilted {tilt:g}° {side.replace('_', ' ')}"
        return None

    def _design_images(self, carved):
        """``carved`` (as printed) shaded under the design light."""
        return self.shader.images(self.as_printed(self.field.heights_mm, original=True),
                                  self.as_printed(carved.sample_heights_mm), self.light_frame)

    def decode_window(self, trial: CarvePlan, carved) -> list[float]:
        """The light elevations around the design one at which the simulated code reads."""
        return decode_window(lambda e: self.failure_at(trial, carved, e) is None,
                             self.lamp.elevation_deg)

    def azimuth_window(self, trial: CarvePlan, carved) -> list[float]:
        """The turns of the lamp about the normal (degrees from the design azimuth, at the
        design elevation) at which the simulated code reads."""
        elevation = self.lamp.elevation_deg
        return decode_window(lambda a: self.failure_at(trial, carved, elevation, 0.0, a) is None,
                             0.0, step=AZIMUTH_STEP_DEG, reach=AZIMUTH_REACH_DEG,
                             limits=(-AZIMUTH_REACH_DEG, AZIMUTH_REACH_DEG))

    def phone_side(self, side: str) -> list[tuple[int, int]]:
        """The in-plane frame axes a phone tilted to ``side`` (of :data:`PHONE_SIDES`) leans
        toward; 'sideways' is both ways across the light's plane."""
        lu, lv = self.light_frame[0], self.light_frame[1]
        along = (int(np.sign(lu)), 0) if abs(lu) >= abs(lv) else (0, int(np.sign(lv)))
        if side == "toward_lamp":
            return [along]
        if side == "away_from_lamp":
            return [(-along[0], -along[1])]
        across = (along[1], along[0])
        return [across, (-across[0], -across[1])]

    def tilt_failure(self, trial: CarvePlan, carved, tilt_deg: float, side: str,
                     lit=None) -> str | None:
        """Why the simulated code of ``carved`` would not read under the design light with
        the phone (at the guide's distance) tilted ``tilt_deg``° to ``side`` (``lit``: the
        carving's design-light images, when the caller has them)."""
        heights = self.as_printed(carved.sample_heights_mm)
        lit = self._design_images(carved) if lit is None else lit
        for toward in self.phone_side(side):
            picture = view.phone_view(self.shader, heights, lit, self.light_frame,
                                      view.PhoneView(tilt_deg, toward, self.phone_distance_mm))
            why = readability.failure_reason(self.readable(trial, replace(lit, Qad=picture),
                                                           always_decode=False))
            if why is not None:
                return why
        return None

    @property
    def phone_distance_mm(self) -> float:
        """The scan guide's recommended phone distance for this code."""
        from ..guide.phone import phone_distance_mm

        module = self.options.module_size_mm
        return float(phone_distance_mm(module, module * self.grid.total_modules)[1])

    def windows(self, trial: CarvePlan, carved) -> Windows:
        """Every window of ``carved`` (the tilt and the room from one shading of it)."""
        lit = self._design_images(carved)
        return Windows(self.decode_window(trial, carved), self.azimuth_window(trial, carved),
                       self.tilt_window(trial, carved, lit), self.room_scale(trial, carved, lit))

    def tilt_window(self, trial: CarvePlan, carved, lit=None) -> dict[str, float]:
        """The largest phone tilt (degrees off the normal, in ``TILT_STEP_DEG`` steps to
        ``TILT_REACH_DEG``) at which the simulated code reads, for each of
        :data:`PHONE_SIDES`; found by bisection (a code that reads leaning further reads
        leaning less). ``lit``: the carving's design-light images, when the caller has them."""
        lit = self._design_images(carved) if lit is None else lit
        steps = np.arange(1, int(round(TILT_REACH_DEG / TILT_STEP_DEG)) + 1) * TILT_STEP_DEG
        return {side: largest(steps, lambda tilt: self.tilt_failure(
                    trial, carved, float(tilt), side, lit) is None)
                for side in PHONE_SIDES}

    def room_scale(self, trial: CarvePlan, carved, lit=None) -> float:
        """The brightest room (of ``ROOM_SCALES``, times the paper's ambient light) in which
        the simulated code of ``carved`` reads under the design lamp; 0 if none does (found by
        bisection: a code that reads in a bright room reads in a darker one)."""
        heights = self.as_printed(carved.sample_heights_mm)
        lit = self._design_images(carved) if lit is None else lit
        term = self.shader.lit_term(heights, self.light_frame, directional=lit.directional)

        def reads(scale: float) -> bool:
            grey = self.shader.grey_in_room(lit.ambient_occlusion, term, self.light_frame, scale)
            found = self.readable(trial, replace(lit, Qad=grey), always_decode=False)
            return readability.failure_reason(found) is None

        return largest(np.asarray(ROOM_SCALES), reads)

    def wall_problem(self, carving) -> str | None:
        """A message when the carving cuts into the wall reserve (samples or mesh lattice), or
        when, clamped at it, it no longer reads."""
        if getattr(carving, "unreadable", None) is not None:
            return self.clamp_problem(carving, carving.unreadable)
        field, limit, min_wall = self.field, self.bound.limit, self.options.min_wall_mm
        message = shell.check_inward(carving.displacement(field), limit, self.frame, field,
                                     min_wall)
        lattice = carving.vertex_heights_mm - field.vertex_heights_mm
        if message is None:
            message = shell.check_inward(lattice, shell.limit_on_lattice(limit, field),
                                         self.frame, field, min_wall)
        rise = float(lattice.max(initial=0.0))
        if message is not None and rise >= self.options.max_height_mm - 0.05:
            # Outward carving is what spares a thin wall, and it is at its cap.
            cap = self.options.max_height_mm
            where = "above" if rise > cap + shell.TOLERANCE_MM else "at"
            message += (f", or a larger --max-height (this carving rises {rise:.2f} mm, "
                        f"{where} the {cap:g} mm cap)")
        return message

    def clamp_problem(self, carving, why: str) -> str:
        """The one-line refusal of a clamped carving that does not read (``why``)."""
        rise = float((carving.vertex_heights_mm - self.field.vertex_heights_mm).max(initial=0.0))
        return shell.clamped_message(carving.clamp, self.bound, why, rise,
                                     self.options.max_height_mm)

    def wall_report(self, carving) -> dict:
        """The report's wall keys: the thinnest wall the carving leaves, the bound it was
        clamped at, and how many samples (lattice vertices) the clamp raised."""
        field, clamp = self.field, getattr(carving, "clamp", None)
        left = self.bound.wall_left_mm(carving.displacement(field),
                                       carving.vertex_heights_mm - field.vertex_heights_mm, field)
        return {"wall_left_mm": round(left, 6) if np.isfinite(left) else None,
                "wall_bound_mm": round(self.bound.reserve_mm, 6),
                "clamped_samples": 0 if clamp is None else clamp.samples,
                "clamped_lattice_points": 0 if clamp is None else clamp.lattice_points}

    def height_problem(self, carving) -> str | None:
        """A message when the carving rises above ``--max-height`` or cuts below
        ``--max-depth`` (on the mesh lattice: what is built)."""
        d = carving.vertex_heights_mm - self.field.vertex_heights_mm
        options = self.options
        rise, cut = float(d.max(initial=0.0)), float(-d.min(initial=0.0))
        if rise > options.max_height_mm + shell.TOLERANCE_MM:
            return (f"the carving would rise {rise:.2f} mm above the surface, more than "
                    f"--max-height {options.max_height_mm:g} mm; raise --max-height to "
                    f"{_up(rise)}, or use a lower --light-elevation or a smaller --module-size")
        if options.max_depth_mm is not None and cut > options.max_depth_mm + shell.TOLERANCE_MM:
            return (f"the carving would cut {cut:.2f} mm into the surface, deeper than "
                    f"--max-depth {options.max_depth_mm:g} mm; raise --max-depth to "
                    f"{_up(cut)}, or use a lower --light-elevation or a smaller --module-size")
        return None

    def refusal(self, trial: CarvePlan, carved, readable_now) -> UserError | None:
        """Why a plan is not good enough, as the error that would refuse it: it does not read,
        cuts into the wall, breaks the height caps, or does not read with the light a little
        off."""
        why = readability.failure_reason(readable_now)
        if why is not None:
            return self._unread(carved, why)
        for check, error in ((self.wall_problem, WallError), (self.height_problem, HeightError)):
            why = check(carved)
            if why is not None:
                return error(why)
        why = self.robustness_problem(trial, carved)
        return None if why is None else self._unread(carved, why)

    def _unread(self, carved, why: str) -> UserError:
        """The error for a plan that does not read: the wall's when the clamp touched it."""
        clamp = getattr(carved, "clamp", None)
        if clamp is not None and (clamp.samples or clamp.lattice_points):
            return WallError(self.clamp_problem(carved, why))
        return UnreadableError(why)

    def problem(self, trial: CarvePlan, carved, readable_now) -> str | None:
        """:meth:`refusal`'s message."""
        refused = self.refusal(trial, carved, readable_now)
        return None if refused is None else str(refused)

    def post_process(self, trial: CarvePlan, carved, lit, label: str):
        """Brightness compensation (§5.4, eq. 10), twice: a tilt changes the neighbours'
        ambient occlusion."""
        with self.timer.stage("post"):
            for _ in range(2):
                _, psi = readability.contrast_and_threshold(lit.Qad)
                tilts, count = optimize.compensate_brightness(
                    self.field, trial, lit, psi, self.light_frame, self.options.shade,
                    self.grid.quiet_zone)
                if count == 0:
                    break
                trial = replace(trial, tilts=tilts)
                carved, lit = self.evaluate(trial, label)
        return trial, carved, lit

    def inward_limit_or_none(self):
        """The inward limit for the rate optimizer: the wall's, within ``--max-depth`` (None
        when neither bounds it: an open mesh, no cap)."""
        limit = self.bound.limit
        if self.options.max_depth_mm is not None:
            limit = np.minimum(limit, self.options.max_depth_mm)
        return limit if np.isfinite(limit).any() else None


def _up(mm: float) -> str:
    """``mm`` rounded up to the next 0.1 mm, for advice."""
    return f"{np.ceil(mm * 10.0 - 1e-6) / 10.0:.1f} mm"


def faces_layers_refusal(up: np.ndarray, normal: np.ndarray, profile) -> str:
    """The one-line refusal of a code printed facing a layer printer's layers."""
    tilt = orientation.tilt_from_up_deg(up, normal)
    lo = orientation.FACES_LAYERS_DEG
    return (f"printed with the model's {orientation.axis_label(up)} up on {profile.words}, the "
            f"code faces the layers (its normal {tilt:.0f}° from the bed's up): its carving "
            f"would print as flat terraces ringed by perimeter grooves, lit like the surface "
            f"around them (path-traced on PrusaSlicer's toolpaths, such codes rarely read: "
            f"benchmarks/results/print.md); put the code on a wall (--print-up auto, or an up "
            f"{lo:g}–{180 - lo:g}° from the code's normal) or print it on resin "
            f"(--printer resin)")


def initial_plan(grid: ModuleGrid, light_axis: int, options) -> CarvePlan:
    """The §4.1 plan of ``grid`` with the light along ``light_axis`` (what the placement search
    predicts and what the methods start from)."""
    dark = grid.padded_dark()
    return CarvePlan(dark=dark, rates=np.zeros(dark.shape), light_axis=light_axis,
                     shadow_margin_mm=options.shadow_margin,
                     azimuth_tolerance_deg=options.azimuth_tolerance_deg,
                     turned_light_modules=finder_modules(grid))


def finder_modules(grid: ModuleGrid) -> np.ndarray:
    """(N, N) bool over the symbol with quiet zone: the three finder patterns' modules."""
    q, n = grid.quiet_zone, grid.size
    mask = np.zeros((grid.total_modules,) * 2, dtype=bool)
    for r, c in ((0, 0), (0, n - 7), (n - 7, 0)):
        mask[q + r:q + r + 7, q + c:q + c + 7] = True
    return mask


def largest(levels: np.ndarray, holds: Callable[[float], bool]) -> float:
    """The largest of the increasing ``levels`` at which ``holds`` (true up to some level and
    false beyond it), by bisection; 0.0 when it holds at none."""
    low, high = -1, len(levels)          # holds at levels[low] (or none), not at levels[high]
    while high - low > 1:
        middle = (low + high) // 2
        if holds(float(levels[middle])):
            low = middle
        else:
            high = middle
    return 0.0 if low < 0 else float(levels[low])


def decode_window(decodes_at: Callable[[float], bool], elevation: float,
                  step: float = WINDOW_STEP_DEG, reach: float = WINDOW_REACH_DEG,
                  limits: tuple[float, float] = (0.5, 89.0)) -> list[float]:
    """[low, high]: the furthest angles (degrees, ``step`` apart, at most ``reach`` from the
    design ``elevation``, which decodes, and within ``limits``) each way at which
    ``decodes_at`` still holds, found by bisection (a code that reads with the lamp further
    off reads with it nearer; benchmarks/results/windows.md measures how often a walk
    disagrees)."""
    bounds = []
    for sign in (-1.0, 1.0):
        steps = [k for k in range(1, int(round(reach / step)) + 1)
                 if limits[0] <= elevation + sign * k * step <= limits[1]]
        k = largest(np.asarray(steps, dtype=float),
                    lambda k: decodes_at(elevation + sign * int(k) * step))
        bounds.append(round(float(elevation + sign * int(k) * step), 4))
    return bounds


def mean_depth_mm(displacement: np.ndarray) -> float:
    """The paper's D̄ (mean |depth| over the carved samples), as the report rounds it."""
    carved = np.abs(displacement) > 1e-9
    return round(float(np.abs(displacement[carved]).mean()) if carved.any() else 0.0, 5)


def depth_metrics(displacement: np.ndarray, images, contrast: float) -> dict:
    """A plan's depths (mean over the carved samples, the paper's D̄), visual disparity and
    symbol contrast."""
    return {"mean_depth_mm": mean_depth_mm(displacement),
            "max_inward_mm": round(float(max(0.0, -displacement.min())), 5),
            "max_outward_mm": round(float(max(0.0, displacement.max())), 5),
            "visual_disparity": round(float(np.sqrt(np.mean((images.Qa - images.U) ** 2))), 5),
            "symbol_contrast": round(float(contrast), 5)}
