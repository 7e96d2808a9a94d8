"""The report's ``scan`` block: where a person puts the lamp and the phone, in the model's axes.

Everything is derived from the report's ``frame``, ``light`` and ``qr`` (the report.json
contract), so it can be rebuilt from any report: directions as unit vectors in model
coordinates and in words naming the model's axes, the decode windows, and the phone's
distance and position (see :mod:`shadowqr.guide.phone`).
"""
from __future__ import annotations

import math

import numpy as np

from .phone import phone_distance_mm
from .room import room_block

#: Model axis names, in coordinate order.
AXES = "XYZ"
#: A second axis is named when its component is at least this share of the unit vector
#: (about 22° off the dominant axis): below that, naming it would mislead more than help.
SECOND_AXIS_SHARE = 0.38
#: Edges of the code as read, for the light's in-plane direction along -v, +u, +v, -u.
CODE_EDGES = ("top", "right", "bottom", "left")
#: The one thing a person gets wrong without being told.
ADVICE = ("use a separate lamp or a second phone's torch, not the scanning phone's flash: "
          "a flash on the camera's axis casts no shadows the camera can see")


def _unit(vector) -> np.ndarray:
    v = np.asarray(vector, dtype=np.float64).reshape(3)
    return v / np.linalg.norm(v)


def _rounded(vector, digits: int = 6) -> list[float]:
    return [round(float(c), digits) + 0.0 for c in vector]


def axis_words(vector) -> str:
    """The model axes a direction points along, dominant first: '+Z', '+X/−Y'.

    The second axis is named only when its share of the unit vector is at least
    ``SECOND_AXIS_SHARE``.

    >>> axis_words([0.2, -0.9, 0.1]), axis_words([0.7, -0.6, 0.1])
    ('−Y', '+X/−Y')
    """
    v = _unit(vector)
    order = np.argsort(-np.abs(v), kind="stable")
    chosen = [order[0]] + ([order[1]] if abs(v[order[1]]) >= SECOND_AXIS_SHARE else [])
    return "/".join(f"{'+' if v[i] > 0 else '−'}{AXES[i]}" for i in chosen)


def in_plane(direction, normal) -> np.ndarray:
    """Unit ``direction`` with its component along the unit ``normal`` removed."""
    d, n = _unit(direction), _unit(normal)
    return _unit(d - (d @ n) * n)


def code_edge(direction, u, v) -> str:
    """The code edge (as read) the light comes over: 'top', 'right', 'bottom' or 'left'."""
    d = _unit(direction)
    along = [-(d @ _unit(v)), d @ _unit(u), d @ _unit(v), -(d @ _unit(u))]
    return CODE_EDGES[int(np.argmax(along))]


def frame_arrays(report: dict) -> dict:
    """The report's frame as (3,) float arrays: origin, normal, u, v."""
    return {k: np.asarray(report["frame"][k], dtype=np.float64) for k in
            ("origin", "normal", "u", "v")}


def region_corners(report: dict) -> np.ndarray:
    """(4, 3) corners of the code region (code + quiet zone) in its plane, model coordinates."""
    f = frame_arrays(report)
    half = 0.5 * float(report["qr"]["region_size_mm"])
    signs = [(-1, -1), (1, -1), (1, 1), (-1, 1)]
    return np.array([f["origin"] + half * (a * f["u"] + b * f["v"]) for a, b in signs])


def window_words(scan: dict, about: str = "") -> list[str]:
    """The decode windows of a ``scan`` block as phrases: 'from 15.7° to 26.6° high',
    'turned -10° to +10°' (+ ``about``)."""
    words = []
    if scan.get("elevation_window_deg"):
        low, high = scan["elevation_window_deg"]
        words.append(f"from {low:.1f}° to {high:.1f}° high")
    if scan.get("azimuth_window_deg"):
        low, high = scan["azimuth_window_deg"]
        words.append(f"turned {low:+.0f}° to {high:+.0f}°{about}")
    return words


def _window(value) -> list[float] | None:
    return None if value is None else [round(float(value[0]), 2), round(float(value[1]), 2)]


