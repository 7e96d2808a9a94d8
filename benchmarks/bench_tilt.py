"""The phone tilted, simulated and path-traced: ``python -m benchmarks.bench_tilt``.

Each model is carved with ``--tilt-tolerance 5`` and with the default ``--tilt-tolerance 0``
(the window predicted, not enforced). The simulator's tilt window of the first carving (the
report's
``light.predicted_tilt_window_deg``) is set beside ``verify_result``'s path-traced phone at
−10, −5, 0, +5 and +10° in the light's plane (+ toward the lamp) and ±5, ±10° across it, on the
ideal mesh, at ``--spp``. A view agrees when the simulator's window holds it and the photo
reads, or neither. Writes ``results/tilt.md``; about 2 min a model on 2 cores.
"""
from __future__ import annotations

import time

import shadowqr
from benchmarks.bench_print import request, verdict_mark
from benchmarks.common import load_average, machine, model_parser, write_table_page
from shadowqr.verify.result import verify_result

MODELS = ("demo", "box", "sphere", "vase")
IN_PLANE = (-10.0, -5.0, 0.0, 5.0, 10.0)
ACROSS = (-10.0, -5.0, 5.0, 10.0)
HEADER = ["model", "mean depth (mm), tolerance 5 / 0", "cost", "simulated window toward / away "
          "/ sideways (°)", "path-traced in plane −10 / −5 / 0 / +5 / +10",
          "path-traced sideways −10 / −5 / +5 / +10", "agree", "time (s)"]


def predicted(window: dict, tilt: float, across: bool) -> bool:
    """Whether the simulator's window holds the view (``tilt`` + toward the lamp)."""
    if tilt == 0.0:
        return True
    side = "sideways" if across else ("toward_lamp" if tilt > 0 else "away_from_lamp")
    return abs(tilt) <= float(window[side]) + 1e-9


def row_for(model: str, spp: int) -> tuple[list, int, int]:
    t0 = time.perf_counter()
    mesh, text, at, options = request(model)
    result = shadowqr.embed(mesh, text, at=at, **{**options, "tilt_tolerance_deg": 5.0})
    square = shadowqr.embed(mesh, text, at=at, **{**options, "tilt_tolerance_deg": 0.0})
    window = result.report["light"]["predicted_tilt_window_deg"]
    verdict = verify_result(result, seed=0, spp=spp, elevation_offsets_deg=(0.0,),
                            tilts_deg=IN_PLANE, side_tilts_deg=ACROSS)
    views = verdict["tilts"]
    agree = sum(predicted(window, v["tilt_deg"], v["across"]) == v["ok"] for v in views)
    marks = [verdict_mark(v["ok"], v["decoded_by"]) for v in views]
    depth, depth_0 = (r.report["metrics"]["mean_depth_mm"] for r in (result, square))
    row = [model, f"{depth:.3f} / {depth_0:.3f}", f"{depth / depth_0:.2f}×",
           " / ".join(f"{window[k]:g}" for k in ("toward_lamp", "away_from_lamp", "sideways")),
           " ".join(marks[:len(IN_PLANE)]), " ".join(marks[len(IN_PLANE):]),
           f"{agree}/{len(views)}", f"{time.perf_counter() - t0:.0f}"]
    return row, agree, len(views)


def main(argv=None) -> int:
    args = model_parser(__doc__, MODELS).parse_args(argv)
    t0, load = time.perf_counter(), load_average()
    runs = [row_for(model, args.spp) for model in args.models]
    agree, views = sum(r[1] for r in runs), sum(r[2] for r in runs)
    wall = time.perf_counter() - t0
    write_table_page(
        "tilt.md", "The phone tilted: simulated window against the path tracer", __doc__,
        HEADER, [r[0] for r in runs],
        f"Agreement: {agree}/{views} views ({100 * agree / views:.0f} %). ✓o / ✓z / ✓oz: "
        f"read by OpenCV / zxing / both; cost: mean depth with the tilt tolerance over without "
        f"it. {args.spp} spp. {machine(load)}; {wall:.0f} s wall.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
