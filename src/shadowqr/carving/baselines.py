"""Baseline carvings to compare the paper's method against, neither using a directional light.

* :func:`engrave`: every black module sunk by one fixed depth along ``N`` (CAD "QR plate" tools).
* :func:`pit`: the self-shadow pits of Peng et al. 2019 ([PLL*19]), each black module deepened
  until its own walls shade it under ambient light alone.

Both give a :class:`~shadowqr.datatypes.Carving` that goes through the same simulation, checks
and mesh build as the paper's carving.
"""
from __future__ import annotations

import math

import numpy as np

from ..simulate import readability
from ..datatypes import Carving, Heightfield

__all__ = ["engrave", "pit", "pit_carving"]

#: Share of the white-module samples whose mean is the white reference of :func:`pit` (the
#: brightest 10 %, as in the symbol contrast of §5.1).
WHITE_REFERENCE_FRACTION = 0.1

#: The grey range of the tone-mapped images: ``Shader.tone_map`` maps into [0, 1], so the
#: contrast margins of :func:`pit` are absolute grey values.
GREY_RANGE = 1.0 - 0.0


def _module_array(array, field: Heightfield, name: str, dtype) -> np.ndarray:
    a = np.asarray(array, dtype=dtype)
    n = field.total_modules
    if a.shape != (n, n):
        raise ValueError(f"{name} must be ({n}, {n}) over the symbol with its quiet zone, "
                         f"got shape {a.shape}")
    return a


def pit_carving(field: Heightfield, depths_mm: np.ndarray) -> Carving:
    """Every module lowered as a whole by its own depth along ``N`` (flat floor).

    Parameters
    ----------
    field : Heightfield
    depths_mm : (N, N) array_like of float
        Depth of each module (mm, >= 0, inward), quiet zone included; 0 leaves it untouched.

    Returns
    -------
    Carving
        ``original - depth`` on every shading sample and every lattice vertex of each module.
    """
    depth = _module_array(depths_mm, field, "depths_mm", np.float64)
    if not np.all(np.isfinite(depth)) or np.any(depth < 0):
        raise ValueError("module depths must be finite and >= 0")
    s = field.samples_per_module
    sample_depth = np.repeat(np.repeat(depth, s, axis=0), s, axis=1)
    vertex_depth = np.repeat(np.repeat(depth, s + 1, axis=0), s + 1, axis=1)
    return Carving(sample_heights_mm=field.heights_mm - sample_depth,
                   vertex_heights_mm=field.vertex_heights_mm - vertex_depth)


def engrave(field: Heightfield, dark: np.ndarray, depth_mm: float) -> Carving:
    """Plain engraving: every black module sunk by ``depth_mm`` along ``N``, white untouched.

    Parameters
    ----------
    field : Heightfield
    dark : (N, N) array_like of bool
        Module colours over the full symbol with its quiet zone (``grid.padded_dark()``; the
        quiet zone is white, so it is never carved).
    depth_mm : float
        Engraving depth (mm, >= 0).

    Returns
    -------
    Carving
        ``carved = original - depth_mm`` on every sample and lattice vertex of a black module,
        ``carved = original`` elsewhere.
    """
    dark = _module_array(dark, field, "dark", bool)
    depth_mm = float(depth_mm)
    if not (math.isfinite(depth_mm) and depth_mm >= 0):
        raise ValueError(f"engraving depth must be finite and >= 0, got {depth_mm}")
    return pit_carving(field, np.where(dark, depth_mm, 0.0))


def _ambient_image(shader, heights: np.ndarray) -> np.ndarray:
    return shader.tone_map(shader.illumination(heights, None), None)


def _white_reference(image: np.ndarray, white_samples: np.ndarray) -> float:
    values = np.sort(image[white_samples])
    if values.size == 0:
        return 1.0
    k = max(1, int(round(WHITE_REFERENCE_FRACTION * values.size)))
    return float(values[-k:].mean())


