"""The code as printed: ``python -m benchmarks.bench_print``.

Each model (the demo bunny, the box, the sphere, the solid vase, the thin vase) carved for each
material (resin-grey, pla-white, pla-grey) and printer (``fdm-auto``: FDM in the orientation
``embed`` chooses; ``fdm-stand``: FDM as the model stands, +Z up; ``resin``: resin, chosen
orientation), every one of them with material, printer and print_up passed explicitly. For each
case: the report's mean depth and ambient disparity, the simulator's verdicts with the light
−2.5°, 0 and +2.5° off the design elevation (from ``light.predicted_window_deg``), and the path
tracer's on the surface a printer makes (``verify.printed.check_printed``: PrusaSlicer, beads
rebuilt from the G-code, Mitsuba, both decoders), and whether the two agree. A refused embed
is the simulator's ✗ at all three; its carving is written anyway (``write_unreadable``) and
path-traced, so refusals count in the agreement too.

Resin rows are checked on the ideal mesh (``run_verification``, what ``shadowqr verify``
does; the simulator treats resin as ideal too) unless ``--resin-toolpaths`` is given: a
0.05 mm resin slice is 150-215 thousand beads on a flat face, minutes a case. The table says
which surface was checked. ``results/print.json`` and ``results/print.md`` are rewritten after
every case; ``--resume`` keeps the rows already there and runs only the missing cases.

Run time, measured on 2 cores shared with other jobs (load average 4-7), spp 16: an FDM
case 40-100 s (embed 10-55 s; slice, rebuild and four path-traced renders of 25-80 thousand
beads 20-65 s), a resin case on the ideal mesh 8-40 s, a refused embed 25-55 s; the whole
matrix of 45 cases about 35 min (the 30 FDM cases alone: 31 min on a quiet machine, with
refusals climbing the refusal ladder). ``--resin-toolpaths`` makes a resin case 3 min on the box
(215 thousand beads, check 167 s) and far longer on a curved spot (the demo's was stopped
after 20 min in docs/method/printed.md).
"""
from __future__ import annotations

import argparse
import json
import re
import shlex
import signal
import subprocess
import time
from contextlib import contextmanager
from pathlib import Path

import shadowqr
from shadowqr.errors import UnreadableError
from benchmarks.bench_agreement import OFFSETS, mark, simulated, write_atomic
from benchmarks.common import (ROOT, RESULTS, SUITE_MODELS, TEXT, load_average, machine,
                               short_error, table)
from shadowqr.fabrication.orientation import axis_label
from shadowqr.verify import run_verification
from shadowqr.verify.printed import check_printed
from shadowqr.verify.render import RenderSettings
from shadowqr.verify.run import save_images

MODEL_NAMES = ("demo", "box", "sphere", "vase", "thin vase")
MATERIALS = ("resin-grey", "pla-white", "pla-grey")
#: --printers name -> (embed's printer, print_up, words).
PRINTERS = {"fdm-auto": ("fdm", "auto", "fdm, auto"),
            "fdm-stand": ("fdm", "+Z", "fdm, as it stands"),
            "resin": ("resin", "auto", "resin, auto")}
#: The demo request's options that this benchmark sets itself in every case.
OWN_OPTIONS = ("material", "printer", "print_up")
HEADER = ["model", "material", "printer / orientation", "code tilt (°)", "mean depth (mm)",
          "ambient disparity", "simulated −2.5 / 0 / +2.5", "checked on",
          "path-traced −2.5 / 0 / +2.5", "agree −2.5 / 0 / +2.5", "beads", "time (s)"]
DECODERS = {"opencv": "o", "zxing": "z"}


class CaseTimeout(Exception):
    """A stage ran past its ``--*-timeout``."""


@contextmanager
def deadline(seconds: float | None, what: str):
    """Raise CaseTimeout in this (main) thread after ``seconds`` (SIGALRM; a C call such as
    a Mitsuba render finishes first)."""
    if not seconds:
        yield
        return

    def ring(signum, frame):
        raise CaseTimeout(f"{what} took more than {seconds:g} s: stopped")

    old = signal.signal(signal.SIGALRM, ring)
    signal.setitimer(signal.ITIMER_REAL, float(seconds))
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)


