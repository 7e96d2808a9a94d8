"""The report (``report.json``, the contract other tools read) and the preview images, built
from one layout's result."""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ._version import __version__
from .carving import carve, printability
from .carving.judge import ROBUST_OFFSETS_DEG, depth_metrics
from .fabrication import orientation
from .guide.scan import scan_block


@dataclass(frozen=True, eq=False)
class LayoutResult:
    """Everything one carved layout produced: what ``build`` and ``images`` read."""

    model: object
    """The prepared Model carved into."""
    grid: object
    rotate: float
    options: object
    spot: object
    lamp: object
    outcome: object
    """The carving method's Outcome (plan, carving, images, readability, fallback)."""
    judge: object
    """The Judge (per-stage depth metrics and displacements)."""
    ambient: object
    """Readability under ambient light alone."""
    windows: object
    """The simulator's windows of the carving (``carving.judge.Windows``; None for pit
    carvings and codes that do not read)."""
    carved: object
    """The carved trimesh.Trimesh."""
    mesh_check: dict
    warnings: list
    """Warnings found while building (added after the general ones)."""
    thinnest_mm: float


def build(result: LayoutResult, times: dict, total_s: float) -> dict:
    """The report of ``result``; ``times`` per stage and ``total_s`` as the timer has them."""
    report = _core(result, times, total_s)
    lamp, options, outcome = result.lamp, result.options, result.outcome
    report["light"]["margin_deg"] = round(lamp.margin_deg, 4) \
        if np.isfinite(lamp.min_elevation_deg) else None
    windows = result.windows
    report["light"]["predicted_window_deg"] = windows and windows.elevation_deg
    report["light"]["predicted_azimuth_window_deg"] = windows and windows.azimuth_deg
    report["light"]["azimuth_tolerance_deg"] = options.azimuth_tolerance_deg
    report["light"]["predicted_tilt_window_deg"] = windows and windows.tilt_deg
    report["light"]["tilt_tolerance_deg"] = options.tilt_tolerance_deg
    report["light"]["predicted_room_scale"] = windows and windows.room_scale
    report["light"]["ambient_lux"] = options.shade.ambient_lux
    report["light"]["directional_lux"] = options.shade.directional_lux
    warnings = general_warnings(result) + list(result.warnings) + print_warnings(report)
    report["warnings"] = warnings
    metrics = report["metrics"]
    metrics["fallback_plan"] = outcome.fallback_plan
    metrics["method"] = outcome.method
    module_plan = outcome.module_plan
    metrics["flipped_modules"] = len(module_plan.flipped) if module_plan is not None else 0
    # Modules brightness compensation tilted in the plan carved (none for a fallback to §4.1).
    metrics["compensated_modules"] = int(np.count_nonzero(_tilted(outcome.plan)))
    metrics["raised_quiet_zone_modules"] = outcome.raised_quiet if module_plan is not None else 0
    field, carving = result.spot.field, outcome.carving
    metrics["min_wall_angle_deg"] = _min_wall_angle(carving.vertex_heights_mm, field)
    metrics["stages"] = result.judge.stages
    if options.method in ("optimized", "initial"):
        metrics["tolerance_cost"] = result.judge.tolerance_cost(outcome.plan, carving)
    metrics.update(_features(carving, field, options, warnings))
    metrics["mesh_check"] = jsonable(result.mesh_check)
    thinnest = result.thinnest_mm
    metrics["thinnest_wall_behind_mm"] = round(thinnest, 4) if np.isfinite(thinnest) else None
    metrics["min_wall_mm"] = options.min_wall_mm
    # The thinnest wall left, the (printable) bound and what the clamp touched.
    metrics.update(result.judge.wall_report(carving))
    if outcome.baseline_info is not None:
        report["baseline"] = jsonable(outcome.baseline_info)
    report["optimization"] = _optimization(result)
    report["scan"] = scan_block(report)
    return report


