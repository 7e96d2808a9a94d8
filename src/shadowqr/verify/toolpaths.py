"""The extrusions of a G-code file, and the beads of plastic they lay down.

A plain parser of the moves a slicer writes (G0/G1 with the E axis, absolute or relative) and
the comments PrusaSlicer adds to them (``;TYPE:``, ``;HEIGHT:``, ``;WIDTH:``, ``;Z:``); no
G-code library fits (see docs/method/printed.md). Each extrusion becomes a bead: a straight
tube whose cross-section is PrusaSlicer's own flow model, a stadium of the line width by the
layer height (a rectangle with half-round sides), hanging below the nozzle's height.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

__all__ = ["Toolpaths", "parse_gcode", "bead_mesh", "gcode_settings"]

_WORD = re.compile(r"([A-Za-z])\s*([-+]?(?:\d+\.?\d*|\.\d+))")
#: Feature types whose beads may show on the part's surface (PrusaSlicer's ;TYPE: names);
#: sparse infill, skirt, supports and the wipe tower lie inside or away from the part.
SURFACE_TYPES = ("External perimeter", "Overhang perimeter", "Perimeter", "Top solid infill",
                 "Solid infill", "Bridge infill", "Gap fill", "Ironing")


@dataclass(frozen=True)
class Toolpaths:
    """Every extruding move of a G-code file, in the printer's axes (mm)."""

    start: np.ndarray
    """(n, 3) nozzle position where each extrusion starts."""
    end: np.ndarray
    """(n, 3) where it ends (the same Z: layers are planar)."""
    width: np.ndarray
    """(n,) line width (;WIDTH:)."""
    height: np.ndarray
    """(n,) layer height (;HEIGHT:): the bead spans [z - height, z]."""
    kind: np.ndarray
    """(n,) index into ``types``."""
    types: tuple[str, ...]
    """The ;TYPE: names seen, in order of first use."""

    def __len__(self) -> int:
        return int(len(self.start))

    def select(self, keep: np.ndarray) -> "Toolpaths":
        """The moves where ``keep`` (a boolean or index array) holds."""
        return Toolpaths(self.start[keep], self.end[keep], self.width[keep],
                         self.height[keep], self.kind[keep], self.types)

    def of_types(self, names=SURFACE_TYPES) -> "Toolpaths":
        """Only the moves of these feature types."""
        wanted = [i for i, name in enumerate(self.types) if name in names]
        return self.select(np.isin(self.kind, wanted))


class _State:
    """The machine state the parser tracks between lines."""

    def __init__(self):
        self.pos = np.zeros(3)
        self.e = 0.0
        self.relative_xyz = False
        self.relative_e = False
        self.kind = -1
        self.width = float("nan")
        self.height = float("nan")


def _comment(state: _State, comment: str, types: list[str]) -> None:
    key, sep, value = comment.partition(":")
    if not sep:
        return
    key, value = key.strip(), value.strip()
    try:
        if key == "TYPE":
            if value not in types:
                types.append(value)
            state.kind = types.index(value)
        elif key == "WIDTH":
            state.width = float(value)
        elif key == "HEIGHT":
            state.height = float(value)
    except ValueError:
        pass  # a malformed comment is not a move; the last good value stays


def _command(state: _State, code: str, moves: list) -> None:
    words = {letter.upper(): float(number) for letter, number in _WORD.findall(code)}
    g, m = words.get("G"), words.get("M")
    if m is not None:
        state.relative_e = {82.0: False, 83.0: True}.get(m, state.relative_e)
    if g in (90.0, 91.0):
        state.relative_xyz = state.relative_e = g == 91.0
    elif g == 92.0:
        state.e = words.get("E", state.e)
    elif g in (0.0, 1.0, 2.0, 3.0):
        target = state.pos.copy()
        for i, axis in enumerate("XYZ"):
            if axis in words:
                target[i] = target[i] + words[axis] if state.relative_xyz else words[axis]
        e = state.e
        if "E" in words:
            e = e + words["E"] if state.relative_e else words["E"]
        # Arcs (G2/G3) are taken as their chord: PrusaSlicer 2.5 writes none by default.
        if e > state.e + 1e-9 and np.any(target[:2] != state.pos[:2]):
            moves.append((*state.pos, *target, state.width, state.height, state.kind))
        state.pos, state.e = target, e


