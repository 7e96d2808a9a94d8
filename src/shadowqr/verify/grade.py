"""A print-quality grade of a verification photo, the way direct-part-mark verifiers grade.

An emulation of ISO/IEC TR 29158 (AIM DPM-1-2006), itself an extension of ISO/IEC 15415, on
the simulated photo of a QR code whose module grid is known (the intended symbol is re-encoded
from the report). Each parameter is graded 0-4; the overall grade is the lowest:

- decode: 4 when a decoder read the payload, else 0;
- cell contrast CC = (ML - MD) / ML of the light and dark lobes of the module-centre
  reflectances, split by Otsu's threshold (4 >= 30 %, 3 >= 25 %, 2 >= 20 %, 1 >= 15 %);
- minimum reflectance: ML as a fraction of a 100 % diffuse white reference under the same light
  (pass >= 5 %: 4, else 0, the 2011 report's pass/fail);
- cell modulation: each module's margin from the threshold T2 = (ML + MD) / 2 relative to its
  lobe's mean, graded 4 >= 0.50 ... 1 >= 0.20; with ISO/IEC 15415's error-correction overlay
  (codewords whose weakest module grades below a level count as erasures at that level);
- unused error correction UEC = 1 - 2 E / (d - p) of each Reed-Solomon block, the lowest block
  counts (4 >= 62 %, 3 >= 50 %, 2 >= 37 %, 1 >= 25 %);
- fixed pattern damage: modules of the finder patterns (with separators), timing patterns and
  alignment patterns sampled on the wrong side of T2, with the same modulation overlay.

Module centres are sampled through a round aperture of 0.8 and of 0.5 module; the better grade
is kept (TR 29158 grades at both apertures). See docs/method/verification.md, "Grade".
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from ..code import qr
from ..datatypes import ModuleGrid

__all__ = ["STANDARD", "APERTURES_MODULES", "Calibration", "Parameter", "Grade", "grade_photo",
           "grade_render", "intended_symbol"]

STANDARD = ("emulation of ISO/IEC TR 29158 (AIM DPM-1-2006) on a simulated image, "
            "not a certified grade")
#: Aperture diameters (modules) the module centres are sampled with; the better grade is kept.
APERTURES_MODULES = (0.8, 0.5)
#: Lowest value of grades 4, 3, 2, 1 (TR 29158 cell contrast).
CC_LIMITS = (0.30, 0.25, 0.20, 0.15)
#: Lowest value of grades 4, 3, 2, 1 (ISO/IEC 15415 modulation, TR 29158 cell modulation).
CM_LIMITS = (0.50, 0.40, 0.30, 0.20)
#: Lowest value of grades 4, 3, 2, 1 (ISO/IEC 15415 unused error correction).
UEC_LIMITS = (0.62, 0.50, 0.37, 0.25)
#: TR 29158 (2011) minimum reflectance: pass (4) at or above this fraction, else 0.
MIN_REFLECTANCE = 0.05
#: Most damaged modules a finder or alignment pattern may have for grades 4, 3, 2, 1.
PATTERN_DAMAGE = (0, 1, 2, 3)
#: Largest damaged fraction of the timing patterns for grades 4, 3, 2, 1.
TIMING_DAMAGE = (0.0, 0.07, 0.11, 0.14)
#: ISO/IEC 18004 Table 9 (note a): misdecode-protection codewords p of the small symbols.
_MISDECODE = {(1, "L"): 3, (1, "M"): 2, (1, "Q"): 1, (1, "H"): 1, (2, "L"): 2, (3, "L"): 1}


@dataclass(frozen=True)
class Calibration:
    """How a photo's grey levels map to reflectance (TR 29158 calibrates against a card of
    known reflectance; here the reference is computed)."""

    tone: Callable[[np.ndarray], np.ndarray] | None = None
    """Sensor level (0-1) -> grey (0-1) of the photo, inverted to linearise it; None = linear."""
    white_level: float = 1.0
    """Sensor level a 100 % diffuse white reference would reach under the same light and
    exposure (may exceed 1: it would clip)."""

    def reflectance(self, photo: np.ndarray) -> np.ndarray:
        """(H, W) float64 reflectance (1 = the white reference) of a uint8 photo."""
        grey = np.arange(256) / 255.0
        if self.tone is None:
            linear = grey
        else:
            levels = np.linspace(0.0, 1.0, 4097)
            linear = np.interp(grey, self.tone(levels), levels)
        return (linear / float(self.white_level))[np.asarray(photo, dtype=np.uint8)]


@dataclass(frozen=True)
class Parameter:
    """One graded parameter."""

    name: str
    value: float
    grade: int
    details: tuple = ()
    """(key, JSON-ready value) pairs shown next to value and grade."""

    def as_dict(self) -> dict:
        return {"value": round(float(self.value), 4), "grade": int(self.grade),
                **dict(self.details)}


@dataclass(frozen=True)
class Grade:
    """What :func:`grade_photo` returns."""

    overall: int
    parameters: tuple[Parameter, ...]
    aperture_modules: float

    @property
    def weakest(self) -> Parameter:
        """The first parameter with the lowest grade."""
        return min(self.parameters, key=lambda p: p.grade)

    def parameter(self, name: str) -> Parameter:
        return next(p for p in self.parameters if p.name == name)

    def as_dict(self) -> dict:
        """``{"overall", "standard", "weakest", "aperture_modules", "parameters": {name:
        {"value", "grade", ...}}}``."""
        return {"overall": int(self.overall), "standard": STANDARD,
                "weakest": self.weakest.name, "aperture_modules": self.aperture_modules,
                "parameters": {p.name: p.as_dict() for p in self.parameters}}


def _graded(value, limits: tuple[float, ...]):
    """4 for ``value >= limits[0]``, ..., 1 for ``>= limits[3]``, else 0 (limits descend);
    element-wise on arrays."""
    value = np.asarray(value, dtype=np.float64)
    grade = sum((value >= limit - 1e-12).astype(np.int64) for limit in limits)
    return int(grade) if grade.ndim == 0 else grade


def _damage_grade(damaged: float, limits: tuple[float, ...]) -> int:
    """4 for ``damaged <= limits[0]``, ..., 1 for ``<= limits[3]``, else 0 (limits ascend)."""
    return int(sum(damaged <= limit + 1e-12 for limit in limits))


# -- sampling -------------------------------------------------------------------------------


def module_samples(reflectance: np.ndarray, box: tuple[int, int, int, int], modules: int,
                   aperture_modules: float) -> np.ndarray:
    """(modules, modules) mean reflectance inside a round aperture at each module centre.

    ``box`` = (row0, row1, col0, col1) pixels spans ``modules`` modules a side (the symbol and
    its quiet zone); the aperture is ``aperture_modules`` of a module across, sampled every
    half pixel with bilinear interpolation.
    """
    from scipy.ndimage import map_coordinates

    r0, r1, c0, c1 = box
    pitch = np.array([(r1 - r0) / modules, (c1 - c0) / modules])
    radius = 0.5 * aperture_modules * float(pitch.min())
    steps = np.arange(-radius, radius + 1e-9, 0.5)
    dy, dx = np.meshgrid(steps, steps, indexing="ij")
    inside = dy ** 2 + dx ** 2 <= radius ** 2 + 1e-9
    dy, dx = (dy[inside], dx[inside]) if inside.any() else (np.zeros(1), np.zeros(1))
    # Pixel k spans [k, k + 1) and map_coordinates puts its value at k: centres shift by 0.5.
    rows = r0 + (np.arange(modules) + 0.5) * pitch[0] - 0.5
    cols = c0 + (np.arange(modules) + 0.5) * pitch[1] - 0.5
    y = rows[:, None, None] + dy[None, None, :]
    x = cols[None, :, None] + dx[None, None, :]
    y, x = np.broadcast_arrays(y, x)
    values = map_coordinates(np.asarray(reflectance, dtype=np.float64), [y.ravel(), x.ravel()],
                             order=1, mode="nearest")
    return values.reshape(y.shape).mean(axis=2)


def _otsu(values: np.ndarray) -> float | None:
    """Otsu's threshold of the samples (the split of the sorted values that maximises the
    between-class variance), None when every sample is the same."""
    v = np.sort(np.asarray(values, dtype=np.float64).ravel())
    n = v.size
    if n < 2:
        return None
    k = np.arange(1, n)
    below = np.cumsum(v)[:-1]
    m0, m1 = below / k, (v.sum() - below) / (n - k)
    between = (k / n) * (1.0 - k / n) * (m0 - m1) ** 2
    between[v[1:] <= v[:-1]] = -1.0  # split only between distinct values
    if between.max() < 0.0:
        return None
    i = int(np.argmax(between))
    return 0.5 * (v[i] + v[i + 1])


@dataclass(frozen=True)
class _Lobes:
    light_mean: float
    dark_mean: float
    threshold: float
    """T2 = (ML + MD) / 2: every module is binarised against it."""


def _lobes(values: np.ndarray) -> _Lobes:
    """TR 29158's histogram of the module centres: split (T1, here Otsu's), the lobes' means
    ML and MD, and the final threshold T2 halfway between them."""
    t1 = _otsu(values)
    if t1 is None:
        mean = float(np.mean(values))
        return _Lobes(mean, mean, mean)
    light, dark = float(values[values > t1].mean()), float(values[values <= t1].mean())
    return _Lobes(light, dark, 0.5 * (light + dark))


def cell_modulation(values: np.ndarray, lobes: _Lobes) -> np.ndarray:
    """Per-module CM: (T2 - R) / (T2 - MD) below the threshold, (R - T2) / (ML - T2) above
    (TR 29158's cell modulation), at most 1; 0 when the lobes coincide."""
    t2 = lobes.threshold
    dark_span, light_span = t2 - lobes.dark_mean, lobes.light_mean - t2
    with np.errstate(divide="ignore", invalid="ignore"):
        cm = np.where(values < t2, (t2 - values) / dark_span, (values - t2) / light_span)
    return np.clip(np.nan_to_num(cm, nan=0.0, posinf=0.0, neginf=0.0), 0.0, 1.0)


# -- the parameters -------------------------------------------------------------------------


def _spare_codewords(grid: ModuleGrid) -> np.ndarray:
    """(b,) d - p of each block: its error-correction codewords less the misdecode-protection
    ones (ISO/IEC 15415's UEC denominator)."""
    return grid.block_ec_codewords - _MISDECODE.get((grid.version, grid.ecc), 0)


@dataclass(frozen=True)
class _Codewords:
    """Every codeword of the interleaved sequence (ISO/IEC 18004 7.6): its block, whether it
    was sampled wrong, and its weakest module's modulation grade."""

    block: np.ndarray
    wrong: np.ndarray
    grade: np.ndarray


def _codewords(grid: ModuleGrid, wrong_modules: np.ndarray, module_grades: np.ndarray
               ) -> _Codewords:
    """:class:`_Codewords` from the (n, n) wrongly sampled modules and modulation grades."""
    data = grid.codeword_index >= 0
    index = grid.codeword_index[data]
    block, _ = qr.interleave_order(grid.block_data_codewords, grid.block_ec_codewords)
    wrong = np.zeros(block.size, dtype=bool)
    np.logical_or.at(wrong, index, wrong_modules[data])
    grade = np.full(block.size, 4, dtype=np.int64)
    np.minimum.at(grade, index, module_grades[data])
    return _Codewords(block=block, wrong=wrong, grade=grade)


def _unused_error_correction(grid: ModuleGrid, words: _Codewords) -> Parameter:
    """UEC = 1 - 2 E / (d - p) per block (E = codewords that differ from the intended ones);
    the lowest block counts. A block past its capacity has none left (0)."""
    spare = _spare_codewords(grid)
    errors = np.bincount(words.block[words.wrong], minlength=spare.size)
    values = np.clip(1.0 - 2.0 * errors / spare, 0.0, 1.0)
    worst = float(values.min())
    return Parameter("unused_error_correction", worst, _graded(worst, UEC_LIMITS),
                     (("block_errors", errors.tolist()),
                      ("block_values", [round(float(v), 4) for v in values])))


def _overlay(grade_at_level: Callable[[int], int]) -> int:
    """ISO/IEC 15415's modulation overlay: the highest level g whose notional grade (modules
    or codewords below g counted as damaged) is at least g; else the best lower bound."""
    return max([0] + [min(g, grade_at_level(g)) for g in (1, 2, 3, 4)])


def _cell_modulation(grid: ModuleGrid, cm: np.ndarray, words: _Codewords) -> Parameter:
    """Per block, codewords whose weakest module grades below a level are erasures at that
    level (one spare codeword each, an error costs two); the lowest block counts."""
    spare = _spare_codewords(grid)
    grades = []
    for b, room in enumerate(spare):
        mine = words.block == b
        errors = int(np.count_nonzero(words.wrong & mine))

        def notional(level: int) -> int:
            weak = int(np.count_nonzero(mine & ~words.wrong & (words.grade < level)))
            return _graded(1.0 - (2.0 * errors + weak) / room, UEC_LIMITS)

        grades.append(_overlay(notional))
    data = grid.codeword_index >= 0
    counts = np.bincount(words.grade, minlength=5).tolist()
    return Parameter("cell_modulation", float(cm[data].mean()), int(min(grades)),
                     (("codewords_per_grade", counts),))


def _alignment_centres(version: int) -> list[tuple[int, int]]:
    """Centres of the alignment patterns (ISO/IEC 18004 6.3.6, Table E.1)."""
    pos = qr.alignment_positions(version)
    if not pos:
        return []
    corners = ((pos[0], pos[0]), (pos[0], pos[-1]), (pos[-1], pos[0]))
    return [(r, c) for r in pos for c in pos if (r, c) not in corners]


def _fixed_segments(grid: ModuleGrid) -> list[tuple[str, np.ndarray, tuple, bool]]:
    """(name, (n, n) mask, damage limits, limits are fractions) of each fixed pattern: the
    finder patterns with their separators (6.3.3-6.3.4), the timing patterns (6.3.5) and the
    alignment patterns (6.3.6)."""
    n = grid.size
    segments = []
    for name, rows, cols in (("finder_top_left", slice(0, 8), slice(0, 8)),
                             ("finder_top_right", slice(0, 8), slice(n - 8, n)),
                             ("finder_bottom_left", slice(n - 8, n), slice(0, 8))):
        mask = np.zeros((n, n), dtype=bool)
        mask[rows, cols] = True
        segments.append((name, mask, PATTERN_DAMAGE, False))
    for name, index in (("timing_horizontal", np.s_[6, 8:n - 8]),
                        ("timing_vertical", np.s_[8:n - 8, 6])):
        mask = np.zeros((n, n), dtype=bool)
        mask[index] = True
        segments.append((name, mask, TIMING_DAMAGE, True))
    for k, (r, c) in enumerate(_alignment_centres(grid.version)):
        mask = np.zeros((n, n), dtype=bool)
        mask[r - 2:r + 3, c - 2:c + 3] = True
        segments.append((f"alignment_{k}", mask, PATTERN_DAMAGE, False))
    return segments


def _fixed_pattern_damage(grid: ModuleGrid, wrong: np.ndarray,
                          module_grades: np.ndarray) -> Parameter:
    """Each segment graded on its damaged modules (sampled wrong, plus at each overlay level
    those whose modulation grades lower); the lowest segment counts. ``value`` = fixed-pattern
    modules sampled wrong."""
    grades, damaged_total = {}, 0
    for name, mask, limits, fraction in _fixed_segments(grid):
        size = int(mask.sum())

        def notional(level: int) -> int:
            damaged = int(np.count_nonzero(mask & (wrong | (module_grades < level))))
            return _damage_grade(damaged / size if fraction else damaged, limits)

        grades[name] = _overlay(notional)
        damaged_total += int(np.count_nonzero(mask & wrong))
    return Parameter("fixed_pattern_damage", float(damaged_total), min(grades.values()),
                     (("segments", grades),))


# -- the grade ------------------------------------------------------------------------------


def _grade_at(reflectance: np.ndarray, grid: ModuleGrid, box, aperture: float,
              decoded: bool) -> Grade:
    q, total = grid.quiet_zone, grid.total_modules
    values = module_samples(reflectance, box, total, aperture)[q:total - q, q:total - q]
    lobes = _lobes(values)
    wrong = (values < lobes.threshold) != grid.dark
    cm = cell_modulation(values, lobes)
    module_grades = _graded(cm, CM_LIMITS)
    words = _codewords(grid, wrong, module_grades)
    cc = (lobes.light_mean - lobes.dark_mean) / lobes.light_mean if lobes.light_mean > 0 else 0.0
    parameters = (
        Parameter("decode", 1.0 if decoded else 0.0, 4 if decoded else 0),
        Parameter("cell_contrast", cc, _graded(cc, CC_LIMITS),
                  (("light_mean", round(lobes.light_mean, 4)),
                   ("dark_mean", round(lobes.dark_mean, 4)))),
        Parameter("minimum_reflectance", lobes.light_mean,
                  4 if lobes.light_mean >= MIN_REFLECTANCE else 0),
        _unused_error_correction(grid, words),
        _fixed_pattern_damage(grid, wrong, module_grades),
        # Last: its overlay never grades above unused error correction, so on a tie the
        # weakest parameter named is the cause, not the consequence.
        _cell_modulation(grid, cm, words),
    )
    return Grade(overall=min(p.grade for p in parameters), parameters=parameters,
                 aperture_modules=float(aperture))


def grade_photo(photo: np.ndarray, grid: ModuleGrid, box: tuple[int, int, int, int], *,
                decoded: bool, calibration: Calibration = Calibration(),
                apertures_modules=APERTURES_MODULES) -> Grade:
    """Grade a photo of ``grid``'s symbol.

    Parameters
    ----------
    photo : (H, W) uint8 grey photo, the symbol upright and unmirrored (rows down, columns right)
    grid : the intended symbol; ``grid.quiet_zone`` modules of quiet zone surround it in ``box``
    box : (row0, row1, col0, col1) pixels of the symbol with its quiet zone
    decoded : whether a decoder read the payload from the photo (the decode parameter)
    calibration : how grey levels map to reflectance (default: linear, full scale = 100 %)
    apertures_modules : aperture diameters tried; the one with the best overall grade is kept

    Returns
    -------
    Grade: ``overall`` (0-4, the lowest parameter) and each parameter's value and grade.

    Examples
    --------
    >>> from shadowqr.code.qr import encode
    >>> grid = encode("hi", version=1, ecc="M")
    >>> photo = np.pad(np.where(grid.dark, 40, 200), 4, constant_values=200)
    >>> photo = np.kron(photo, np.ones((8, 8))).astype(np.uint8)
    >>> grade_photo(photo, grid, (0, 232, 0, 232), decoded=True).overall
    4
    """
    reflectance = calibration.reflectance(photo)
    grades = [_grade_at(reflectance, grid, box, a, decoded) for a in apertures_modules]
    return max(grades, key=lambda g: g.overall)


def intended_symbol(report: dict) -> ModuleGrid | None:
    """The report's symbol re-encoded (payload, version, ecc, mask, quiet zone), or None when
    the report lacks one of them or they do not give its ``qr.modules``."""
    from ..errors import ShadowQRError

    info = report.get("qr") or {}
    try:
        grid = qr.encode(str(report["payload"]), version=int(info["version"]),
                         ecc=str(info["ecc"]), mask=int(info["mask"]))
    except (KeyError, TypeError, ValueError, ShadowQRError):
        return None
    if grid.size != int(info.get("modules", grid.size)):
        return None
    return replace(grid, quiet_zone=int(info.get("quiet_zone_modules", 4)))


def grade_render(photo: np.ndarray, radiance: np.ndarray, report: dict, renderer, camera,
                 decoded: bool) -> Grade | None:
    """Grade the verifier's orthographic photo of the report's code (None when the report
    does not give the intended symbol, see :func:`intended_symbol`).

    The intended symbol is re-encoded from the report (payload, version, ecc, mask). The
    reflectance reference is a flat 100 % white Lambertian card under the same lights and
    exposure: radiance L_ambient + I_d sin(elevation) / pi, times the photo's exposure.

    Parameters
    ----------
    photo : (H, W) uint8 capture of ``radiance`` by ``camera``
    radiance : (H, W) float64 linear render the photo was taken of (sets the auto-exposure)
    report : report.json dict (``payload``, ``qr``)
    renderer : the :class:`~shadowqr.verify.render.Renderer` that rendered it
    camera : the :class:`~shadowqr.phone.camera.PhoneCamera` that took it
    decoded : whether a decoder read the payload
    """
    grid = intended_symbol(report)
    if grid is None:
        return None
    exposure = camera.exposure if camera.exposure is not None else camera.auto_exposure(radiance)
    settings = renderer.settings
    sine = max(0.0, float(renderer.light_direction() @ renderer.view.normal))
    white = settings.ambient_radiance + settings.directional_irradiance * sine / math.pi
    calibration = Calibration(tone=camera.tone, white_level=float(exposure) * white)
    return grade_photo(photo, grid, renderer.code_box_px(), decoded=decoded,
                       calibration=calibration)