def _core(result: LayoutResult, times: dict, total_s: float) -> dict:
    model, grid, options, lamp = result.model, result.grid, result.options, result.lamp
    frame, outcome = result.spot.frame, result.outcome
    displacement = outcome.carving.displacement(result.spot.field)
    readable, ambient = outcome.readable, result.ambient
    depth = depth_metrics(displacement, outcome.images, readable.symbol_contrast)
    return {
        "tool": {"name": "shadowqr", "version": __version__},
        "input": {"mesh": model.name, "sha256": model.sha256, "scale": options.scale,
                  "faces": int(len(model.mesh.faces)), "watertight": model.watertight},
        "payload": grid.payload,
        "qr": {"version": grid.version, "ecc": grid.ecc, "mask": grid.mask,
               "modules": grid.size, "module_size_mm": options.module_size_mm,
               "quiet_zone_modules": grid.quiet_zone,
               "region_size_mm": grid.total_modules * options.module_size_mm,
               "block_capacity": grid.block_capacity.tolist()},
        "frame": {"origin": _list(frame.origin), "normal": _list(frame.normal),
                  "u": _list(frame.u), "v": _list(frame.v)},
        "light": {"direction": _list(lamp.direction),
                  "elevation_deg": round(float(lamp.elevation_deg), 4),
                  "azimuth_deg": round(float(lamp.azimuth_deg), 4),
                  "min_elevation_deg": round(float(lamp.min_elevation_deg), 4),
                  "elevation_auto": options.light_elevation_deg is None,
                  "azimuth_auto": options.light_azimuth_deg is None,
                  "azimuth_candidates": [{"azimuth_deg": a, "min_elevation_deg": round(t, 3)}
                                         for a, t in lamp.candidates]},
        "metrics": {
            "method": options.method,
            "mean_depth_mm": depth["mean_depth_mm"],
            "max_inward_mm": depth["max_inward_mm"],
            "max_outward_mm": depth["max_outward_mm"],
            "carved_fraction": round(float((np.abs(displacement) > 1e-9).mean()), 5),
            "visual_disparity": depth["visual_disparity"],
            # The same RMS (carved - uncarved ambient image, tone-mapped 0-1, over the code and
            # its quiet zone), named to pair with ``verification.ambient_disparity_pbr``.
            "ambient_disparity": depth["visual_disparity"],
            "symbol_contrast": depth["symbol_contrast"],
            "threshold": round(readable.threshold, 5),
            "module_errors": readable.module_errors,
            "finder_errors": readable.finder_errors,
            "block_errors": readable.block_errors.tolist(),
            "rs_decoded": readable.rs_decoded,
            "flipped_modules": 0,
            "decoded": bool(readable.decoded),
            "ambient_decoded": bool(ambient.decoded),
            "ambient_symbol_contrast": round(ambient.symbol_contrast, 5),
            "filled_feature_faces": int(result.spot.patch.filled_faces),
            "volume_change_mm3": round(float(result.carved.volume - model.mesh.volume), 4)
            if model.watertight else None,
        },
        "timings_s": _timings(times, total_s),
        "outputs": {},
        "options": jsonable(options.to_dict()),
        "rotate_deg": float(result.rotate),
        "material": options.surface.to_dict(),
        "print": print_block(options, getattr(result.judge, "orientation", None),
                             getattr(result.judge, "printing", None) is not None),
    }


def print_block(options, orientation=None, as_printed: bool = False) -> dict:
    """The report's ``print`` block: the printer's profile and which way of the model points
    up on the bed (``up_model``, model axes; None while ``print_up`` is 'auto' and no
    orientation was chosen; the judge's ``orientation``, when given, fills it and says it in
    ``up_words``; ``shaded_as_printed``: the simulator judged the layered surface)."""
    up = options.up_model
    block = options.print_profile.to_dict()
    block["up_model"] = None if up is None else _list(up)
    block["up_auto"] = up is None
    if orientation is not None:
        block.update(orientation.to_dict())
    block["shaded_as_printed"] = bool(as_printed)
    block["shadow_margin_mm"] = options.shadow_margin
    return block


def _timings(times: dict, total_s: float) -> dict:
    timings = {k: measured(v) for k, v in times.items()}
    timings["total"] = measured(total_s)
    return timings


def measured(seconds: float, digits: int = 4) -> float | None:
    """A run's own time, rounded, for a report; None with SOURCE_DATE_EPOCH set (the
    reproducible-builds convention: nothing that depends on the run goes into the report,
    so it is byte-identical too)."""
    return None if os.environ.get("SOURCE_DATE_EPOCH") else round(float(seconds), digits)


def _features(carving, field, options, warnings: list) -> dict:
    """The smallest carved feature and the steepest overhang (a warning below the minimum)."""
    feature = printability.min_feature_mm(carving.vertex_heights_mm, field.vertex_x_mm,
                                          field.vertex_y_mm, field.vertex_heights_mm)
    smallest = feature["min_feature_mm"]
    if smallest is not None and smallest < options.min_feature_mm - 1e-9:
        warnings.append(f"the smallest carved feature is {smallest:.2f} mm, "
                        f"below --min-feature {options.min_feature_mm} mm")
    return {"min_feature_mm": None if smallest is None else round(float(smallest), 4),
            "max_overhang_deg": round(float(feature["max_overhang_deg"]), 3)}


