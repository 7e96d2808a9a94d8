"""Decode windows of the demos: embed the bunny demo and a sphere code, then sweep light
elevation, azimuth, ambient level and scanning tilt with the independent physically based
renderer and the phone-camera emulation (50 noisy trials a point).

Run: ``python -m benchmarks.bench_sweep`` (a few minutes). Writes
``benchmarks/results/sweep.md``, ``sweep_<name>.json`` and ``sweep_<name>.png``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import trimesh

import shadowqr
from benchmarks.common import RESULTS, TEXT, render, table, write_result
from shadowqr.cli.demo import DEMO_AT, DEMO_OPTIONS, DEMO_TEXT, bundled_model
from shadowqr.verify.plots import write_sweep_png
from shadowqr.verify.sweep import describe_window, sweep

TRIALS = 50
CASES = {
    "bunny_demo": lambda: (bundled_model(), DEMO_TEXT, DEMO_AT, dict(DEMO_OPTIONS)),
    "sphere": lambda: (trimesh.creation.icosphere(subdivisions=6, radius=40.0),
                       TEXT, (0.0, 0.0, 40.0), dict(version=3, module_size_mm=1.0)),
}
HEADER = ["case", "version", "design elevation (°)", "D̄ (mm)", "decode window",
          "sweep time (s)"]


def sweep_case(name: str, make) -> list:
    """Embed one case, sweep it, write its curves (JSON) and plot; returns its table row."""
    mesh, text, at, options = make()
    result = shadowqr.embed(mesh, text, at=at, **options)
    start = time.perf_counter()
    curves = sweep(result.mesh, result.report, trials=TRIALS, seed=0)
    seconds = time.perf_counter() - start
    write_result(f"sweep_{name}.json", json.dumps(curves, indent=1) + "\n")
    write_sweep_png(curves, RESULTS / f"sweep_{name}.png")
    window = describe_window(curves["decode_window"])
    print(name, window, f"{seconds:.0f} s", flush=True)
    rep = result.report
    return [name, rep["qr"]["version"], f"{rep['light']['elevation_deg']:.1f}",
            f"{rep['metrics']['mean_depth_mm']:.3f}", window, f"{seconds:.0f}"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.parse_args(argv)
    RESULTS.mkdir(parents=True, exist_ok=True)
    rows = [sweep_case(name, make) for name, make in CASES.items()]
    text = render("sweep.md", {
        "trials": TRIALS, "table": table(HEADER, rows),
        "images": [f"![{name}](sweep_{name}.png)" for name in CASES]})
    write_result("sweep.md", text)
    print(text.rstrip("\n"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
