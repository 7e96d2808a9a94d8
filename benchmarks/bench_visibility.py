"""How visible the carving is under ambient light: ``python -m benchmarks.bench_visibility``.

Each case is carved once (the flat box with each of the four methods) and checked once in the
path-traced verifier against the uncarved model: the ambient disparity the simulator predicts,
the path-traced one (``verify.ambient_disparity_pbr``) with the render's noise floor, the
largest steps, the predicted light windows and the verify verdict at the design light, ±2.5°
and the azimuth tolerance. ``--label`` names the run ("before", "after"): the raw rows go into
``visibility.json`` under that label, and ``visibility.md`` shows every label's rows side by
side. ``--out`` puts both in another folder (to run an older checkout and keep the results
here). Cases run one after the other; about 10 minutes on 2 cores.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import shadowqr
from benchmarks.common import (BUNNY, MODELS, RESULTS, ROOT, TEXT, f3, load_average, machine,
                               render, short_error, table)
from shadowqr.data import DEMO_AT, DEMO_OPTIONS, DEMO_TEXT
from shadowqr.cli.verify import default_azimuth_offsets
from shadowqr.config import AUTO
from shadowqr.errors import UserError
from shadowqr.io.meshes import load_mesh
from shadowqr.io.outputs import write_files
from shadowqr.pipeline import embed
from shadowqr.verify import verify_result

#: The light elevation offsets of the check (the paper's ±2.5° window).
ELEVATION_OFFSETS = (-2.5, 0.0, 2.5)
METHODS = ("optimized", "initial", "pit", "engrave")
#: The baselines are written even where the simulator says they do not read (as in
#: ``bench_suite``): the path-traced check says whether they do.
METHOD_OPTIONS = {"pit": {"write_unreadable": True},
                  "engrave": {"depth_mm": 1.0, "write_unreadable": True}}
HEADER = ["run", "model", "settings", "method", "D̄ (mm)", "max in (mm)", "max out (mm)",
          "sim. ambient disparity", "PBR ambient disparity", "PBR noise floor",
          "elevation window (°)", "azimuth window (°)", "verify: passed; −2.5° / 0 / +2.5°; "
          "azimuth −T / +T"]


def thin_vase() -> object:
    """A smooth revolved vase with a 2 mm wall, 84 mm across, 100 mm high (the tests'
    generator)."""
    sys.path.insert(0, str(ROOT / "tests"))
    try:
        from shell_mesh import thin_vase as make
    finally:
        sys.path.remove(str(ROOT / "tests"))
    return make(wall_mm=2.0, radius_mm=42.0, amplitude_mm=0.0, height_mm=100.0)


@dataclass(frozen=True)
class Case:
    """One model and spot, carved with each of ``methods``."""

    model: str
    settings: str
    make: Callable[[], object]
    at: object
    options: dict
    text: str = TEXT
    methods: tuple = ("optimized",)


def cases() -> list[Case]:
    box, sphere, vase = MODELS["box"], MODELS["sphere"], MODELS["vase"]
    return [
        Case("bunny (demo)", "demo spot, v2-L, 1.2 mm, light auto", lambda: str(BUNNY), DEMO_AT,
             dict(DEMO_OPTIONS), DEMO_TEXT),
        Case("box 120×120×20 mm", "v4-M, 1.5 mm, 12°", box.make, box.at,
             {**box.options, "version": 4, "light_elevation_deg": 12.0}, methods=METHODS),
        Case("bunny", "--at auto --module-size auto", lambda: str(BUNNY), AUTO,
             {"module_size_mm": AUTO}),
        Case("sphere r = 40 mm", "v4-M, 1.0 mm, light auto", sphere.make, sphere.at,
             {**sphere.options, "version": 4}),
        Case("vase ×150", "v4-M, 1.5 mm, light auto", vase.make, vase.at,
             {**vase.options, "version": 4}),
        Case("thin vase (2 mm wall, Ø 84 mm)", "1.2 mm, 15°", thin_vase, (42.0, 0.0, 50.0),
             {"module_size_mm": 1.2, "light_elevation_deg": 15.0}),
    ]


def lever_cases() -> list[Case]:
    """The levers of the issue tried one at a time on the flat box and the demo spot, each
    against that case's default row (``--levers``, label 'levers')."""
    box = MODELS["box"]
    base = {**box.options, "version": 4, "light_elevation_deg": 12.0}
    flat = [("--azimuth-tolerance 0", {"azimuth_tolerance_deg": 0.0}),
            ("--azimuth-tolerance 5", {"azimuth_tolerance_deg": 5.0}),
            ("--max-height 0.75", {"max_height_mm": 0.75}),
            ("--alpha 1 --beta 0", {"alpha": 1.0, "beta": 0.0}),
            ("light 10° instead of 12°", {"light_elevation_deg": 10.0}),
            ("light 8° instead of 12°", {"light_elevation_deg": 8.0})]
    demo = [("--azimuth-tolerance 0", {"azimuth_tolerance_deg": 0.0}),
            ("--light-margin 4 (auto light 3° lower)", {"elevation_margin_deg": 4.0})]
    return [Case("box 120×120×20 mm", f"v4-M, 1.5 mm, 12°; {name}", box.make, box.at,
                 {**base, **extra}) for name, extra in flat] + \
        [Case("bunny (demo)", f"demo spot; {name}", lambda: str(BUNNY), DEMO_AT,
              {**DEMO_OPTIONS, **extra}, DEMO_TEXT) for name, extra in demo]