def parse_gcode(text: str) -> Toolpaths:
    """The extruding moves of G-code ``text``: moves where E advances and X or Y changes.

    Travels, retractions, Z hops and wipes (E does not advance) are dropped. Width and height
    come from the last ;WIDTH: and ;HEIGHT: comments (NaN before any), the feature type from
    the last ;TYPE:.
    """
    state, moves, types = _State(), [], []
    for raw in text.splitlines():
        code, _, comment = raw.partition(";")
        if comment and not code.strip():
            _comment(state, comment, types)
        if code.strip():
            _command(state, code, moves)
    a = np.asarray(moves, dtype=np.float64).reshape(-1, 9)
    return Toolpaths(start=a[:, 0:3], end=a[:, 3:6], width=a[:, 6], height=a[:, 7],
                     kind=a[:, 8].astype(np.int64), types=tuple(types))


def gcode_settings(text: str, keys=("layer_height", "first_layer_height", "extrusion_width",
                                    "external_perimeter_extrusion_width", "perimeters",
                                    "nozzle_diameter", "fill_density", "top_solid_layers",
                                    "support_material")) -> dict:
    """The slicer's settings as the G-code's closing ``; key = value`` block records them."""
    found = {}
    for match in re.finditer(r"^; (\w+) = (.*)$", text[-200_000:], re.MULTILINE):
        if match.group(1) in keys:
            found[match.group(1)] = match.group(2).strip()
    return found


#: Angles (degrees) of the points on each half-round side of a bead's cross-section: three
#: facets per side, enough for the shading of a ridge a few pixels wide.
_SIDE_ANGLES = np.radians([-90.0, -30.0, 30.0, 90.0])


def _section(paths: Toolpaths) -> np.ndarray:
    """(n, 8, 2) cross-section of each bead: (across, up) offsets from the nozzle's path."""
    r = 0.5 * paths.height[:, None]
    flat = np.maximum(0.5 * paths.width[:, None] - r, 0.0)
    cos, sin = np.cos(_SIDE_ANGLES)[None], np.sin(_SIDE_ANGLES)[None]
    right = np.stack([flat + r * cos, -r + r * sin], axis=-1)
    left = np.stack([-(flat + r * cos[:, ::-1]), -r + r * sin[:, ::-1]], axis=-1)
    return np.concatenate([right, left], axis=1)  # counter-clockwise seen against the path


def _faces(n: int) -> np.ndarray:
    """Triangles of n tubes of 8 + 8 vertices (start ring, end ring), outward facing."""
    k = np.arange(8)
    a, b = k, (k + 1) % 8
    sides = np.concatenate([np.stack([a, 8 + a, b], 1), np.stack([b, 8 + a, 8 + b], 1)])
    fan = np.stack([np.zeros(6, int), np.arange(2, 8), np.arange(1, 7)], 1)
    one = np.concatenate([sides, fan[:, [0, 2, 1]], fan + 8])
    return (one[None] + 16 * np.arange(n)[:, None, None]).reshape(-1, 3)


def bead_mesh(paths: Toolpaths) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (16 n, 3), faces (28 n, 3)): one closed tube per extrusion, in the printer's
    axes. Beads overlap their neighbours as printed plastic fuses; the union is not taken
    (a path tracer only sees the outer surface)."""
    d = paths.end - paths.start
    d[:, 2] = 0.0
    length = np.linalg.norm(d, axis=1, keepdims=True)
    d = d / np.where(length > 0, length, 1.0)
    across = np.stack([d[:, 1], -d[:, 0], np.zeros(len(d))], axis=1)  # right of the path
    section = _section(paths)
    offsets = (section[..., 0:1] * across[:, None] +
               section[..., 1:2] * np.array([0.0, 0.0, 1.0]))
    rings = np.concatenate([paths.start[:, None] + offsets, paths.end[:, None] + offsets], 1)
    return rings.reshape(-1, 3), _faces(len(paths))
