"""The scan guide's smaller panels: the code as the phone sees it, a side sketch of the
angles, the model's axes, the lamp glyph and the instructions in words."""
from __future__ import annotations

import textwrap

import numpy as np

from ..io.previews import pyplot
from . import raycast
from .scan import region_corners, window_words
from .raycast import View

#: Pixels of the close-up render (what the phone sees) along its side.
CLOSEUP_PX = 480
#: The close-up shows this much around the code region (its side, as a multiple).
CLOSEUP_GROW = 1.5
#: Grey level of the lamp-lit, uncarved surface in the close-up.
CLOSEUP_EXPOSURE = 0.75
#: A model axis is drawn on the close-up when this share of it lies in the code's plane.
AXIS_IN_PLANE = 0.38
#: Characters a line of the instructions (fits the figure's width at their type size).
STEP_WIDTH = 96
#: Wrap widths tried (start, stop, step) when the instructions share their row.
STEP_WIDTHS = (60, 122, 2)
#: Line spacing of the instructions, in multiples of the type size.
STEP_LINE_SPACING = 1.4
AXIS_COLOURS = {"X": "#c62828", "Y": "#2e7d32", "Z": "#1565c0"}
CODE_COLOUR, LAMP_COLOUR, PHONE_COLOUR = "#d4007a", "#e08a00", "#1f5fbf"


def lamp_glyph(ax, centre, colour: str, size: float = 11.0) -> None:
    """A lamp: a filled disc with rays, ``size`` points across."""
    ax.plot(*centre, marker=(8, 2, 0), markersize=2.6 * size, color=colour, mew=2.0)
    ax.plot(*centre, marker="o", markersize=1.5 * size, color=colour, mec="k", mew=1.0)


def draw_triad(ax, view: View) -> None:
    """The model's X, Y and Z axes as the main view shows them; an axis pointing away from
    the viewer is dashed (two axes can look alike from some directions)."""
    tips = view.project(np.eye(3))
    labels = _spread(np.array([t * (1.0 + 0.32 / max(np.hypot(*t), 0.2)) for t in tips]))
    away = False
    for i, name in enumerate("XYZ"):
        colour = AXIS_COLOURS[name]
        dashed = view.toward[i] < -0.3
        away |= dashed
        ax.annotate("", xy=tips[i], xytext=(0, 0),
                    arrowprops={"arrowstyle": "-|>", "color": colour, "lw": 2.2,
                                "ls": "--" if dashed else "-"})
        ax.text(*labels[i], f"+{name}", color=colour, fontsize=12, weight="bold",
                ha="center", va="center")
    ax.set_xlim(-1.45, 1.45)
    ax.set_ylim(-1.45, 1.45)
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.set_title("model axes" + ("\n(dashed: away)" if away else ""), fontsize=10,
                 color="0.3")


def _spread(points: np.ndarray, gap: float = 0.5) -> np.ndarray:
    """Label positions moved apart vertically until no two are closer than ``gap``."""
    points = points.copy()
    for _ in range(3):
        for i in range(len(points)):
            for j in range(i + 1, len(points)):
                apart = points[j] - points[i]
                if np.hypot(*apart) < gap:
                    push = 0.5 * (gap - abs(apart[1])) * (1.0 if apart[1] >= 0 else -1.0)
                    points[i, 1] -= push
                    points[j, 1] += push
    return points


