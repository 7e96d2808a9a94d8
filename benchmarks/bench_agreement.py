"""Simulator and path tracer at low light: ``python -m benchmarks.bench_agreement``.

On the flat box of ``bench_optimize`` (version 4, ECC M) at light elevations 6-12° and module
sizes 1.0-1.5 mm: does ``embed`` carve, does its own simulator read the code with the light
−2.5°, 0 and +2.5° off the design elevation (the report's ``light.predicted_window_deg``), and
does the physically based check (``verify``) read it there? Rows are kept per ``--label`` in
``results/agreement.json``; ``results/agreement.md`` shows every label's table.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import shadowqr
from benchmarks.common import (MODELS, RESULTS, TEXT, load_average, machine, render,
                               short_error, table, time_embed)
from shadowqr.verify import run_verification, verify_result

ELEVATIONS = (6.0, 8.0, 10.0, 12.0)
SIZES = (1.0, 1.2, 1.5)
VERSION = 4
#: The physically based check's light offsets from the design elevation (°).
OFFSETS = (-2.5, 0.0, 2.5)
#: The path-traced window is searched outward from ±2.5° in these steps, this far (°).
SWEEP_STEP, SWEEP_REACH = 0.5, 6.0
HEADER = ["light (°)", "module (mm)", "carved", "method", "predicted window (°)",
          "simulated −2.5 / 0 / +2.5", "path-traced −2.5 / 0 / +2.5",
          "photo contrast −2.5 / 0 / +2.5", "agree −2.5 / 0 / +2.5"]


def mark(ok) -> str:
    return "—" if ok is None else ("✓" if ok else "✗")


def simulated(window, elevation: float) -> dict:
    """{offset: does the simulator read there} from the predicted decode window."""
    if window is None:
        return {o: None for o in OFFSETS}
    return {o: window[0] - 1e-9 <= elevation + o <= window[1] + 1e-9 for o in OFFSETS}


def sweep_offsets() -> list[float]:
    """The extra light offsets of the window search, beyond ±2.5°."""
    steps = int(round((SWEEP_REACH - OFFSETS[-1]) / SWEEP_STEP))
    out = [OFFSETS[-1] + k * SWEEP_STEP for k in range(1, steps + 1)]
    return [-o for o in out] + out


def path_traced_window(result, reads: dict) -> list[float]:
    """[low, high] offsets (°) from the design light at which the path-traced photo still
    reads, walking out from 0 over ±2.5° and the sweep offsets to the first failure."""
    verdict = run_verification(result.mesh, result.report,
                               elevation_offsets_deg=sweep_offsets(),
                               with_ambient_check=False).verdict
    reads = {**reads, **{c["elevation_offset_deg"]: c["ok"] for c in verdict["conditions"]
                         if c["elevation_offset_deg"] != 0.0}}
    edges = []
    for sign in (-1.0, 1.0):
        last = 0.0
        for o in sorted((o for o in reads if o * sign > 0), key=abs):
            if not reads[o]:
                break
            last = o
        edges.append(last)
    return edges


def run_case(box, elevation: float, size: float, version: int, sweep: bool) -> dict:
    """One case's row: embed, the simulator's verdicts, the path-traced ones."""
    timed = time_embed(box, MODELS["box"].at, {"version": version, "module_size_mm": size,
                                                "light_elevation_deg": elevation})
    row = {"elevation_deg": elevation, "module_mm": size, "version": version,
           "embed_s": round(timed.wall_s, 2), "ok": timed.result is not None,
           "error": timed.error}
    if timed.result is None:
        return row
    report = timed.result.report
    window = report["light"]["predicted_window_deg"]
    verdict = verify_result(timed.result)
    by_offset = {c["elevation_offset_deg"]: c for c in verdict["conditions"]}
    row.update({"method": report["metrics"]["method"], "window": window,
                "azimuth_deg": report["light"]["azimuth_deg"],
                "mean_depth_mm": report["metrics"]["mean_depth_mm"],
                "simulated": {str(o): v for o, v in simulated(window, elevation).items()},
                "path_traced": {str(o): by_offset[o]["ok"] for o in OFFSETS},
                "contrast": {str(o): round(by_offset[o]["contrast"], 4) for o in OFFSETS},
                "decoded_by": {str(o): by_offset[o]["decoded_by"] for o in OFFSETS},
                "verify_s": verdict["timings_s"]["total"]})
    if sweep:
        row["path_traced_window"] = path_traced_window(
            timed.result, {o: by_offset[o]["ok"] for o in OFFSETS})
    return row


def table_row(row: dict) -> list:
    """The Markdown cells of one stored row."""
    head = [f"{row['elevation_deg']:g}", f"{row['module_mm']:g}"]
    if not row["ok"]:
        return head + [short_error(row["error"])] + [""] * (len(HEADER) - 3)
    keys = [str(o) for o in OFFSETS]
    sim, pbr = row["simulated"], row["path_traced"]
    window = row["window"]
    agree = [mark(sim[k] == pbr[k]) if sim[k] is not None else "—" for k in keys]
    return head + ["yes", row["method"],
                   "—" if window is None else f"{window[0]:g} – {window[1]:g}",
                   " ".join(mark(sim[k]) for k in keys), " ".join(mark(pbr[k]) for k in keys),
                   " / ".join(f"{row['contrast'][k]:.3f}" for k in keys), " ".join(agree)]


WINDOW_HEADER = ["light (°)", "module (mm)", "simulated window (° off design)",
                 "path-traced window (° off design)", "simulator optimistic by (° low / high)"]


def _edge(x: float) -> str:
    """An offset of the path-traced window; at the search's reach it may extend further."""
    return f"{x:+g}" + ("…" if abs(x) >= SWEEP_REACH - 1e-9 else "")


