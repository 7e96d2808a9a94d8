"""The shaded height field as a tilted phone sees it (the scanning view the paper fixes).

A phone held off the code's normal sees the relief in parallax: a sample ``h`` mm high moves
by about ``h tan(tilt)`` in the picture, a raised edge hides what lies behind it, and the
module walls facing the phone come into view -- lit by the lamp inside black modules seen from
the lamp's side, in shadow over white modules seen from the far side. :func:`phone_view`
rasterises the surface along the tilt's lines through a perspective camera and returns the
picture rectified to the code's plane, as a decoder samples it after fitting the symbol.
The model, its limits and its agreement with the path tracer: docs/method/tilted_phone.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .heightfield import SampleGrid

__all__ = ["PhoneView", "phone_view"]


@dataclass(frozen=True)
class PhoneView:
    """Where the phone is: tilted ``tilt_deg`` off the normal toward the in-plane frame axis
    ``toward`` ((±1, 0) along u or (0, ±1) along v), its lens ``distance_mm`` from the code."""

    tilt_deg: float
    toward: tuple[int, int]
    distance_mm: float


def phone_view(shader, heights_mm: np.ndarray, lit, light_frame, view: PhoneView) -> np.ndarray:
    """(H, W) grey picture of the shaded surface ``lit`` (:class:`Images` of ``heights_mm``
    under ``light_frame``) seen from ``view``, on the sample grid of the code's plane.

    Two passes: along the tilt's lines with the tilt and the camera's perspective there, then
    along the other axis with its perspective only, on what the first pass saw."""
    l = np.asarray(light_frame, dtype=np.float64)
    l = l / np.linalg.norm(l)
    along_v = view.toward[0] == 0
    sign = view.toward[1] if along_v else view.toward[0]
    height = view.distance_mm * math.cos(math.radians(view.tilt_deg))
    seen = (_relative(np.asarray(heights_mm, dtype=np.float64)), lit.Qad, lit.ambient_occlusion)
    seen = _pass(shader, seen, l, along_v, sign, view.tilt_deg, height)
    seen = _pass(shader, seen, l, not along_v, 1, 0.0, height)
    return seen[1]


def _pass(shader, seen, l, along_v: bool, sign: int, tilt_deg: float, height_mm: float):
    """(heights, grey, occlusion) as seen along the rows (``along_v``: the columns) by a
    camera ``height_mm`` above the code's plane, tilted ``tilt_deg`` toward ``sign``."""
    def lines(a):  # the pass's lines as rows, the camera toward +column
        a = a.T if along_v else a
        return a[:, ::-1] if sign < 0 else a

    line_light = (sign * (l[1] if along_v else l[0]), l[2])
    h, g, ao = (lines(a) for a in seen)
    walls = _wall_values(shader, ao, l, line_light)
    out = _rasterise(h, np.stack([g, ao], axis=-1), walls, line_light, shader.grid,
                     tilt_deg, height_mm)
    out = [a[:, ::-1] if sign < 0 else a for a in out]
    return tuple(a.T if along_v else a for a in out)


def _relative(h: np.ndarray) -> np.ndarray:
    """Heights above their least-squares plane: the plane a decoder rectifies the symbol on."""
    rows, cols = np.indices(h.shape, dtype=np.float64)
    design = np.column_stack([np.ones(h.size), rows.ravel(), cols.ravel()])
    coef, *_ = np.linalg.lstsq(design, h.ravel(), rcond=None)
    return h - (design @ coef).reshape(h.shape)


def _wall_values(shader, ao, light_frame, line_light) -> tuple[np.ndarray, np.ndarray]:
    """Grey values of a module wall beside each sample: (facing the lamp and lit, in shadow).
    A wall sees at most half the sky, and less inside a pit: half the sample's occlusion."""
    c = shader.config
    ambient = c.ambient_lux * c.albedo * math.pi * 0.5 * ao
    lit_wall = ambient + c.directional_lux * c.albedo * abs(line_light[0])
    return shader.tone_map(lit_wall, light_frame), shader.tone_map(ambient, light_frame)


