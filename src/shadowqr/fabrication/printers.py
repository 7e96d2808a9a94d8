"""Printers and print orientation: the layer height and line width that turn the ideal mesh
into the surface a user gets, and which way of the model points up on the bed."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..errors import OptionError


@dataclass(frozen=True)
class PrintProfile:
    """What a printer makes of a surface (mm)."""

    name: str
    layer_mm: float
    """Layer height: a surface not parallel or perpendicular to the layers is a staircase of
    this step."""
    line_mm: float
    """Extrusion line width (FDM) or pixel size (resin): steps across a layer are rounded to it."""
    min_feature_mm: float
    """Smallest wall, ridge or step it makes reliably."""
    words: str = ""

    def to_dict(self) -> dict:
        return {"printer": self.name, "layer_mm": self.layer_mm, "line_mm": self.line_mm,
                "min_feature_mm": self.min_feature_mm, "words": self.words}


#: The printers ``--printer`` names (docs/materials.md): an ordinary FDM printer at its usual
#: settings, the same at fine settings, and a resin (MSLA) printer.
PRINTERS = {p.name: p for p in (
    PrintProfile("fdm", 0.20, 0.45, 0.45, "an FDM printer, 0.2 mm layers, 0.45 mm lines"),
    PrintProfile("fdm-fine", 0.10, 0.40, 0.40, "an FDM printer, 0.1 mm layers, 0.4 mm lines"),
    PrintProfile("resin", 0.05, 0.05, 0.30, "a resin (MSLA) printer, 0.05 mm layers"),
)}

#: The model's axes ``--print-up`` may name.
AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0),
        "+z": (0, 0, 1), "-z": (0, 0, -1)}


def print_profile(name: str, layer_mm: float | None = None,
                  line_mm: float | None = None) -> PrintProfile:
    """``--printer`` with ``--layer-height`` and ``--line-width`` overriding its values."""
    key = str(name).strip().lower()
    if key not in PRINTERS:
        raise OptionError(f"--printer must be one of {', '.join(PRINTERS)}, got {name!r}")
    profile = PRINTERS[key]
    for flag, value in (("--layer-height", layer_mm), ("--line-width", line_mm)):
        if value is not None and not (isinstance(value, (int, float)) and 0 < value <= 2):
            raise OptionError(f"{flag} must be above 0 and at most 2 mm, got {value!r}")
    profile = replace(profile, layer_mm=float(layer_mm or profile.layer_mm),
                      line_mm=float(line_mm or profile.line_mm))
    if profile.layer_mm > profile.line_mm:
        raise OptionError(f"--layer-height {profile.layer_mm:g} mm is above the line width "
                          f"{profile.line_mm:g} mm: no printer lays lines thinner than they are "
                          "tall; use a layer height of about half the line width")
    return profile


def print_up(value) -> np.ndarray | None:
    """``--print-up``: None for 'auto', else the unit vector (model axes) that points up on
    the bed, from '+Z', '-X'... or 'X,Y,Z'; OptionError otherwise."""
    if value is None or (isinstance(value, str) and value.strip().lower() == "auto"):
        return None
    given = value
    if isinstance(value, str):
        text = value.strip().lower()
        if text in AXES:
            return np.asarray(AXES[text], dtype=np.float64)
        value = text.split(",")
    try:
        vector = np.asarray([float(c) for c in value], dtype=np.float64)
    except (TypeError, ValueError):
        vector = np.zeros(0)
    if vector.shape != (3,) or not np.all(np.isfinite(vector)):
        raise OptionError(f"--print-up must be auto, an axis (+X, -Y, +Z...) or a direction "
                          f"X,Y,Z in the model's axes, got {given!r}")
    length = float(np.linalg.norm(vector))
    if not length > 1e-9 or not math.isfinite(length):
        raise OptionError("--print-up has zero length: give the model direction that points up "
                          "on the bed, e.g. +Z or 0,0,1")
    return vector / length
