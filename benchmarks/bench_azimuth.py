"""The lamp turned about the normal: ``python -m benchmarks.bench_azimuth``.

For the demo and the benchmark models, carve with ``azimuth_tolerance_deg`` = 0, 5, 10, 15
and check each carved mesh in the path tracer with the lamp turned and tilted. Writes
``results/azimuth.md``.
"""
from __future__ import annotations

import argparse
import time

from benchmarks.common import (MODELS, TEXT, f3, load_average, machine, render, short_error,
                               table, write_result)
from shadowqr.data import DEMO_AT, DEMO_OPTIONS, DEMO_TEXT, bundled_model
from shadowqr.errors import UserError
from shadowqr.pipeline import embed
from shadowqr.verify.result import DEFAULT_SPP
from shadowqr.verify.run import run_verification

TOLERANCES = (0.0, 5.0, 10.0, 15.0)
TURNS = (-15.0, -10.0, -5.0, 5.0, 10.0, 15.0)
ELEVATION_OFFSETS = (-2.5, 2.5)
CASES = ("demo", "box", "sphere", "vase")
HEADER = ["model", "δ (°)", "method", "D̄ (mm)", "vs δ=0", "max out (mm)",
          "simulated elevations (°)", "simulated turns (°)", "path-traced turns read (°)",
          "path-traced ±2.5° read", "s"]


def carve(name: str, tolerance: float):
    """The EmbedResult of ``name`` carved for ``tolerance``."""
    if name == "demo":
        return embed(bundled_model(), DEMO_TEXT, DEMO_AT, **DEMO_OPTIONS,
                     azimuth_tolerance_deg=tolerance)
    model = MODELS[name]
    return embed(model.make(), TEXT, model.at, **model.options, azimuth_tolerance_deg=tolerance)


def path_traced(result, spp: int) -> tuple[list[float], list[float]]:
    """(turns that decode, elevation offsets that decode) in the path tracer."""
    verdict = run_verification(result.mesh, result.report, spp=spp,
                               elevation_offsets_deg=(0.0, *ELEVATION_OFFSETS),
                               azimuth_offsets_deg=TURNS, with_ambient_check=False).verdict
    conditions = verdict["conditions"]
    turns = [c["azimuth_offset_deg"] for c in conditions
             if c["azimuth_offset_deg"] and c["ok"]]
    elevations = [c["elevation_offset_deg"] for c in conditions
                  if c["elevation_offset_deg"] and not c["azimuth_offset_deg"] and c["ok"]]
    return turns, elevations


def row(name: str, tolerance: float, base: float | None, spp: int) -> tuple[list, float]:
    t0 = time.perf_counter()
    try:
        result = carve(name, tolerance)
    except UserError as exc:
        return [name, f"{tolerance:g}", "refused: " + short_error(str(exc)), *["—"] * 8], None
    report = result.report
    light, m = report["light"], report["metrics"]
    turns, elevations = path_traced(result, spp)
    depth = m["mean_depth_mm"]
    ratio = "—" if not base else f"{depth / base:.2f}"
    return [name, f"{tolerance:g}", m["method"], f3(depth), ratio, f"{m['max_outward_mm']:.2f}",
            _span(light["predicted_window_deg"]), _span(light["predicted_azimuth_window_deg"]),
            ", ".join(f"{t:+g}" for t in turns) or "none",
            ", ".join(f"{e:+g}" for e in elevations) or "none",
            f"{time.perf_counter() - t0:.0f}"], depth


def _span(window) -> str:
    return "—" if not window else f"{window[0]:.1f} … {window[1]:.1f}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default=",".join(CASES))
    parser.add_argument("--spp", type=int, default=DEFAULT_SPP)
    args = parser.parse_args(argv)
    load, t0 = load_average(), time.perf_counter()
    rows = []
    for name in args.cases.split(","):
        base = None
        for tolerance in TOLERANCES:
            cells, depth = row(name, tolerance, base, args.spp)
            base = depth if tolerance == 0 else base
            rows.append(cells)
            print(" | ".join(cells), flush=True)
    text = render("azimuth.md", {
        "tolerances": ", ".join(f"{t:g}" for t in TOLERANCES),
        "offsets": ", ".join(f"{t:+g}" for t in TURNS), "text": TEXT, "spp": args.spp,
        "machine": machine(load), "wall": f"{time.perf_counter() - t0:.0f}",
        "table": table(HEADER, rows), "notes": []})
    print(write_result("azimuth.md", text))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
