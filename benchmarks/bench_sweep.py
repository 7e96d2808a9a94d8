"""Decode windows of the demos (issue "Will it scan?"): embed the bunny demo and a sphere code,
then sweep light elevation, azimuth, ambient level and scanning tilt with the independent
physically based renderer and the phone-camera emulation (50 noisy trials a point).

Run: ``python -m benchmarks.bench_sweep`` (a few minutes). Writes
``benchmarks/results/sweep.md``, ``sweep_<name>.json`` and ``sweep_<name>.png``.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import trimesh

import shadowqr
from shadowqr.cli.demo import DEMO_AT, DEMO_OPTIONS, DEMO_TEXT, bundled_model
from shadowqr.verify.plots import write_sweep_png
from shadowqr.verify.sweep import describe_window, sweep

RESULTS = Path(__file__).parent / "results"

CASES = {
    "bunny_demo": lambda: (bundled_model(), DEMO_TEXT, DEMO_AT, dict(DEMO_OPTIONS)),
    "sphere": lambda: (trimesh.creation.icosphere(subdivisions=6, radius=40.0),
                       "https://example.com/p/42", (0.0, 0.0, 40.0),
                       dict(version=3, module_size_mm=1.0)),
}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    trials = 50
    RESULTS.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, make in CASES.items():
        mesh, text, at, options = make()
        result = shadowqr.embed(mesh, text, at=at, **options)
        start = time.perf_counter()
        curves = sweep(result.mesh, result.report, trials=trials, seed=0)
        seconds = time.perf_counter() - start
        (RESULTS / f"sweep_{name}.json").write_text(json.dumps(curves, indent=1) + "\n")
        write_sweep_png(curves, RESULTS / f"sweep_{name}.png")
        window = curves["decode_window"]
        rows.append((name, result.report["qr"]["version"], result.report["light"]["elevation_deg"],
                     result.report["metrics"]["mean_depth_mm"], describe_window(window),
                     seconds))
        print(name, describe_window(window), f"{seconds:.0f} s", flush=True)
    lines = ["# Decode windows (`python -m benchmarks.bench_sweep`)", "",
             f"Independent Mitsuba render + phone-camera emulation, {trials} noisy trials a point; "
             "the window is the contiguous range of light elevations around the design "
             "elevation where at least 90 % of trials decode with any decoder.", "",
             "| case | version | design elevation (°) | D̄ (mm) | decode window | sweep time (s) |",
             "|---|---|---|---|---|---|"]
    for name, version, elevation, depth, window, seconds in rows:
        lines.append(f"| {name} | {version} | {elevation:.1f} | {depth:.3f} | {window} | "
                     f"{seconds:.0f} |")
    lines += ["", *[f"![{name}](sweep_{name}.png)" for name in CASES]]
    (RESULTS / "sweep.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
