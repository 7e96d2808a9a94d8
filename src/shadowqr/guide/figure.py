"""``scan_guide.png``: a printable picture of how to light and scan the part.

A ray-cast view of the whole model (code outlined, the lamp as an arrow at its elevation and
azimuth, the phone at its distance along the code's normal, the model's axes), the code as the
phone sees it under the lamp, a side sketch of the angles, the part on the printer's bed (when
the report has a ``print`` block, :mod:`shadowqr.guide.bed`) and the instructions in words.
Everything it says comes from the report's ``scan`` block (:mod:`shadowqr.guide.scan`).
"""
from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
import trimesh

from . import bed, raycast, sketch
from .sketch import CODE_COLOUR, LAMP_COLOUR, PHONE_COLOUR
from .raycast import View
from .scan import frame_arrays, region_corners, scan_block

#: Figure size in pixels and its resolution: type a person reads on an A4/letter printout.
FIGURE_PX = (1600, 1200)
DPI = 150
#: Pixels of the ray-cast view of the whole model along its longer side.
RENDER_PX = 1000
#: The view looks at the code this far off its normal, from the side of the lamp's path ...
VIEW_TILT_DEG = 45.0
#: ... turned this share toward the lamp, so the arrow shows its length and its elevation.
VIEW_LAMP_SHARE = 0.35
#: A typical phone's outline (width, height) in mm.
PHONE_MM = (72.0, 150.0)
#: The lamp's arrow is drawn this long, as a share of the model's diagonal (the lamp is far).
LAMP_DRAW = 0.55
#: The phone is drawn at its true distance unless that exceeds this share of the diagonal.
PHONE_DRAW_MAX = 0.9
#: Room left beside the lamp and the phone for their labels, as a share of the view's span
#: (across, up): the labels are a line or two of text.
LABEL_ROOM = np.array([0.38, 0.1])
#: The bed picture's axes (left, bottom, width, height), bottom right beside the instructions,
#: which then end left of ``STEPS_RIGHT`` (a share of the width; a report without a print
#: block has no bed picture: the instructions keep the whole width).
BED_BOX = (0.725, 0.075, 0.265, 0.24)
STEPS_RIGHT = 0.70


@dataclass(frozen=True, eq=False)
class Scene:
    """The main view and what is drawn on it, in image-plane mm (for drawing and tests)."""

    view: View
    image: np.ndarray
    """(H, W, 4) float RGBA ray-cast view of the whole model."""
    extent: tuple
    """(left, right, bottom, top) of ``image`` in image-plane mm."""
    outline: np.ndarray
    """(5, 2) the code region's square (closed), projected."""
    lamp: np.ndarray
    """(2, 2) the lamp arrow: from the lamp glyph to just above the code."""
    phone: np.ndarray
    """(5, 2) the phone's outline (closed), projected."""
    code_centre: np.ndarray
    phone_centre: np.ndarray
    phone_to_scale: bool
    """False when the phone is drawn closer than it is held (a small model)."""
    limits: np.ndarray
    """(2, 2) [[x0, y0], [x1, y1]]: the view's axes limits, everything drawn inside."""


def _as_mesh(mesh_or_model) -> trimesh.Trimesh:
    mesh = getattr(mesh_or_model, "mesh", mesh_or_model)
    if not isinstance(mesh, trimesh.Trimesh):
        raise TypeError(f"expected a trimesh.Trimesh or a Model, got {type(mesh_or_model)}")
    return mesh


def choose_view(mesh: trimesh.Trimesh, report: dict, scan: dict) -> View:
    """The view of the code from beside the lamp's path (either side), tilted off the normal;
    the candidate that sees most of the code region wins (first on a tie)."""
    f = frame_arrays(report)
    normal = f["normal"]
    flat = np.asarray(scan["lamp"]["in_plane_model"], dtype=np.float64)
    side = np.cross(normal, flat)
    points = _region_surface(mesh, report)
    best, best_seen = None, -1.0
    for tilt in (VIEW_TILT_DEG, 0.6 * VIEW_TILT_DEG):
        for sign in (1.0, -1.0):
            s = sign * side + VIEW_LAMP_SHARE * flat
            s /= np.linalg.norm(s)
            t = np.radians(tilt)
            toward = np.cos(t) * normal + np.sin(t) * s
            seen = raycast.visible_fraction(mesh, points, toward, lift_mm=0.5)
            if seen > best_seen + 1e-9:
                best, best_seen = toward, seen
    return View.looking_from(best)


