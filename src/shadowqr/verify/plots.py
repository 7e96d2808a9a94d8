"""The figure of a robustness sweep, like the paper's Figure 18 b-d (matplotlib Agg, no pyplot).

Four panels: light elevation with the decode window, light azimuth, ambient light level with
ambient light alone, scanning tilt with the 2D code as the reference; and, for a sweep with an
elevation x azimuth grid, a heat map of it. PNGs carry no metadata, so they are byte-identical
for the same result.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np

__all__ = ["sweep_figure", "sweep_png", "write_sweep_png", "grid_figure", "grid_png"]

#: name -> (label, matplotlib style). "any" is drawn first and largest so overlapping curves
#: (all at 100 %) stay visible as nested markers.
_STYLES = {
    "any": ("any decoder", dict(color="black", lw=2.4, marker="o", ms=9, mfc="none", mew=1.8,
                                zorder=3)),
    "zxing": ("zxing-cpp", dict(color="#1f77b4", lw=1.5, ls="--", marker="s", ms=5, zorder=4)),
    "opencv": ("OpenCV", dict(color="#ff7f0e", lw=1.5, ls=":", marker="^", ms=5, zorder=5)),
}
_REFERENCE = ("original 2D code, any decoder", dict(color="#2ca02c", lw=1.8, ls="-.",
                                                    marker="D", ms=4, zorder=6))


def _percent(values) -> np.ndarray:
    return 100.0 * np.asarray(values, dtype=np.float64)


def _rates(ax, x, rates: dict, reference: dict | None = None) -> None:
    # Curves carry no label: one legend for the whole figure names them (see sweep_figure).
    for name in ("any", "zxing", "opencv"):
        if name in rates:
            ax.plot(x, _percent(rates[name]), **_STYLES[name][1])
    if reference is not None:
        ax.plot(x, _percent(reference["any"]), **_REFERENCE[1])


def _frame(ax, xlabel: str, title: str) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel("decoding success rate [%]")
    ax.set_ylim(-5, 108)
    ax.set_yticks(range(0, 101, 20))
    ax.set_title(title, fontsize=11)
    ax.grid(True, alpha=0.3)


def sweep_figure(result: dict):
    """A ``matplotlib.figure.Figure`` (2 x 2 panels) of a :func:`shadowqr.verify.sweep.sweep`
    result."""
    from matplotlib.figure import Figure

    curves = result["curves"]
    design = result["design"]
    fig = Figure(figsize=(12.0, 9.5), dpi=110)
    axes = fig.subplots(2, 2)
    _elevation_panel(axes[0, 0], curves["elevation"], design, result["decode_window"])
    _azimuth_panel(axes[0, 1], curves["azimuth"], design)
    _ambient_panel(axes[1, 0], curves["ambient"], design, result.get("ambient_only"))
    _tilt_panel(axes[1, 1], curves["tilt"])
    _figure_legend(fig)
    _title(fig, result)
    fig.tight_layout(rect=(0, 0, 1, 0.925))
    return fig


def _elevation_panel(ax, c: dict, design: dict, window: dict) -> None:
    """(a) light elevation, with the decode window shaded."""
    if window["low_deg"] is not None:
        ax.axvspan(window["low_deg"], window["high_deg"], color="#2ca02c", alpha=0.12,
                   label=f"decode window (≥ {100 * window['threshold']:.0f} %)")
    ax.axvline(design["elevation_deg"], color="grey", ls="--", lw=1,
               label=f"design {design['elevation_deg']:.1f}°")
    _rates(ax, c["x"], c["rates"])
    _frame(ax, "light elevation above the surface [°]",
           f"(a) light elevation (cf. paper Fig. 18 d)\n{_window_text(window)}")
    _legend(ax)


def _azimuth_panel(ax, c: dict, design: dict) -> None:
    """(b) light azimuth at the design elevation."""
    ax.axvline(0.0, color="grey", ls="--", lw=1,
               label=f"design azimuth {design['azimuth_deg']:.0f}°")
    _rates(ax, c["x"], c["rates"])
    _frame(ax, "light azimuth offset from design [°]",
           f"(b) light azimuth (elevation {design['elevation_deg']:.1f}°)")
    _legend(ax)


def _ambient_panel(ax, c: dict, design: dict, alone: dict | None) -> None:
    """(c) ambient light level on a log scale, ambient light alone at the right."""
    x = np.asarray(c["x"], dtype=np.float64)
    ax.axvline(1.0, color="grey", ls="--", lw=1,
               label=f"design: ambient / directional irradiance "
                     f"{design['ambient_to_directional']:.2f} on the flat surface")
    _rates(ax, x, c["rates"], c.get("reference_2d"))
    ticks = list(x)
    labels = [f"{v:g}×" for v in x]
    if alone is not None:
        x_alone = float(x.max()) * 2.0
        ax.plot([x_alone], [100.0 * alone["rates"]["any"]], ls="none", marker="X", ms=10,
                color="#d62728", label="ambient light alone (should be 0 %)")
        ticks.append(x_alone)
        labels.append("ambient\nonly")
    ax.set_xscale("log", base=2)
    ax.set_xticks(ticks)
    ax.set_xticklabels(labels)
    ax.minorticks_off()
    _frame(ax, "ambient light level [× design]  (dim room → bright room)",
           "(c) ambient light (cf. paper Fig. 18 b)")
    _legend(ax)


def _tilt_panel(ax, c: dict) -> None:
    """(d) scanning tilt, with the 2D code as the reference."""
    _rates(ax, c["x"], c["rates"], c.get("reference_2d"))
    _frame(ax, "scanning tilt from the surface normal [°]",
           "(d) scanning angle, perspective camera (cf. paper Fig. 18 c)")
    _legend(ax)


def _figure_legend(fig) -> None:
    """One legend naming the decoder curves of every panel."""
    from matplotlib.lines import Line2D

    styles = (*(_STYLES[n] for n in ("any", "zxing", "opencv")), _REFERENCE)
    handles = [Line2D([], [], **style) for _, style in styles]
    labels = [label for label, _ in styles]
    fig.legend(handles, labels, loc="upper center", ncol=4, fontsize=10, frameon=False,
               bbox_to_anchor=(0.5, 0.945))


def _title(fig, result: dict) -> None:
    design = result["design"]
    qr = result.get("qr", {})
    code = (f"version {qr.get('version', '?')}-{qr.get('ecc', '?')}, "
            f"{qr.get('module_size_mm', '?')} mm modules")
    fig.suptitle(f"Decoding success over {result['trials']} noisy captures per point: "
                 f"{result['payload']!r} ({code})\n"
                 f"design light {design['elevation_deg']:.1f}° elevation, "
                 f"{design['azimuth_deg']:.0f}° azimuth; path-traced renders "
                 f"({result['render']['spp']} spp), emulated phone camera", fontsize=12)


def _legend(ax) -> None:
    """The panel's own entries (design line, window...), where they hide the least."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8.5, framealpha=0.85)


