"""Light that bounces on inside pits, and the gloss coat of a plastic: what eq. 3 leaves out.

Eq. 1 counts an occluded direction as black. In a bright material it is a wall sending back
``rho`` of its light, so the floor of a pit (a black module) turns grey. The model is a
two-surface radiosity balance per sample (the floor point and the walls it sees), solved in
closed form; a glossy coat passes less diffuse light at grazing incidence (1 - Fresnel). Both
are described, with their check against the path tracer, in docs/method/shading.md
("Inter-reflection" and "Gloss").
"""
from __future__ import annotations

import functools
import math

import numpy as np

__all__ = ["cavity", "fresnel", "coat_factor", "lux_terms"]


def cavity(oa, albedo: float) -> tuple[np.ndarray, np.ndarray]:
    """Ambient term with inter-reflection and the multi-bounce denominator.

    A sample sees the sky in the cosine-weighted fraction ``O`` of its hemisphere and walls in
    ``1 - O``; the walls are taken to see half its sky (a vertical wall's upper half-space)
    and the rest of the pit. Solving ``B_p = rho (E_p + (1 - O) B_w)``,
    ``B_w = rho (E_w + (1 - O/2) B_p)`` gives, per unit of a flat open surface's ambient,

    ``A = (O + rho (1 - O) O / 2) / D``, ``D = 1 - rho^2 (1 - O) (1 - O / 2)``;

    directional light that reaches the pit (directly or off a lit wall) is multiplied by
    ``1 / D``. ``A = O`` at ``rho = 0`` and ``A = 1`` at ``rho = 1`` (a white furnace).

    Parameters
    ----------
    oa : array_like of float in [0, 1]
        Ambient occlusion ``O_a`` (eq. 1).
    albedo : float
        rho.

    Returns
    -------
    (ambient, denominator) : float64 arrays of ``oa``'s shape.
    """
    o = np.clip(np.asarray(oa, dtype=np.float64), 0.0, 1.0)
    rho = float(albedo)
    wall = 0.5 * o
    denominator = 1.0 - rho * rho * (1.0 - o) * (1.0 - wall)
    return (o + rho * (1.0 - o) * wall) / denominator, denominator


def fresnel(cos_i, ior: float) -> np.ndarray:
    """Unpolarised Fresnel reflectance of a smooth dielectric (air -> ``ior``) at incidence
    cosine ``cos_i`` (clipped to [0, 1])."""
    c = np.clip(np.asarray(cos_i, dtype=np.float64), 0.0, 1.0)
    eta = float(ior)
    sin_t = np.sqrt(1.0 - c * c) / eta
    cos_t = np.sqrt(np.maximum(0.0, 1.0 - sin_t * sin_t))
    rs = (c - eta * cos_t) / np.maximum(c + eta * cos_t, 1e-300)
    rp = (eta * c - cos_t) / np.maximum(eta * c + cos_t, 1e-300)
    return 0.5 * (rs * rs + rp * rp)


@functools.lru_cache(maxsize=32)
def _mean_transmittance(ior: float) -> float:
    """Cosine-weighted hemispherical mean of ``1 - F``: what a uniform sky gets through."""
    mu = (np.arange(2000) + 0.5) / 2000.0  # midpoint rule in cos^2, exact weight 2 mu d mu
    c = np.sqrt(mu)
    return float(np.mean(1.0 - fresnel(c, ior)))


def coat_factor(cos_i, ior: float | None) -> np.ndarray:
    """Diffuse light through a glossy coat at incidence ``cos_i``, relative to the ambient's.

    ``(1 - F(cos_i)) / mean(1 - F)``: the factors both share (the way out to the camera, the
    coat's internal reflections) cancel in the tone mapping. 1 everywhere for a matte surface
    (``ior`` None).
    """
    c = np.asarray(cos_i, dtype=np.float64)
    if ior is None:
        return np.ones_like(c)
    return (1.0 - fresnel(c, ior)) / _mean_transmittance(float(ior))


def lux_terms(oa, config) -> tuple[np.ndarray, np.ndarray]:
    """``(ambient, scale)`` with ``I = ambient + scale * lit`` (eq. 3 with inter-reflection):
    ``ambient = I_a rho pi A`` (:func:`cavity`), or eq. 3's own ``I_a rho pi O_a`` when
    ``config.interreflection`` is off, and ``scale = I_d rho``. ``lit`` is
    :meth:`shadowqr.simulate.shade.Shader.lit_term`, whose walls' bounce carries ``1 / D``."""
    oa = np.asarray(oa, dtype=np.float64)
    rho = config.albedo
    ambient = cavity(oa, rho)[0] if config.interreflection else oa
    return config.ambient_lux * rho * math.pi * ambient, config.directional_lux * rho