def _region_surface(mesh: trimesh.Trimesh, report: dict, n: int = 7) -> np.ndarray:
    """(k, 3) surface points of the code region: a grid dropped onto the mesh along -normal."""
    f = frame_arrays(report)
    half = 0.5 * float(report["qr"]["region_size_mm"])
    a = np.linspace(-half, half, n)
    x, y = (g.ravel() for g in np.meshgrid(a, a))
    above = f["origin"] + x[:, None] * f["u"] + y[:, None] * f["v"] + 5.0 * half * f["normal"]
    where, _, _ = mesh.ray.intersects_location(
        above, np.broadcast_to(-f["normal"], above.shape), multiple_hits=False)
    return where if len(where) else f["origin"][None]


def build_scene(mesh_or_model, report: dict, scan: dict | None = None) -> Scene:
    """The main view of ``report``'s code on the model, rendered and projected."""
    mesh = _as_mesh(mesh_or_model)
    scan = scan or report.get("scan") or scan_block(report)
    f = frame_arrays(report)
    view = choose_view(mesh, report, scan)
    diagonal = float(np.linalg.norm(mesh.extents))
    lamp_dir = np.asarray(scan["lamp"]["direction_model"], dtype=np.float64)
    true_mm = float(scan["phone"]["distance_mm"])
    drawn_mm = min(true_mm, PHONE_DRAW_MAX * diagonal)
    phone_at = f["origin"] + drawn_mm * f["normal"]
    shrink = drawn_mm / true_mm
    w, h = 0.5 * shrink * PHONE_MM[0], 0.5 * shrink * PHONE_MM[1]
    signs = [(-1, -1), (1, -1), (1, 1), (-1, 1), (-1, -1)]
    phone = np.array([phone_at + a * w * f["u"] + b * h * f["v"] for a, b in signs])
    lamp = np.array([f["origin"] + LAMP_DRAW * diagonal * lamp_dir,
                     f["origin"] + 0.03 * diagonal * lamp_dir])
    projected = view.project(mesh.vertices)
    bounds = np.array([projected.min(axis=0), projected.max(axis=0)])
    image, extent = raycast.render(mesh, view, lamp_dir, bounds, RENDER_PX)
    outline = view.project(np.vstack([region_corners(report), region_corners(report)[:1]]))
    limits = _limits(bounds, view.project(phone), view.project(lamp)[:1],
                     view.project(f["origin"])[0])
    return Scene(view=view, image=image, extent=extent, outline=outline,
                 lamp=view.project(lamp), phone=view.project(phone),
                 code_centre=view.project(f["origin"])[0],
                 phone_centre=view.project(phone_at)[0],
                 phone_to_scale=drawn_mm >= true_mm, limits=limits)


def _limits(bounds: np.ndarray, phone: np.ndarray, lamp: np.ndarray,
            centre: np.ndarray) -> np.ndarray:
    """Axes limits holding the model, the glyphs and room for their labels (on the side away
    from the code, see ``_label``)."""
    drawn = np.vstack([bounds, phone, lamp])
    span = float(np.ptp(drawn, axis=0).max())
    room = [glyph + span * LABEL_ROOM * label_direction(glyph, centre) for glyph in (phone, lamp)]
    drawn = np.vstack([drawn] + room)
    pad = 0.04 * span
    return np.array([drawn.min(axis=0) - pad, drawn.max(axis=0) + pad])


