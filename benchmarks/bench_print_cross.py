"""One carving in every material, as printed: ``python -m benchmarks.bench_print_cross``.

Which material should be the default? The one whose carving reads in every listed one. Each
model is carved once for ``--carved-for`` (default pla-white) on the FDM printer with
``--print-up auto``; PrusaSlicer's toolpaths of that one mesh are then path-traced in each
material of the table (``verify.printed.check_printed`` with the report's material block
replaced) at −2.5°, 0 and +2.5° off the design elevation, with the simulator's prediction
beside it (``material.predicted_reads_in``). Writes ``results/print_cross.md``; about 1 min
a model to carve and 40 s a material to slice and render, on 2 cores.
"""
from __future__ import annotations

import copy
import time

import shadowqr
from benchmarks.bench_agreement import OFFSETS
from benchmarks.bench_print import request, verdict_mark
from benchmarks.common import load_average, machine, model_parser, write_table_page
from shadowqr.fabrication.materials import MATERIALS
from shadowqr.verify.printed import check_printed

MODELS = ("demo", "box")
HEADER = ["model", "carved for", "elevation (°)", "mean depth (mm)", "rendered in",
          "simulator predicts", "path-traced −2.5 / 0 / +2.5"]


def rows_for(model: str, carved_for: str, spp: int) -> list[list]:
    mesh, text, at, options = request(model)
    options = {k: v for k, v in options.items() if k not in ("material", "printer", "print_up")}
    result = shadowqr.embed(mesh, text, at=at, material=carved_for, printer="fdm",
                            print_up="auto", **options)
    report = result.report
    predicted = set(report["material"].get("predicted_reads_in") or [])
    out = []
    for name, item in MATERIALS.items():
        swapped = copy.deepcopy(report)
        swapped["material"] = {**item.to_dict(), "predicted_reads_in": []}
        verdict = check_printed(result.mesh, swapped, spp=spp,
                                elevation_offsets_deg=OFFSETS).verdict
        by = {c["elevation_offset_deg"]: c for c in verdict["conditions"]}
        marks = " ".join(verdict_mark(by[o]["ok"], by[o]["decoded_by"]) for o in OFFSETS)
        out.append([model, carved_for, f"{report['light']['elevation_deg']:.1f}",
                    f"{report['metrics']['mean_depth_mm']:.3f}", name,
                    "reads" if name in predicted else "fails", marks])
    return out


def main(argv=None) -> int:
    parser = model_parser(__doc__, MODELS)
    parser.add_argument("--carved-for", default="pla-white")
    args = parser.parse_args(argv)
    t0, load = time.perf_counter(), load_average()
    rows = [row for model in args.models for row in rows_for(model, args.carved_for, args.spp)]
    wall = time.perf_counter() - t0
    write_table_page(
        "print_cross.md", "One carving in every material, as printed", __doc__, HEADER, rows,
        f"✓o / ✓z / ✓oz: read by OpenCV / zxing / both. {args.spp} spp. "
        f"{machine(load)}; {len(rows)} renders, {wall:.0f} s wall.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
