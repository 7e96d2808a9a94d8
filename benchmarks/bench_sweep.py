"""Decode windows of the demos: embed the bunny demo and a sphere code, then sweep light
elevation, azimuth, ambient level and scanning tilt with the independent physically based
renderer and the phone-camera emulation (50 noisy trials a point).

Run: ``python -m benchmarks.bench_sweep [--grid]`` (a few minutes; ``--grid`` also sweeps
every light elevation x azimuth pair, azimuths -15..+15 degrees, several times longer). Writes
``benchmarks/results/sweep.md``, ``sweep_<name>.json``, ``sweep_<name>.png`` and with
``--grid`` ``sweep_<name>_grid.png``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import trimesh

import shadowqr
from benchmarks.common import RESULTS, TEXT, render, table, write_result
from shadowqr.data import DEMO_AT, DEMO_OPTIONS, DEMO_TEXT, bundled_model
from shadowqr.io.meshes import atomic_write_bytes
from shadowqr.verify.plots import grid_png, write_sweep_png
from shadowqr.verify.sweep import describe_window, sweep

TRIALS = 50
CASES = {
    "bunny_demo": lambda: (bundled_model(), DEMO_TEXT, DEMO_AT, dict(DEMO_OPTIONS)),
    "sphere": lambda: (trimesh.creation.icosphere(subdivisions=6, radius=40.0),
                       TEXT, (0.0, 0.0, 40.0), dict(version=3, module_size_mm=1.0)),
}
HEADER = ["case", "version", "design elevation (°)", "D̄ (mm)", "decode window",
          "sweep time (s)"]
#: Azimuth offsets of the ``--grid`` sweep (the issue's goal is +-10 degrees).
GRID_AZIMUTHS_DEG = (-15.0, -10.0, -5.0, 0.0, 5.0, 10.0, 15.0)
GRID_HEADER = ["azimuths read at the design elevation", "elevation x azimuth read"]


def sweep_case(name: str, make, grid: bool = False) -> list:
    """Embed one case, sweep it, write its curves (JSON) and plots; returns its table row."""
    mesh, text, at, options = make()
    result = shadowqr.embed(mesh, text, at=at, **options)
    start = time.perf_counter()
    curves = sweep(result.mesh, result.report, trials=TRIALS, seed=0,
                   azimuths_deg=GRID_AZIMUTHS_DEG if grid else None)
    seconds = time.perf_counter() - start
    write_result(f"sweep_{name}.json", json.dumps(curves, indent=1) + "\n")
    write_sweep_png(curves, RESULTS / f"sweep_{name}.png")
    window = describe_window(curves["decode_window"])
    print(name, window, f"{seconds:.0f} s", flush=True)
    rep = result.report
    row = [name, rep["qr"]["version"], f"{rep['light']['elevation_deg']:.1f}",
           f"{rep['metrics']['mean_depth_mm']:.3f}", window, f"{seconds:.0f}"]
    if grid:
        atomic_write_bytes(RESULTS / f"sweep_{name}_grid.png", grid_png(curves))
        cells = curves["grid"]
        design_row = cells["read"][cells["elevation_offsets_deg"].index(0.0)]
        row += [", ".join(f"{a:+g}°" for a, ok in zip(cells["azimuth_offsets_deg"], design_row)
                          if ok) or "none",
                f"{cells['points_read']} of {sum(map(len, cells['read']))}"]
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", action="store_true",
                        help="also sweep every light elevation x azimuth pair "
                             f"(azimuths {', '.join(f'{a:+g}' for a in GRID_AZIMUTHS_DEG)})")
    args = parser.parse_args(argv)
    RESULTS.mkdir(parents=True, exist_ok=True)
    rows = [sweep_case(name, make, args.grid) for name, make in CASES.items()]
    images = [f"![{name}](sweep_{name}.png)" for name in CASES]
    if args.grid:
        images += [f"![{name} grid](sweep_{name}_grid.png)" for name in CASES]
    text = render("sweep.md", {
        "trials": TRIALS, "table": table(HEADER + (GRID_HEADER if args.grid else []), rows),
        "images": images})
    write_result("sweep.md", text)
    print(text.rstrip("\n"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