def draw_closeup(ax, mesh, report: dict, scan: dict) -> None:
    """The code region as the phone sees it (looking along -normal, the model's up as up, like
    the main view) under the design lamp; the lamp's in-plane direction with its azimuth window, and the
    model axes that lie in the code's plane."""
    frame = report["frame"]
    normal = np.asarray(frame["normal"], dtype=np.float64)
    view = View.looking_from(normal)
    centre = view.project(frame["origin"])[0]
    half = 0.5 * CLOSEUP_GROW * float(report["qr"]["region_size_mm"])
    lamp_dir = np.asarray(scan["lamp"]["direction_model"], dtype=np.float64)
    bounds = np.array([centre - half, centre + half])
    # Lamp only, exposed for the lit surface: the shadows a phone sees in a dim room.
    gain = CLOSEUP_EXPOSURE / max(np.sin(np.radians(scan["lamp"]["elevation_deg"])), 0.05)
    image, extent = raycast.render(mesh, view, lamp_dir, bounds, CLOSEUP_PX, lamp_gain=gain,
                                   fill=0.0)
    ax.imshow(image, extent=extent, interpolation="antialiased")
    square = view.project(region_corners(report))
    ax.plot(*np.vstack([square, square[:1]]).T, color=CODE_COLOUR, lw=1.5, ls="--")
    _closeup_lamp(ax, view, centre, half, scan)
    _closeup_axes(ax, view, centre, half)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title("the phone's view under the lamp", fontsize=11)


def _closeup_lamp(ax, view: View, centre, half: float, scan: dict) -> None:
    """The lamp's in-plane direction as an arrow into the code, its azimuth window as a fan."""
    flat = view.project(scan["lamp"]["in_plane_model"])[0]
    flat = flat / np.linalg.norm(flat)
    start = centre + 0.98 * half * flat
    ax.annotate("", xy=centre + 0.72 * half * flat, xytext=start,
                arrowprops={"arrowstyle": "-|>,head_width=0.5,head_length=0.9",
                            "color": LAMP_COLOUR, "lw": 3.0})
    window = scan.get("azimuth_window_deg")
    if window:
        base = np.arctan2(flat[1], flat[0])
        for offset in window:
            a = base + np.radians(offset)
            ray = np.array([np.cos(a), np.sin(a)])
            ax.plot(*np.array([centre + 0.72 * half * ray, centre + 0.98 * half * ray]).T,
                    color=LAMP_COLOUR, lw=1.5, ls=":")


def _closeup_axes(ax, view: View, centre, half: float) -> None:
    """Model axes lying in the code's plane, from the lower-left corner, so a person holding
    the part knows which way the code is turned."""
    corner = centre + np.array([-0.78, -0.78]) * half
    for i, name in enumerate("XYZ"):
        shown = view.project(np.eye(3)[i])[0]
        if np.linalg.norm(shown) < AXIS_IN_PLANE:
            continue
        tip = corner + 0.22 * half * shown / np.linalg.norm(shown)
        ax.annotate("", xy=tip, xytext=corner,
                    arrowprops={"arrowstyle": "-|>", "color": AXIS_COLOURS[name], "lw": 2.5})
        label = corner + 0.34 * half * shown / np.linalg.norm(shown)
        ax.text(*label, f"+{name}", color=AXIS_COLOURS[name], fontsize=11, weight="bold",
                ha="center", va="center",
                bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8})


def draw_side(ax, scan: dict) -> None:
    """A side sketch in the plane of the lamp and the normal: the surface, the lamp's
    elevation with its window, the phone straight out along the normal."""
    e = np.radians(scan["lamp"]["elevation_deg"])
    ax.plot([-1.3, 1.3], [0, 0], color="0.45", lw=4, solid_capstyle="butt")
    ax.plot([-0.25, 0.25], [0, 0], color=CODE_COLOUR, lw=6, solid_capstyle="butt")
    window = scan.get("elevation_window_deg")
    if window:
        low, high = np.radians(window)
        fan = np.linspace(low, high, 20)
        ax.fill(np.r_[0, 1.25 * np.cos(fan)], np.r_[0, 1.25 * np.sin(fan)],
                color=LAMP_COLOUR, alpha=0.2, lw=0)
    tip = 1.25 * np.array([np.cos(e), np.sin(e)])
    ax.annotate("", xy=(0.08 * np.cos(e), 0.08 * np.sin(e)), xytext=tip,
                arrowprops={"arrowstyle": "-|>", "color": LAMP_COLOUR, "lw": 2.5})
    lamp_glyph(ax, tip, LAMP_COLOUR, size=7)
    arc = np.linspace(0, e, 20)
    ax.plot(0.55 * np.cos(arc), 0.55 * np.sin(arc), color=LAMP_COLOUR, lw=1.2)
    label = f"{scan['lamp']['elevation_deg']:.0f}°"
    if window:
        label += f"\n(reads {window[0]:.1f}–{window[1]:.1f}°)"
    ax.text(tip[0], tip[1] + 0.1, label, fontsize=10, color=LAMP_COLOUR, va="bottom",
            ha="center")
    phone = scan["phone"]
    ax.plot([0, 0], [0, 0.95], color=PHONE_COLOUR, lw=1.2, ls="--")
    ax.add_patch(pyplot().Rectangle((-0.3, 0.95), 0.6, 0.09, color=PHONE_COLOUR))
    low, high = phone["distance_range_mm"]
    ax.text(-0.36, 0.99, f"phone {phone['distance_mm']:.0f} mm\n({low:.0f}–{high:.0f} mm)",
            fontsize=10, color=PHONE_COLOUR, ha="right", va="center")
    ax.set_xlim(-1.6, 1.95)
    ax.set_ylim(-0.08, 1.12)
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.set_title("side view, across the code toward the lamp (not to scale)", fontsize=10,
                 color="0.3")