def request(name: str) -> tuple:
    """(mesh or path, payload, at, options) of a model; the demo's read at run time."""
    if name == "demo":
        from shadowqr.data import DEMO_AT, DEMO_OPTIONS, DEMO_TEXT, bundled_model
        options = {k: v for k, v in DEMO_OPTIONS.items() if k not in OWN_OPTIONS}
        return str(bundled_model()), DEMO_TEXT, tuple(DEMO_AT), options
    model = SUITE_MODELS[name]
    return model.make(), TEXT, tuple(model.at), dict(model.options)


def case_key(model: str, material: str, printer: str) -> str:
    return f"{model} | {material} | {printer}"


def head_of(model: str, material: str, printer: str) -> dict:
    embed_printer, up, _ = PRINTERS[printer]
    return {"key": case_key(model, material, printer), "model": model, "material": material,
            "printer": printer, "embed_printer": embed_printer, "print_up": up}


def report_fields(report: dict) -> dict:
    """What a row keeps of the report."""
    light, block = report["light"], report.get("print") or {}
    up = block.get("up_model")
    window = light["predicted_window_deg"]
    return {"up": None if up is None else axis_label(up), "up_words": block.get("up_words"),
            "elevation_deg": light["elevation_deg"], "window": window,
            "method": report["metrics"]["method"],
            "mean_depth_mm": report["metrics"]["mean_depth_mm"],
            "ambient_disparity": report["metrics"]["ambient_disparity"],
            "shaded_as_printed": block.get("shaded_as_printed"),
            "predicted_reads_in": report["material"].get("predicted_reads_in"),
            "simulated": {str(o): v for o, v in
                          simulated(window, light["elevation_deg"]).items()}}


def verdict_fields(verdict: dict, surface: str) -> dict:
    """What a row keeps of a verdict (``check_printed``'s or ``run_verification``'s)."""
    by = {c["elevation_offset_deg"]: c for c in verdict["conditions"]}
    out = {"checked_on": surface,
           "path_traced": {str(o): bool(by[o]["ok"]) for o in OFFSETS},
           "decoded_by": {str(o): list(by[o]["decoded_by"]) for o in OFFSETS},
           "contrast": {str(o): round(float(by[o]["contrast"]), 4) for o in OFFSETS},
           "passed": bool(verdict["passed"])}
    if surface == "toolpaths":
        out.update({"beads": verdict["gcode"]["beads"],
                    "gcode_layer_mm": verdict["gcode"]["layer_mm"],
                    "gcode_width_mm": verdict["gcode"]["width_mm"],
                    "surface_deviation": verdict["surface_deviation"],
                    "orientation": verdict["orientation"]["words"],
                    "check_timings_s": verdict["timings_s"]})
    return out


def check(result, row: dict, args) -> tuple[dict, dict]:
    """(verdict fields, photos): the toolpath surface, or the ideal mesh for resin rows
    without --resin-toolpaths."""
    if row["embed_printer"] == "resin" and not args.resin_toolpaths:
        settings = RenderSettings(px_per_module=args.px_per_module, spp=args.spp)
        checked = run_verification(result.mesh, result.report, spp=args.spp,
                                   elevation_offsets_deg=OFFSETS, settings=settings)
        return verdict_fields(checked.verdict, "ideal mesh"), checked.images
    printed = check_printed(result.mesh, result.report, spp=args.spp,
                            elevation_offsets_deg=OFFSETS, printer=row["embed_printer"])
    return verdict_fields(printed.verdict, "toolpaths"), printed.images


