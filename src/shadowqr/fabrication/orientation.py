"""Which way of the model points up on the bed: ``--print-up auto``.

The candidates are the model's six axes and the wall the layers read on: the code's normal
horizontal, the layers stacked toward the lamp's azimuth, so the lamp comes from above across
the layers' edges (a flat vertical wall is made of those edges, and a grazing light across them
sees no staircase). Orientations that would print the code facing down (-U within
``FACE_DOWN_DEG`` of N: on the bed or on supports) are never chosen.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .printers import AXES

#: The code may not face down more steeply than this (its normal within this many degrees of
#: -U): another engineer's placement decides the bed face; the code is not put on it.
FACE_DOWN_DEG = 45.0


@dataclass(frozen=True)
class Orientation:
    """A print orientation: the model direction that points up on the bed, in words."""

    up_model: np.ndarray
    """(3,) float64 unit, model axes."""
    words: str
    auto: bool
    """Chosen by ``--print-up auto`` (else given)."""
    scores: tuple = ()
    """(label, score) of the candidates judged by 'auto' (empty when given or not judged)."""

    def to_dict(self) -> dict:
        return {"up_model": [round(float(c), 6) for c in self.up_model],
                "up_words": self.words, "up_auto": self.auto,
                "up_candidates": [{"up": label, "score": [round(float(v), 4) for v in score]}
                                  for label, score in self.scores]}


def axis_label(up: np.ndarray) -> str:
    """'+Y' for a model axis, else the direction rounded and the axis nearest it:
    'direction (0.96, -0.25, 0.15), nearly +X'."""
    for name, axis in AXES.items():
        if np.allclose(up, axis, atol=1e-9):
            return name.upper()
    nearest = max(AXES, key=lambda name: float(np.dot(up, AXES[name])))
    return f"direction ({', '.join(f'{c:.2f}' for c in up)}), nearly {nearest.upper()}"


def describe(up: np.ndarray, normal: np.ndarray, lamp_direction: np.ndarray) -> str:
    """In words: which way is up and where that puts the code and its lamp."""
    cos_n = float(np.dot(up, normal))
    head = f"print with the model's {axis_label(up)} up"
    if cos_n > np.cos(np.radians(30.0)):
        return f"{head}: the code faces up, parallel to the layers"
    if on_wall(up, normal):
        side = "from above" if float(np.dot(up, lamp_direction)) > 0.0 else "from below"
        return f"{head}: the code on a vertical wall, lamp {side}"
    tilt = float(np.degrees(np.arccos(np.clip(cos_n, -1.0, 1.0))))
    return f"{head}: the code tilted {tilt:.0f}° from facing up"


def candidates(normal: np.ndarray, lamp_direction: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """(label, up) the 'auto' search judges: the wall case first, then the six axes; none that
    makes the code face down."""
    normal = np.asarray(normal, dtype=np.float64)
    along = lamp_direction - np.dot(lamp_direction, normal) * normal
    found = []
    if np.linalg.norm(along) > 1e-9:
        wall = along / np.linalg.norm(along)
        found.append(("wall, lamp from above", wall))
    found += [(name.upper(), np.asarray(axis, dtype=np.float64)) for name, axis in AXES.items()]
    limit = -np.cos(np.radians(FACE_DOWN_DEG))
    return [(label, up) for label, up in found if float(np.dot(up, normal)) > limit]


def facing_up(normal: np.ndarray, lamp_direction: np.ndarray) -> Orientation:
    """The model axis nearest the code's normal (for a printer whose steps do not show: the
    code faces up, away from supports), chosen without judging."""
    label, up = max(candidates(normal, lamp_direction)[1:],
                    key=lambda item: float(np.dot(item[1], normal)))
    return Orientation(up, describe(up, normal, lamp_direction), auto=True)


def choose(normal: np.ndarray, lamp_direction: np.ndarray,
           score: Callable[[np.ndarray], tuple]) -> Orientation:
    """The candidate with the highest ``score(up)`` (a tuple whose first entry says whether it
    reads; larger reads better), a wall first among those that read alike; ties keep the
    earlier candidate.

    Why walls first: path-traced on FDM toolpaths (benchmarks/results/print.md), codes
    printed face up read at all three test elevations in 0 of 8 cases, codes on a wall (the
    layers' edges across the code) in 9 of 14; the simulator's layered surface cannot tell
    them apart.
    """
    judged = [(label, up, tuple(score(up))) for label, up in candidates(normal, lamp_direction)]

    def rank(item):
        reads, *rest = item[2]
        return (reads, on_wall(item[1], normal), *rest)

    best = judged[0]
    for item in judged[1:]:
        if rank(item) > rank(best):
            best = item
    return Orientation(best[1], describe(best[1], normal, lamp_direction), auto=True,
                       scores=tuple((label, s) for label, _, s in judged))


def given(up: np.ndarray, normal: np.ndarray, lamp_direction: np.ndarray) -> Orientation:
    """``--print-up`` as the user gave it."""
    up = np.asarray(up, dtype=np.float64)
    return Orientation(up, describe(up, normal, lamp_direction), auto=False)


#: A code whose normal lies within this many degrees of horizontal (for the given up) is on a
#: wall: its lamp comes from above, across the layers.
WALL_DEG = 15.0


#: A code whose normal lies within this many degrees of up or down faces the layers: a layer
#: printer makes it of top (or bottom) surfaces.
FACES_LAYERS_DEG = 45.0


def faces_layers(up: np.ndarray, normal: np.ndarray) -> bool:
    """Whether printing with ``up`` up makes the code (``normal``) face the layers.

    Why it matters: path-traced on PrusaSlicer's toolpaths (benchmarks/results/print.md),
    FDM codes facing the layers rarely read at all three test elevations, codes on a wall
    mostly do: the carving's sloped floors print as flat terraces lit like the surface, and
    each pit is ringed by perimeters whose grooves shadow the white modules. The height-field
    simulator resolves neither, so such a print is not judged readable on a layer printer.
    """
    return abs(float(np.dot(up, normal))) > np.cos(np.radians(FACES_LAYERS_DEG))


def tilt_from_up_deg(up: np.ndarray, normal: np.ndarray) -> float:
    """The angle (degrees) between the code's normal and the bed's up."""
    return float(np.degrees(np.arccos(np.clip(float(np.dot(up, normal)), -1.0, 1.0))))


def on_wall(up: np.ndarray, normal: np.ndarray) -> bool:
    """Whether printing with ``up`` up puts the code (``normal``) on a wall: its normal within
    ``WALL_DEG`` of horizontal."""
    return abs(float(np.dot(up, normal))) < np.sin(np.radians(WALL_DEG))


def wall_azimuth(normal: np.ndarray, up: np.ndarray, reference: tuple) -> float | None:
    """The light azimuth (degrees, against ``reference``'s (right, up) axes) that puts the lamp
    above a code on a wall printed with ``up`` up, across its layers; None off a wall."""
    normal, up = np.asarray(normal, dtype=np.float64), np.asarray(up, dtype=np.float64)
    if not on_wall(up, normal):
        return None
    along = up - float(up @ normal) * normal
    right, ref_up = reference
    return float(np.degrees(np.arctan2(along @ ref_up, along @ right)) % 360.0)


def lamp_across_layers(options, normal: np.ndarray, reference_axes: Callable) -> object:
    """``options`` with an automatic light azimuth set to come from above across the layers
    when the given ``--print-up`` puts the code (``normal``) on a wall of a printer whose
    layers show; else unchanged (``reference_axes(normal)``: the azimuths' (right, up))."""
    from dataclasses import replace

    from .printed import is_ideal
    up = options.up_model
    if up is None or options.light_azimuth_deg is not None or is_ideal(options.print_profile):
        return options
    normal = np.asarray(normal, dtype=np.float64)
    azimuth = wall_azimuth(normal, up, reference_axes(normal))
    return options if azimuth is None else replace(options, light_azimuth_deg=round(azimuth, 6))


def up_rotation(up) -> np.ndarray:
    """(3, 3) rotation taking the model direction ``up`` to +Z (the smallest such turn);
    the identity for None (the model printed as it stands)."""
    if up is None:
        return np.eye(3)
    a = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    z = np.array([0.0, 0.0, 1.0])
    axis, c = np.cross(a, z), float(a @ z)
    s = float(np.linalg.norm(axis))
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * (K @ K)
