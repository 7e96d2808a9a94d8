"""The scan guide's bed picture: the part as it should sit on the printer's bed.

The model is turned by the smallest rotation that takes the report's ``print.up_model`` to the
bed's +Z (the model as it stands when there is none) and set down so its lowest point touches
the plate; the picture is a ray-cast view of it from above the bed (the camera is turned, not
the mesh, so the mesh's ray caster is reused), with the plate drawn under it, the code region
outlined, an arrow naming the model axis that points up, and the printer and orientation in
words.
"""
from __future__ import annotations

import textwrap
from dataclasses import dataclass

import numpy as np
import trimesh

from ..fabrication.orientation import up_rotation as rotation_to_up
from . import raycast
from .raycast import View
from .scan import axis_words, frame_arrays, region_corners
from .sketch import CODE_COLOUR

#: The bed view looks down on the part from this elevation (degrees) ...
VIEW_ELEVATION_DEG = 28.0
#: ... this far around from the way the code faces, so the code and the part's depth both show.
VIEW_TURN_DEG = 35.0
#: The code counts as facing up or down (any turn of the view sees it alike) when less than
#: this share of its normal lies level with the bed.
LEVEL_SHARE = 0.3
#: The view's turn (degrees about the bed's +Z, from its +X) when the code faces up or down.
DEFAULT_AZIMUTH_DEG = -60.0
#: Pixels of the bed render along its longer side (the panel is about 450 px wide).
BED_PX = 420
#: The plate reaches beyond the part's footprint by this share of the footprint's larger side,
#: and is this share of the part's diagonal thick.
PLATE_MARGIN, PLATE_THICK = 0.22, 0.035
#: Within this angle (degrees) of a model axis the up direction is named as that axis.
AXIS_TOLERANCE_DEG = 1.0
#: Characters a line of the bed picture's caption.
CAPTION_WIDTH = 44
#: How the printers ``--printer`` names read in the guide.
PRINTER_NAMES = {"fdm": "FDM", "fdm-fine": "FDM (fine)", "resin": "resin (MSLA)"}
PLATE_TOP, PLATE_SIDE, PLATE_EDGE, UP_COLOUR = "#cfd8dc", "#90a4ae", "#546e7a", "#37474f"


def _unit(vector) -> np.ndarray:
    v = np.asarray(vector, dtype=np.float64).reshape(3)
    return v / np.linalg.norm(v)


@dataclass(frozen=True, eq=False)
class BedPose:
    """How the model sits on the bed: ``bed = rotation @ model + offset`` (bed +Z up, the
    footprint centred on the bed's origin, the lowest point at z = 0)."""

    rotation: np.ndarray
    offset: np.ndarray
    up_model: np.ndarray
    """(3,) unit, model axes: what points up (the model's +Z when the report names none)."""
    given: bool
    """The report names the up direction (else the model is shown as it stands)."""

    def to_bed(self, points) -> np.ndarray:
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return points @ self.rotation.T + self.offset

    def to_model(self, points) -> np.ndarray:
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return (points - self.offset) @ self.rotation


def report_up(report: dict) -> np.ndarray | None:
    """The report's ``print.up_model`` as a unit (3,) array, or None (no print block, or no
    orientation chosen)."""
    up = (report.get("print") or {}).get("up_model")
    return None if up is None else _unit(up)


def bed_pose(mesh: trimesh.Trimesh, up_model=None) -> BedPose:
    """The pose putting ``up_model`` (None: the model's +Z) up and the mesh on the bed."""
    given = up_model is not None
    up = _unit(up_model) if given else np.array([0.0, 0.0, 1.0])
    rotation = rotation_to_up(up)
    turned = mesh.vertices @ rotation.T
    low, high = turned.min(axis=0), turned.max(axis=0)
    offset = -np.array([0.5 * (low[0] + high[0]), 0.5 * (low[1] + high[1]), low[2]])
    return BedPose(rotation=rotation, offset=offset, up_model=up, given=given)


def up_label(up) -> str:
    """The model axis pointing up, as '+X', or '≈ +X' / '≈ +X/−Y' when it is off the axes."""
    u = _unit(up)
    near = float(np.abs(u).max()) >= np.cos(np.radians(AXIS_TOLERANCE_DEG))
    return axis_words(u) if near else f"≈ {axis_words(u)}"