def draw_steps(fig, scan: dict, report: dict, top: float = 0.325, *,
               right: float | None = None, print_step: str | None = None) -> None:
    """The instructions in words, numbered, across the bottom of the figure (below ``top``,
    a share of its height); the type shrinks from 13 pt only when they need more lines. With
    ``right`` (a share of the width: something is drawn beside them) they wrap at the width
    that gives the largest type still ending left of it, else at ``STEP_WIDTH`` characters."""
    room_pt = 0.97 * top * fig.get_figheight() * 72
    best = None
    for width in ([STEP_WIDTH] if right is None else range(*STEP_WIDTHS)):
        lines = step_lines(scan, report, width=width, print_step=print_step)
        size = min(13.0, room_pt / (STEP_LINE_SPACING * len(lines)))
        if right is not None:
            # Text widths scale with the type size: measured once at 10 pt.
            probe = fig.text(0.02, top, "\n".join(lines), fontsize=10.0)
            wide = probe.get_window_extent(fig.canvas.get_renderer()).width / 10.0
            probe.remove()
            size = min(size, (right - 0.02) * fig.get_figwidth() * fig.dpi / wide)
        if best is None or size > best[0] + 1e-9:
            best = (size, lines)
    size, lines = best
    fig.text(0.02, top, "\n".join(lines), fontsize=size, va="top",
             linespacing=STEP_LINE_SPACING)


def step_lines(scan: dict, report: dict, *, width: int = STEP_WIDTH,
               print_step: str | None = None) -> list[str]:
    """The numbered instructions, wrapped to ``width`` characters; ``print_step`` (how it
    goes on the printer's bed) comes first: the part is printed before it is scanned."""
    lamp, phone, code = scan["lamp"], scan["phone"], scan["code_faces"]
    size = float(report["qr"]["region_size_mm"])
    reads = window_words(scan, about=" about the code")
    steps = [
        f"Code: {code['words'].removeprefix('the code is ')}, a {size:.1f} mm square "
        "(outlined).",
        f"Lamp: {lamp['words']}, shining across the code: with the code upright (finder "
        f"squares top-left, top-right, bottom-left) it comes over its {lamp['code_edge']} edge."
        + (f" It reads with the lamp {' and '.join(reads)}." if reads else "")
        + (" The arrow carved beside the code points toward the lamp." if report.get("mark")
           else ""),
        f"Phone: {phone['words']}.",
        "Light: " + scan["advice"] + ". " + (
            f"Room: {scan['room']['words']}." if scan.get("room")
            else "Dim the room lights: the shadows show best."),
    ]
    steps = ([print_step] if print_step else []) + steps
    lines = []
    for i, step in enumerate(steps, 1):
        wrapped = textwrap.wrap(step, width)
        lines += [f"{i}.  {wrapped[0]}"] + [f"     {line}" for line in wrapped[1:]]
    return lines