def window_row(row: dict) -> list | None:
    """The window table's cells of one stored row (None without the search)."""
    if not row["ok"] or row["window"] is None or "path_traced_window" not in row:
        return None
    e = row["elevation_deg"]
    sim = [round(row["window"][0] - e, 2), round(row["window"][1] - e, 2)]
    pbr = row["path_traced_window"]
    # Positive: the simulator reads further out than the photo (capped at the search reach).
    low = max(0.0, min(SWEEP_REACH, -sim[0]) - (-pbr[0]))
    high = max(0.0, min(SWEEP_REACH, sim[1]) - pbr[1])
    return [f"{e:g}", f"{row['module_mm']:g}", f"{sim[0]:+g} / {sim[1]:+g}",
            f"{_edge(pbr[0])} / {_edge(pbr[1])}", f"{low:g} / {high:g}"]


def disagreements(rows: list[dict]) -> list[str]:
    """One line per (case, offset) where the simulator and the path tracer differ."""
    out = []
    for row in rows:
        if not row["ok"]:
            continue
        for k in (str(o) for o in OFFSETS):
            sim, pbr = row["simulated"][k], row["path_traced"][k]
            if sim is not None and sim != pbr:
                out.append(f"{row['elevation_deg']:g}°, {row['module_mm']:g} mm, offset "
                           f"{float(k):+g}°: simulator {'reads' if sim else 'fails'}, path "
                           f"tracer {'reads' if pbr else 'fails'}")
    return out


def load_runs(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}


def write_atomic(path: Path, text: str) -> None:
    """Write ``path`` whole or not at all (through a temporary file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def render_md(runs: dict) -> str:
    """``agreement.md`` from every label's stored rows."""
    sections = []
    for label, run in runs.items():
        rows = run["rows"]
        found = disagreements(rows)
        sections += [f"## {label}", "", f"{run['machine']}; code {run['code']}. "
                     f"{len(rows)} cases, {run['wall_s']:.0f} s wall.", "",
                     *table(HEADER, [table_row(r) for r in rows]), "",
                     f"Disagreements ({len(found)}):", "",
                     *([f"- {d}" for d in found] or ["- (none)"]), ""]
        windows = [w for w in map(window_row, rows) if w is not None]
        if windows:
            sections += [f"Decode windows ({label}; the path-traced one searched in "
                         f"{SWEEP_STEP:g}° steps out to ±{SWEEP_REACH:g}°, … = reads there "
                         "too):", "", *table(WINDOW_HEADER, windows), ""]
    return render("agreement.md", {"text": repr(TEXT), "version": VERSION,
                                   "sections": sections})


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--label", default="after",
                        help="the name this run's rows are kept under (e.g. before, after)")
    parser.add_argument("--out", type=Path, default=RESULTS,
                        help="the results folder (default: benchmarks/results)")
    parser.add_argument("--elevations", type=float, nargs="+", default=ELEVATIONS)
    parser.add_argument("--sizes", type=float, nargs="+", default=SIZES)
    parser.add_argument("--no-sweep", dest="sweep", action="store_false",
                        help="skip the path-traced window search (its extra renders)")
    args = parser.parse_args(argv)
    load, t0 = load_average(), time.perf_counter()
    box = MODELS["box"].make()
    rows = []
    for elevation in args.elevations:
        for size in args.sizes:
            rows.append(run_case(box, elevation, size, VERSION, args.sweep))
            print(json.dumps(rows[-1], ensure_ascii=False), flush=True)
    path = args.out / "agreement.json"
    runs = load_runs(path)
    runs[args.label] = {"rows": rows, "wall_s": time.perf_counter() - t0,
                        "machine": machine(load, system=False),
                        "code": str(Path(shadowqr.__file__).parents[1])}
    write_atomic(path, json.dumps(runs, indent=1, ensure_ascii=False) + "\n")
    write_atomic(args.out / "agreement.md", render_md(runs))
    print(f"wrote {args.out / 'agreement.md'} and {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