def run_case(model: str, material: str, printer: str, args) -> dict:
    """One case's row; a failed embed or check is a row saying so."""
    row = head_of(model, material, printer)
    mesh, text, at, options = request(model)
    t0 = time.perf_counter()
    try:
        with deadline(args.embed_timeout, "embed"):
            result = shadowqr.embed(mesh, text, at=at, material=material,
                                    printer=row["embed_printer"], print_up=row["print_up"],
                                    **options)
    except UnreadableError as exc:
        # The simulator's verdict is "does not read": the carving it refused is checked too,
        # so a refusal counts in the agreement like a reading carving.
        refusal = f"{type(exc).__name__}: {exc}"
        try:
            with deadline(args.embed_timeout, "embed"):
                result = shadowqr.embed(mesh, text, at=at, material=material,
                                        printer=row["embed_printer"], print_up=row["print_up"],
                                        write_unreadable=True, **options)
        except Exception:  # noqa: BLE001 - nothing to check: the refusal is the row
            return {**row, "status": "embed failed", "error": refusal,
                    "embed_s": round(time.perf_counter() - t0, 1)}
        row.update({"status": "refused", "error": refusal})
    except Exception as exc:  # noqa: BLE001 - any failure is a row, not a crash
        return {**row, "status": "embed failed", "error": f"{type(exc).__name__}: {exc}",
                "embed_s": round(time.perf_counter() - t0, 1)}
    row.update({"embed_s": round(time.perf_counter() - t0, 1), **report_fields(result.report)})
    if row.get("status") == "refused":
        row["simulated"] = {str(o): False for o in OFFSETS}
    t1 = time.perf_counter()
    try:
        with deadline(args.check_timeout, "the check"):
            fields, images = check(result, row, args)
    except Exception as exc:  # noqa: BLE001 - a slicer or render failure is a row too
        return {**row, "status": "check failed", "error": f"{type(exc).__name__}: {exc}",
                "check_s": round(time.perf_counter() - t1, 1)}
    if args.photos:
        folder = Path(args.photos) / row["key"].replace(" | ", "_").replace(" ", "-")
        folder.mkdir(parents=True, exist_ok=True)
        save_images({k: v for k, v in images.items() if "photo" in k}, folder)
    row.update({"status": row.get("status", "ok"), **fields,
                "check_s": round(time.perf_counter() - t1, 1)})
    return row


# -- the table ---------------------------------------------------------------------------------


def verdict_mark(ok: bool, decoded_by: list) -> str:
    """✓ with the decoders that read it (o = OpenCV, z = zxing), or ✗."""
    return ("✓" + "".join(sorted(DECODERS.get(d, d) for d in decoded_by))) if ok else "✗"


def brief(error: str) -> str:
    """An error's first clause, safe for a table cell (the whole message is in print.json)."""
    return short_error(re.sub(r"\s+\([^()]*\)", "", error).split(";")[0].strip())


def printer_cell(row: dict) -> str:
    words = PRINTERS[row["printer"]][2]
    up = row.get("up")
    return f"{words} → {up}" if up and row["print_up"] == "auto" else words


def agree_marks(row: dict) -> list[str]:
    keys = [str(o) for o in OFFSETS]
    return [mark(row["simulated"][k] == row["path_traced"][k])
            if row["simulated"][k] is not None else "—" for k in keys]


def cells(row: dict) -> list:
    """The Markdown cells of one stored row."""
    head = [row["model"], row["material"], printer_cell(row),
            "—" if tilt(row) is None else f"{tilt(row):g}"]
    if row["status"] == "embed failed":
        return head + [f"embed fails: {brief(row['error'])}"] + [""] * 6 \
            + [f"{row['embed_s']:.0f}"]
    keys = [str(o) for o in OFFSETS]
    sim = "refused" if row["status"] == "refused" else \
        " ".join(mark(row["simulated"][k]) for k in keys)
    mid = [f"{row['mean_depth_mm']:.3f}", f"{row['ambient_disparity']:.3f}", sim]
    if row["status"] == "check failed":
        return head + mid + [f"check fails: {brief(row['error'])}", "", "", "",
                             f"{row['embed_s'] + row['check_s']:.0f}"]
    pbr = " ".join(verdict_mark(row["path_traced"][k], row["decoded_by"][k]) for k in keys)
    beads = f"{row['beads']:,}".replace(",", " ") if "beads" in row else "—"
    return head + mid + [row["checked_on"], pbr, " ".join(agree_marks(row)), beads,
                         f"{row['embed_s'] + row['check_s']:.0f}"]


