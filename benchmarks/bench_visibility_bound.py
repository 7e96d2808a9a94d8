"""What the ambient visibility depends on: ``python -m benchmarks.bench_visibility_bound``.

Three parts, written to ``results/visibility_bound.md``:

1. An idealised carving in the simulator: every black sample of a v4-M symbol cut just below
   the shadow line of the light at the top of the ±2.5° window (no optimizer, no raised
   occluders), with the light along the module grid or turned against it, at several light
   elevations and module sizes: the simulated ambient disparity of each.
2. Where the box's optimized carving (v4-M, 1.5 mm, 12°) is seen: its simulated ambient
   darkening split by how deep each sample is cut and by the finder patterns.
3. The path-traced disparity of the optimized box carving against the light elevation (the
   rows of ``visibility.json``), with a straight-line fit in tan(elevation + 2.5°).

About 20 s on 2 cores (no path tracing: part 3 reads ``bench_visibility``'s results).
"""
from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

import shadowqr
from benchmarks.common import MODELS, RESULTS, TEXT, load_average, machine, table, write_result
from shadowqr.code import qr
from shadowqr.io.meshes import load_mesh
from shadowqr.simulate.shade import Shader

#: The light window's half width above the design elevation (°): the carving's shadow line.
MARGIN_DEG = 2.5
SAMPLES = 5
QUIET = 4
#: Ray-march step back toward the light, in modules.
STEP = 0.04


def symbol(version: int = 4, ecc: str = "M") -> np.ndarray:
    """(n, n) bool dark modules of the benchmark payload, quiet zone included."""
    grid = qr.encode(TEXT, version=version, ecc=ecc, mask=None)
    return np.pad(grid.dark, QUIET, constant_values=False)


def ideal_heights(dark: np.ndarray, module_mm: float, tan_e: float,
                  azimuths_deg) -> np.ndarray:
    """Heights (mm, ≤ 0) of the idealised inward carving: each black sample as deep as the
    light, arriving along ``+u`` turned by each of ``azimuths_deg``, needs to leave it in the
    shadow of the white surface before it (the deepest over the azimuths)."""
    n = dark.shape[0]
    centres = (np.arange(n * SAMPLES) + 0.5) / SAMPLES
    x, y = np.meshgrid(centres, centres)
    dark_s = np.kron(dark, np.ones((SAMPLES, SAMPLES), dtype=bool))
    depth = np.zeros(dark_s.shape)
    for azimuth in azimuths_deg:
        dx, dy = math.cos(math.radians(azimuth)), math.sin(math.radians(azimuth))
        run = np.zeros(dark_s.shape)
        open_ = dark_s.copy()
        t = 0.0
        while open_.any():
            t += STEP
            i, j = np.floor(y - dy * t).astype(int), np.floor(x - dx * t).astype(int)
            inside = (i >= 0) & (i < n) & (j >= 0) & (j < n)
            white = ~inside | ~dark[np.clip(i, 0, n - 1), np.clip(j, 0, n - 1)]
            run[open_ & white] = t
            open_ &= ~white
        depth = np.maximum(depth, run * module_mm * tan_e)
    return -depth


