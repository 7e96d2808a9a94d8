"""The placement search's filters: ``--prefer-side``, ``--avoid``, and distinct spots in the
listing."""
from __future__ import annotations

import math

import numpy as np

from ..errors import OptionError

#: ``prefer_side``: region normals farther than this from it are refused.
SIDE_LIMIT_DEG = 60.0

_AXES = {"x": 0, "y": 1, "z": 2}


def parse_side(side) -> np.ndarray | None:
    """``'-z'``, ``'+x'``, ``'y'``, ``'0,0,-1'`` or a 3-vector -> unit vector; None stays None."""
    if side is None:
        return None
    if isinstance(side, str):
        text = side.strip().lower().replace(" ", "")
        name = text.lstrip("+-")
        if name in _AXES and len(text) - len(name) <= 1:
            vector = np.zeros(3)
            vector[_AXES[name]] = -1.0 if text.startswith("-") else 1.0
            return vector
    vector = numbers(side)
    if vector.shape != (3,) or not np.all(np.isfinite(vector)) or np.linalg.norm(vector) == 0:
        raise OptionError(f"--prefer-side must be an axis such as -z or +x, or three numbers "
                          f"X,Y,Z, got {side!r}")
    return vector / np.linalg.norm(vector)


def numbers(value) -> np.ndarray:
    """``'1, 2, 3'`` or a sequence of numbers -> flat float64 array (empty if unreadable)."""
    if isinstance(value, str):
        try:
            value = [float(p) for p in value.replace(" ", "").split(",")]
        except ValueError:
            return np.zeros(0)
    try:
        return np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        return np.zeros(0)


def parse_box(box) -> tuple[np.ndarray, np.ndarray]:
    """``'X0,Y0,Z0,X1,Y1,Z1'`` or ``((x0, y0, z0), (x1, y1, z1))`` -> (lower, upper) corners."""
    values = numbers(box)
    if values.shape != (6,) or not np.all(np.isfinite(values)):
        raise OptionError(f"--avoid must be six numbers X0,Y0,Z0,X1,Y1,Z1 (two opposite corners "
                          f"of a box, mm), got {box!r}")
    a, b = values[:3], values[3:]
    return np.minimum(a, b), np.maximum(a, b)


def box_distance(points: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Euclidean distance from each point to an axis-aligned box (0 inside)."""
    gap = np.maximum(np.maximum(lower - points, points - upper), 0.0)
    return np.linalg.norm(gap, axis=1)


def distinct(spots: list[dict], side: float, room_for_more: float) -> list[dict]:
    """The listing: no two regions overlap (centres a ``side`` apart), and a flat face keeps
    one spot unless it has room for ``room_for_more`` codes across (a better one's room)."""
    kept = []
    for spot in spots:
        at, normal = np.asarray(spot["at"]), np.asarray(spot["normal"])
        if any(np.linalg.norm(at - k["at"]) < side or (
                same_plane(k, at, normal) and k["_room_mm"] < 0.5 * room_for_more * side)
               for k in kept):
            continue
        kept.append(spot)
    return kept


def same_plane(spot: dict, at: np.ndarray, normal: np.ndarray) -> bool:
    """Whether a point with ``normal`` lies in the flat face of ``spot``."""
    other = np.asarray(spot["normal"])
    return bool(spot["height_range_mm"] < 0.05 and normal @ other > math.cos(math.radians(2.0))
                and abs((at - np.asarray(spot["at"])) @ other) < 0.5)