def tilt(row: dict) -> float | None:
    """The angle (°) of the code's normal from the bed's up, from ``check_printed``'s
    orientation words (0: the code faces up, parallel to the layers; 90: on a wall)."""
    found = re.search(r"normal is ([0-9.]+)°", row.get("orientation") or "")
    return None if found is None else float(found[1])


def tilt_line(tool: list) -> str:
    """Reads and agreement of the toolpath rows split by the code's tilt."""
    parts = []
    for words, test in (("the code facing up (normal < 45° from the bed's up, parallel to "
                         "the layers)", lambda t: t < 45), ("the code on a wall (≥ 45°)",
                                                            lambda t: t >= 45)):
        mine = [r for r in tool if tilt(r) is not None and test(tilt(r))]
        a, n, _ = agreement(mine)
        parts.append(f"{words}: {sum(map(all_three, mine))}/{len(mine)} read at all three, "
                     f"agreement {percent(a, n)}")
    return "- On the toolpaths, " + "; ".join(parts) + "."


def tilt_agreement_line(judged: list) -> str:
    """Agreement on the toolpath rows (refused ones included) split by the code's tilt."""
    parts = []
    for words, test in (("facing up", lambda t: t < 45), ("on a wall", lambda t: t >= 45)):
        a, n, _ = agreement([r for r in judged if tilt(r) is not None and test(tilt(r))])
        parts.append(f"{words} {percent(a, n)}")
    return "- Agreement on the toolpaths with refusals counted: " + ", ".join(parts) + "."


def all_three(row: dict) -> bool:
    return all(row["path_traced"][str(o)] for o in OFFSETS)


def count_line(rows: list, field: str, names) -> str:
    """'name a/b, …': cases reading at all three offsets among the checked ones."""
    parts = []
    for name in names:
        mine = [r for r in rows if r[field] == name]
        if mine:
            parts.append(f"{name} {sum(map(all_three, mine))}/{len(mine)}")
    return ", ".join(parts) or "none checked"


def agreement(rows: list) -> tuple[int, int, dict]:
    """(agreeing, compared, {offset: (agreeing, compared)}) over (case, offset) pairs."""
    per = {}
    for o in OFFSETS:
        pairs = [(r["simulated"][str(o)], r["path_traced"][str(o)]) for r in rows
                 if r["simulated"][str(o)] is not None]
        per[o] = (sum(a == b for a, b in pairs), len(pairs))
    return sum(a for a, _ in per.values()), sum(n for _, n in per.values()), per


def offset(o: float) -> str:
    """'−2.5°', '0°', '+2.5°'."""
    return "0°" if o == 0 else f"{o:+g}°".replace("-", "−")


def coverage(rows: dict) -> list[str]:
    """A grid of the matrix: which cases have a row (✓), which not (·)."""
    combos = [(a, p) for a in MATERIALS for p in PRINTERS]
    header = ["model"] + [f"{a} {p}" for a, p in combos]
    grid = [[m] + ["✓" if case_key(m, a, p) in rows else "·" for a, p in combos]
            for m in MODEL_NAMES]
    return table(header, grid)


def percent(a: int, n: int) -> str:
    return f"{a}/{n} ({100.0 * a / n:.0f} %)" if n else "0/0"


