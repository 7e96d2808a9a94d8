"""Preview images a person can judge at a glance (like the paper's Figure 2, bottom row)."""
from __future__ import annotations

import io
from functools import partial

import numpy as np
from PIL import Image

#: Long side of the grey previews in pixels (nearest-neighbour upscaled from the sample grid).
PREVIEW_PIXELS = 820
#: The scan guide written beside the previews (shadowqr.guide.figure).
SCAN_GUIDE = "scan_guide.png"
#: The previews every embed writes (and depth_<stage>.png for each stage it ran).
PREVIEW_NAMES = ("U.png", "Qa.png", "Qad.png", "depth.png", "profile.png", "convergence.png",
                 SCAN_GUIDE)


def grey_png(image: np.ndarray) -> bytes:
    """PNG bytes of a [0, 1] grey image, upscaled by an integer factor."""
    image = np.clip(np.asarray(image, dtype=np.float64), 0.0, 1.0)
    factor = max(1, PREVIEW_PIXELS // max(image.shape))
    big = np.kron(image, np.ones((factor, factor)))
    buffer = io.BytesIO()
    Image.fromarray(np.round(big * 255).astype(np.uint8), mode="L").save(buffer, format="PNG")
    return buffer.getvalue()


def depth_png(displacement_mm: np.ndarray, size_mm: float, title: str = "",
              compensated: np.ndarray | None = None) -> bytes:
    """PNG bytes of a colour-coded displacement map over a region ``size_mm`` wide:
    blue inward, red outward, white untouched; ``compensated`` (N, N) modules are outlined."""
    plt = pyplot()

    d = np.asarray(displacement_mm, dtype=np.float64)
    limit = max(float(np.abs(d).max()), 1e-3)
    half = 0.5 * size_mm
    fig, ax = plt.subplots(figsize=(6.4, 5.4), dpi=130)
    im = ax.imshow(d, cmap="RdBu_r", vmin=-limit, vmax=limit, interpolation="nearest",
                   extent=(-half, half, half, -half))
    cbar = fig.colorbar(im, ax=ax, shrink=0.85)
    cbar.set_label("displacement along N [mm]  (blue = inward, red = outward)")
    ax.set_xlabel("u [mm] (code columns, as read)")
    ax.set_ylabel("v [mm] (code rows, as read)")
    if compensated is not None and np.any(compensated):
        n = compensated.shape[0]
        m = size_mm / n
        for r, c in np.argwhere(compensated):
            ax.add_patch(plt.Rectangle((-half + c * m, -half + r * m), m, m, fill=False,
                                       edgecolor="tab:orange", lw=1.2))
        title = f"{title or 'carving depth'}\n{int(np.count_nonzero(compensated))} white " \
                "modules tilted toward the light (orange, §5.4)"
    ax.set_title(title or "carving depth")
    return _figure_bytes(fig)


def _figure_bytes(fig) -> bytes:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", metadata={"Software": None})
    plt.close(fig)
    return buffer.getvalue()


def pyplot():
    """matplotlib.pyplot on the file-only Agg backend (no display needed)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def convergence_png(history: list) -> bytes:
    """PNG bytes of the rate optimization's convergence (the paper's Figure 16): the objective
    of eq. 5, the mean depth and the visual disparity after each round."""
    plt = pyplot()
    it = [h["iteration"] for h in history]
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=130)
    ax.plot(it, [h["objective"] for h in history], "o-", color="k", label="objective (eq. 5)")
    ax.set_xlabel("round")
    ax.set_ylabel("objective (1 = initial carving)")
    ax.set_xticks(it)
    right = ax.twinx()
    right.plot(it, [h["mean_depth_mm"] for h in history], "s--", color="tab:blue",
               label="mean depth D̄ [mm]")
    right.plot(it, [h["visual_disparity"] for h in history], "^:", color="tab:red",
               label="visual disparity")
    right.set_ylabel("D̄ [mm] / disparity")
    lines = ax.get_lines() + right.get_lines()
    ax.legend(lines, [line.get_label() for line in lines], loc="upper right", fontsize=8)
    ax.set_title("carving optimization (§5.3)")
    return _figure_bytes(fig)


def profile_png(profile: dict) -> bytes:
    """PNG bytes of a cut along the light through the code (the paper's 1D views): original
    and carved surface, the modules' colours, the design light's shadow lines from the
    occluders' back edges, and the white modules brightness compensation tilted."""
    plt = pyplot()
    x = np.asarray(profile["position_mm"])
    original = np.asarray(profile["original_mm"])
    carved = np.asarray(profile["carved_mm"])
    dark = np.asarray(profile["dark"], dtype=bool)
    tilted = np.asarray(profile["compensated"], dtype=bool)
    m = float(profile["module_size_mm"])
    tan_e = np.tan(np.radians(profile["elevation_deg"]))
    fig, ax = plt.subplots(figsize=(9.0, 4.0), dpi=130)
    ax.plot(x, original, color="0.6", lw=1.0, label="original surface")
    ax.plot(x, carved, color="k", lw=1.2, label="carved surface")
    low = float(min(original.min(), carved.min()))
    high = float(max(original.max(), carved.max()))
    bar = low - 0.08 * max(high - low, 0.1)
    per_module = len(x) // len(dark)             # lattice vertices a module
    for i, is_dark in enumerate(dark):
        ax.fill_between([i * m, (i + 1) * m], bar, bar + 0.04 * max(high - low, 0.1),
                        color="k" if is_dark else "w", edgecolor="0.5", lw=0.3)
        if tilted[i]:
            ax.axvspan(i * m, (i + 1) * m, color="tab:orange", alpha=0.25, lw=0)
        starts_run = is_dark and (i == 0 or not dark[i - 1])
        if starts_run and i > 0:
            # Shadow line of the design light from the occluder's back edge.
            edge = i * per_module - 1            # the occluder's back edge
            end = i
            while end < len(dark) and dark[end]:
                end += 1
            xs = np.array([x[edge], end * m])
            ax.plot(xs, carved[edge] - (xs - x[edge]) * tan_e, color="tab:olive", lw=0.7,
                    ls="--")
    ax.plot([], [], color="tab:olive", lw=0.7, ls="--", label="shadow line (design light)")
    if tilted.any():
        ax.fill_between([], [], color="tab:orange", alpha=0.25,
                        label="brightness-compensated module")
    top = high + 0.15 * max(high - low, 0.1)
    ax.annotate("light", xy=(x[0] + 4 * m, top), xytext=(x[0], top + 4 * m * tan_e),
                arrowprops={"arrowstyle": "->"}, fontsize=8)
    ax.set_xlabel(f"distance along the light [mm] (module column {profile['column']}, "
                  "light from the left)")
    ax.set_ylabel("height along N [mm]")
    ax.set_ylim(bar - 0.05 * max(high - low, 0.1), top + 4.5 * m * tan_e)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=4)
    ax.set_title(f"profile: walls between modules are vertical (reflection elimination, "
                 f"τ = 90°); light at {profile['elevation_deg']:.1f}°")
    return _figure_bytes(fig)


