"""Options of an embedding run, with their defaults and limits in one place."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from .errors import OptionError
from .types import ShadeConfig

METHODS = ("optimized", "initial", "engrave", "pit")


@dataclass(frozen=True)
class Options:
    """Everything ``shadowqr.embed`` can be told, in millimetres and degrees."""

    module_size_mm: float = 1.5
    """Side of one QR module on the surface. The paper's readability floor is 1.2 mm."""
    ecc: str = "M"
    """Reed-Solomon level: L, M, Q or H."""
    version: int | None = None
    """QR version 1-40; None picks the smallest that holds the payload."""
    mask: int | None = None
    """QR mask pattern 0-7; None lets segno choose (ISO/IEC 18004 7.8.3 penalty rules)."""
    light_elevation_deg: float | None = None
    """Angle of the light above the tangent plane; None = auto (see below)."""
    light_azimuth_deg: float | None = None
    """In-plane light direction (0 = reference right, 90 = reference up, counter-clockwise as
    seen from outside); None = the direction needing the lowest elevation."""
    rotate_deg: float | None = None
    """Turns the code on the surface in steps of 90° (the light stays where it is); None picks
    the quarter turn whose finder patterns need the least carving (the quiet zone cannot be
    raised, so runs that start at it cannot use outward carving)."""
    scale: float = 1.0
    """Applied to the input mesh first, for models not drawn in millimetres."""
    samples_per_module: int = 5
    """Height-field samples along each module side (>= 5, the paper's 5 x 5)."""
    wall_mm: float = 0.02
    """Horizontal width of the near-vertical walls between modules."""
    shadow_margin_mm: float = 0.01
    """Delta of §4.1: black samples sit this far below the shadow line."""
    elevation_margin_deg: float = 7.0
    """Auto elevation = minimal elevation (every white module lit) + this margin ..."""
    elevation_floor_deg: float = 12.0
    """... but never below this, so white modules are bright enough to read."""
    elevation_tolerance_deg: float = 2.75
    """Black modules stay in shadow for lights up to this much above the design elevation
    (the verification's +2.5° and a quarter degree more: cut for exactly +2.5°, the simulated
    40 mm sphere v4 no longer read at +2.5°)."""
    low_light_tolerance_deg: float = 3.0
    """Outward carving never shadows the next module's centre for lights this much below the
    design elevation."""

    min_feature_mm: float = 0.3
    """Smallest step, wall or ridge the printer makes (0.3 resin; about 0.8 for FDM)."""
    min_wall_mm: float = 0.8
    """Material the inward carving must leave behind it (thin shells, hollow parts)."""
    method: str = "optimized"
    """'optimized' (paper §5), 'initial' (the §4.1 carving only), or a baseline: 'engrave'
    (black modules sunk by depth_mm) or 'pit' (self-shadow pits, Peng et al. 2019)."""
    depth_mm: float = 1.0
    """Engraving depth of ``method='engrave'`` (every black module sunk this far)."""
    alpha: float = 0.5
    """Weight of visual disparity in eq. 5."""
    beta: float = 0.5
    """Weight of mean carving depth in eq. 5."""
    ecc_budget: float = 0.5
    """Share of each Reed-Solomon block's correction capacity module flips may spend."""
    force: bool = False
    """Write the result even when the checks say it will not decode."""
    seed: int = 0
    """Seed for every random choice, so runs are reproducible."""
    shade: ShadeConfig = field(default_factory=ShadeConfig)

    def validate(self) -> "Options":
        """Raise OptionError for out-of-range values; return self."""
        if not (self.module_size_mm > 0) or self.module_size_mm > 100:
            raise OptionError(f"--module-size must be between 0 and 100 mm, got {self.module_size_mm}")
        if self.ecc not in ("L", "M", "Q", "H"):
            raise OptionError(f"--ecc must be one of L, M, Q, H, got {self.ecc!r}")
        if self.version is not None and not 1 <= int(self.version) <= 40:
            raise OptionError(f"--version must be 1-40, got {self.version}")
        if self.light_elevation_deg is not None and not 0 < self.light_elevation_deg < 90:
            raise OptionError(f"--light-elevation must be between 0 and 90 degrees (exclusive), "
                              f"got {self.light_elevation_deg}; a light at or below the surface "
                              "cannot cast the code's shadows")
        if self.samples_per_module < 5:
            raise OptionError("samples per module must be at least 5 (the paper's 5 x 5)")
        if not 0 < self.wall_mm < 0.2 * self.module_size_mm:
            raise OptionError("wall width must be positive and well below the module size")
        if self.method not in METHODS:
            raise OptionError(f"--method must be one of {', '.join(METHODS)}, got {self.method!r}")
        for name in ("alpha", "beta", "ecc_budget"):
            value = getattr(self, name)
            if not 0 <= value <= 1:
                raise OptionError(f"--{name.replace('_', '-')} must be in [0, 1], got {value}")
        if not self.min_feature_mm >= 0:
            raise OptionError(f"--min-feature must be zero or more mm, got {self.min_feature_mm}")
        if self.module_size_mm - self.wall_mm < self.min_feature_mm:
            raise OptionError(f"--module-size {self.module_size_mm} mm is below --min-feature "
                              f"{self.min_feature_mm} mm: the printer cannot make such modules; "
                              "use a larger --module-size (>= 1.2 mm reads reliably)")
        if self.light_azimuth_deg is not None and not np.isfinite(self.light_azimuth_deg):
            raise OptionError(f"--light-azimuth must be a finite angle in degrees, got "
                              f"{self.light_azimuth_deg}")
        if not 0 < self.depth_mm <= 100:
            raise OptionError(f"--depth must be between 0 and 100 mm, got {self.depth_mm}")
        if not self.min_wall_mm >= 0:
            raise OptionError(f"--min-wall must be zero or more mm, got {self.min_wall_mm}")
        if not 0 <= self.elevation_margin_deg <= 45:
            raise OptionError(f"--light-margin must be 0-45 degrees, got "
                              f"{self.elevation_margin_deg}")
        if self.scale <= 0:
            raise OptionError(f"--scale must be positive, got {self.scale}")
        return self

    def to_dict(self) -> dict:
        return asdict(self)
