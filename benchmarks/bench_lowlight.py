"""Curved spots under a low light: ``python -m benchmarks.bench_lowlight``.

At the benchmark's module sizes most curved spots need a light steeper than 20° (part of the
surface falls away from any lower light; ``optimize.md`` lists them as not run). A smaller code
is flatter: for the bunny, the sphere and the vase at the spots of ``bench_optimize``, versions
3 and 4, this finds the largest module size in ``SIZES`` whose spot needs at most the design
elevation minus 2.5° (so the physically based check's lower light still reaches every white
module), then carves it with the initial (§4.1) and the optimized (§5) method at 12° and 20°
and checks the optimized mesh in the physically based renderer at the design light and ±2.5°.
Writes ``results/lowlight.md``.
"""
from __future__ import annotations

import argparse
import os
import platform
import time

from benchmarks.bench_optimize import MODELS, RESULTS, TEXT, Runner, f3, short_error, table

CASES = ("bunny", "sphere", "vase")
VERSIONS = (3, 4)
ELEVATIONS = (12.0, 20.0)
SIZES = (1.2, 1.0, 0.8)
#: The physically based check's lower light: the spot must need no more than elevation - this.
LOW_DEG = 2.5


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.parse_args(argv)
    RESULTS.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    runner = Runner()
    rows, notes, flags = [], [], []
    for name in CASES:
        for version in VERSIONS:
            needs = {}
            for size in SIZES:
                r = runner.run("lowlight", name, version=version, method="initial",
                               module_size_mm=size)
                if r["ok"]:
                    needs[size] = r["report"]["light"]["min_elevation_deg"]
                else:
                    notes.append(f"{name} v{version}, {size:g} mm: {short_error(r['error'])}")
            for elev in ELEVATIONS:
                fits = [s for s in SIZES if s in needs and needs[s] <= elev - LOW_DEG]
                if not fits:
                    sizes = ", ".join(f"{s:g}" for s in SIZES)
                    if needs:
                        flat = min(needs, key=needs.get)
                        why = f"the flattest, {flat:g} mm, needs {needs[flat]:.1f}°"
                    else:
                        why = "none can be placed"
                    notes.append(f"{name} v{version} @ {elev:g}°: at no module size of {sizes} "
                                 f"mm does the {elev - LOW_DEG:g}° light reach every white "
                                 f"module ({why})")
                    continue
                size = max(fits)
                runs = {m: runner.run("lowlight", name, version=version, method=m,
                                      module_size_mm=size, light_elevation_deg=elev,
                                      verify=m == "optimized")
                        for m in ("initial", "optimized")}
                if not all(r["ok"] for r in runs.values()):
                    notes.append(f"{name} v{version} @ {elev:g}°, {size:g} mm: " + " / ".join(
                        short_error(r["error"]) for r in runs.values() if not r["ok"]))
                    continue
                init, opt = (runs[m]["report"]["metrics"] for m in ("initial", "optimized"))
                ratio = opt["mean_depth_mm"] / init["mean_depth_mm"]
                decoded = runs["optimized"]["verify"]["decoded"]
                pbr = " ".join("✓" if decoded.get(o) else "✗" for o in (-2.5, 0.0, 2.5))
                down = opt["visual_disparity"] < init["visual_disparity"]
                if ratio > 0.5 or not down or "✗" in pbr:
                    flags.append(f"{name} v{version} @ {elev:g}°, {size:g} mm: D̄ ratio "
                                 f"{ratio:.2f}, disparity down {down}, PBR {pbr}")
                rows.append([name, version, f"{size:g}", f"{needs[size]:.1f}", f"{elev:g}",
                             opt["method"], f3(init["mean_depth_mm"]),
                             f3(opt["mean_depth_mm"]), f"{ratio:.2f}" + (" ⚠" if ratio > 0.5
                                                                         else ""),
                             f"{init['visual_disparity']:.4f}", f"{opt['visual_disparity']:.4f}",
                             pbr])
    wall = time.perf_counter() - t0
    lines = [
        "# Curved spots under a low light (`python -m benchmarks.bench_lowlight`)", "",
        __doc__.split("\n\n", 1)[1].strip().replace("\n", " "), "",
        f"Payload {TEXT!r}, ECC M, seed 0. Spots: " + "; ".join(
            f"{k}: {MODELS[k][3].split(',')[0]} at ({', '.join(f'{c:g}' for c in MODELS[k][1])})"
            for k in CASES) + ".", "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs (1-minute load average "
        f"{load:.1f} at the start), Python {platform.python_version()}. "
        f"{sum(1 for r in runner.rows if not r['shared_run'])} embed runs, {wall:.0f} s wall.",
        "",
        "'needs' = the spot's minimal elevation at that module size (white modules all lit); "
        "D̄ = mean |displacement| over carved samples (report); PBR = the physically based "
        "check of the optimized mesh at the design elevation −2.5°, +0, +2.5°; ⚠ marks "
        "D̄_opt/D̄_init > 0.5. Codes below 1.2 mm modules carry the report's warning that "
        "printed codes read reliably from 1.2 mm up (paper, Figure 19).", "",
        *table(["model", "v", "module (mm)", "needs (°)", "light (°)", "method",
                "D̄ initial (mm)", "D̄ optimized (mm)", "opt/init", "disparity initial",
                "disparity optimized", "PBR −2.5° / 0 / +2.5°"], rows), "",
        "Not run:", "", *(f"- {n}" for n in notes or ["(none)"]), "",
        "## Flags", "", *(f"- {f}" for f in flags or ["(none)"]), "",
    ]
    text = "\n".join(lines)
    print(text)
    path = RESULTS / "lowlight.md"
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    print(f"wrote {path} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