def summary(rows: list) -> list[str]:
    """The lines above the table: reads on the toolpaths, on the ideal mesh, agreement."""
    done = [r for r in rows if r["status"] == "ok"]
    tool = [r for r in done if r["checked_on"] == "toolpaths"]
    ideal = [r for r in done if r["checked_on"] == "ideal mesh"]
    judged = [r for r in rows if r["status"] in ("ok", "refused")]
    a, n, per = agreement(judged)
    ta, tn, _ = agreement([r for r in judged if r["checked_on"] == "toolpaths"])
    lines = [f"- Read at all three offsets (−2.5, 0, +2.5°) **on the toolpath surface**: "
             f"{sum(map(all_three, tool))} of {len(tool)} cases; per material: "
             f"{count_line(tool, 'material', MATERIALS)}; per printer: "
             f"{count_line(tool, 'printer', PRINTERS)}."]
    if ideal:
        lines.append(f"- Read at all three offsets on the **ideal mesh** (resin rows, no "
                     f"toolpaths): {sum(map(all_three, ideal))} of {len(ideal)}; per "
                     f"material: {count_line(ideal, 'material', MATERIALS)}.")
    lines += [f"- Simulator and path tracer agree on {percent(a, n)} of (case, offset) "
              f"verdicts (acceptance: ≥ 90 %); per offset: "
              + ", ".join(f"{offset(o)} {percent(*per[o])}" for o in OFFSETS)
              + f"; on the toolpath rows alone {percent(ta, tn)}. A refused embed is the "
              f"simulator's ✗ at all three; its carving (``write_unreadable``) is path-traced "
              f"like the others ({sum(r['status'] == 'refused' for r in rows)} refused cases).",
              tilt_line(tool),
              tilt_agreement_line([r for r in judged if r["checked_on"] == "toolpaths"]),
              f"- Failed: {sum(r['status'] == 'embed failed' for r in rows)} embeds, "
              f"{sum(r['status'] == 'check failed' for r in rows)} checks."]
    return lines


def disagreements(rows: list) -> list[str]:
    out = []
    for r in rows:
        if r["status"] not in ("ok", "refused"):
            continue
        for o in OFFSETS:
            sim, pbr = r["simulated"][str(o)], r["path_traced"][str(o)]
            if sim is not None and sim != pbr:
                out.append(f"- {r['model']}, {r['material']}, {printer_cell(r)}, {offset(o)}: "
                           f"simulator {'reads' if sim else 'fails'}, path tracer "
                           f"{'reads' if pbr else 'fails'} on the {r['checked_on']} "
                           f"(photo contrast {r['contrast'][str(o)]:.3f})")
    return out or ["- (none)"]


def refusals(rows: list) -> list[str]:
    return [f"- {r['model']}, {r['material']}, {printer_cell(r)}: {brief(r['error'])}"
            for r in rows if r["status"] == "refused"] or ["- (none)"]


def matrix() -> list[str]:
    return [case_key(m, a, p) for m in MODEL_NAMES for a in MATERIALS for p in PRINTERS]


def run_lines(runs: list) -> list[str]:
    lines = [f"- `{r['command']}`: {r['cases']} cases run in {r['wall_s']:.0f} s wall; "
             f"{r['machine']}; commit {r['commit']}" for r in runs]
    total = sum(r["wall_s"] for r in runs)
    return lines + [f"- In all: {sum(r['cases'] for r in runs)} cases, {total:.0f} s "
                    f"({total / 60:.0f} min) wall."]


def render_md(state: dict) -> str:
    """``print.md`` from the stored rows, in the matrix's order."""
    order = {k: i for i, k in enumerate(matrix())}
    rows = sorted(state["rows"].values(), key=lambda r: order.get(r["key"], len(order)))
    s = state["settings"]
    text = ["# The code as printed: decoding on the toolpath surface", "",
            f"{len(rows)} of the {len(order)} cases of the matrix (models × materials × "
            "printers) have run (✓; · = not run):", "", *coverage(state["rows"]), "",
            "Runs (`--resume` keeps earlier rows):", "", *run_lines(state["runs"]), "",
            f"Path tracing at {s['spp']} spp; toolpath checks at `check_printed`'s own "
            f"resolution ({s['toolpath_px_per_module']:g} px a module), ideal-mesh checks at "
            f"{s['px_per_module']:g} px a module. Resin rows are checked on "
            + ("the toolpaths (0.05 mm layers, lines widened to 0.1 mm)." if s["resin_toolpaths"]
               else "the **ideal mesh** (`run_verification`, like `shadowqr verify`; "
                    "`--resin-toolpaths` slices them).") + " The simulator's verdicts come "
            "from the report's predicted decode window (on the layered surface for FDM).", "",
            *summary(rows), "",
            *table(HEADER, [cells(r) for r in rows]), "",
            "✓o / ✓z / ✓oz: read by OpenCV / zxing / both. Embed and check failures show the "
            "message's first clause (print.json has it whole). \"fdm, auto → +Y\": the "
            "orientation `print_up=\"auto\"` chose (model axis up on the bed). Time: embed "
            "and check, seconds (the only column that changes from run to run).", "",
            "Refused (the simulator's ✗; the carving written with `write_unreadable` was "
            "checked):", "", *refusals(rows), "",
            "Disagreements:", "", *disagreements(rows), ""]
    return "\n".join(text)


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=ROOT,
                             capture_output=True, text=True, timeout=30).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (out.replace("-dirty", " (plus uncommitted changes in the checkout)")
            or "unknown")