def ideal_row(dark, elevation: float, module_mm: float, azimuth: float, tolerance: float):
    """One idealised case: [light, module, turn, tolerance, mean black depth, largest depth,
    simulated ambient disparity, the lightest black and darkest white module centre under the
    design light (the carving reads if the first is well below the second)]."""
    tan_e = math.tan(math.radians(elevation + MARGIN_DEG))
    turns = [azimuth] if tolerance == 0 else \
        [azimuth + f * tolerance for f in (-1.0, -0.5, 0.0, 0.5, 1.0)]
    h = ideal_heights(dark, module_mm, tan_e, turns)
    shader = Shader(module_mm / SAMPLES, SAMPLES)
    e, a = math.radians(elevation), math.radians(azimuth)
    light = np.array([-math.cos(e) * math.cos(a), -math.cos(e) * math.sin(a), math.sin(e)])
    images = shader.images(np.zeros_like(h), h, light)
    rms = float(np.sqrt(np.mean((images.Qa - images.U) ** 2)))
    centre = images.Qad[SAMPLES // 2::SAMPLES, SAMPLES // 2::SAMPLES]
    dark_s = np.kron(dark, np.ones((SAMPLES, SAMPLES), dtype=bool))
    return [f"{elevation:g}", f"{module_mm:g}", f"{azimuth:g}", f"±{tolerance:g}",
            f"{-h[dark_s].mean():.3f}", f"{-h.min():.2f}", f"{100 * rms:.1f} %",
            f"{centre[dark].max():.2f} / {centre[~dark].min():.2f}"]


def part_ideal() -> list[str]:
    dark = symbol()
    cases = [(12.0, 1.5, a, t) for t in (0.0, 10.0) for a in (0.0, 20.0, 30.0, 45.0)]
    cases += [(e, 1.5, 0.0, 0.0) for e in (4.0, 6.0, 8.0, 10.0, 16.0, 20.0, 25.0)]
    cases += [(12.0, m, 0.0, 0.0) for m in (1.0, 2.0)]
    rows = [ideal_row(dark, *case) for case in cases]
    return table(["light (°)", "module (mm)", "light turned against the grid (°)",
                  "azimuth tolerance (°)", "mean black depth (mm)", "largest depth (mm)",
                  "sim. ambient disparity",
                  "under the light: lightest black / darkest white module"], rows)


def part_split() -> tuple[list[str], dict]:
    """The optimized box carving's simulated darkening by cut depth and by finder pattern."""
    box = MODELS["box"]
    options = {**box.options, "version": 4, "light_elevation_deg": 12.0}
    result = shadowqr.embed(load_mesh(box.make()), TEXT, box.at, **options)
    diff = result.images["Qa"] - result.images["U"]
    depth = result.images["depth"]
    energy = float(np.sum(diff ** 2))
    bins = [("raised (> 0.01 mm out)", depth > 0.01),
            ("uncut (within 0.01 mm)", np.abs(depth) <= 0.01)]
    bins += [(f"cut {lo:g}–{hi:g} mm", (-depth > lo) & (-depth <= hi))
             for lo, hi in ((0.01, 0.2), (0.2, 0.5), (0.5, 1.0), (1.0, 99.0))]
    bins.append(("the three finder patterns and separators", _finder_mask(result.report, depth)))
    rows = [[name, f"{100 * m.mean():.1f} %", f"{100 * np.sum(diff[m] ** 2) / energy:.0f} %",
             f"{diff[m].mean():+.3f}"] for name, m in bins]
    lines = table(["samples", "share of the area", "share of the squared difference",
                   "mean grey change"], rows)
    return lines, result.report["metrics"]


def _finder_mask(report: dict, depth: np.ndarray) -> np.ndarray:
    """Sample mask of the 8 × 8 finder corners (pattern and separator) as carved: the symbol's
    quarter turn is the one whose dark modules best match the modules cut or left uncut."""
    q = report["qr"]["quiet_zone_modules"]
    grid = qr.encode(TEXT, version=report["qr"]["version"], ecc=report["qr"]["ecc"],
                     mask=report["qr"]["mask"])
    dark = np.pad(grid.dark, q, constant_values=False)
    n, n_sym = dark.shape[0], grid.dark.shape[0]
    per = depth.shape[0] // n
    cut = depth.reshape(n, per, n, per).min(axis=(1, 3)) < -0.01
    turn = max(range(4), key=lambda k: np.mean(np.rot90(dark, k) == cut))
    corners = np.zeros((n, n), dtype=bool)
    for r, c in ((q, q), (q, q + n_sym - 8), (q + n_sym - 8, q)):
        corners[r:r + 8, c:c + 8] = True
    return np.kron(np.rot90(corners, turn), np.ones((per, per), dtype=bool))


def part_law() -> list[str]:
    """The box's path-traced disparity against the light, from visibility.json."""
    runs = json.loads((RESULTS / "visibility.json").read_text(encoding="utf-8"))
    points = {}
    for label in ("after", "levers", "law"):
        for row in runs.get(label, {}).get("rows", []):
            if (row.get("ok") and row["model"].startswith("box") and row["method"] == "optimized"
                    and "pbr" in row and "modules" not in row["settings"]
                    and ("light" in row["settings"] or row["settings"] == "v4-M, 1.5 mm, 12°")):
                points[row["elevation_deg"]] = (row["pbr"], row["noise_floor"])
    e = np.array(sorted(points))
    x = np.tan(np.radians(e + MARGIN_DEG))
    y = np.array([points[k][0] for k in e])
    b, a = np.polyfit(x, y, 1)
    rows = [[f"{k:g}", f"{xx:.3f}", f"{100 * yy:.1f} %", f"{100 * (a + b * xx):.1f} %"]
            for k, xx, yy in zip(e, x, y)]
    lines = table(["light (°)", "tan(light + 2.5°)", "PBR ambient disparity", "fit"], rows)
    lines += ["", f"Fit: PBR ≈ {100 * a:.1f} % + {100 * b:.1f} % × tan(light + 2.5°) "
              f"(noise floor {100 * points[e[0]][1]:.1f} %)."]
    for goal in (0.03, 0.04):
        t = (goal - a) / b
        at = math.degrees(math.atan(t)) - MARGIN_DEG if t > 0 else float("nan")
        lines.append(f"- {100 * goal:.0f} % would need a light at about {at:.1f}° on this face.")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.parse_args(argv)
    load = load_average()
    t0 = time.perf_counter()
    ideal = part_ideal()
    split, metrics = part_split()
    law = part_law()
    text = "\n".join([
        "# What the ambient visibility depends on (`python -m benchmarks.bench_visibility_bound`)",
        "", f"Payload {TEXT!r}, v4-M. {machine(load, system=False)}; "
        f"{time.perf_counter() - t0:.0f} s wall.", "",
        "## 1. An idealised carving in the simulator", "",
        "Every black sample cut just below the shadow line of the light at the top of the "
        "±2.5° window (the light and the turned lights of the tolerance), nothing raised, "
        "nothing flipped: the simulator's ambient disparity over the symbol and quiet zone.",
        "", *ideal, "",
        "## 2. Where the optimized box carving is seen", "",
        f"Box 120×120×20 mm, v4-M, 1.5 mm, 12° (simulated ambient disparity "
        f"{100 * metrics['ambient_disparity']:.1f} %, D̄ {metrics['mean_depth_mm']:.3f} mm). "
        "Each sample's share of the squared ambient difference, by how deep it is cut.", "",
        *split, "",
        "## 3. The path-traced disparity against the light", "",
        "The optimized box carving (v4-M, 1.5 mm) at each light elevation measured by "
        "`bench_visibility` (labels after, levers, law).", "", *law, ""])
    print(text)
    print(f"wrote {write_result('visibility_bound.md', text)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