def printer_words(block: dict) -> str:
    """'FDM, 0.2 mm layers': the printer and its layer height."""
    name = str(block.get("printer", "printer"))
    return f"{PRINTER_NAMES.get(name, name)}, {float(block['layer_mm']):g} mm layers"


def caption(report: dict) -> str:
    """The bed picture's line of words: the printer, its layers and which way is up."""
    block = report["print"]
    up = report_up(report)
    if up is None:
        how = "printed as the model stands (the model's +Z up: no orientation was chosen)"
    else:
        how = block.get("up_words") or f"print with the model's {up_label(up)} up"
    return f"{printer_words(block)}; {how}"


def print_step(report: dict) -> str | None:
    """The instructions' print step, or None for a report without a ``print`` block."""
    block = report.get("print")
    if not block:
        return None
    up = report_up(report)
    if up is None:
        return (f"Print it as it stands, with the model's +Z up (see the bed picture), on "
                f"{printer_words(block)}.")
    words = str(block.get("up_words") or "")
    why = words.split(": ", 1)[1] if ": " in words else ""
    return (f"Print it with the model's {up_label(up)} up (see the bed picture)"
            + (f": {why}" if why else "") + f"; {printer_words(block)}.")


@dataclass(frozen=True, eq=False)
class BedScene:
    """The bed picture, in image-plane mm of ``view`` (a view in model axes)."""

    pose: BedPose
    view: View
    image: np.ndarray
    extent: tuple
    plate: list
    """(k, 2) closed polygons: the plate's top, then its sides facing the viewer."""
    outline: np.ndarray
    """(5, 2) the code region's square (closed)."""
    code_seen: bool
    """The code region faces the viewer and is not hidden by the part."""
    arrow: np.ndarray
    """(2, 2) the up arrow, from the plate to above the part's middle height."""
    limits: np.ndarray


def choose_view(mesh: trimesh.Trimesh, report: dict, pose: BedPose) -> View:
    """A view from above the bed, turned from the way the code faces (either side; the one
    that sees more of the code region wins, the first on a tie), image up = the bed's up."""
    f = frame_arrays(report)
    normal = pose.rotation @ f["normal"]
    level = normal[:2]
    if np.linalg.norm(level) < LEVEL_SHARE:
        turns = [np.radians(DEFAULT_AZIMUTH_DEG)]
    else:
        base = np.arctan2(level[1], level[0])
        turns = [base + np.radians(VIEW_TURN_DEG), base - np.radians(VIEW_TURN_DEG)]
    points = np.vstack([region_corners(report), f["origin"]]) + 2.0 * f["normal"]
    e = np.radians(VIEW_ELEVATION_DEG)
    best, best_seen = None, -1.0
    for a in turns:
        toward = pose.rotation.T @ np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a),
                                             np.sin(e)])
        seen = raycast.visible_fraction(mesh, points, toward, lift_mm=0.5)
        if seen > best_seen + 1e-9:
            best, best_seen = toward, seen
    return View.looking_from(best, up=pose.up_model)


def plate_top(mesh: trimesh.Trimesh, pose: BedPose) -> np.ndarray:
    """(4, 3) the plate's top corners in bed axes (counter-clockwise from above, z = 0): the
    part's footprint grown by ``PLATE_MARGIN``."""
    placed = pose.to_bed(mesh.vertices)
    low, high = placed[:, :2].min(axis=0), placed[:, :2].max(axis=0)
    grow = PLATE_MARGIN * float(np.max(high - low))
    (x0, y0), (x1, y1) = low - grow, high + grow
    return np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], dtype=np.float64)


def _plate(mesh: trimesh.Trimesh, pose: BedPose, view: View) -> list:
    """The plate under the part as projected closed polygons: its top, then the sides that
    face the viewer (a box seen from above shows no more)."""
    top = plate_top(mesh, pose)
    drop = np.array([0.0, 0.0, PLATE_THICK * float(np.linalg.norm(mesh.extents))])
    toward = pose.rotation @ view.toward
    polygons = [top]
    for i in range(4):
        a, b = top[i], top[(i + 1) % 4]
        outward = np.array([b[1] - a[1], a[0] - b[0], 0.0])       # of a counter-clockwise top
        if outward @ toward > 0:
            polygons.append(np.array([a, b, b - drop, a - drop]))
    return [view.project(pose.to_model(np.vstack([p, p[:1]]))) for p in polygons]