def write(state: dict, out: Path) -> None:
    write_atomic(out / "print.json", json.dumps(state, indent=1, ensure_ascii=False) + "\n")
    write_atomic(out / "print.md", render_md(state))


def parse(argv) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", nargs="+", default=list(MODEL_NAMES), choices=MODEL_NAMES)
    p.add_argument("--materials", nargs="+", default=list(MATERIALS), choices=MATERIALS)
    p.add_argument("--printers", nargs="+", default=list(PRINTERS), choices=list(PRINTERS))
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--px-per-module", type=float, default=RenderSettings().px_per_module,
                   help="resolution of the ideal-mesh checks (check_printed takes none: "
                        "its renders are at RenderSettings' default)")
    p.add_argument("--resin-toolpaths", action="store_true",
                   help="slice resin rows too (minutes a case) instead of the ideal mesh")
    p.add_argument("--resume", action="store_true",
                   help="keep the rows already in print.json; run only the missing cases")
    p.add_argument("--embed-timeout", type=float, default=300.0, help="s; 0 = none")
    p.add_argument("--check-timeout", type=float, default=1200.0, help="s; 0 = none")
    p.add_argument("--photos", default=None, help="a folder for each case's photos")
    p.add_argument("--render", action="store_true",
                   help="only rewrite print.md from print.json (runs nothing)")
    p.add_argument("--out", type=Path, default=RESULTS)
    return p.parse_args(argv)


def main(argv=None) -> int:
    import sys
    args = parse(sys.argv[1:] if argv is None else argv)
    path = args.out / "print.json"
    if args.render:
        write_atomic(args.out / "print.md",
                     render_md(json.loads(path.read_text(encoding="utf-8"))))
        return 0
    state = json.loads(path.read_text(encoding="utf-8")) if args.resume and path.exists() \
        else {"rows": {}, "runs": []}
    state["settings"] = {"spp": args.spp, "px_per_module": args.px_per_module,
                         "toolpath_px_per_module": RenderSettings().px_per_module,
                         "resin_toolpaths": args.resin_toolpaths}
    command = "python -m benchmarks.bench_print " + shlex.join(
        sys.argv[1:] if argv is None else argv)
    run = {"command": command.strip(), "cases": 0, "wall_s": 0.0,
           "machine": machine(load_average(), system=False), "commit": git_commit()}
    state["runs"].append(run)
    t0 = time.perf_counter()
    todo = [(m, a, p) for m in args.models for a in args.materials for p in args.printers
            if not (args.resume and case_key(m, a, p) in state["rows"])]
    for model, material, printer in todo:
        print(f"== {case_key(model, material, printer)}", flush=True)
        row = run_case(model, material, printer, args)
        state["rows"][row["key"]] = row
        run["cases"] += 1
        run["wall_s"] = round(time.perf_counter() - t0, 1)
        print(json.dumps(row, ensure_ascii=False), flush=True)
        write(state, args.out)
    run["wall_s"] = round(time.perf_counter() - t0, 1)
    write(state, args.out)
    print(f"wrote {args.out / 'print.md'} and {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
