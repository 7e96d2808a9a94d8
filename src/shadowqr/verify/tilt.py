"""The scanning angle (the paper's Figure 18 c): a phone camera tilted off the code's normal.

The phone is the scan guide's typical main camera (:mod:`shadowqr.guide.phone`: a 26 mm-
equivalent lens, a 1920-px preview frame) at the guide's recommended distance, looking at the
code's centre. Only the code's neighbourhood of the phone's frame is rendered, at the pixel
density the phone has there. The camera tilts in the plane of the light: a positive tilt moves
it toward the lamp's side, a negative one away from it (see docs/method/verification.md).
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .render import Renderer, RenderSettings

__all__ = ["DEFAULT_TILTS_DEG", "MAX_PX_PER_MODULE", "report_tilts", "report_rooms",
           "lamp_heading_deg", "phone_settings",
           "phone_renderer", "tilt_radiance", "tilt_info", "tilt_side"]

#: Camera tilts ``shadowqr verify`` tries when the report names no tilt tolerance T (it tries
#: -T, 0, +T in the light's plane and -T, +T across it otherwise), degrees off the normal.
DEFAULT_TILTS_DEG = (0.0, 15.0, 30.0)
#: The phone's pixel density is used up to this many pixels a module: beyond it the decoders
#: gain nothing and the render time grows with its square.
MAX_PX_PER_MODULE = 12.0


def report_tilts(report: dict) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The phone tilts a report is checked at: (-T, 0, +T) in the light's plane and (-T, +T)
    across it. T is the report's ``light.tilt_tolerance_deg``, else the lean its guide
    promises (``guide.scan.promised_lean``, its narrowest side); a report with neither gets
    ``DEFAULT_TILTS_DEG`` and no sideways views."""
    from ..guide.scan import promised_lean

    light = report.get("light") or {}
    tolerance = _degrees_or_zero(light.get("tilt_tolerance_deg"))
    window = light.get("predicted_tilt_window_deg")
    if tolerance <= 0.0 and isinstance(window, dict):
        try:
            tolerance = float(min(promised_lean(window).values()))
        except (KeyError, TypeError, ValueError):
            tolerance = 0.0
    if tolerance <= 0.0:
        return DEFAULT_TILTS_DEG, ()
    return (-tolerance, 0.0, tolerance), (-tolerance, tolerance)


def _degrees_or_zero(value) -> float:
    try:
        value = abs(float(value))
    except (TypeError, ValueError):
        return 0.0
    return value if math.isfinite(value) else 0.0


def report_rooms(report: dict) -> tuple[float, ...]:
    """The room ``shadowqr verify`` photographs the code in by default: the brightest the
    report's ``scan.room`` promises, when that is brighter than the render's own ambient."""
    room = (report.get("scan") or {}).get("room") or {}
    try:
        scale = float(room.get("ambient_scale"))
    except (TypeError, ValueError):
        return ()
    return (scale,) if math.isfinite(scale) and scale > 1.0 else ()


def lamp_heading_deg(renderer: Renderer) -> float:
    """The light's in-plane direction, degrees from the frame's +u toward +v."""
    view = renderer.view
    return math.degrees(math.atan2(float(view.light @ view.v), float(view.light @ view.u)))


def phone_settings(report: dict, settings: RenderSettings) -> RenderSettings:
    """``settings`` as the phone sees the code, untilted: perspective at the guide's
    recommended distance, at the preview frame's pixels per module there."""
    from ..guide.phone import FRAME_WIDTH_PX, horizontal_fov_deg, phone_distance_mm

    qr = report["qr"]
    module = float(qr["module_size_mm"])
    side = module * (int(qr["modules"]) + 2 * int(qr.get("quiet_zone_modules", 4)))
    _, distance, _ = phone_distance_mm(module, side)
    frame_mm = 2.0 * distance * math.tan(math.radians(0.5 * horizontal_fov_deg()))
    density = min(MAX_PX_PER_MODULE, module * FRAME_WIDTH_PX / frame_mm)
    return replace(settings, projection="perspective", distance_mm=float(distance),
                   px_per_module=float(density), tilt_deg=0.0)


def phone_renderer(renderer: Renderer, report: dict, tilt_deg: float,
                   across: bool = False) -> Renderer:
    """``renderer``'s mesh seen by the phone tilted ``tilt_deg`` toward the lamp (+) or away
    from it (-), in the plane of the light; ``across``: in the plane across it (sideways, +
    a quarter turn counter-clockwise from the lamp's side, seen from outside)."""
    phone = phone_settings(report, renderer.settings)
    heading = lamp_heading_deg(renderer) + (90.0 if across else 0.0)
    return renderer.with_settings(replace(phone, tilt_deg=float(tilt_deg),
                                          tilt_heading_deg=heading))


def tilt_radiance(tilted: Renderer, seed: int, index: int) -> np.ndarray:
    """(H, W) linear radiance under ambient + the design light; the sampler seeds are
    ``seed + 201 + index`` (ambient) and ``seed + 301 + index`` (light), as in the sweep."""
    return (tilted.render_ambient(seed=seed + 201 + index)
            + tilted.render_directional(seed=seed + 301 + index))


def tilt_side(tilt_deg: float, across: bool = False) -> str:
    """Where a signed tilt puts the phone, in words."""
    if tilt_deg == 0.0:
        return "along the normal"
    if across:
        return "sideways"
    return "toward the lamp" if tilt_deg > 0.0 else "away from the lamp"


def tilt_info(tilted: Renderer, across: bool = False) -> dict:
    """The JSON-ready description of a tilted phone view."""
    s = tilted.settings
    return {"tilt_deg": float(s.tilt_deg), "side": tilt_side(s.tilt_deg, across),
            "across": bool(across),
            "distance_mm": float(tilted.distance_mm),
            "px_per_module": round(float(s.px_per_module), 2),
            "resolution_px": tilted.resolution_px}