def pit(field: Heightfield, dark: np.ndarray, function: np.ndarray, shader, *,
        step_mm: float = 0.05, max_depth_mm: float = 10.0, function_margin: float = 0.2,
        data_margin: float = 0.12) -> tuple[Carving, dict]:
    """Self-shadow pits of Peng et al. 2019: black modules deepened until dark under ambient light.

    Every black module is a pit along ``N`` with a flat floor and vertical walls (the shape of
    :func:`engrave`, with a depth of its own). Each round simulates the ambient image and
    deepens by ``step_mm`` every black module not yet dark enough and not yet at
    ``max_depth_mm``; every black module is re-tested each round (a deeper pit shades its
    neighbours too). A module is dark enough when its centre value
    (:func:`shadowqr.simulate.readability.module_values`) is at least ``margin * GREY_RANGE``
    below the white reference (the mean of the brightest 10 % of white-module samples).

    Parameters
    ----------
    field : Heightfield
    dark : (N, N) array_like of bool
        Module colours with the (white) quiet zone, ``grid.padded_dark()``.
    function : (N, N) array_like of bool
        Function-pattern modules (``grid.padded_function()``; the quiet zone's value is
        irrelevant, it has no black module).
    shader : shadowqr.simulate.shade.Shader
        Built for ``field``'s sample spacing and samples per module; only its ambient image
        is used (no directional light).
    step_mm : float
        Depth increment of a round (mm). Every depth is an integer multiple of it.
    max_depth_mm : float
        Cap on a module's depth (mm); it is rounded down to a multiple of ``step_mm``.
    function_margin, data_margin : float
        Required darkness below the white reference, as a fraction of the grey range, for
        function and data modules.

    Returns
    -------
    (Carving, dict)
        The carving and ``{"iterations": rounds of deepening, "unsatisfied_modules": black
        modules still not dark enough at the end (all at the cap), "max_depth_mm": the deepest
        pit carved (mm), "unsatisfied": [[row, col], ...] of those modules (full-symbol
        indices, quiet zone included)}``.
    """
    dark = _module_array(dark, field, "dark", bool)
    function = _module_array(function, field, "function", bool)
    step_mm, max_depth_mm = _checked_pit_options(field, shader, step_mm, max_depth_mm,
                                                 function_margin, data_margin)
    margin = np.where(function, float(function_margin), float(data_margin)) * GREY_RANGE
    steps, failing, iterations = _deepen_until_dark(field, shader, dark, margin, step_mm,
                                                    max_depth_mm)
    depth = steps * step_mm
    rows, cols = np.nonzero(failing)
    info = {"iterations": iterations,
            "unsatisfied_modules": int(failing.sum()),
            "max_depth_mm": round(float(depth.max()), 9) if depth.size else 0.0,
            "unsatisfied": [[int(r), int(c)] for r, c in zip(rows, cols)]}
    return pit_carving(field, depth), info


def _checked_pit_options(field: Heightfield, shader, step_mm, max_depth_mm, function_margin,
                         data_margin) -> tuple[float, float]:
    """``(step_mm, max_depth_mm)`` as floats, once every option of :func:`pit` is valid."""
    step_mm = float(step_mm)
    max_depth_mm = float(max_depth_mm)
    if not (math.isfinite(step_mm) and step_mm > 0):
        raise ValueError(f"step_mm must be positive, got {step_mm}")
    if not (math.isfinite(max_depth_mm) and max_depth_mm >= 0):
        raise ValueError(f"max_depth_mm must be finite and >= 0, got {max_depth_mm}")
    for name, value in (("function_margin", function_margin), ("data_margin", data_margin)):
        if not (math.isfinite(value) and 0 <= value <= 1):
            raise ValueError(f"{name} must be in [0, 1], got {value}")
    s = field.samples_per_module
    if shader.samples_per_module != s or not math.isclose(
            shader.spacing_mm, field.sample_spacing_mm, rel_tol=1e-9):
        raise ValueError("the shader was built for another sampling of the region "
                         f"({shader.spacing_mm} mm, {shader.samples_per_module} a module) "
                         f"than the field ({field.sample_spacing_mm} mm, {s} a module)")
    return step_mm, max_depth_mm


def _deepen_until_dark(field: Heightfield, shader, dark: np.ndarray, margin: np.ndarray,
                       step_mm: float, max_depth_mm: float):
    """The rounds of :func:`pit`: (N, N) depth in steps, (N, N) bool black modules still not
    dark enough, and the number of rounds that deepened a pit."""
    s = field.samples_per_module
    white_samples = np.repeat(np.repeat(~dark, s, axis=0), s, axis=1)
    max_steps = int(math.floor(max_depth_mm / step_mm + 1e-9))
    steps = np.zeros(dark.shape, dtype=np.int64)
    s_expand = np.ones((s, s), dtype=np.int64)
    iterations = 0
    while True:
        depth = steps * step_mm
        heights = field.heights_mm - np.kron(depth, s_expand)
        image = _ambient_image(shader, heights)
        reference = _white_reference(image, white_samples)
        values = readability.module_values(image, s)
        failing = dark & (values > reference - margin)
        grow = failing & (steps < max_steps)
        if not grow.any():
            break
        steps[grow] += 1
        iterations += 1
    return steps, failing, iterations