def law_cases() -> list[Case]:
    """What the disparity follows on the flat box (``--law``, label 'law'): the light
    elevation (the levers' 8° and 10° and the default 12° complete the series) and the module
    size at 12°."""
    box = MODELS["box"]
    base = {**box.options, "version": 4, "light_elevation_deg": 12.0}
    series = [(f"light {e:g}°", {"light_elevation_deg": e}) for e in (6.0, 16.0, 20.0)]
    series += [(f"{m:g} mm modules", {"module_size_mm": m}) for m in (1.0, 2.0)]
    return [Case("box 120×120×20 mm", f"v4-M, 1.5 mm, 12°; {name}", box.make, box.at,
                 {**base, **extra}) for name, extra in series]


def _error(exc: Exception) -> str:
    """The one-line message of a refusal; anything else is a crash and says so."""
    text = str(exc).splitlines()[0] if str(exc) else ""
    return text if isinstance(exc, UserError) else f"crash: {type(exc).__name__}: {text}"


def run_case(case: Case, mesh, method: str) -> dict:
    """The raw row of one case and method: the report's numbers and the verdict's."""
    row = {"model": case.model, "settings": case.settings, "method": method, "ok": False}
    t0 = time.perf_counter()
    try:
        result = embed(mesh, case.text, case.at,
                       **{**case.options, **METHOD_OPTIONS.get(method, {}), "method": method})
    except Exception as exc:  # a row says why, whatever went wrong
        return {**row, "error": _error(exc), "embed_s": round(time.perf_counter() - t0, 1)}
    row["embed_s"] = round(time.perf_counter() - t0, 1)
    report = result.report
    m, light = report["metrics"], report["light"]
    key = "ambient_disparity" if "ambient_disparity" in m else "visual_disparity"
    row.update(ok=True, method_used=m["method"], mean_depth_mm=m["mean_depth_mm"],
               max_inward_mm=m["max_inward_mm"], max_outward_mm=m["max_outward_mm"],
               sim_disparity=m[key], sim_disparity_key=key,
               elevation_deg=light["elevation_deg"],
               elevation_window_deg=light.get("predicted_window_deg"),
               azimuth_window_deg=light.get("predicted_azimuth_window_deg"),
               warnings=list(report.get("warnings", [])))
    t1 = time.perf_counter()
    azimuths = default_azimuth_offsets(report)
    row["azimuth_tolerance_deg"] = max(azimuths)
    try:
        verdict = verify_result(result, original_mesh=result.model.mesh,
                                elevation_offsets_deg=ELEVATION_OFFSETS,
                                azimuth_offsets_deg=azimuths)
    except Exception as exc:  # the carving's numbers stay; the verify cell says why
        return {**row, "verify_error": _error(exc)}
    row["verify_s"] = round(time.perf_counter() - t1, 1)
    conditions = verdict["conditions"]
    row.update(pbr=verdict["ambient_disparity_pbr"], noise_floor=verdict["ambient_noise_floor"],
               passed=verdict["passed"],
               reason=verdict["reason"],
               elevation_read=[[c["elevation_offset_deg"], c["ok"]] for c in conditions
                               if c["azimuth_offset_deg"] == 0.0],
               azimuth_read=[[c["azimuth_offset_deg"], c["ok"]] for c in conditions
                             if c["azimuth_offset_deg"] != 0.0])
    return row


def measure(chosen: list[Case]) -> list[dict]:
    rows = []
    for case in chosen:
        mesh = case.make()
        mesh = mesh if isinstance(mesh, str) else load_mesh(mesh)
        for method in case.methods:
            row = run_case(case, mesh, method)
            print(f"{case.model} / {method}: "
                  + (row.get("error") or f"PBR {row.get('pbr')} floor {row.get('noise_floor')}"),
                  file=sys.stderr, flush=True)
            rows.append(row)
    return rows


# -- the table ---------------------------------------------------------------------------------


