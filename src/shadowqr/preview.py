"""Preview images a person can judge at a glance (like the paper's Figure 2, bottom row)."""
from __future__ import annotations

import io

import numpy as np
from PIL import Image

#: Long side of the grey previews in pixels (nearest-neighbour upscaled from the sample grid).
PREVIEW_PIXELS = 820


def grey_png(image: np.ndarray) -> bytes:
    """PNG bytes of a [0, 1] grey image, upscaled by an integer factor."""
    image = np.clip(np.asarray(image, dtype=np.float64), 0.0, 1.0)
    factor = max(1, PREVIEW_PIXELS // max(image.shape))
    big = np.kron(image, np.ones((factor, factor)))
    buffer = io.BytesIO()
    Image.fromarray(np.round(big * 255).astype(np.uint8), mode="L").save(buffer, format="PNG")
    return buffer.getvalue()


def depth_png(displacement_mm: np.ndarray, size_mm: float, title: str = "") -> bytes:
    """PNG bytes of a colour-coded displacement map over a region ``size_mm`` wide:
    blue inward, red outward, white untouched."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    ax.set_title(title or "carving depth")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", metadata={"Software": None})
    plt.close(fig)
    return buffer.getvalue()


def preview_files(images: dict, module_size_mm: float, samples_per_module: int) -> dict:
    """name -> PNG bytes: U, Qa, Qad, depth (final) and depth_<stage> for every stage given."""
    out = {f"{key}.png": grey_png(images[key]) for key in ("U", "Qa", "Qad")}
    size_mm = module_size_mm / samples_per_module * images["depth"].shape[1]
    out["depth.png"] = depth_png(images["depth"], size_mm, "carving depth (final)")
    for key, depth in images.items():
        if key.startswith("depth_"):
            stage = key[len("depth_"):]
            out[f"{key}.png"] = depth_png(depth, size_mm, f"carving depth after '{stage}'")
    return out