def preview_makers(images: dict, module_size_mm: float, samples_per_module: int,
                   history: list | None = None) -> dict:
    """name -> a function making that PNG: U, Qa, Qad, depth (final), depth_<stage> for every
    stage given, profile (a cut along the light) and, with the optimization's history,
    convergence. A face draws them all (``preview_files``) or each when it is asked for."""
    out = {f"{key}.png": partial(grey_png, images[key]) for key in ("U", "Qa", "Qad")}
    size_mm = module_size_mm / samples_per_module * images["depth"].shape[1]
    compensated = images.get("compensated")
    out["depth.png"] = partial(depth_png, images["depth"], size_mm, "carving depth (final)",
                               compensated)
    for key, depth in images.items():
        if key.startswith("depth_"):
            stage = key[len("depth_"):]
            out[f"{key}.png"] = partial(depth_png, depth, size_mm,
                                        f"carving depth after '{stage}'",
                                        compensated if stage == "post" else None)
    if "profile" in images:
        out["profile.png"] = partial(profile_png, images["profile"])
    if history:
        out["convergence.png"] = partial(convergence_png, history)
    return out


def preview_files(images: dict, module_size_mm: float, samples_per_module: int,
                  history: list | None = None) -> dict:
    """name -> PNG bytes of every preview ``preview_makers`` lists."""
    makers = preview_makers(images, module_size_mm, samples_per_module, history)
    return {name: make() for name, make in makers.items()}
