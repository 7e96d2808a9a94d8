"""Materials a part is printed in: how much light their surface sends back (albedo) and how
glossy it is. The table and where its values come from are in docs/materials.md."""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

from ..errors import OptionError


@dataclass(frozen=True)
class Material:
    """A printed surface's optical behaviour, as the simulator and the path tracer use it."""

    name: str
    """The table's name, or ``albedo-0.55`` for a number given by the user."""
    albedo: float
    """Diffuse reflectance (0-1) of the surface (its colour, as a grey)."""
    roughness: float | None = None
    """GGX alpha of the glossy coat (Mitsuba ``roughplastic``), None for a matte surface."""
    ior: float = 1.5
    """Refractive index of the coat (sets how much of the light the gloss reflects)."""
    words: str = ""
    """What it is, for people ("white PLA, satin")."""

    @property
    def glossy(self) -> bool:
        return self.roughness is not None

    def to_dict(self) -> dict:
        return {"name": self.name, "albedo": self.albedo, "roughness": self.roughness,
                "ior": self.ior, "words": self.words}


#: The materials ``--material`` names. Albedo and gloss are estimates of the usual filament
#: and powder colours (docs/materials.md says where each comes from); the paper's is first.
MATERIALS = {m.name: m for m in (
    Material("resin-grey", 0.36, None, 1.5, "grey resin, matte (the paper's print)"),
    Material("pla-white", 0.80, 0.15, 1.46, "white PLA, satin"),
    Material("pla-grey", 0.30, 0.15, 1.46, "grey PLA, satin"),
    Material("pla-black", 0.05, 0.15, 1.46, "black PLA, satin"),
    Material("petg-white", 0.75, 0.08, 1.57, "white PETG, glossy"),
    Material("nylon-white", 0.75, None, 1.53, "white nylon (SLS), matte"),
)}


def material(value) -> Material:
    """``--material NAME|ALBEDO``: a table entry, or a matte surface of that albedo in (0, 1);
    OptionError naming the choices otherwise."""
    if isinstance(value, Material):
        return value
    if isinstance(value, str) and value.strip().lower() in MATERIALS:
        return MATERIALS[value.strip().lower()]
    albedo = _number(value)
    if albedo is None:
        raise OptionError(f"--material must be one of {', '.join(MATERIALS)} or an albedo "
                          f"between 0 and 1 (a matte surface), got {value!r}")
    if not 0 < albedo < 1:
        raise OptionError(f"--material {albedo:g}: an albedo is the share of light the surface "
                          "sends back, above 0 and below 1 (white PLA is about 0.8, black 0.05)")
    return Material(f"albedo-{albedo:g}", albedo, None, 1.5, f"a matte surface of albedo "
                    f"{albedo:g}")


def _number(value) -> float | None:
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        return float(value) if math.isfinite(value) else None
    try:
        number = float(str(value))
    except ValueError:
        return None
    return number if math.isfinite(number) else None