def _window_text(window: dict) -> str:
    if window["low_deg"] is None:
        return (f"no decode window: the design elevation decodes in < "
                f"{100 * window['threshold']:.0f} % of trials")
    from .sweep import describe_window

    return (f"decode window {describe_window(window)} (design {window['low_offset_deg']:+.1f}° "
            f"/ {window['high_offset_deg']:+.1f}°)").replace("<=", "≤ ").replace(">=", "≥ ")


def grid_figure(result: dict):
    """A ``matplotlib.figure.Figure``: the elevation x azimuth grid of a sweep as a heat map of
    the any-decoder success rate, each cell labelled in %, the design light outlined."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    grid, design = result["grid"], result["design"]
    rates = _percent(grid["rates"]["any"])
    azimuths, elevations = grid["azimuth_offsets_deg"], grid["elevation_deg"]
    fig = Figure(figsize=(max(7.5, 2.5 + 0.75 * len(azimuths)), 2.4 + 0.45 * len(elevations)),
                 dpi=110)
    ax = fig.subplots()
    image = ax.imshow(rates, cmap="RdYlGn", vmin=0.0, vmax=100.0, origin="lower",
                      aspect="auto")
    for i, row in enumerate(rates):
        for j, value in enumerate(row):
            read = grid["read"][i][j]
            ax.text(j, i, f"{value:.0f}", ha="center", va="center", fontsize=9,
                    fontweight="bold" if read else "normal")
    centre = (azimuths.index(0.0), grid["elevation_offsets_deg"].index(0.0))
    ax.add_patch(Rectangle((centre[0] - 0.5, centre[1] - 0.5), 1, 1, fill=False, lw=2.5,
                           ec="black"))
    ax.set_xticks(range(len(azimuths)))
    ax.set_xticklabels([f"{a:+g}" for a in azimuths])
    ax.set_yticks(range(len(elevations)))
    ax.set_yticklabels([f"{e:.1f} ({o:+g})" for e, o in
                        zip(elevations, grid["elevation_offsets_deg"])])
    ax.set_xlabel("light azimuth offset from design [°] (counter-clockwise seen from outside)")
    ax.set_ylabel("light elevation [°] (offset)")
    fig.colorbar(image, ax=ax, label="decoding success, any decoder [%]")
    ax.set_title(f"{result['payload']!r}\n{grid['points_read']} of {rates.size} light "
                 f"directions read in ≥ {100 * grid['threshold']:.0f} % of {result['trials']} "
                 f"noisy captures (bold)\ndesign light {design['elevation_deg']:.1f}° elevation, "
                 f"{design['azimuth_deg']:.0f}° azimuth (outlined)", fontsize=10)
    fig.tight_layout()
    return fig


def _png(fig) -> bytes:
    """PNG bytes of a figure, without metadata (deterministic)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", metadata={"Software": None})
    return buffer.getvalue()


def sweep_png(result: dict) -> bytes:
    """PNG bytes of :func:`sweep_figure` (deterministic: no metadata)."""
    return _png(sweep_figure(result))


def grid_png(result: dict) -> bytes:
    """PNG bytes of :func:`grid_figure` (deterministic: no metadata)."""
    return _png(grid_figure(result))


def write_sweep_png(result: dict, path) -> Path:
    """Write :func:`sweep_png` to ``path`` (through a temporary file); returns the path."""
    from ..io.meshes import atomic_write_bytes

    path = Path(path)
    atomic_write_bytes(path, sweep_png(result))
    return path