def _percent(x) -> str:
    return "—" if x is None else f"{100.0 * x:.1f} %"


def _window(w, signed: bool = False) -> str:
    if not w:
        return "—"
    return f"{w[0]:+.1f} … {w[1]:+.1f}" if signed else f"{w[0]:.1f} … {w[1]:.1f}"


def _verify_cell(row: dict) -> str:
    if "verify_error" in row:
        return short_error(row["verify_error"])
    if "passed" not in row:
        return "—"
    marks = " / ".join("✓" if ok else "✗" for _, ok in sorted(row["elevation_read"]))
    azimuth = " / ".join("✓" if ok else "✗" for _, ok in sorted(row["azimuth_read"]))
    tolerance = row["azimuth_tolerance_deg"]
    return (f"{'passed' if row['passed'] else 'FAILED'}; {marks}; "
            + (f"±{tolerance:g}°: {azimuth}" if azimuth else "azimuth tolerance 0"))


def _cells(label: str, row: dict) -> list:
    head = [label, row["model"], row["settings"], row["method"]]
    if not row["ok"]:
        return head + [short_error(row["error"])] + [""] * (len(HEADER) - len(head) - 1)
    method = row["method"] if row["method_used"] == row["method"] else \
        f"{row['method']} → {row['method_used']}"
    method += " (baseline)" if row["method"] in METHOD_OPTIONS else ""
    sim = f"{_percent(row['sim_disparity'])} ({row['sim_disparity_key'].split('_')[0]})"
    return [label, row["model"], row["settings"], method, f3(row["mean_depth_mm"]),
            f3(row["max_inward_mm"]), f3(row["max_outward_mm"]), sim,
            _percent(row.get("pbr")), _percent(row.get("noise_floor")),
            f"{_window(row['elevation_window_deg'])} (design {row['elevation_deg']:.1f})",
            _window(row["azimuth_window_deg"], signed=True), _verify_cell(row)]


def _labels(runs: dict) -> list[str]:
    first = [k for k in ("before", "after") if k in runs]
    return first + sorted(k for k in runs if k not in first)


def render_md(runs: dict) -> str:
    """Every label's row of a case and method next to each other, the labels' machines."""
    labels = _labels(runs)
    keys = []
    for label in labels:
        keys += [(r["model"], r["settings"], r["method"]) for r in runs[label]["rows"]
                 if (r["model"], r["settings"], r["method"]) not in keys]
    rows = []
    for key in keys:
        for label in labels:
            rows += [_cells(label, r) for r in runs[label]["rows"]
                     if (r["model"], r["settings"], r["method"]) == key]
    runs_lines = [f"- **{label}**: {runs[label]['machine']}; shadowqr from "
                  f"`{runs[label]['code']}`; {runs[label]['wall_s']:.0f} s wall"
                  for label in labels]
    warnings = [f"- {label}, {r['model']} / {r['method']}: {short_error(w)}"
                for label in labels for r in runs[label]["rows"] for w in r.get("warnings", [])]
    return render("visibility.md", {"text": repr(TEXT), "demo_text": repr(DEMO_TEXT),
                                    "runs": runs_lines, "table": table(HEADER, rows),
                                    "warnings": warnings or ["- (none)"]})


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--label", default="after",
                        help="the name of this run's rows (default after)")
    parser.add_argument("--out", default=str(RESULTS), metavar="DIR",
                        help="folder of visibility.json and visibility.md (default %(default)s)")
    parser.add_argument("--levers", action="store_true",
                        help="run the levers (one setting changed at a time) under the label "
                             "'levers' instead of the cases")
    parser.add_argument("--law", action="store_true",
                        help="run the box at other light elevations and module sizes under "
                             "the label 'law' instead of the cases")
    parser.add_argument("--table-only", action="store_true",
                        help="only write visibility.md again from visibility.json (no runs)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    store = out / "visibility.json"
    runs = json.loads(store.read_text(encoding="utf-8")) if store.exists() else {}
    if not args.table_only:
        load = load_average()
        t0 = time.perf_counter()
        label = "levers" if args.levers else "law" if args.law else args.label
        chosen = lever_cases() if args.levers else law_cases() if args.law else cases()
        rows = measure(chosen)
        runs[label] = {"machine": machine(load, system=False),
                            "code": str(Path(shadowqr.__file__).parent),
                            "wall_s": round(time.perf_counter() - t0, 1), "rows": rows}
    text = render_md(runs)
    write_files({store: (json.dumps(runs, indent=1, ensure_ascii=False) + "\n").encode(),
                 out / "visibility.md": text.encode()}, overwrite=True, creates=[out])
    print(text)
    print(f"wrote {out / 'visibility.md'} and visibility.json"
          + ("" if args.table_only else f" (label {label!r})"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
