"""How far a typical phone camera should be from the printed code.

The phone is modelled as its main camera: a 26 mm-equivalent lens (on the 36 x 24 mm full
frame, so the horizontal field of view is 2 atan(18 / 26)) whose decoder works on a
1920-pixel-wide preview frame. Two limits bound the distance: far enough that the camera can
focus and the code with its quiet zone fills at most a part of the frame (room to aim), near
enough that every module still covers a few pixels.
"""
from __future__ import annotations

import math

#: Focal length of a typical phone main camera, as its 35 mm-film equivalent.
PHONE_LENS_MM_35 = 26.0
#: Half the width of the 35 mm film frame the equivalent focal length refers to.
FILM_HALF_WIDTH_MM = 18.0
#: Width of the preview frame phone QR decoders work on.
FRAME_WIDTH_PX = 1920
#: Fewest pixels per module a phone decoder reads reliably.
MIN_PX_PER_MODULE = 4.0
#: Closest distance a phone main camera focuses at.
MIN_FOCUS_MM = 100.0
#: Largest share of the frame width the code and its quiet zone may fill, so aiming is easy.
MAX_FRAME_FILL = 0.6
#: The recommended distance is rounded to this step, a value a person can measure.
ROUND_MM = 10.0


def horizontal_fov_deg() -> float:
    """Horizontal field of view of the typical phone main camera, in degrees (about 69.4)."""
    return math.degrees(2.0 * math.atan(FILM_HALF_WIDTH_MM / PHONE_LENS_MM_35))


def _frame_width_mm(distance_mm: float) -> float:
    """Width of the scene the camera sees at ``distance_mm``."""
    return 2.0 * distance_mm * FILM_HALF_WIDTH_MM / PHONE_LENS_MM_35


def phone_distance_mm(module_size_mm: float, region_size_mm: float) -> tuple[float, float, float]:
    """(nearest, recommended, farthest) camera-to-code distance in mm for a typical phone.

    The camera is a phone main camera (26 mm-equivalent lens, decoding on a 1920-px-wide
    preview frame): far enough that the focus works (``MIN_FOCUS_MM``) and the whole code +
    quiet zone (``region_size_mm`` on a side) fills at most ``MAX_FRAME_FILL`` of the frame
    width, near enough for ``MIN_PX_PER_MODULE`` pixels per module. The recommended distance
    is the geometric mean of the two limits rounded to ``ROUND_MM``, kept inside them.

    When the modules are too small for the pixel limit at the nearest usable distance, all
    three values are the nearest distance (the camera cannot do better; ``nearest ==
    farthest`` tells the caller).

    Examples
    --------
    >>> phone_distance_mm(1.0, 29.0)
    (100.0, 190.0, 346.6666666666667)
    """
    if module_size_mm <= 0 or region_size_mm <= 0:
        raise ValueError("module and region sizes must be positive")
    px_per_mm_at_1mm = FRAME_WIDTH_PX / _frame_width_mm(1.0)
    farthest = module_size_mm * px_per_mm_at_1mm / MIN_PX_PER_MODULE
    nearest = max(MIN_FOCUS_MM, region_size_mm / (MAX_FRAME_FILL * _frame_width_mm(1.0)))
    if farthest <= nearest:
        return nearest, nearest, nearest
    recommended = ROUND_MM * round(math.sqrt(nearest * farthest) / ROUND_MM)
    return nearest, min(max(recommended, nearest), farthest), farthest
