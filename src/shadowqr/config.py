"""Options of an embedding run, with their defaults and limits in one place."""
from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, field, fields, replace

from .errors import OptionError
from .datatypes import ShadeConfig
from .fabrication import materials, printers
from .fabrication.materials import Material
from .fabrication.printed import is_ideal
from .fabrication.printers import PrintProfile

METHODS = ("optimized", "initial", "engrave", "pit")
#: Alignment marks ``--mark`` can carve beside the code (``carving.mark``).
MARKS = ("none", "arrow")
#: The value that asks shadowqr to choose a setting (module size, light, turn, spot).
AUTO = "auto"
#: The smallest module size ``module_size_mm='auto'`` tries (the paper's readability floor).
AUTO_MIN_MODULE_MM = 1.2
#: The paper's §4.1 delta, kept for an ideal printer (``Options.shadow_margin``).
IDEAL_SHADOW_MARGIN_MM = 0.01
#: ... and a layered printer's, in layers (1.5 was measured too: benchmarks/results/print.md
#: read fewer FDM cases at all three elevations, docs/method/printed_surface.md).
LAYERED_SHADOW_MARGIN_LAYERS = 1.0
#: How far the phone must be able to lean (``Options.tilt_tolerance_deg``). 0: the tilt window is
#: predicted and promised, not enforced -- enforcing 5° changed carvings that read as printed in
#: white PLA into ones that did not (docs/method/tilted_phone.md).
DEFAULT_TILT_TOLERANCE_DEG = 0.0
#: Settings that may be AUTO; None means AUTO too (the older spelling).
_AUTO_FIELDS = ("light_elevation_deg", "light_azimuth_deg", "rotate_deg")
#: Command-line flag of each numeric field, for messages.
FLAGS = {"module_size_mm": "--module-size", "light_elevation_deg": "--light-elevation",
          "light_azimuth_deg": "--light-azimuth", "rotate_deg": "--rotate", "scale": "--scale",
          "elevation_margin_deg": "--light-margin", "min_feature_mm": "--min-feature",
          "min_wall_mm": "--min-wall", "depth_mm": "--depth", "alpha": "--alpha",
          "beta": "--beta", "ecc_budget": "--ecc-budget", "version": "--version",
          "mark_depth_mm": "--mark-depth", "max_height_mm": "--max-height",
          "max_depth_mm": "--max-depth",
          "mask": "--mask", "seed": "--seed", "samples_per_module": "samples_per_module",
          "wall_mm": "wall_mm", "shadow_margin_mm": "shadow_margin_mm",
          "elevation_floor_deg": "elevation_floor_deg",
          "elevation_tolerance_deg": "elevation_tolerance_deg",
          "low_light_tolerance_deg": "low_light_tolerance_deg",
          "azimuth_tolerance_deg": "--azimuth-tolerance",
          "tilt_tolerance_deg": "--tilt-tolerance",
          "layer_height_mm": "--layer-height", "line_width_mm": "--line-width"}
_INTEGERS = ("version", "mask", "seed", "samples_per_module")


def is_auto(value) -> bool:
    """``value`` asks for an automatic choice: None or the text 'auto' (any case)."""
    return value is None or (isinstance(value, str) and value.strip().lower() == AUTO)


def parse_point(value) -> tuple[float, float, float]:
    """``--at``: three finite numbers in mm, as 'X,Y,Z' text or a sequence; OptionError
    otherwise ('auto' is the caller's to test first, with ``is_auto``)."""
    if isinstance(value, str):
        parts = value.replace(" ", "").split(",")
        try:
            value = [float(p) for p in parts]
        except ValueError:
            value = ()
    try:
        point = tuple(float(c) for c in value)
    except (TypeError, ValueError):
        point = ()
    if len(point) != 3:
        raise OptionError(f"--at must be three numbers X,Y,Z in mm or 'auto', got {value!r}")
    if not all(math.isfinite(c) for c in point):
        raise OptionError(f"--at must be three finite numbers X,Y,Z in mm, got {value!r}")
    return point


def number_or_auto(value, flag: str, what: str = "degrees"):
    """A setting given as text that is a number or 'auto' (None); non-text passes through."""
    if not isinstance(value, str):
        return value
    if is_auto(value):
        return None
    try:
        return float(value)
    except ValueError:
        raise OptionError(f"{flag} must be {what} or 'auto', got {value!r}") from None