def scan_block(report: dict) -> dict:
    """The ``scan`` block of ``report`` (needs ``frame``, ``light`` and ``qr``); the keys are
    documented in docs/usage.md ("Scanning the printed part")."""
    frame, light, qr = report["frame"], report["light"], report["qr"]
    normal = _unit(frame["normal"])
    origin = np.asarray(frame["origin"], dtype=np.float64)
    direction = _unit(light["direction"])
    flat = in_plane(direction, normal)
    elevation = float(light["elevation_deg"])
    side = axis_words(flat)
    faces = axis_words(normal)
    return {
        "lamp": {"direction_model": _rounded(direction), "in_plane_model": _rounded(flat),
                 "side": side, "elevation_deg": round(elevation, 2),
                 "code_edge": code_edge(direction, frame["u"], frame["v"]),
                 "words": f"from the model's {side} side, {elevation:.0f}° above the code's "
                          "surface"},
        "code_faces": {"side": faces, "normal_model": _rounded(normal),
                       "centre_model": _rounded(origin, 3),
                       "words": f"the code is on the model's {faces}-facing surface, centred "
                                f"at ({', '.join(f'{c:.1f}' for c in origin)}) mm"},
        "elevation_window_deg": _window(light.get("predicted_window_deg")),
        "azimuth_window_deg": _window(light.get("predicted_azimuth_window_deg")),
        "room": room_block(light),
        "phone": _phone(origin, normal, float(qr["module_size_mm"]),
                        float(qr["region_size_mm"]), light.get("predicted_tilt_window_deg")),
        "advice": ADVICE,
    }


#: The guide promises this much less lean than the simulator predicts: against the path tracer
#: its window was about one 2.5° step wide (docs/method/tilted_phone.md).
TILT_MARGIN_DEG = 2.5


def promised_lean(window: dict | None) -> dict[str, int] | None:
    """How far (whole degrees) the guide tells the user the phone may lean each way: the
    predicted tilt window less ``TILT_MARGIN_DEG``, rounded down (None: no window)."""
    if not window:
        return None
    return {side: max(0, int(math.floor(float(window[side]) - TILT_MARGIN_DEG + 1e-9)))
            for side in ("toward_lamp", "away_from_lamp", "sideways")}


def tilt_words(window: dict | None) -> str:
    """How far the phone may lean, in words, from the predicted tilt window (degrees toward
    the lamp, away from it and sideways; None: no window predicted)."""
    lean = promised_lean(window)
    if lean is None:
        return "square to it (within about 5°: the carving's relief shifts the modules in a " \
               "tilted view)"
    toward, away, side = lean["toward_lamp"], lean["away_from_lamp"], lean["sideways"]
    if min(toward, away, side) <= 0:
        return "square to it: the carving's relief shifts the modules in any tilted view"
    if toward == away == side:
        return f"square to it, or leaning up to {toward}° any way"
    return (f"square to it, or leaning up to {toward}° toward the lamp, {away}° away from it "
            f"and {side}° sideways")


def _phone(origin: np.ndarray, normal: np.ndarray, module_mm: float, region_mm: float,
           window: dict | None = None) -> dict:
    nearest, recommended, farthest = phone_distance_mm(module_mm, region_mm)
    words = (f"hold the phone {recommended:.0f} mm from the code ({nearest:.0f}–{farthest:.0f} "
             f"mm), straight out along the code's normal and {tilt_words(window)}")
    if farthest <= nearest:
        words = (f"hold the phone as close as it focuses ({nearest:.0f} mm), straight out along "
                 "the code's normal: the modules are small for a phone camera")
    return {"distance_mm": round(recommended, 1),
            "distance_range_mm": [round(nearest, 1), round(farthest, 1)],
            "position_model": _rounded(origin + recommended * normal, 3),
            "looking_along_model": _rounded(-normal),
            "tilt_window_deg": None if not window else {k: float(v) for k, v in window.items()},
            "lean_deg": promised_lean(window),
            "words": words}
