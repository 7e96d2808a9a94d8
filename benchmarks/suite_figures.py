"""The figures of ``bench_suite``: the simulated images under ambient and design light per
method, and the mean carving depth per model and method."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmarks.common import SUITE_MODELS, pyplot
from benchmarks.suite_matrix import FIGURE_CASES, METHOD_NAMES, METHODS, Suite


def figure_ambient_lit(suite: Suite, path: Path) -> None:
    """Qa and Qad of the figure cases, one row per method (cf. paper Figs. 1 and 23)."""
    plt = pyplot()
    cols = [(case, key) for case in FIGURE_CASES for key in ("Qa", "Qad")]
    fig, axes = plt.subplots(len(METHODS), len(cols), figsize=(15, 4.4 * len(METHODS)),
                             constrained_layout=True)
    im = None
    for row, method in enumerate(METHOD_NAMES):
        for col, ((name, version), key) in enumerate(cols):
            ax = axes[row, col]
            entry = suite.figure_images.get((name, version, method))
            if entry is None:
                ax.set_axis_off()
                rec = suite.find(name, version, None, method)
                msg = rec.get("error", "not run") if rec else "not run"
                ax.text(0.5, 0.5, f"{name} v{version} {method}:\nfailed\n{msg[:60]}",
                        ha="center", va="center", fontsize=9, wrap=True)
                continue
            half = 0.5 * entry["region_mm"]
            im = ax.imshow(entry[key], cmap="gray", vmin=0, vmax=1, interpolation="nearest",
                           extent=(-half, half, half, -half))
            m = entry["metrics"]
            light = "ambient light only" if key == "Qa" else \
                f"ambient + directional light {m['elevation_used']:.1f}°"
            ok = m["ambient_decoded"] if key == "Qa" else m["decoded"]
            if key == "Qad" and method == "pit":
                verdict = "pit is judged on Qa"
            else:
                verdict = ("ambient check: " if key == "Qa" else "lit check: ") + \
                    ("decodes" if ok else "does not decode")
            ax.set_title(f"{name} v{version} — {method}\n{key}: {light}\n"
                         f"{verdict}; D̄ = {m['mean_depth_mm']:.2f} mm", fontsize=10)
            ax.set_xlabel("u [mm]")
            ax.set_ylabel("v [mm]")
    if im is not None:
        cb = fig.colorbar(im, ax=axes, shrink=0.35, aspect=30, location="right")
        cb.set_label("simulated grey value (tone-mapped, 0 = black, 1 = flat lit surface)")
    fig.suptitle("Simulated appearance under ambient light (Qa) and under the design light (Qad)"
                 " — rows: methods (cf. paper Figs. 1 and 23)", fontsize=14)
    fig.savefig(path, dpi=80, metadata={"Software": None})
    plt.close(fig)


def figure_depth_bars(suite: Suite, path: Path) -> None:
    """D̄ per model and method at versions 3 and 4, auto light (cf. paper Fig. 22)."""
    plt = pyplot()
    names = list(SUITE_MODELS)
    colours = ["#1f77b4", "#7f7f7f", "#d62728", "#ffbf00", "#ff7f0e"]
    fig, axes = plt.subplots(2, 1, figsize=(13, 10), constrained_layout=True)
    for ax, version in zip(axes, (3, 4)):
        width = 0.8 / len(METHODS)
        x = np.arange(len(names))
        top = 0.0
        for i, method in enumerate(METHOD_NAMES):
            for j, name in enumerate(names):
                r = suite.find(name, version, None, method)
                xpos = x[j] - 0.4 + width * (i + 0.5)
                if r is None or not r["ok"]:
                    err = (r or {}).get("error", "")
                    why = "failed: wall check" if "carving would cut" in err else \
                        "failed: mesh check" if "validity check" in err else "failed"
                    ax.text(xpos, 0.05, why, rotation=90, ha="center", va="bottom",
                            fontsize=8.5, color="black")
                    continue
                d = r["mean_depth_mm"]
                top = max(top, d)
                ax.bar(xpos, d, width, color=colours[i], edgecolor="black",
                       hatch=None if r["decoded"] else "//")
                ax.text(xpos, d + 0.03, f"{d:.2f}", ha="center", va="bottom", fontsize=7.5,
                        rotation=90)
        handles = [plt.Rectangle((0, 0), 1, 1, color=c, ec="black") for c in colours]
        handles.append(plt.Rectangle((0, 0), 1, 1, fc="white", ec="black", hatch="//"))
        ax.legend(handles, METHOD_NAMES + ["hatched: own check does not decode (pit: on Qa)"],
                  fontsize=9,
                  loc="upper left", ncol=3)
        ax.set_xticks(x)
        labels = []
        for name in names:
            r = suite.find(name, version, None, "optimized")
            r = r if r is not None and r["ok"] else next(
                (q for q in suite.records if q["model"] == name and q["version"] == version
                 and q["elevation_requested"] is None and q["ok"]), None)
            labels.append(name + (f"\n(light {r['elevation_used']:.1f}°)" if r else
                                  "\n(no run)"))
        ax.set_xticklabels(labels, fontsize=11)
        ax.set_ylim(0, top * 1.35 + 0.1)
        ax.set_ylabel("mean carving depth D̄ [mm]")
        ax.set_xlabel("model (auto light elevation)")
        ax.set_title(f"QR version {version}: mean carving depth D̄ per model and method"
                     + (" (bunny at its v4 spot)" if version == 4 else ""), fontsize=12)
        ax.grid(True, axis="y", alpha=0.3)
    fig.suptitle("Mean carving depth D̄ of the carved samples (cf. paper Fig. 22); "
                 "pit = Peng et al. 2019 self-shadow pits", fontsize=13)
    fig.savefig(path, dpi=90, metadata={"Software": None})
    plt.close(fig)
