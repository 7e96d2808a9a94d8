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

__all__ = ["DEFAULT_TILTS_DEG", "MAX_PX_PER_MODULE", "lamp_heading_deg", "phone_settings",
           "phone_renderer", "tilt_radiance", "tilt_info", "tilt_side"]

#: Camera tilts ``shadowqr verify`` tries, degrees off the normal: toward the lamp, the harder
#: side (docs/method/verification.md); negative tilts look from the side away from it.
DEFAULT_TILTS_DEG = (0.0, 15.0, 30.0)
#: The phone's pixel density is used up to this many pixels a module: beyond it the decoders
#: gain nothing and the render time grows with its square.
MAX_PX_PER_MODULE = 12.0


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


def phone_renderer(renderer: Renderer, report: dict, tilt_deg: float) -> Renderer:
    """``renderer``'s mesh seen by the phone tilted ``tilt_deg`` toward the lamp (+) or away
    from it (-), in the plane of the light."""
    phone = phone_settings(report, renderer.settings)
    return renderer.with_settings(replace(phone, tilt_deg=float(tilt_deg),
                                          tilt_heading_deg=lamp_heading_deg(renderer)))


def tilt_radiance(tilted: Renderer, seed: int, index: int) -> np.ndarray:
    """(H, W) linear radiance under ambient + the design light; the sampler seeds are
    ``seed + 201 + index`` (ambient) and ``seed + 301 + index`` (light), as in the sweep."""
    return (tilted.render_ambient(seed=seed + 201 + index)
            + tilted.render_directional(seed=seed + 301 + index))


def tilt_side(tilt_deg: float) -> str:
    """Where a signed tilt puts the phone, in words."""
    if tilt_deg == 0.0:
        return "along the normal"
    return "toward the lamp" if tilt_deg > 0.0 else "away from the lamp"


def tilt_info(tilted: Renderer) -> dict:
    """The JSON-ready description of a tilted phone view."""
    s = tilted.settings
    return {"tilt_deg": float(s.tilt_deg), "side": tilt_side(s.tilt_deg),
            "distance_mm": float(tilted.distance_mm),
            "px_per_module": round(float(s.px_per_module), 2),
            "resolution_px": tilted.resolution_px}
