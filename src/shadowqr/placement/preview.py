"""Spot previews: the model from two or three sides with the candidate regions marked."""
from __future__ import annotations

import io
import math

import numpy as np

from ..io.meshes import atomic_write_bytes
from ..surface import orient
from ..surface.model import prepare
from .filters import parse_side

_COLOURS = [(230, 25, 75), (245, 130, 48), (255, 200, 0), (60, 180, 75), (0, 130, 200),
            (145, 30, 180), (70, 240, 240), (240, 50, 230), (128, 128, 0), (0, 128, 128)]


def preview_spots(mesh, spots: list[dict], path, *, scale: float = 1.0, views=None,
                  pixels: int = 420) -> list[str]:
    """Write a PNG of the model from two or three sides with the spots' regions marked.

    Each region is tinted in its rank's colour with a bold outline, on the surface itself (hidden
    parts stay hidden), and numbered by rank at its centre. Views are picked among the six axis
    directions so that every spot faces at least one of them where possible (``views`` forces
    them: names like ``'-y'``, the direction the camera looks from).

    Returns the names of the views drawn.
    """
    from PIL import Image, ImageDraw

    model = prepare(mesh, scale).mesh
    chosen = _choose_views(spots, views)
    font = _font(max(14, pixels // 18))
    small = _font(max(11, pixels // 30))
    panels = []
    for name in chosen:
        image, centres = _render_view(model, spots, _view_direction(name), pixels)
        panel = Image.fromarray(image)
        draw = ImageDraw.Draw(panel)
        for rank, (x, y) in centres.items():
            colour = _COLOURS[(rank - 1) % len(_COLOURS)]
            r = max(10, pixels // 28)
            draw.ellipse((x - r, y - r, x + r, y + r), fill=(255, 255, 255), outline=colour,
                         width=3)
            draw.text((x, y), str(rank), fill=(0, 0, 0), font=font, anchor="mm")
        panels.append((name, panel))
    legend_rows = max(1, len(spots))
    line = max(16, pixels // 22)
    title = max(16, pixels // 24)
    width = sum(p.width for _, p in panels) + 10 * (len(panels) + 1)
    tallest = max(p.height for _, p in panels)
    height = 10 + title + tallest + 20 + line * (legend_rows + 1)
    sheet = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    x = 10
    for name, panel in panels:
        draw.text((x, 8), f"seen from {name}", fill=(30, 30, 30), font=small)
        sheet.paste(panel, (x, 10 + title))
        x += panel.width + 10
    y = 10 + title + tallest + 20
    legend = _font(max(12, pixels // 28))
    draw.text((10, y), "rank: centre (mm), facing, min light elevation, predicted mean depth "
                       "(initial carving), score (lower is better)", fill=(0, 0, 0), font=legend)
    for i, spot in enumerate(spots):
        rank = spot.get("rank", i + 1)
        colour = _COLOURS[(rank - 1) % len(_COLOURS)]
        yy = y + line * (i + 1)
        draw.rectangle((10, yy + 2, 10 + line - 4, yy + line - 2), fill=colour)
        at = ", ".join(f"{c:.1f}" for c in spot["at"])
        normal = ", ".join(f"{c:+.2f}" for c in spot["normal"])
        draw.text((10 + line + 4, yy), f"{rank}: ({at})  N ({normal})  "
                  f"{spot.get('min_elevation_deg', float('nan')):.1f}°  "
                  f"{spot.get('predicted_mean_depth_mm', float('nan')):.2f} mm  "
                  f"score {spot.get('score', float('nan')):.1f}", fill=(0, 0, 0), font=legend)
    buffer = io.BytesIO()
    sheet.save(buffer, format="PNG")
    atomic_write_bytes(path, buffer.getvalue())
    return chosen


_VIEW_ORDER = ("-y", "+x", "+y", "-x", "+z", "-z")


def _view_direction(name: str) -> np.ndarray:
    """'-y' (the camera on the -y side) -> the direction it looks along (+y)."""
    return -parse_side(name)


def _choose_views(spots, views) -> list[str]:
    if views:
        return [str(v) for v in views]
    chosen = []
    uncovered = list(range(len(spots)))
    while uncovered and len(chosen) < 3:
        # The view that sees the uncovered spots most squarely (sum of their cosines).
        best, best_cover, best_sum = None, [], 0.0
        for name in _VIEW_ORDER:
            if name in chosen:
                continue
            d = _view_direction(name)
            facing = {i: -(np.asarray(spots[i]["normal"]) @ d) for i in uncovered}
            cover = [i for i, c in facing.items() if c > 0.35]
            total = sum(facing[i] for i in cover)
            if total > best_sum + 1e-9:
                best, best_cover, best_sum = name, cover, total
        if best is None:
            break
        chosen.append(best)
        uncovered = [i for i in uncovered if i not in best_cover]
    for name in _VIEW_ORDER:
        if len(chosen) >= 3:
            break
        if name not in chosen:
            chosen.append(name)
    # Side views read best left to right in the usual order.
    return sorted(chosen, key=_VIEW_ORDER.index)


def _render_view(model, spots, d, pixels: int):
    """(H, W, 3) uint8 orthographic ray-cast shading looking along ``d``, spots tinted; and
    {rank: (x, y)} pixel centres of the spots visible in this view."""
    up = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    right = np.cross(d, up)
    right /= np.linalg.norm(right)
    up = np.cross(right, d)
    corners = np.array([[x, y, z] for x in model.bounds[:, 0] for y in model.bounds[:, 1]
                        for z in model.bounds[:, 2]])
    pr, pu = corners @ right, corners @ up
    pad = 0.04 * max(np.ptp(pr), np.ptp(pu))
    r0, r1, u0, u1 = pr.min() - pad, pr.max() + pad, pu.min() - pad, pu.max() + pad
    size = max(r1 - r0, u1 - u0) / pixels
    w, h = int(math.ceil((r1 - r0) / size)), int(math.ceil((u1 - u0) / size))
    cols, rows = np.meshgrid(np.arange(w), np.arange(h))
    px = r0 + (cols.ravel() + 0.5) * size
    py = u1 - (rows.ravel() + 0.5) * size
    back = (corners @ d).min() - 1.0
    origins = px[:, None] * right + py[:, None] * up + back * d
    faces, rays, where = model.ray.intersects_id(origins, np.repeat(d[None], len(origins), 0),
                                                 multiple_hits=False, return_locations=True)
    image = np.full((h * w, 3), 255.0)
    normals = model.face_normals[faces]
    key = -d + 0.45 * up - 0.3 * right
    key /= np.linalg.norm(key)
    shade = 0.25 + 0.75 * np.clip(normals @ key, 0.0, 1.0)
    image[rays] = (shade[:, None] * np.array([205.0, 205.0, 210.0]))
    # Outlines where the depth jumps (silhouettes, steps such as lettering) make flat CAD
    # faces legible.
    depth = np.full(h * w, np.nan)
    depth[rays] = (where - origins[rays]) @ d
    depth = depth.reshape(h, w)
    # A jump is more than the surface's own slope explains (plus three pixels' worth).
    c = np.clip(np.abs(normals @ d), 0.05, 1.0)
    slope = np.zeros(h * w)
    slope[rays] = np.sqrt(1.0 - c ** 2) / c
    slope = slope.reshape(h, w)
    jump = np.zeros((h, w), dtype=bool)
    with np.errstate(invalid="ignore"):
        dx = ~(np.abs(np.diff(depth, axis=1))
               <= size * (np.maximum(slope[:, 1:], slope[:, :-1]) + 3.0))
        dy = ~(np.abs(np.diff(depth, axis=0))
               <= size * (np.maximum(slope[1:, :], slope[:-1, :]) + 3.0))
    hit = np.isfinite(depth)
    dx &= hit[:, 1:] | hit[:, :-1]
    dy &= hit[1:, :] | hit[:-1, :]
    jump[:, 1:] |= dx
    jump[1:, :] |= dy
    image.reshape(h, w, 3)[jump] *= 0.45
    centres = {}
    for i in reversed(range(len(spots))):      # rank 1 drawn last, on top
        spot = spots[i]
        rank = spot.get("rank", i + 1)
        colour = np.array(_COLOURS[(rank - 1) % len(_COLOURS)], dtype=np.float64)
        at = np.asarray(spot["at"], dtype=np.float64)
        n = np.asarray(spot["normal"], dtype=np.float64)
        if "u" in spot and "v" in spot:
            u, v = np.asarray(spot["u"]), np.asarray(spot["v"])
        else:
            u, v = orient.reference_axes(n)
        half = 0.5 * float(spot.get("region_size_mm", 40.0))
        offset = where - at
        x, y, z = offset @ u, offset @ v, offset @ n
        border = max(0.06 * half, 1.2 * size)
        near = (np.abs(z) <= max(0.4 * half, 3.0)) & (normals @ n > 0.0)
        inside = near & (np.maximum(np.abs(x), np.abs(y)) <= half)
        edge = inside & (np.maximum(np.abs(x), np.abs(y)) >= half - border)
        fill = inside & ~edge
        image[rays[fill]] = 0.55 * image[rays[fill]] + 0.45 * colour
        image[rays[edge]] = colour
        if -(n @ d) > 0.35 and inside.any():
            centre = rays[inside][np.argmin(np.hypot(x[inside], y[inside]))]
            centres[rank] = (int(centre % w), int(centre // w))
    return np.clip(image, 0, 255).astype(np.uint8).reshape(h, w, 3), centres


def _font(size: int):
    from PIL import ImageFont
    try:
        return ImageFont.load_default(size=size)
    except TypeError:          # Pillow < 10.1: a fixed bitmap font
        return ImageFont.load_default()