def _optimization(result: LayoutResult) -> dict:
    module_plan = result.outcome.module_plan
    return {
        "history": list(result.outcome.history),
        "flipped": [list(rc) for rc in module_plan.flipped] if module_plan else [],
        "budget_used_per_block": module_plan.budget_used.tolist() if module_plan else [],
        "budget_allowed_per_block": module_plan.budget_allowed.tolist() if module_plan else [],
        "block_capacity": result.grid.block_capacity.tolist(),
    }


def general_warnings(result: LayoutResult) -> list[str]:
    """Things the user should know although the code was made."""
    options, lamp = result.options, result.lamp
    elevation, min_elevation = lamp.elevation_deg, lamp.min_elevation_deg
    out = []
    low = -min(ROBUST_OFFSETS_DEG)
    if np.isfinite(min_elevation) and elevation - min_elevation < low:
        out.append(f"the light is only {elevation - min_elevation:.1f}° above the "
                   f"{min_elevation:.1f}° this spot needs: a lamp {low:g}° lower puts white "
                   f"modules in shadow; use --light-elevation {min_elevation + low:.1f} or more "
                   "(or auto) for a code that tolerates an imprecise lamp")
    if not result.model.watertight:
        out.append("the input mesh is not watertight (open or non-manifold); the region itself "
                   "is sound, but the output is only as closed as the input")
    if options.module_size_mm < 1.2:
        out.append(f"module size {options.module_size_mm:g} mm is below 1.2 mm: the printer must "
                   "resolve modules this small (printed codes read reliably from 1.2 mm up, paper "
                   "Figure 19)")
    if result.ambient.decoded and options.method in ("optimized", "initial"):
        out.append(f"the code also reads under ambient light alone in the simulation (the light "
                   f"needs {elevation:.0f}° and the carving is deep): it will be visible; try a "
                   "flatter spot or a smaller code")
    return out


def print_warnings(report: dict) -> list[str]:
    """A warning when a layered print puts the code off a wall: path-traced on FDM toolpaths,
    codes face up or tilted read less than codes on a wall (benchmarks/results/print.md)."""
    block = report["print"]
    up = block.get("up_model")
    if not block.get("shaded_as_printed") or up is None:
        return []
    normal = np.asarray(report["frame"]["normal"], dtype=np.float64)
    if orientation.on_wall(np.asarray(up, dtype=np.float64), normal):
        return []
    tilt = float(np.degrees(np.arccos(np.clip(np.dot(up, normal), -1.0, 1.0))))
    return [f"printed this way up the code is {tilt:.0f}° from facing up, not on a wall: "
            "path-traced on FDM toolpaths such codes read less often than codes on a wall "
            "(benchmarks/results/print.md); --print-up auto puts it on a wall where one reads"]


def images(result: LayoutResult) -> dict:
    """The arrays behind the previews: U, Qa, Qad, depth, compensated, profile, and the depth
    after each optimisation stage (``depth_<stage>``)."""
    outcome, field = result.outcome, result.spot.field
    tilted = _tilted(outcome.plan)
    out = {"U": outcome.images.U, "Qa": outcome.images.Qa, "Qad": outcome.images.Qad,
           "depth": outcome.carving.displacement(field), "compensated": tilted,
           "profile": _profile(field, outcome.carving, outcome.plan, tilted,
                               result.lamp.elevation_deg)}
    for label, d in result.judge.depths.items():
        out[f"depth_{label}"] = d
    return out


def _tilted(plan) -> np.ndarray:
    return np.zeros(plan.dark.shape, dtype=bool) if plan.tilts is None else plan.tilts > 0


def _profile(field, carving, plan, compensated: np.ndarray, elevation: float) -> dict:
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
        rise.append(np.abs(h[step - 1:-1:step] - h[step::step]).ravel())
    rise = np.concatenate(rise)
    walls = rise[rise > 0.05]
    if len(walls) == 0:
        return 90.0
    return round(float(np.degrees(np.arctan(walls.min() / field.wall_mm))), 3)


def _list(vector) -> list[float]:
    return [round(float(c), 9) for c in np.asarray(vector)]


def jsonable(value):
    """``value`` with numpy scalars turned into Python numbers (for json)."""
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value
