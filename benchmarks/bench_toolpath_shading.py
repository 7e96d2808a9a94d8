"""The simulator's light model on the toolpath surface: ``python -m benchmarks.bench_toolpath_shading``.

Why face-up FDM codes are refused (docs/method/printed_surface.md): each model is carved
(``write_unreadable``, so a refused print is carved too) on the FDM printer with the code
facing the layers (+Z up) and on a wall (``auto``). Three height fields over the code, 10
samples a module, are shaded with the simulator's own light model at the design light:
the ideal mesh, the layered height field the Judge shades (``fabrication.printed``), and the
surface of PrusaSlicer's beads (``verify.printed.toolpath_surface``). The table gives the
share of lit samples (white modules and the uncarved surface read as lit when above the
image's mid-grey) and the median sample: where the layered model keeps the white modules
white and the beads do not, the height field misses what the toolpaths print.
Writes ``results/toolpath_shading.md``. Needs PrusaSlicer and Mitsuba; about 2 min a case.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

import shadowqr
from benchmarks.bench_print import request
from benchmarks.common import load_average, machine, table, write_result
from shadowqr.datatypes import ShadeConfig
from shadowqr.fabrication import printed
from shadowqr.fabrication.printers import PRINTERS
from shadowqr.simulate import shade
from shadowqr.verify.printed import surface_heights, toolpath_surface
from shadowqr.verify.render import frame_from_report

SAMPLES = 10
MODELS = ("box", "sphere")
UPS = ("+Z", "auto")
HEADER = ["model", "print-up", "code tilt (°)", "light (°)", "surface",
          "median lit sample", "share above mid-grey"]


def heights(result) -> tuple[dict, float, np.ndarray]:
    """({surface: (n, n) heights}, sample spacing, the light in frame axes)."""
    report, mesh = result.report, result.mesh
    view = frame_from_report(report)
    half = 0.5 * (view.total_modules - 8) * view.module_size_mm
    n = int(round(2 * half / view.module_size_mm)) * SAMPLES
    ideal = np.nan_to_num(surface_heights(mesh.vertices, mesh.faces, view, half, n), nan=-3.0)
    beads = toolpath_surface(mesh, report)
    beads = np.nan_to_num(surface_heights(*beads, view, half, n), nan=-3.0)
    axes = np.stack([view.u, view.v, view.normal])
    up = np.asarray(report["print"]["up_model"], dtype=np.float64)
    profile = PRINTERS[report["print"]["printer"]]
    how = printed.Printing(up_frame=axes @ up, layer_mm=profile.layer_mm,
                           line_mm=profile.line_mm)
    g = (np.arange(n) + 0.5) / n * 2 * half - half
    layered = printed.printed_heights(ideal, g, g, how)
    light = axes @ np.asarray(report["light"]["direction"], dtype=np.float64)
    return {"ideal mesh": ideal, "layered (simulator)": layered, "toolpaths": beads}, \
        view.module_size_mm / SAMPLES, light


def rows_for(model: str, up: str) -> list[list]:
    mesh, text, at, options = request(model)
    result = shadowqr.embed(mesh, text, at=at, printer="fdm", print_up=up,
                            write_unreadable=True, **options)
    fields, spacing, light = heights(result)
    shader = shade.Shader(spacing, SAMPLES, ShadeConfig(**result.report["options"]["shade"]))
    normal = np.asarray(result.report["frame"]["normal"], dtype=np.float64)
    tilt = float(np.degrees(np.arccos(np.clip(
        normal @ np.asarray(result.report["print"]["up_model"]), -1.0, 1.0))))
    out = []
    for name, h in fields.items():
        q = shader.images(np.zeros_like(h), h, light).Qad
        mid = 0.5 * (q.min() + q.max())
        out.append([model, up, f"{tilt:.0f}", f"{result.report['light']['elevation_deg']:g}",
                    name, f"{np.median(q):.2f}", f"{np.mean(q > mid):.2f}"])
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=list(MODELS))
    args = parser.parse_args(argv)
    t0, load = time.perf_counter(), load_average()
    rows = [row for model in args.models for up in UPS for row in rows_for(model, up)]
    wall = time.perf_counter() - t0
    text = ["# The simulator's light model on the toolpath surface", "",
            __doc__.split("\n\n", 1)[1].strip(), "",
            *table(HEADER, rows), "",
            f"{machine(load)}; {len(rows) // 3} cases, {wall:.0f} s wall.", ""]
    write_result("toolpath_shading.md", "\n".join(text))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
