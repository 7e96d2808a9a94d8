"""In which materials a finished carving is predicted to read: the simulator's readability
checks on the same carved heights, shaded at each material's albedo."""
from __future__ import annotations

from dataclasses import replace
from typing import Iterable, Sequence

import numpy as np

from ..datatypes import ModuleGrid, ShadeConfig
from ..fabrication.materials import MATERIALS, Material
from . import readability
from .shade import Shader

__all__ = ["shade_config_for", "reads_in_material", "predicted_reads_in"]


def shade_config_for(material: Material, base: ShadeConfig = ShadeConfig()) -> ShadeConfig:
    """``base`` with the material's albedo."""
    return replace(base, albedo=material.albedo)


def reads_in_material(original_heights, carved_heights, spacing_mm: float,
                      samples_per_module: int, lights_frame: Sequence, grid: ModuleGrid,
                      material: Material, base: ShadeConfig = ShadeConfig(),
                      intended_dark: np.ndarray | None = None) -> list[bool]:
    """Does the simulated code of ``carved_heights`` read under each light of
    ``lights_frame`` (frame coordinates, toward the light) in ``material``?

    ``intended_dark`` is the plan's colours without the quiet zone (``grid.dark`` if None),
    as :func:`shadowqr.simulate.readability.readability` takes it.
    """
    shader = Shader(spacing_mm, samples_per_module, shade_config_for(material, base))
    out = []
    for light in lights_frame:
        lit = shader.images(original_heights, carved_heights, light)
        check = readability.readability(lit.Qad, grid, samples_per_module, intended_dark,
                                        always_decode=False)
        out.append(readability.failure_reason(check) is None)
    return out


def predicted_reads_in(original_heights, carved_heights, spacing_mm: float,
                       samples_per_module: int, light_frame, grid: ModuleGrid,
                       base: ShadeConfig = ShadeConfig(),
                       intended_dark: np.ndarray | None = None,
                       materials: Iterable[Material] | None = None) -> list[str]:
    """Names of the materials (the table, ``MATERIALS``, by default) in which the carving is
    predicted to read under the design light: for the report's ``material.predicted_reads_in``.
    """
    chosen = list(MATERIALS.values()) if materials is None else list(materials)
    return [m.name for m in chosen
            if reads_in_material(original_heights, carved_heights, spacing_mm,
                                 samples_per_module, [light_frame], grid, m, base,
                                 intended_dark)[0]]