def parse_module_size(value) -> float | str:
    """``--module-size``: millimetres, or AUTO."""
    size = number_or_auto(value, "--module-size", "millimetres")
    return AUTO if size is None else size


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@dataclass(frozen=True)
class Options:
    """Everything ``shadowqr.embed`` can be told, in millimetres and degrees."""

    module_size_mm: float | str = 1.5
    """Side of one QR module on the surface (the paper's readability floor is 1.2 mm), or
    'auto': the largest that fits the spot (see ``placement.largest_module_size``)."""
    ecc: str = "M"
    """Reed-Solomon level: L, M, Q or H."""
    version: int | None = None
    """QR version 1-40; None picks the smallest that holds the payload."""
    mask: int | None = None
    """QR mask pattern 0-7; None lets segno choose (ISO/IEC 18004 7.8.3 penalty rules)."""
    light_elevation_deg: float | str | None = None
    """Angle of the light above the tangent plane; None or 'auto' = automatic (see below)."""
    light_azimuth_deg: float | str | None = None
    """In-plane light direction (0 = reference right, 90 = reference up, counter-clockwise as
    seen from outside); None or 'auto' = the direction needing the lowest elevation."""
    rotate_deg: float | str | None = None
    """Turns the code on the surface in steps of 90° (the light stays where it is); None picks
    the quarter turn whose finder patterns need the least carving (the quiet zone cannot be
    raised, so runs that start at it cannot use outward carving)."""
    scale: float = 1.0
    """Applied to the input mesh first, for models not drawn in millimetres."""
    samples_per_module: int = 5
    """Height-field samples along each module side (>= 5, the paper's 5 x 5)."""
    wall_mm: float = 0.02
    """Horizontal width of the near-vertical walls between modules."""
    shadow_margin_mm: float | None = None
    """Delta of §4.1: black samples sit this far below the shadow line (None: 0.01 mm on an
    ideal printer, one layer on a layered one; see ``shadow_margin``)."""
    elevation_margin_deg: float = 7.0
    """Auto elevation = minimal elevation (every white module lit) + this margin ..."""
    elevation_floor_deg: float = 12.0
    """... but never below this, so white modules are bright enough to read."""
    elevation_tolerance_deg: float = 2.75
    """Black modules stay in shadow for lights up to this much above the design elevation
    (the verification's +2.5° and a quarter degree to spare)."""
    low_light_tolerance_deg: float = 3.0
    """Outward carving never shadows the next module's centre for lights this much below the
    design elevation."""
    azimuth_tolerance_deg: float = 10.0
    """The code must also read with the lamp turned this far about the surface normal either
    way (a hand-held lamp is rarely aimed better than 10°): carved for it and checked there."""
    tilt_tolerance_deg: float = DEFAULT_TILT_TOLERANCE_DEG
    """The code must also read with the phone tilted this far off the normal toward the lamp,
    away from it and sideways (simulated through the guide's phone at its distance)."""

    min_feature_mm: float = 0.3
    """Smallest step, wall or ridge the printer makes (0.3 resin; about 0.8 for FDM)."""
    min_wall_mm: float = 0.8
    """Material the inward carving must leave behind it (thin shells, hollow parts)."""
    max_height_mm: float = 1.5
    """Outward carving rises at most this far above the original surface (a raised block of
    several millimetres shows on any part)."""
    max_depth_mm: float | None = None
    """Inward carving cuts at most this deep (None: only ``min_wall_mm`` bounds it)."""
    method: str = "optimized"
    """'optimized' (paper §5), 'initial' (the §4.1 carving only), or a baseline: 'engrave'
    (black modules sunk by depth_mm) or 'pit' (self-shadow pits, Peng et al. 2019)."""
    depth_mm: float = 1.0
    """Engraving depth of ``method='engrave'`` (every black module sunk this far)."""
    mark: str = "none"
    """'arrow' also carves a small, shallow arrow beside the code, outside its quiet zone,
    pointing toward the lamp (``carving.mark``); 'none' carves the code only."""
    mark_depth_mm: float = 0.3
    """How deep the arrow of ``mark='arrow'`` is engraved."""
    alpha: float = 0.5
    """Weight of visual disparity in eq. 5."""
    beta: float = 0.5
    """Weight of mean carving depth in eq. 5."""
    ecc_budget: float = 0.5
    """Share of each Reed-Solomon block's correction capacity module flips may spend."""
    write_unreadable: bool = False
    """Write the result even when the checks say it will not decode (or that the light is
    below what the spot needs, or that the carving cuts into the --min-wall reserve)."""
    seed: int = 0
    """Seed for every random choice, so runs are reproducible."""
    material: str | float = "pla-grey"
    """What the part is printed in (``fabrication.materials.MATERIALS``: resin-grey,
    pla-white, ...) or an albedo in (0, 1) for a matte surface; the light simulator, the
    verifier and ``shade.albedo`` follow it."""
    printer: str = "fdm"
    """What prints it (``fabrication.printers.PRINTERS``: fdm, fdm-fine, resin)."""
    layer_height_mm: float | None = None
    """The printer's layer height, if not its profile's."""
    line_width_mm: float | None = None
    """The printer's line width, if not its profile's."""
    print_up: str | tuple = "auto"
    """The model direction that points up on the bed: 'auto', an axis ('+Z', '-X'...) or a
    direction (x, y, z) in the model's axes."""
    shade: ShadeConfig = field(default_factory=ShadeConfig)

    def __post_init__(self):
        # 'auto' and None mean the same for the automatic settings; None is what the stages
        # test. The module size keeps AUTO until the spot is known (``embed`` resolves it).
        for name in _AUTO_FIELDS:
            if is_auto(getattr(self, name)):
                object.__setattr__(self, name, None)
        if isinstance(self.module_size_mm, str) and is_auto(self.module_size_mm):
            object.__setattr__(self, "module_size_mm", AUTO)
        self.validate()
        if isinstance(self.print_up, list):
            object.__setattr__(self, "print_up", tuple(self.print_up))
        # The material is the one source of the albedo every stage shades with.
        if self.shade.albedo != self.surface.albedo:
            object.__setattr__(self, "shade", replace(self.shade, albedo=self.surface.albedo))

    @property
    def surface(self) -> Material:
        """The printed material (``material``, resolved)."""
        return materials.material(self.material)

    @property
    def print_profile(self) -> PrintProfile:
        """The printer (``printer`` with ``layer_height_mm`` and ``line_width_mm``)."""
        return printers.print_profile(self.printer, self.layer_height_mm, self.line_width_mm)

    @property
    def shadow_margin(self) -> float:
        """The shadow margin carved (mm): ``shadow_margin_mm``, or by default 0.01 mm for an
        ideal printer and ``LAYERED_SHADOW_MARGIN_LAYERS`` layers for a layered one (a printed
        rim is rounded by its bead and moved by up to half a layer by the slicing, so the
        shadow line must clear it; the share is measured: docs/method/printed_surface.md)."""
        if self.shadow_margin_mm is not None:
            return float(self.shadow_margin_mm)
        profile = self.print_profile
        if is_ideal(profile):
            return IDEAL_SHADOW_MARGIN_MM
        return LAYERED_SHADOW_MARGIN_LAYERS * float(profile.layer_mm)

    @property
    def up_model(self):
        """(3,) unit vector, model axes, that points up on the bed; None for 'auto'."""
        return printers.print_up(self.print_up)

    @property
    def module_size_auto(self) -> bool:
        return self.module_size_mm == AUTO

    def validate(self) -> "Options":
        """Raise OptionError for out-of-range values; return self. Construction runs it (an
        Options that exists is valid), so callers need not."""
        self._check_types()
        if self.module_size_auto:
            # The smallest size 'auto' tries must pass every size-dependent check.
            replace(self, module_size_mm=AUTO_MIN_MODULE_MM)
            return self
        if not (self.module_size_mm > 0) or self.module_size_mm > 100:
            raise OptionError(f"--module-size must be between 0 and 100 mm, got {self.module_size_mm}")
        if self.ecc not in ("L", "M", "Q", "H"):
            raise OptionError(f"--ecc must be one of L, M, Q, H, got {self.ecc!r}")
        if self.version is not None and not 1 <= int(self.version) <= 40:
            raise OptionError(f"--version must be 1-40, got {self.version}")
        self._check_elevation()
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
        if self.light_azimuth_deg is not None and not math.isfinite(self.light_azimuth_deg):
            raise OptionError(f"--light-azimuth must be a finite angle in degrees, got "
                              f"{self.light_azimuth_deg}")
        if not 0 < self.depth_mm <= 100:
            raise OptionError(f"--depth must be between 0 and 100 mm, got {self.depth_mm}")
        if self.mark not in MARKS:
            raise OptionError(f"--mark must be one of {', '.join(MARKS)}, got {self.mark!r}")
        if not 0 < self.mark_depth_mm <= 5:
            raise OptionError(f"--mark-depth must be between 0 and 5 mm, got "
                              f"{self.mark_depth_mm}")
        if not self.min_wall_mm >= 0:
            raise OptionError(f"--min-wall must be zero or more mm, got {self.min_wall_mm}")
        if not 0 <= self.max_height_mm <= 100:
            raise OptionError(f"--max-height is how far the carving may rise above the surface, "
                              f"0-100 mm; got {self.max_height_mm:g}")
        if self.max_depth_mm is not None and not 0 < self.max_depth_mm <= 100:
            raise OptionError(f"--max-depth is how deep the carving may cut, above 0 and at most "
                              f"100 mm; got {self.max_depth_mm:g}")
        if self.shadow_margin_mm is not None and not 0 <= self.shadow_margin_mm <= 1:
            raise OptionError(f"shadow_margin_mm is how far black samples sit below the shadow "
                              f"line, 0-1 mm (None: by printer); got {self.shadow_margin_mm:g}")
        if not 0 <= self.elevation_margin_deg <= 45:
            raise OptionError(f"--light-margin must be 0-45 degrees, got "
                              f"{self.elevation_margin_deg}")
        if not 0 <= self.azimuth_tolerance_deg <= 30:
            raise OptionError(f"--azimuth-tolerance is how far the lamp may be turned about the "
                              f"surface normal, 0-30 degrees; got {self.azimuth_tolerance_deg:g}: "
                              "use about 10 for a hand-held lamp")
        if not 0 <= self.tilt_tolerance_deg <= 30:
            raise OptionError(f"--tilt-tolerance is how far the phone may lean off the code's "
                              f"normal, 0-30 degrees; got {self.tilt_tolerance_deg:g}: use "
                              f"5 for a hand-held phone")
        if not (0 < self.scale < math.inf):
            raise OptionError(f"--scale must be a positive number, got {self.scale}")
        self.surface, self.print_profile, self.up_model    # each raises its own OptionError
        return self

    def _check_types(self) -> None:
        """Every numeric setting is a number (or 'auto' where allowed): a string or a list
        here would otherwise fail later as a TypeError far from its cause."""
        for item in fields(self):
            name, value = item.name, getattr(self, item.name)
            if name not in FLAGS or value is None or (name == "module_size_mm" and value == AUTO):
                continue
            if name in _INTEGERS:
                if not (_is_number(value) and float(value).is_integer()):
                    raise OptionError(f"{FLAGS[name]} must be a whole number, got {value!r}")
            elif not _is_number(value):
                auto = " or 'auto'" if name in _AUTO_FIELDS or name == "module_size_mm" else ""
                raise OptionError(f"{FLAGS[name]} must be a number{auto}, got {value!r}")
        if not isinstance(self.ecc, str):
            raise OptionError(f"--ecc must be one of L, M, Q, H, got {self.ecc!r}")
        if not isinstance(self.shade, ShadeConfig):
            raise OptionError(f"shade must be a ShadeConfig, got {type(self.shade).__name__}")

    def _check_elevation(self) -> None:
        e = self.light_elevation_deg
        if e is None:
            return
        if not math.isfinite(e) or e >= 90:
            raise OptionError(f"--light-elevation is the lamp's angle above the code's surface, "
                              f"between 0 and 90 degrees (90 is straight above, which casts no "
                              f"shadows); got {e:g}: use about 12-30, or 'auto'")
        if e <= 0:
            raise OptionError(f"--light-elevation must be above 0 degrees (a lamp at or below the "
                              f"surface casts no shadows on it); got {e:g}: use about 12-30, or "
                              "'auto'")

    def to_dict(self) -> dict:
        return asdict(self)


def options_with(options: Options | None = None, overrides: dict | None = None) -> Options:
    """``options`` (default ``Options()``) with the keyword ``overrides`` replacing single
    fields; an unknown keyword or a value out of range is an OptionError."""
    if options is not None and not isinstance(options, Options):
        raise OptionError(f"options must be a shadowqr.Options, got {type(options).__name__}; "
                          "or pass the settings as keywords")
    try:
        return replace(options or Options(), **(overrides or {}))
    except TypeError as exc:
        known = ", ".join(f.name for f in fields(Options))
        raise OptionError(f"{exc}; the options are: {known}") from None