def scan_guide_png(mesh_or_model, report: dict) -> bytes:
    """PNG bytes of the scan guide of ``report``'s code on ``mesh_or_model`` (a
    trimesh.Trimesh or a prepared Model: the carved mesh shows the code under the lamp).
    Deterministic: the same mesh and report give the same bytes."""
    plt = sketch.pyplot()
    mesh = _as_mesh(mesh_or_model)
    scan = report.get("scan") or scan_block(report)
    scene = build_scene(mesh, report, scan)
    fig = plt.figure(figsize=(FIGURE_PX[0] / DPI, FIGURE_PX[1] / DPI), dpi=DPI)
    fig.text(0.02, 0.975, "How to scan this part", fontsize=22, weight="bold", va="top")
    fig.text(0.02, 0.928, f"code: \"{_short(report.get('payload', ''))}\"", fontsize=12,
             va="top", color="0.3")
    _draw_view(fig.add_axes((0.10, 0.36, 0.51, 0.56)), scene, scan)
    sketch.draw_triad(fig.add_axes((0.005, 0.36, 0.11, 0.17)), scene.view)
    sketch.draw_closeup(fig.add_axes((0.64, 0.55, 0.33, 0.38)), mesh, report, scan)
    sketch.draw_side(fig.add_axes((0.62, 0.355, 0.37, 0.16)), scan)
    if report.get("print"):
        bed.draw_bed(fig.add_axes(BED_BOX), bed.build_bed(mesh, report), report)
        sketch.draw_steps(fig, scan, report, right=STEPS_RIGHT,
                          print_step=bed.print_step(report))
    else:
        sketch.draw_steps(fig, scan, report)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI, metadata={"Software": None})
    plt.close(fig)
    return buffer.getvalue()


def _short(text: str, limit: int = 60) -> str:
    """The payload on one line of the title, cut at ``limit`` characters."""
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[:limit - 1] + "…"


def _draw_view(ax, scene: Scene, scan: dict) -> None:
    """The whole model, the code outline, the lamp arrow and the phone with its distance."""
    (x0, y0), (x1, y1) = scene.limits
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.imshow(scene.image, extent=scene.extent, interpolation="antialiased")
    ax.plot(*scene.outline.T, color=CODE_COLOUR, lw=2.2)
    (lx, ly), (tx, ty) = scene.lamp
    lamp_way = label_direction(scene.lamp[:1], scene.code_centre)
    phone_way = label_direction(scene.phone, scene.code_centre)
    _label(ax, scene.outline[:4], "code", CODE_COLOUR, -(lamp_way + phone_way))
    ax.annotate("", xy=(tx, ty), xytext=(lx, ly),
                arrowprops={"arrowstyle": "-|>,head_width=0.5,head_length=1.0",
                            "color": LAMP_COLOUR, "lw": 3.5})
    sketch.lamp_glyph(ax, (lx, ly), LAMP_COLOUR)
    _label(ax, scene.lamp[:1], f"lamp, {scan['lamp']['elevation_deg']:.0f}° high",
           LAMP_COLOUR, lamp_way, offset=18)
    ax.plot(*scene.phone.T, color=PHONE_COLOUR, lw=2.5)
    ax.fill(*scene.phone.T, color=PHONE_COLOUR, alpha=0.12)
    ax.plot(*np.array([scene.phone_centre, scene.code_centre]).T, color=PHONE_COLOUR, lw=1.5,
            ls="--")
    note = "\n(drawn closer)" if not scene.phone_to_scale else ""
    _label(ax, scene.phone[:4], f"phone, {scan['phone']['distance_mm']:.0f} mm{note}",
           PHONE_COLOUR, phone_way)


def _unit2(vector) -> np.ndarray:
    vector = np.asarray(vector, dtype=np.float64)
    length = float(np.linalg.norm(vector))
    return vector / length if length > 1e-12 else np.array([0.0, 1.0])


def label_direction(points: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Unit image direction from the code ``centre`` to the middle of ``points``: a glyph's
    label goes on that side of it, away from the code."""
    return _unit2(np.mean(points, axis=0) - centre)


def _label(ax, points, text: str, colour: str, direction, offset: float = 10.0) -> None:
    """``text`` beside ``points`` on the side ``direction``."""
    d = _unit2(direction)
    anchor = points[np.argmax(points @ d)]
    ha = "left" if d[0] > 0.4 else ("right" if d[0] < -0.4 else "center")
    va = "bottom" if d[1] > 0.4 else ("top" if d[1] < -0.4 else "center")
    ax.annotate(text, anchor, xytext=tuple(offset * d), textcoords="offset points", ha=ha,
                va=va, color=colour, fontsize=12.5, weight="bold")
