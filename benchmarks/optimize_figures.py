"""The figures of ``bench_optimize``: depth maps for the α/β trade-off (paper Fig. 15) and after
each stage (Fig. 2 b-d), and the convergence of the rate optimization (Fig. 16)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmarks.common import pyplot

#: Depth maps are coloured up to this percentile of |displacement| (the few deepest samples
#: would otherwise wash out the rest); the colour bar is marked as extended.
COLOR_PERCENTILE = 99.0


def colour_limit(maps) -> float:
    """Symmetric colour limit: COLOR_PERCENTILE of |d| over the carved samples of ``maps``."""
    values = np.concatenate([np.abs(d[np.abs(d) > 1e-9]).ravel() for d in maps]) if maps \
        else np.zeros(0)
    return float(np.percentile(values, COLOR_PERCENTILE)) if values.size else 1.0


def depth_panel(ax, d, rep, vmax):
    """Draw one depth map on ``ax`` in region coordinates (mm); returns the image."""
    half = 0.5 * rep["qr"]["region_size_mm"]
    im = ax.imshow(d, cmap="RdBu_r", vmin=-vmax, vmax=vmax, interpolation="nearest",
                   extent=(-half, half, half, -half))
    ax.set_xlabel("u [mm]")
    ax.set_ylabel("v [mm]")
    return im


def figure_alpha_beta(cases, weights, maps, path: Path) -> None:
    """One row of depth maps per case, one column per (α, β) of ``weights``; ``maps`` maps
    (label, α, β) to (depth map, metrics, report)."""
    plt = pyplot()
    fig, axes = plt.subplots(len(cases), 3, figsize=(13.5, 4.6 * len(cases)),
                             constrained_layout=True)
    for row, (_, _, label) in enumerate(cases):
        found = [maps[k][0] for k in maps if k[0] == label]
        vmax = colour_limit(found)
        im = None
        for col, (a, b) in enumerate(weights):
            ax = axes[row, col]
            if (label, a, b) not in maps:
                ax.set_axis_off()
                ax.set_title(f"{label}: α={a:g}, β={b:g} failed")
                continue
            d, m, rep = maps[(label, a, b)]
            im = depth_panel(ax, d, rep, vmax)
            # The plan's layout and method: a plan that failed its check may come from another
            # turn or a fallback (the panels then differ by more than the weights).
            ax.set_title(f"{label}: α = {a:g}, β = {b:g}\nD̄ = {m['mean_depth_mm']:.3f} mm, "
                         f"disparity = {m['visual_disparity']:.4f}\nmax in "
                         f"{m['max_inward_mm']:.2f} / out {m['max_outward_mm']:.2f} mm; "
                         f"mask {rep['qr']['mask']}, turn {rep['rotate_deg']:g}°"
                         + ("" if m["method"] == "optimized" else f"\n{m['method']}"),
                         fontsize=11)
        if im is not None:
            cb = fig.colorbar(im, ax=axes[row, :], shrink=0.9, extend="both")
            cb.set_label(f"displacement along N [mm] (− = carved in)\n"
                         f"colours clipped at ±{vmax:.2f} mm ({COLOR_PERCENTILE:g}th pct)")
    fig.suptitle("Trade-off of eq. 5: α weights visual disparity, β the mean carving depth "
                 "(cf. paper Fig. 15)", fontsize=13)
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)


def figure_convergence(cases, path: Path) -> None:
    """D̄ (top) and visual disparity (bottom) per iteration; ``cases`` is a list of (label,
    report or None for a failed run), one column each."""
    plt = pyplot()
    fig, axes = plt.subplots(2, len(cases), figsize=(12, 8), constrained_layout=True)
    for col, (label, rep) in enumerate(cases):
        if rep is None:
            continue
        hist = rep["optimization"]["history"]
        st = rep["metrics"]["stages"]
        it = [h["iteration"] for h in hist]
        x_post = (max(it) if it else 0) + 1
        for row, (key, ylabel) in enumerate((("mean_depth_mm", "mean carving depth D̄ [mm]"),
                                            ("visual_disparity",
                                             "visual disparity [RMS of Qa − U, intensity 0-1]"))):
            ax = axes[row, col]
            ax.plot(it, [h[key] for h in hist], "o-", color="#1f77b4", lw=2, ms=7,
                    label="rate optimization (history)")
            ax.plot([x_post], [st["post"][key]], "D", color="#d62728", ms=9,
                    label="after post-processing (§5.4)")
            ax.axhline(st["initial"][key], color="grey", ls="--", lw=1.2,
                       label=f"initial carving (§4.1) = {st['initial'][key]:.3f}")
            ax.axhline(st["modules"][key], color="#2ca02c", ls=":", lw=1.5,
                       label=f"after module flips = {st['modules'][key]:.3f}")
            ax.set_xticks(list(it) + [x_post])
            ax.set_xticklabels([str(i) for i in it] + ["post"])
            ax.set_xlabel("optimization iteration")
            ax.set_ylabel(ylabel)
            ax.set_title(f"{label}: {'D̄' if row == 0 else 'disparity'}", fontsize=11)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8.5, loc="best", framealpha=0.9)
    fig.suptitle("Convergence of the carving-rate optimization (cf. paper Fig. 16)", fontsize=13)
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)


def figure_stages(rep, stages, maps, path: Path) -> None:
    """The depth map after each of ``stages`` ((key, title) pairs), on one colour scale."""
    plt = pyplot()
    st = rep["metrics"]["stages"]
    vmax = colour_limit(maps)
    fig, axes = plt.subplots(2, 2, figsize=(12.5, 11.5), constrained_layout=True)
    for ax, (key, title), d in zip(axes.ravel(), stages, maps):
        im = depth_panel(ax, d, rep, vmax)
        ax.set_title(f"{title}\nD̄ = {st[key]['mean_depth_mm']:.3f} mm, "
                     f"disparity = {st[key]['visual_disparity']:.4f}, max in "
                     f"{st[key]['max_inward_mm']:.2f} / out {st[key]['max_outward_mm']:.2f} mm",
                     fontsize=11)
    cb = fig.colorbar(im, ax=axes, shrink=0.7, extend="both")
    cb.set_label(f"displacement along N [mm] (− = carved in); shared scale, clipped at "
                 f"±{vmax:.2f} mm ({COLOR_PERCENTILE:g}th percentile)")
    light = rep["light"]["elevation_deg"]
    fig.suptitle(f"Bunny, QR version 3, 1.2 mm modules, light {light:.1f}°:"
                 "\ndepth after each stage (cf. paper Fig. 2 b-d)", fontsize=13)
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)
