"""Preview images a person can judge at a glance (like the paper's Figure 2, bottom row)."""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image

from .meshfile import atomic_write_bytes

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


def write_previews(folder, images: dict, module_size_mm: float, samples_per_module: int,
                   extra_depths: dict | None = None) -> list[str]:
    """Write U.png, Qa.png, Qad.png and depth.png (+ depth_<stage>.png) into ``folder``.

    Returns the file names written.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for key in ("U", "Qa", "Qad"):
        atomic_write_bytes(folder / f"{key}.png", grey_png(images[key]))
        names.append(f"{key}.png")
    size_mm = module_size_mm / samples_per_module * images["depth"].shape[1]
    atomic_write_bytes(folder / "depth.png",
                       depth_png(images["depth"], size_mm, "carving depth (final)"))
    names.append("depth.png")
    for stage, depth in (extra_depths or {}).items():
        name = f"depth_{stage}.png"
        atomic_write_bytes(folder / name, depth_png(depth, size_mm, f"carving depth ({stage})"))
        names.append(name)
    return names
