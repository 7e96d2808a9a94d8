"""Curved spots under a low light: ``python -m benchmarks.bench_lowlight``.

For the bunny, sphere and vase spots of ``bench_optimize`` (versions 3 and 4), find the largest
module size whose spot a 12° or 20° light still reaches (with 2.5° to spare), carve it with the
initial and the optimized method and check the optimized mesh in the physically based renderer.
Writes ``results/lowlight.md``.
"""
from __future__ import annotations

import argparse
import time

from benchmarks.common import (MODELS, TEXT, Runner, f3, load_average, machine, render,
                               short_error, spot_text, table, write_result)

CASES = ("bunny", "sphere", "vase")
VERSIONS = (3, 4)
ELEVATIONS = (12.0, 20.0)
SIZES = (1.2, 1.0, 0.8)
#: The physically based check's lower light: the spot must need no more than elevation - this.
LOW_DEG = 2.5
HEADER = ["model", "v", "module (mm)", "needs (°)", "light (°)", "method", "D̄ initial (mm)",
          "D̄ optimized (mm)", "opt/init", "disparity initial", "disparity optimized",
          "PBR −2.5° / 0 / +2.5°"]


def minimal_elevations(runner: Runner, name: str, version: int, notes: list[str]) -> dict:
    """{module size: the spot's minimal light elevation} for the sizes that can be placed."""
    needs = {}
    for size in SIZES:
        r = runner.run("lowlight", name, version=version, method="initial", module_size_mm=size)
        if r["ok"]:
            needs[size] = r["report"]["light"]["min_elevation_deg"]
        else:
            notes.append(f"{name} v{version}, {size:g} mm: {short_error(r['error'])}")
    return needs


def _no_size(name: str, version: int, elev: float, needs: dict) -> str:
    sizes = ", ".join(f"{s:g}" for s in SIZES)
    if needs:
        flat = min(needs, key=needs.get)
        why = f"the flattest, {flat:g} mm, needs {needs[flat]:.1f}°"
    else:
        why = "none can be placed"
    return (f"{name} v{version} @ {elev:g}°: at no module size of {sizes} "
            f"mm does the {elev - LOW_DEG:g}° light reach every white "
            f"module ({why})")


def carve_low(runner: Runner, name: str, version: int, elev: float, needs: dict,
              notes: list[str], flags: list[str]) -> list | None:
    """The table row of both methods at light ``elev`` with the largest module size it
    reaches, or None (the reason added to ``notes``)."""
    fits = [s for s in SIZES if s in needs and needs[s] <= elev - LOW_DEG]
    if not fits:
        notes.append(_no_size(name, version, elev, needs))
        return None
    size = max(fits)
    runs = {m: runner.run("lowlight", name, version=version, method=m,
                          module_size_mm=size, light_elevation_deg=elev,
                          verify=m == "optimized")
            for m in ("initial", "optimized")}
    if not all(r["ok"] for r in runs.values()):
        notes.append(f"{name} v{version} @ {elev:g}°, {size:g} mm: " + " / ".join(
            short_error(r["error"]) for r in runs.values() if not r["ok"]))
        return None
    init, opt = (runs[m]["report"]["metrics"] for m in ("initial", "optimized"))
    ratio = opt["mean_depth_mm"] / init["mean_depth_mm"]
    decoded = runs["optimized"]["verify"]["decoded"]
    pbr = " ".join("✓" if decoded.get(o) else "✗" for o in (-2.5, 0.0, 2.5))
    down = opt["visual_disparity"] < init["visual_disparity"]
    if ratio > 0.5 or not down or "✗" in pbr:
        flags.append(f"{name} v{version} @ {elev:g}°, {size:g} mm: D̄ ratio "
                     f"{ratio:.2f}, disparity down {down}, PBR {pbr}")
    return [name, version, f"{size:g}", f"{needs[size]:.1f}", f"{elev:g}",
            opt["method"], f3(init["mean_depth_mm"]),
            f3(opt["mean_depth_mm"]), f"{ratio:.2f}" + (" ⚠" if ratio > 0.5 else ""),
            f"{init['visual_disparity']:.4f}", f"{opt['visual_disparity']:.4f}", pbr]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.parse_args(argv)
    load = load_average()
    t0 = time.perf_counter()
    runner = Runner()
    rows, notes, flags = [], [], []
    for name in CASES:
        for version in VERSIONS:
            needs = minimal_elevations(runner, name, version, notes)
            for elev in ELEVATIONS:
                row = carve_low(runner, name, version, elev, needs, notes, flags)
                if row is not None:
                    rows.append(row)
    wall = time.perf_counter() - t0
    text = render("lowlight.md", {
        "text": repr(TEXT), "machine": machine(load, system=False), "wall": f"{wall:.0f}",
        "spots": "; ".join(f"{k}: {MODELS[k].label.split(',')[0]} at {spot_text(MODELS[k].at)}"
                           for k in CASES),
        "computed": sum(1 for r in runner.rows if not r["shared_run"]),
        "table": table(HEADER, rows), "notes": [f"- {n}" for n in notes or ["(none)"]],
        "flags": [f"- {f}" for f in flags or ["(none)"]]})
    print(text)
    path = write_result("lowlight.md", text)
    print(f"wrote {path} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
