"""Room light against the lamp (the paper's Figure 18 b): ``python -m benchmarks.bench_ambient``.

Each model is carved with the default settings; the report's ``scan.room`` gives the brightest
room the simulator predicts it reads in (a multiple of the paper's ambient light, I_a = 32.6
against I_d = 1227.6). ``verify_result`` then photographs the ideal mesh under the lamp at
−2.5, 0 and +2.5° in the simulator's rooms, 1–16 times the paper's (the ambient render scaled: it is linear in
the sky's radiance). A room agrees when the simulator's promise holds it (at the design
elevation) and the photo reads, or neither. Writes ``results/ambient.md``; about 1.5 min a
model on 2 cores.
"""
from __future__ import annotations

import time

import shadowqr
from benchmarks.bench_print import request
from benchmarks.common import load_average, machine, model_parser, write_table_page
from shadowqr.carving.judge import ROOM_SCALES
from shadowqr.verify.result import verify_result

MODELS = ("demo", "box", "sphere", "vase")
SCALES = tuple(s for s in ROOM_SCALES if s <= 16.0)   # the simulator's own rooms
OFFSETS = (-2.5, 0.0, 2.5)
#: The paper's room and lamp as it measured them (lux on the code, §4.2): the room over the lamp.
PAPER_RATIO = 32.6 / 1227.6


def row_for(model: str, spp: int) -> tuple[list, list, int, bool]:
    t0 = time.perf_counter()
    mesh, text, at, options = request(model)
    result = shadowqr.embed(mesh, text, at=at, **options)
    room = result.report["scan"]["room"]
    promised = float(room["ambient_scale"]) if room else 0.0
    verdict = verify_result(result, seed=0, spp=spp, elevation_offsets_deg=OFFSETS,
                            ambient_scales=[s for s in SCALES if s != 1.0])
    by = {(r["ambient_scale"], r["elevation_offset_deg"]): r for r in verdict["rooms"]}
    for c in verdict["conditions"]:
        if c["azimuth_offset_deg"] == 0.0:
            by[(1.0, c["elevation_offset_deg"])] = c
    cells, reads_all = [], []
    agree = 0
    holds = promised in SCALES and by[(promised, 0.0)]["ok"]
    for scale in SCALES:
        marks = [by[(scale, o)] for o in OFFSETS]
        cells.append("".join("✓" if m["ok"] else "✗" for m in marks))
        reads_all.append(all(m["ok"] for m in marks))
        agree += (scale <= promised) == by[(scale, 0.0)]["ok"]
    row = [model, f"{result.report['light']['elevation_deg']:.1f}",
           f"{result.report['metrics']['mean_depth_mm']:.3f}",
           f"{promised:g}× ({100 * PAPER_RATIO * promised:.0f} %)", *cells,
           f"{agree}/{len(SCALES)}", f"{time.perf_counter() - t0:.0f}"]
    return row, reads_all, agree, holds


def main(argv=None) -> int:
    args = model_parser(__doc__, MODELS).parse_args(argv)
    t0, load = time.perf_counter(), load_average()
    runs = [row_for(model, args.spp) for model in args.models]
    header = ["model", "elevation (°)", "mean depth (mm)", "simulator: brightest room"] + [
        f"{s:g}× ({100 * PAPER_RATIO * s:.0f} %)" for s in SCALES] + ["agree", "time (s)"]
    rate = ["**read at all three**", "", "", ""] + [
        f"{sum(r[1][i] for r in runs)}/{len(runs)}" for i in range(len(SCALES))] + ["", ""]
    agree = sum(r[2] for r in runs)
    held = sum(bool(r[3]) for r in runs)
    wall = time.perf_counter() - t0
    write_table_page(
        "ambient.md", "Room light against the lamp", __doc__, header,
        [r[0] for r in runs] + [rate],
        "Columns: the room as a multiple of the paper's ambient light (its light on the code as "
        "a share of the lamp's); each cell is the lamp at −2.5 / 0 / +2.5°. Agreement at the "
        f"design elevation: {agree}/{len(runs) * len(SCALES)}; the simulator's promise (its "
        f"brightest room) reads in the path tracer at the design elevation on {held} of "
        f"{len(runs)} models. {args.spp} spp. {machine(load)}; {wall:.0f} s wall.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