def _segments(h, values, walls, line_light, grid: SampleGrid):
    """The surface of each line as segments ``(x0, z0, v0, x1, z1, v1)`` (``v``: the value
    channels, (H, K, C)): linear within a module, flat cell tops and a vertical wall at a step
    (shading.md's occlusion surface), the wall split at its shadow line into a lit and a
    shadowed part (grey from ``walls``, occlusion from the wall's foot)."""
    s, dx = grid.samples_per_module, grid.spacing_mm
    H, W = h.shape
    x = (np.arange(W) + 0.5) * dx
    inner = np.array([i for i in range(W - 1) if (i + 1) % s], dtype=np.int64)
    b = np.arange(s, W, s)
    xb = np.broadcast_to(b * dx, (H, b.size))
    smooth = np.repeat(grid.column_continuity(h), s, axis=0)[:, :, None]
    lo_side, hi_side = h[:, b - 1], h[:, b]
    top_l = np.where(smooth[..., 0], 0.5 * (lo_side + hi_side), lo_side)
    top_r = np.where(smooth[..., 0], 0.5 * (lo_side + hi_side), hi_side)
    split = _shadow_line(h, x, b, top_l, top_r, line_light)
    rising = top_l < top_r
    foot = np.where(rising, b - 1, b)  # the sample at the wall's foot
    at_foot = np.take_along_axis(values, foot[..., None], axis=1)
    dark = np.stack([np.take_along_axis(walls[1], foot, axis=1), at_foot[..., 1]], axis=-1)
    faces_light = (np.where(rising, -line_light[0], line_light[0]) > 0)[..., None]
    upper = np.where(faces_light, np.stack([np.take_along_axis(walls[0], foot, axis=1),
                                            at_foot[..., 1]], axis=-1), dark)
    first = np.where(rising[..., None], dark, upper)   # the wall's parts, left to right
    second = np.where(rising[..., None], upper, dark)
    vl, vr = values[:, b - 1], values[:, b]
    mid_v = 0.5 * (vl + vr)
    edge_l, edge_r = np.where(smooth, mid_v, vl), np.where(smooth, mid_v, vr)
    xs = np.broadcast_to(x, (H, W))
    ends = (np.zeros((H, 1)), np.full((H, 1), W * dx))
    parts = [
        (xs[:, inner], h[:, inner], values[:, inner], xs[:, inner + 1], h[:, inner + 1],
         values[:, inner + 1]),
        (xs[:, b - 1], lo_side, vl, xb, top_l, edge_l),
        (xb, top_l, first, xb, split, first),
        (xb, split, second, xb, top_r, second),
        (xb, top_r, edge_r, xs[:, b], hi_side, vr),
        (ends[0], h[:, :1], values[:, :1], xs[:, :1], h[:, :1], values[:, :1]),
        (xs[:, -1:], h[:, -1:], values[:, -1:], ends[1], h[:, -1:], values[:, -1:]),
    ]
    return [np.concatenate([p[k] for p in parts], axis=1) for k in range(6)]


def _shadow_line(h, x, b, top_l, top_r, line_light) -> np.ndarray:
    """Height on each border's wall below which the lamp is hidden by the line's own relief
    toward the lamp (a wall not facing the lamp is split at its middle, both parts dark)."""
    lx, lz = line_light
    lo, hi = np.minimum(top_l, top_r), np.maximum(top_l, top_r)
    if abs(lx) < 1e-12:
        return 0.5 * (top_l + top_r)
    slope = lz / abs(lx)
    xb = 0.5 * (x[b - 1] + x[b])
    if lx > 0:  # lamp toward +x: what lies at or beyond the border casts the shadow
        reach = np.maximum.accumulate((h - x * slope)[:, ::-1], axis=1)[:, ::-1]
        shadow = reach[:, b] + xb * slope
    else:
        reach = np.maximum.accumulate(h + x * slope, axis=1)
        shadow = reach[:, b - 1] - xb * slope
    return np.clip(shadow, lo, hi)


def _rasterise(h, values, walls, line_light, grid: SampleGrid, tilt_deg: float,
               height_mm: float):
    """(heights, grey, occlusion) of each line at the sample centres: the front-most segment
    hit by the ray from the camera (``height_mm`` above the plane, tilted toward +x) through
    each point of the code's plane, perspective."""
    H, W = h.shape
    dx = grid.spacing_mm
    x0, z0, v0, x1, z1, v1 = _segments(h, values, walls, line_light, grid)
    cx, cz = 0.5 * W * dx + height_mm * math.tan(math.radians(tilt_deg)), height_mm

    def project(x, z):
        return cx + (x - cx) * cz / (cz - z), np.hypot(x - cx, z - cz)

    p0, r0 = project(x0, z0)
    p1, r1 = project(x1, z1)
    first = np.ceil(p0 / dx - 0.5).astype(np.int64)
    count = np.maximum(0, np.ceil(p1 / dx - 0.5).astype(np.int64) - first).ravel()
    seg = np.repeat(np.arange(count.size), count)
    j = first.ravel()[seg] + (np.arange(seg.size) - np.repeat(np.cumsum(count) - count, count))
    frac = ((j + 0.5) * dx - p0.ravel()[seg]) / np.maximum(p1 - p0, 1e-12).ravel()[seg]
    depth = r0.ravel()[seg] + frac * (r1 - r0).ravel()[seg]
    keep = (j >= 0) & (j < W)
    pixel = ((seg // x0.shape[1]) * W + j)[keep]
    order = np.lexsort((depth[keep], pixel))
    front = order[np.r_[True, pixel[order][1:] != pixel[order][:-1]]]
    hit, f = seg[keep][front], frac[keep][front][:, None]
    channels = np.concatenate([z0[..., None], v0], axis=-1).reshape(-1, 1 + values.shape[-1])
    ends = np.concatenate([z1[..., None], v1], axis=-1).reshape(-1, 1 + values.shape[-1])
    out = np.concatenate([h[..., None], values], axis=-1).reshape(H * W, -1)
    out[pixel[front]] = channels[hit] + f * (ends[hit] - channels[hit])
    # A point no segment covers keeps its own height and shade.
    out = out.reshape(H, W, -1)
    return [out[..., k] for k in range(out.shape[-1])]