def build_bed(mesh: trimesh.Trimesh, report: dict) -> BedScene:
    """The bed picture of ``report``'s part: posed, rendered and projected."""
    pose = bed_pose(mesh, report_up(report))
    view = choose_view(mesh, report, pose)
    # A light from above the bed and from the viewer's side: the part's shape shows.
    light = _unit(pose.rotation.T @ np.array([0.0, 0.0, 1.0]) + 0.6 * view.toward)
    projected = view.project(mesh.vertices)
    bounds = np.array([projected.min(axis=0), projected.max(axis=0)])
    image, extent = raycast.render(mesh, view, light, bounds, BED_PX)
    plate = _plate(mesh, pose, view)
    corners = region_corners(report)
    outline = view.project(np.vstack([corners, corners[:1]]))
    normal = frame_arrays(report)["normal"]
    lifted = np.vstack([corners, frame_arrays(report)["origin"]]) + 2.0 * normal
    seen = (normal @ view.toward > 0.05
            and raycast.visible_fraction(mesh, lifted, view.toward, lift_mm=0.5) >= 0.5)
    span = float(np.ptp(bounds, axis=0).max())
    # Beside the part, from its foot up most of its height: bed up is image up.
    x, low, high = bounds[0, 0] - 0.1 * span, bounds[0, 1], bounds[1, 1]
    arrow = np.array([[x, low], [x, low + 0.8 * (high - low)]])
    drawn = np.vstack([bounds, arrow, *plate])
    pad = np.array([0.04, 0.04]) * span
    limits = np.array([drawn.min(axis=0) - pad - [0.08 * span, 0], drawn.max(axis=0) + pad])
    return BedScene(pose=pose, view=view, image=image, extent=extent, plate=plate,
                    outline=outline, code_seen=bool(seen), arrow=arrow, limits=limits)


def draw_bed(ax, scene: BedScene, report: dict) -> None:
    """The part on its plate, the code outlined (dashed when hidden), the up arrow named with
    the model axis, the printer and orientation in words below."""
    for i, polygon in enumerate(scene.plate):
        ax.fill(*polygon.T, color=PLATE_TOP if i == 0 else PLATE_SIDE, lw=0, zorder=1)
        ax.plot(*polygon.T, color=PLATE_EDGE, lw=0.8, zorder=1)
    ax.imshow(scene.image, extent=scene.extent, interpolation="antialiased", zorder=2)
    ax.plot(*scene.outline.T, color=CODE_COLOUR, lw=2.0, ls="-" if scene.code_seen else "--",
            zorder=3)
    ax.fill(*scene.outline.T, color=CODE_COLOUR, alpha=0.18 if scene.code_seen else 0.0,
            lw=0, zorder=3)
    (x, y0), (_, y1) = scene.arrow
    ax.annotate("", xy=(x, y1), xytext=(x, y0), zorder=4,
                arrowprops={"arrowstyle": "-|>,head_width=0.45,head_length=0.9",
                            "color": UP_COLOUR, "lw": 2.5})
    # Along the shaft, reading upward: a label above the tip would run into a tall part.
    ax.annotate(f"model {up_label(scene.pose.up_model)} up", (x, 0.5 * (y0 + y1)),
                xytext=(-5, 0), textcoords="offset points", rotation=90, ha="right",
                va="center", color=UP_COLOUR, fontsize=10.5, weight="bold", zorder=4)
    (x0, b0), (x1, b1) = scene.limits
    ax.set_xlim(x0, x1)
    ax.set_ylim(b0, b1)
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.set_title("on the printer's bed", fontsize=11)
    ax.text(0.5, -0.02, "\n".join(textwrap.wrap(caption(report), CAPTION_WIDTH)),
            transform=ax.transAxes, ha="center", va="top", fontsize=9.5, color="0.2")
