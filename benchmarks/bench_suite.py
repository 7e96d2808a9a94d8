"""The evaluation suite of issue 4: the paper's method against its baselines on every test model.

Run from the repository root::

    python -m benchmarks.bench_suite            # also run by ``python -m benchmarks``

Writes ``benchmarks/results/suite.md`` (also printed), ``suite.csv`` (one row per embed run, and
one per scaling case) and the figures ``suite_ambient_lit.png`` (paper Figs. 1/23) and
``suite_depth_bars.png`` (Fig. 22) in ``benchmarks/results/``:

1. every model (box = the paper's "Cube", sphere, solid vase, bunny, thin-walled vase) at QR
   versions 3-6, light elevation automatic (and 6°, 12°, 20° on the box), with the methods
   ``optimized`` (paper §5), ``initial`` (§4.1), ``pit`` (self-shadow pits, Peng et al. 2019) and
   ``engrave`` (1.0 and 2.0 mm): stage times, depths, visual disparity, symbol contrast and
   the pipeline's own decode checks; for version 4 of every model the independent
   physically based verifier (Mitsuba + phone camera + zxing/OpenCV) on optimized, initial and pit;
2. a comparison: D̄ of the paper's method over D̄ of the pits (target <= 0.5), and its visual
   disparity against plain engraving;
3. the figures;
4. scaling of ``embed`` (time and peak memory, one subprocess per case) with the QR version on
   a 200 x 200 x 20 mm box and with the face count of a sphere of radius 100 mm.

The baselines run with ``write_unreadable=True``, so one that does not decode still gets its numbers (and
is marked "no"); ``write_unreadable`` also lets them cut into a thin wall, which the table marks. The
paper's methods run without ``write_unreadable``: their failures are listed with the library's message.
The method matrix runs on two worker processes (``--workers``, one embed per core at a time;
``--workers 1`` for one process); the verifier then runs alone (Mitsuba uses every core), and
the scaling cases one subprocess at a time, so their times and memory are undisturbed. About
7.5 minutes on 2 cores with little else running (matrix 3.5, verifier 3, scaling 1.2); other
work on the machine stretches it (up to 15-20 minutes seen). ``--verify-spp 32`` halves the
verifier's part but makes its ambient check weaker (see ``VERIFY_SPP``).
"""
from __future__ import annotations

import argparse
import csv
import gc
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import trimesh

from benchmarks.bench_optimize import (BUNNY, BUNNY_V4_AT, MODELS, RESULTS, TEXT, f3,
                                       short_error, table)
from shadowqr.cli.verify import DEFAULT_SPP
from shadowqr.errors import ShadowQRError
from shadowqr.io.meshes import load_mesh
from shadowqr.config import Options
from shadowqr.pipeline import embed

ROOT = Path(__file__).resolve().parents[1]
_OPT = Options()
VERSIONS = (3, 4, 5, 6)
#: Explicit light elevations tried on the box besides 'auto' (which is 12° there).
BOX_ELEVATIONS = (6.0, 12.0, 20.0)
#: (label, embed options); the baselines are forced so a non-decoding one still reports.
METHODS = (
    ("optimized", {"method": "optimized"}),
    ("initial", {"method": "initial"}),
    ("pit", {"method": "pit", "write_unreadable": True}),
    ("engrave 1.0", {"method": "engrave", "depth_mm": 1.0, "write_unreadable": True}),
    ("engrave 2.0", {"method": "engrave", "depth_mm": 2.0, "write_unreadable": True}),
)
METHOD_NAMES = [m for m, _ in METHODS]
#: Methods given to the independent verifier (version 4 of every model, auto elevation).
VERIFIED = ("optimized", "initial", "pit")
VERIFY_VERSION = 4
#: Samples per pixel of the verifier: its CLI default. Fewer (``--verify-spp 32`` halves the
#: verifier's time) make the photos noisier, and noise hides a faint code: at 32 spp the ambient
#: photo of the pits read in 2 of 5 models instead of 5 of 5, so the 'unreadable under ambient
#: light' half of the verdict gets easier to pass.
VERIFY_SPP = DEFAULT_SPP
#: Runs whose images go into suite_ambient_lit.png: (model, version).
FIGURE_CASES = (("bunny", 3), ("box", 4))
#: Messages of errors raised while placing the region, before any carving: the same for every
#: method, so the remaining methods of that setting are not run. Everything else (the wall
#: check, the decode check, an explicit elevation below the minimum, the watertight build
#: check) can depend on the method and is run for each.
METHOD_DEPENDENT = ("the carving would cut", "the carved code would not decode",
                    "at --light-elevation", "internal error")
#: Scaling: (QR version, module size) on SCALING_BOX, and icosphere subdivisions (r = 100 mm).
SCALING_VERSIONS = ((2, 1.5), (4, 1.5), (6, 1.5), (10, 1.0), (15, 0.8))
SCALING_BOX = (200.0, 200.0, 20.0)
SCALING_SUBDIVISIONS = (4, 6, 8)
SCALING_RADIUS = 100.0
SCALING_VERSION_SPHERE = 3
CHILD_TAG = "SUITE_CHILD_RESULT "


# -- test models ---------------------------------------------------------------------------


def _thin_vase() -> trimesh.Trimesh:
    sys.path.insert(0, str(ROOT / "tests"))
    try:
        from shell_mesh import thin_vase
    finally:
        sys.path.remove(str(ROOT / "tests"))
    return thin_vase(wall_mm=2.0, radius_mm=50, amplitude_mm=0.0, height_mm=100)


#: name -> (mesh factory, spot, spot by version, embed overrides, label)
SUITE_MODELS = {
    "box": (MODELS["box"][0], MODELS["box"][1], {}, MODELS["box"][2],
            "box 120×120×20 mm (the paper's Cube), 1.5 mm modules"),
    "sphere": (MODELS["sphere"][0], MODELS["sphere"][1], {}, MODELS["sphere"][2],
               "icosphere (6 subdivisions) r = 40 mm, 1.0 mm modules"),
    "vase": (MODELS["vase"][0], MODELS["vase"][1], {}, MODELS["vase"][2],
             "solid vase ×150, 1.5 mm modules"),
    "bunny": (lambda: str(BUNNY), MODELS["bunny"][1], {4: BUNNY_V4_AT}, MODELS["bunny"][2],
              "bunny, 1.2 mm modules"),
    "thin vase": (_thin_vase, (50.0, 0.0, 50.0), {}, {"module_size_mm": 1.0},
                  "thin-walled vase (wall 2 mm, r = 50 mm, h = 100 mm), 1.0 mm modules"),
}


def _spot(name: str, version: int) -> tuple:
    return tuple(SUITE_MODELS[name][2].get(version, SUITE_MODELS[name][1]))


# -- running -------------------------------------------------------------------------------


class Suite:
    """Runs embed settings; keeps a compact record of every run, the images of the figure
    cases and, for the verifier, the carved meshes of the verified runs (``pending``)."""

    def __init__(self):
        self.meshes: dict[str, trimesh.Trimesh] = {}
        self.records: list[dict] = []
        self.figure_images: dict[tuple, dict] = {}
        self.pending: list[tuple[int, trimesh.Trimesh, dict]] = []
        self.verify_s = 0.0
        self.embed_s = 0.0
        self.embed_cpu_s = 0.0
        self.verify_cpu_s = 0.0

    def mesh(self, name: str) -> trimesh.Trimesh:
        if name not in self.meshes:
            self.meshes[name] = load_mesh(SUITE_MODELS[name][0]())
        return self.meshes[name]

    def run_setting(self, name: str, version: int, elevation: float | None,
                    auto_used: dict) -> None:
        at = _spot(name, version)
        placement_error = None
        for method, extra in METHODS:
            rec = {"model": name, "version": version, "at": at,
                   "elevation_requested": elevation, "method": method,
                   "write_unreadable": bool(extra.get("write_unreadable", False))}
            if elevation is not None and auto_used.get((name, version, method)) == elevation:
                rec.update(ok=False, shared_with_auto=True,
                           error=f"identical to the auto run (auto used {elevation:g}°)")
                self.records.append(rec)
                continue
            if elevation is not None and method == "pit" and (name, version, method) in auto_used:
                # The pits are grown, judged and measured under ambient light only: every number
                # of the row is independent of the directional light.
                rec.update(ok=False, shared_with_auto=True,
                           error="identical to the auto run (pit ignores the light)")
                self.records.append(rec)
                continue
            if placement_error is not None:
                rec.update(ok=False, error=placement_error, not_run=True)
                self.records.append(rec)
                continue
            options = {**SUITE_MODELS[name][3], **extra, "version": version,
                       "light_elevation_deg": elevation}
            mesh = self.mesh(name)
            t, c = time.perf_counter(), time.process_time()
            try:
                result = embed(mesh, TEXT, at, **options)
            except ShadowQRError as exc:  # UserError, or a failed validity check of the output
                rec.update(ok=False, error=f"{type(exc).__name__}: {exc}",
                           wall_s=time.perf_counter() - t, cpu_s=time.process_time() - c)
                if not str(exc).startswith(METHOD_DEPENDENT):
                    placement_error = rec["error"]
                self.embed_s += rec["wall_s"]
                self.embed_cpu_s += rec["cpu_s"]
                self.records.append(rec)
                continue
            rec["wall_s"] = time.perf_counter() - t
            rec["cpu_s"] = time.process_time() - c
            self.embed_s += rec["wall_s"]
            self.embed_cpu_s += rec["cpu_s"]
            rec.update(ok=True, **_summarize(result))
            if elevation is None:
                auto_used[(name, version, method)] = rec["elevation_used"]
            if (name, version) in FIGURE_CASES and elevation is None:
                self.figure_images[(name, version, method)] = {
                    "Qa": np.asarray(result.images["Qa"]), "Qad": np.asarray(result.images["Qad"]),
                    "region_mm": result.report["qr"]["region_size_mm"], "metrics": rec}
            if version == VERIFY_VERSION and elevation is None and method in VERIFIED:
                # Verified later, alone on the machine (Mitsuba renders on every core).
                self.pending.append((len(self.records), result.mesh, result.report))
            del result
            self.records.append(rec)
            print(f"  {name} v{version} {'auto' if elevation is None else f'{elevation:g}°'} "
                  f"{method}: D̄ {rec['mean_depth_mm']:.3f} mm, decoded "
                  f"{rec['decoded']}, {rec['wall_s']:.1f} s", flush=True)


def _summarize(result) -> dict:
    rep = result.report
    m = rep["metrics"]
    t = rep["timings_s"]
    method = m["method"]
    if method == "initial":
        cav = t.get("initial_carve")
    else:
        cav = t.get("carve")
    rec = {"method_reported": method, "elevation_used": rep["light"]["elevation_deg"],
           "min_elevation_deg": rep["light"]["min_elevation_deg"],
           "rotate_deg": rep.get("rotate_deg"),
           "mod_t": t.get("modules"), "cav_t": cav, "post_t": t.get("post"),
           "total_t": t.get("total"),
           "timings": dict(t), "faces": rep["input"]["faces"],
           "region_mm": rep["qr"]["region_size_mm"], "warnings": list(rep.get("warnings", [])),
           "watertight_out": bool(result.mesh.is_watertight)}
    for k in ("mean_depth_mm", "max_inward_mm", "max_outward_mm", "visual_disparity",
              "symbol_contrast", "decoded", "ambient_decoded", "ambient_symbol_contrast",
              "flipped_modules", "compensated_modules", "thinnest_wall_behind_mm",
              "min_wall_mm", "module_errors", "rs_decoded"):
        rec[k] = m.get(k)
    rec["max_depth_mm"] = max(m["max_inward_mm"], m["max_outward_mm"])
    baseline = rep.get("baseline") or {}
    rec["pit_unsatisfied"] = baseline.get("unsatisfied_modules")
    rec["pit_iterations"] = baseline.get("iterations")
    wall = m.get("thinnest_wall_behind_mm")
    rec["wall_note"] = ""
    if wall is not None:
        if m["max_inward_mm"] >= wall - 1e-6:
            rec["wall_note"] = f"pierces the {wall:.2f} mm wall"
        elif m["max_inward_mm"] > wall - m["min_wall_mm"] + 1e-6:
            rec["wall_note"] = (f"leaves {wall - m['max_inward_mm']:.2f} mm of wall "
                                f"(< {m['min_wall_mm']:g} mm reserve)")
    return rec


def _verify(result) -> dict:
    from shadowqr.cli.verify import verify_result

    t, c = time.perf_counter(), time.process_time()
    verdict = verify_result(result, seed=0, spp=VERIFY_SPP)
    wall = time.perf_counter() - t
    cpu = time.process_time() - c
    payload = verdict["payload"]
    conds = {float(c["elevation_offset_deg"]): bool(c["ok"]) for c in verdict["conditions"]
             if float(c.get("azimuth_offset_deg", 0.0)) == 0.0}
    ambient = verdict.get("ambient") or {}
    readers = [n for n, x in (ambient.get("decoded") or {}).items() if x == payload]
    return {"verify_passed": bool(verdict["passed"]), "verify_conditions": conds,
            "verify_ambient_read": bool(readers), "verify_ambient_readers": readers,
            "verify_reason": verdict["reason"], "verify_s": wall, "verify_cpu_s": cpu}


#: The worker process's Suite (meshes are loaded once a process).
_WORKER: Suite | None = None


def _matrix_task(name: str, version: int) -> tuple:
    """One model and version, every elevation and method: (records, figure images, pending
    verifications, embed wall s, embed CPU s). Runs in a worker process (or in this one)."""
    global _WORKER
    if _WORKER is None:
        _WORKER = Suite()
    suite = _WORKER
    suite.records, suite.figure_images, suite.pending = [], {}, []
    suite.embed_s = suite.embed_cpu_s = 0.0
    auto_used: dict = {}
    suite.run_setting(name, version, None, auto_used)
    if name == "box":
        for elevation in BOX_ELEVATIONS:
            suite.run_setting(name, version, elevation, auto_used)
    return (suite.records, suite.figure_images, suite.pending, suite.embed_s,
            suite.embed_cpu_s)


def run_matrix(workers: int) -> Suite:
    """Every (model, version) task, on ``workers`` processes; results in a fixed order."""
    tasks = [(name, version) for name in SUITE_MODELS for version in VERSIONS]
    # The box tasks (four elevations each) are the longest: start them first.
    order = sorted(range(len(tasks)), key=lambda i: tasks[i][0] != "box")
    results: dict[int, tuple] = {}
    if workers <= 1:
        for i in order:
            results[i] = _matrix_task(*tasks[i])
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {i: pool.submit(_matrix_task, *tasks[i]) for i in order}
            results = {i: f.result() for i, f in futures.items()}
    suite = Suite()
    suite.workers = workers
    for i in range(len(tasks)):
        records, images, pending, wall, cpu = results[i]
        offset = len(suite.records)
        suite.records += records
        suite.figure_images.update(images)
        suite.pending += [(offset + j, mesh, report) for j, mesh, report in pending]
        suite.embed_s += wall
        suite.embed_cpu_s += cpu
    return suite


# -- scaling (one subprocess per case) -----------------------------------------------------


def _status_mb(key: str) -> float | None:
    try:
        with open("/proc/self/status", encoding="ascii") as handle:
            for line in handle:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _child(spec: dict) -> None:
    """One scaling case, in its own process: build the mesh, reset the peak-RSS counter, embed."""
    if spec["kind"] == "box":
        mesh = trimesh.creation.box(SCALING_BOX)
        at = (0.0, 0.0, SCALING_BOX[2] / 2)
    else:
        mesh = trimesh.creation.icosphere(subdivisions=spec["subdivisions"],
                                          radius=SCALING_RADIUS)
        at = (0.0, 0.0, SCALING_RADIUS)
    gc.collect()
    # Linux: writing 5 to clear_refs resets the peak RSS (VmHWM, also ru_maxrss) to the current
    # RSS, so the peak below is that of embed alone (plus the mesh already in memory).
    try:
        with open("/proc/self/clear_refs", "w", encoding="ascii") as handle:
            handle.write("5")
        how = "VmHWM after clear_refs"
    except OSError:
        how = "ru_maxrss (not reset)"
    before = _status_mb("VmRSS")
    before_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    t = time.perf_counter()
    error = None
    out = {}
    try:
        result = embed(mesh, TEXT, at, version=spec["version"],
                       module_size_mm=spec["module_size_mm"])
    except ShadowQRError as exc:
        error = f"{type(exc).__name__}: {exc}"
    else:
        rep = result.report
        out = {"decoded": rep["metrics"]["decoded"],
               "mean_depth_mm": rep["metrics"]["mean_depth_mm"],
               "elevation_used": rep["light"]["elevation_deg"], "timings": rep["timings_s"],
               "modules": rep["qr"]["modules"], "quiet": rep["qr"]["quiet_zone_modules"],
               "region_mm": rep["qr"]["region_size_mm"], "out_faces": int(len(result.mesh.faces))}
    wall = time.perf_counter() - t
    peak = _status_mb("VmHWM") if how.startswith("VmHWM") else None
    if peak is None:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(CHILD_TAG + json.dumps({**spec, **out, "error": error, "wall_s": wall,
                                   "faces": int(len(mesh.faces)), "rss_before_mb": before,
                                   "peak_before_reset_mb": before_peak, "peak_mb": peak,
                                   "memory_method": how}), flush=True)


def run_scaling() -> list[dict]:
    specs = [{"kind": "box", "version": v, "module_size_mm": m} for v, m in SCALING_VERSIONS]
    specs += [{"kind": "sphere", "subdivisions": s, "version": SCALING_VERSION_SPHERE,
               "module_size_mm": 1.5} for s in SCALING_SUBDIVISIONS]
    out = []
    for spec in specs:
        t = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "benchmarks.bench_suite", "--child",
                               json.dumps(spec)], cwd=ROOT, capture_output=True, text=True,
                              timeout=600)
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith(CHILD_TAG)]
        if proc.returncode != 0 or not lines:
            tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
            row = {**spec, "error": f"subprocess failed (exit {proc.returncode}): {tail}"}
        else:
            row = json.loads(lines[-1][len(CHILD_TAG):])
        row["process_s"] = time.perf_counter() - t
        print(f"  scaling {spec}: {row.get('wall_s', float('nan')):.1f} s, peak "
              f"{row.get('peak_mb', float('nan')):.0f} MB {row.get('error') or ''}", flush=True)
        out.append(row)
    return out


# -- formatting ----------------------------------------------------------------------------


def _t(x) -> str:
    return "—" if x is None else f"{x:.2f}"


def _yn(x) -> str:
    return "—" if x is None else ("yes" if x else "no")


def _elev_label(rec) -> str:
    e = rec["elevation_requested"]
    return "auto" if e is None else f"{e:g}°"


def method_tables(suite: Suite) -> tuple[list[str], list[str]]:
    lines, failures = [], []
    for name in SUITE_MODELS:
        rows = []
        for rec in suite.records:
            if rec["model"] != name:
                continue
            if not rec["ok"]:
                if not rec.get("shared_with_auto"):
                    failures.append((rec, rec["error"]))
                continue
            notes = []
            if rec["method"] == "pit" and rec["pit_unsatisfied"]:
                notes.append(f"{rec['pit_unsatisfied']} pits at the depth cap")
            if rec["method_reported"] != rec["method"].split()[0]:
                notes.append(f"ran as {rec['method_reported']}")
            if rec["wall_note"]:
                notes.append(rec["wall_note"] + " (write_unreadable)")
            if not rec["watertight_out"]:
                notes.append("output not watertight")
            shared = [r for r in suite.records if r["model"] == name
                      and r["version"] == rec["version"] and r["method"] == rec["method"]
                      and r.get("shared_with_auto") and rec["elevation_requested"] is None]
            elev = _elev_label(rec) + (" (= " + ", ".join(_elev_label(r) for r in shared) + ")"
                                       if shared else "")
            rows.append([rec["version"], f"{elev} → {rec['elevation_used']:.1f}", rec["method"],
                         _t(rec["mod_t"]), _t(rec["cav_t"]), _t(rec["post_t"]),
                         _t(rec["total_t"]), f3(rec["mean_depth_mm"]), f3(rec["max_depth_mm"]),
                         f"{rec['visual_disparity']:.4f}", f"{rec['symbol_contrast']:.3f}",
                         _yn(rec["decoded"]) + (" (ambient)" if rec["method"] == "pit" else ""),
                         _yn(rec["ambient_decoded"]), "; ".join(notes)])
        spec = SUITE_MODELS[name]
        spots = {f"v{v}: ({', '.join(f'{c:g}' for c in a)})" for v, a in spec[2].items()}
        where = f"at ({', '.join(f'{c:g}' for c in spec[1])})" + (
            f", {', '.join(sorted(spots))}" if spots else "")
        lines += [f"### {name} — {spec[4]}, {where}", ""]
        lines += table(["v", "elev. req → used (°)", "method", "ModT (s)", "CavT (s)",
                        "PostT (s)", "embed total (s)", "D̄ (mm)", "max depth (mm)",
                        "disparity", "contrast", "decoded", "ambient decoded", "notes"], rows)
        lines.append("")
    fail_lines = []
    seen = set()
    for rec, msg in failures:
        key = (rec["model"], rec["version"], rec["elevation_requested"], msg)
        if rec.get("not_run"):
            continue
        same = [r["method"] for r in suite.records if r["model"] == rec["model"]
                and r["version"] == rec["version"]
                and r["elevation_requested"] == rec["elevation_requested"]
                and not r["ok"] and r.get("error") == msg]
        if key in seen:
            continue
        seen.add(key)
        label = "all methods" if len(same) == len(METHODS) else ", ".join(same)
        if len(same) == len(METHODS) and any(r.get("not_run") for r in suite.records
                                              if r["model"] == rec["model"]
                                              and r["version"] == rec["version"]
                                              and r["elevation_requested"]
                                              == rec["elevation_requested"]):
            label += " (placement error: raised by the first, the others not run)"
        fail_lines.append(f"- {rec['model']} v{rec['version']} @ {_elev_label(rec)} ({label}): "
                          f"{short_error(msg)}")
    return lines, fail_lines


def verify_table(suite: Suite) -> list[str]:
    rows = []
    for name in SUITE_MODELS:
        for method in VERIFIED:
            recs = [r for r in suite.records if r["model"] == name
                    and r["version"] == VERIFY_VERSION and r["elevation_requested"] is None
                    and r["method"] == method]
            if not recs:
                continue
            r = recs[0]
            if not r["ok"] or "verify_passed" not in r:
                rows.append([name, method, "—", "—", "—", "—", "—", "—",
                             "not verified: " + short_error(r.get("error", "no result"))])
                continue
            c = r["verify_conditions"]
            cell = " / ".join(_yn(c.get(o)) for o in (-2.5, 0.0, 2.5))
            rows.append([name, method, f"{r['elevation_used']:.1f}", cell,
                         "yes" if r["verify_ambient_read"] else "no",
                         _yn(r["decoded"]), _yn(r["ambient_decoded"]),
                         "PASSED" if r["verify_passed"] else "failed",
                         short_error(r["verify_reason"])])
    return table(["model", "method", "design elev. (°)", "verifier decodes at −2.5 / 0 / +2.5°",
                  "verifier: ambient alone reads", "own check: lit decoded",
                  "own check: ambient decoded", "verdict", "verifier's reason"], rows)


def _find(suite, name, version, elevation, method):
    for r in suite.records:
        if (r["model"], r["version"], r["elevation_requested"], r["method"]) == \
                (name, version, elevation, method):
            if r.get("shared_with_auto"):
                return _find(suite, name, version, None, method)
            return r
    return None


def comparison(suite: Suite) -> tuple[list[str], list[str], dict]:
    rows, fails = [], []
    stats = {"pit_pairs": 0, "pit_met": 0, "eng_pairs": 0, "eng_lower": 0, "eng_ambient": 0,
             "opt_ambient": 0, "opt_runs": 0}
    settings = []
    for r in suite.records:
        key = (r["model"], r["version"], r["elevation_requested"])
        if key not in settings and not r.get("shared_with_auto"):
            settings.append(key)
    for name, version, elevation in settings:
        get = {m: _find(suite, name, version, elevation, m) for m in METHOD_NAMES}
        opt = get["optimized"]
        if opt is None or not opt["ok"]:
            continue
        if elevation is not None and all(
                r is not None and r.get("shared_with_auto") for r in
                [x for x in suite.records if (x["model"], x["version"], x["elevation_requested"])
                 == (name, version, elevation)]):
            continue
        pit = get["pit"]
        stats["opt_runs"] += 1
        stats["opt_ambient"] += bool(opt["ambient_decoded"])
        ratio = target = ""
        if pit is not None and pit["ok"]:
            rt = opt["mean_depth_mm"] / pit["mean_depth_mm"] if pit["mean_depth_mm"] else np.nan
            both = bool(opt["decoded"]) and bool(pit["decoded"])
            ratio = f"{rt:.2f}"
            if both:
                stats["pit_pairs"] += 1
                stats["pit_met"] += rt <= 0.5
                target = "yes" if rt <= 0.5 else "**NO**"
                if rt > 0.5:
                    fails.append(f"{name} v{version} @ {_elev_label(opt)} (light "
                                 f"{opt['elevation_used']:.1f}°): D̄ {opt['mean_depth_mm']:.3f} "
                                 f"vs pit {pit['mean_depth_mm']:.3f} mm = {rt:.2f}")
            else:
                target = "n/a (" + ("optimized" if not opt["decoded"] else "pit") \
                    + " does not decode)"
        eng = []
        for label in ("engrave 1.0", "engrave 2.0"):
            e = get[label]
            if e is None or not e["ok"]:
                eng += ["—", "—"]
                continue
            stats["eng_pairs"] += 1
            stats["eng_lower"] += opt["visual_disparity"] < e["visual_disparity"]
            stats["eng_ambient"] += bool(e["ambient_decoded"])
            eng += [f"{e['visual_disparity']:.4f}",
                    f"{opt['visual_disparity'] / e['visual_disparity']:.2f}"
                    if e["visual_disparity"] else "—"]
        rows.append([name, version, f"{_elev_label(opt)} → {opt['elevation_used']:.1f}",
                     f3(opt["mean_depth_mm"]), _yn(opt["decoded"]),
                     f3(pit["mean_depth_mm"]) if pit and pit["ok"] else "—",
                     _yn(pit["decoded"]) if pit and pit["ok"] else "—", ratio, target,
                     f"{opt['visual_disparity']:.4f}", *eng, _yn(opt["ambient_decoded"])])
    lines = table(["model", "v", "elev. → used (°)", "D̄ opt (mm)", "opt decoded (lit)",
                   "D̄ pit (mm)", "pit decoded (ambient)", "D̄ opt / pit", "≤ 0.5?",
                   "disparity opt", "disparity engrave 1.0", "opt / engr. 1.0",
                   "disparity engrave 2.0", "opt / engr. 2.0", "opt visible (ambient decodes)"],
                  rows)
    return lines, fails, stats


def scaling_tables(rows: list[dict]) -> list[str]:
    out = []
    for kind, title in (("box", f"QR version on a {SCALING_BOX[0]:g}×{SCALING_BOX[1]:g}×"
                                f"{SCALING_BOX[2]:g} mm box (light auto)"),
                        ("sphere", f"face count of an icosphere r = {SCALING_RADIUS:g} mm, "
                                   f"v{SCALING_VERSION_SPHERE}, 1.5 mm modules (light auto)")):
        body = []
        for r in rows:
            if r["kind"] != kind:
                continue
            first = [r["version"], r["module_size_mm"]] if kind == "box" else \
                [r["subdivisions"], f"{r.get('faces', 0):,}"]
            if r.get("error"):
                body.append([*first, *[""] * 11, short_error(r["error"])])
                continue
            t = r["timings"]
            total = r["modules"] + 2 * r["quiet"]
            body.append([*first, f"{r['modules']} (+{2 * r['quiet']})", f"{r['region_mm']:.1f}",
                         f"{(total * 5) ** 2:,}", _t(t.get("place")), _t(t.get("sample")),
                         _t(t.get("carve")), _t(t.get("build")), _t(t.get("total")),
                         f"{r['peak_mb']:.0f}", f"{r['peak_mb'] - r['rss_before_mb']:.0f}",
                         f"{r['mean_depth_mm']:.3f}", _yn(r["decoded"])])
        head = ["v", "module (mm)"] if kind == "box" else ["subdiv.", "faces"]
        out += [f"**{title}**", ""]
        out += table([*head, "modules (+quiet)", "region (mm)", "samples", "place (s)",
                      "sample (s)", "carve (s)", "build (s)", "embed total (s)",
                      "peak RSS (MB)", "Δ peak over start (MB)", "D̄ (mm)", "decoded"], body)
        out.append("")
    return out


# -- figures -------------------------------------------------------------------------------


def figure_ambient_lit(suite: Suite) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = [(case, key) for case in FIGURE_CASES for key in ("Qa", "Qad")]
    fig, axes = plt.subplots(len(METHODS), len(cols), figsize=(15, 4.4 * len(METHODS)),
                             constrained_layout=True)
    im = None
    for row, method in enumerate(METHOD_NAMES):
        for col, ((name, version), key) in enumerate(cols):
            ax = axes[row, col]
            entry = suite.figure_images.get((name, version, method))
            if entry is None:
                ax.set_axis_off()
                rec = _find(suite, name, version, None, method)
                msg = rec.get("error", "not run") if rec else "not run"
                ax.text(0.5, 0.5, f"{name} v{version} {method}:\nfailed\n{msg[:60]}",
                        ha="center", va="center", fontsize=9, wrap=True)
                continue
            half = 0.5 * entry["region_mm"]
            im = ax.imshow(entry[key], cmap="gray", vmin=0, vmax=1, interpolation="nearest",
                           extent=(-half, half, half, -half))
            m = entry["metrics"]
            light = "ambient light only" if key == "Qa" else \
                f"ambient + directional light {m['elevation_used']:.1f}°"
            ok = m["ambient_decoded"] if key == "Qa" else m["decoded"]
            if key == "Qad" and method == "pit":
                verdict = "pit is judged on Qa"
            else:
                verdict = ("ambient check: " if key == "Qa" else "lit check: ") + \
                    ("decodes" if ok else "does not decode")
            ax.set_title(f"{name} v{version} — {method}\n{key}: {light}\n"
                         f"{verdict}; D̄ = {m['mean_depth_mm']:.2f} mm", fontsize=10)
            ax.set_xlabel("u [mm]")
            ax.set_ylabel("v [mm]")
    if im is not None:
        cb = fig.colorbar(im, ax=axes, shrink=0.35, aspect=30, location="right")
        cb.set_label("simulated grey value (tone-mapped, 0 = black, 1 = flat lit surface)")
    fig.suptitle("Simulated appearance under ambient light (Qa) and under the design light (Qad)"
                 " — rows: methods (cf. paper Figs. 1 and 23)", fontsize=14)
    fig.savefig(RESULTS / "suite_ambient_lit.png", dpi=80, metadata={"Software": None})
    plt.close(fig)


def figure_depth_bars(suite: Suite) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(SUITE_MODELS)
    colours = ["#1f77b4", "#7f7f7f", "#d62728", "#ffbf00", "#ff7f0e"]
    fig, axes = plt.subplots(2, 1, figsize=(13, 10), constrained_layout=True)
    for ax, version in zip(axes, (3, 4)):
        width = 0.8 / len(METHODS)
        x = np.arange(len(names))
        top = 0.0
        for i, method in enumerate(METHOD_NAMES):
            for j, name in enumerate(names):
                r = _find(suite, name, version, None, method)
                xpos = x[j] - 0.4 + width * (i + 0.5)
                if r is None or not r["ok"]:
                    err = (r or {}).get("error", "")
                    why = "failed: wall check" if "carving would cut" in err else \
                        "failed: mesh check" if "validity check" in err else "failed"
                    ax.text(xpos, 0.05, why, rotation=90, ha="center", va="bottom",
                            fontsize=8.5, color="black")
                    continue
                d = r["mean_depth_mm"]
                top = max(top, d)
                ax.bar(xpos, d, width, color=colours[i], edgecolor="black",
                       hatch=None if r["decoded"] else "//")
                ax.text(xpos, d + 0.03, f"{d:.2f}", ha="center", va="bottom", fontsize=7.5,
                        rotation=90)
        handles = [plt.Rectangle((0, 0), 1, 1, color=c, ec="black") for c in colours]
        handles.append(plt.Rectangle((0, 0), 1, 1, fc="white", ec="black", hatch="//"))
        ax.legend(handles, METHOD_NAMES + ["hatched: own check does not decode (pit: on Qa)"],
                  fontsize=9,
                  loc="upper left", ncol=3)
        ax.set_xticks(x)
        labels = []
        for name in names:
            r = _find(suite, name, version, None, "optimized")
            r = r if r is not None and r["ok"] else next(
                (q for q in suite.records if q["model"] == name and q["version"] == version
                 and q["elevation_requested"] is None and q["ok"]), None)
            labels.append(name + (f"\n(light {r['elevation_used']:.1f}°)" if r else
                                  "\n(no run)"))
        ax.set_xticklabels(labels, fontsize=11)
        ax.set_ylim(0, top * 1.35 + 0.1)
        ax.set_ylabel("mean carving depth D̄ [mm]")
        ax.set_xlabel("model (auto light elevation)")
        ax.set_title(f"QR version {version}: mean carving depth D̄ per model and method"
                     + (" (bunny at its v4 spot)" if version == 4 else ""), fontsize=12)
        ax.grid(True, axis="y", alpha=0.3)
    fig.suptitle("Mean carving depth D̄ of the carved samples (cf. paper Fig. 22); "
                 "pit = Peng et al. 2019 self-shadow pits", fontsize=13)
    fig.savefig(RESULTS / "suite_depth_bars.png", dpi=90, metadata={"Software": None})
    plt.close(fig)


# -- csv -----------------------------------------------------------------------------------


def write_csv(suite: Suite, scaling: list[dict]) -> None:
    rows = []
    for rec in suite.records:
        row = {"section": "methods"}
        for k, v in rec.items():
            if k in ("timings", "verify_conditions", "warnings", "verify_ambient_readers"):
                continue
            row[k] = " ".join(f"{c:g}" for c in v) if k == "at" else v
        for k, v in (rec.get("timings") or {}).items():
            row[f"t_{k}"] = v
        for o, ok in (rec.get("verify_conditions") or {}).items():
            row[f"verify_decoded_{o:+g}deg"] = ok
        if rec.get("warnings"):
            row["warnings"] = " | ".join(rec["warnings"])
        if rec.get("verify_ambient_readers"):
            row["verify_ambient_readers"] = " ".join(rec["verify_ambient_readers"])
        rows.append(row)
    for r in scaling:
        row = {"section": f"scaling_{r['kind']}"}
        for k, v in r.items():
            if k == "timings":
                for kk, vv in v.items():
                    row[f"t_{kk}"] = vv
            elif k != "kind":
                row[k] = v
        rows.append(row)
    fields: list[str] = []
    for row in rows:
        fields += [k for k in row if k not in fields]
    with open(RESULTS / "suite.csv", "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


# -- main ----------------------------------------------------------------------------------


def main(argv=None) -> int:
    global VERIFY_SPP
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--no-scaling", action="store_true", help="skip the scaling section")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), metavar="N",
                        help="processes for the method matrix (default: 2, or 1 on one core); "
                             "1 runs it in this process, one embed at a time")
    parser.add_argument("--verify-spp", type=int, default=VERIFY_SPP, metavar="N",
                        help=f"samples per pixel of the verifier (default {VERIFY_SPP}; the "
                             f"CLI's default is {DEFAULT_SPP})")
    args = parser.parse_args(argv)
    if args.child:
        _child(json.loads(args.child))
        return 0
    RESULTS.mkdir(parents=True, exist_ok=True)
    VERIFY_SPP = args.verify_spp
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    suite = run_matrix(args.workers)
    matrix_s = time.perf_counter() - t0
    t = time.perf_counter()
    for index, mesh, report in suite.pending:
        rec = suite.records[index]
        rec.update(_verify(SimpleNamespace(mesh=mesh, report=report)))
        suite.verify_s += rec["verify_s"]
        suite.verify_cpu_s += rec["verify_cpu_s"]
        print(f"  verify {rec['model']} v{rec['version']} {rec['method']}: "
              f"{'passed' if rec['verify_passed'] else 'failed'}, {rec['verify_s']:.1f} s",
              flush=True)
    suite.pending = []
    verify_s = time.perf_counter() - t
    t = time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    scaling = [] if args.no_scaling else run_scaling()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_children = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    scaling_s = time.perf_counter() - t
    figure_ambient_lit(suite)
    figure_depth_bars(suite)
    wall = time.perf_counter() - t0
    load_end = os.getloadavg()[0]

    methods, failures = method_tables(suite)
    compare, compare_fails, stats = comparison(suite)
    verified = verify_table(suite)
    computed = sum(1 for r in suite.records if "wall_s" in r)
    lines = [
        "# Evaluation suite (`python -m benchmarks.bench_suite`)",
        "",
        f"Payload {TEXT!r}, ECC M, seed 0, 5 samples a module side. Models: " + "; ".join(
            f"**{k}**: {v[4]}" for k, v in SUITE_MODELS.items()) + ".",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs (1-minute load average {load:.1f}"
        f" at the start), Python {platform.python_version()}, {platform.system()} "
        f"{platform.release()}. Wall times: method matrix {matrix_s:.0f} s ({computed} embed "
        f"runs on {suite.workers} worker process(es): {suite.embed_s:.0f} s of embed wall time, "
        f"{suite.embed_cpu_s:.0f} s CPU), verifier {verify_s:.0f} s "
        f"({sum('verify_s' in r for r in suite.records)} runs, one at a time, "
        f"{suite.verify_cpu_s:.0f} s CPU: Mitsuba renders on every core), scaling "
        f"{scaling_s:.0f} s ({cpu_children:.0f} s CPU in its subprocesses); **{wall:.0f} s wall "
        f"in all** (1-minute load average {load_end:.1f} at the end: other work on the machine "
        "slows every time here; the CPU times do not depend on it much).",
        "",
        "## 1. Methods on every model",
        "",
        "Methods: **optimized** = the paper's method (§5: module flips, carving-rate "
        "optimization, brightness compensation); **initial** = the §4.1 carving alone; "
        "**pit** = self-shadow pits of Peng et al. 2019 (each black module a flat-floored pit, "
        "deepened in 0.05 mm steps until dark under *ambient* light; its `decoded` is judged on "
        "the ambient image Qa, as the pipeline does); **engrave d** = every black module sunk "
        "d mm. Baselines run with `write_unreadable=True` (they report even when they do not decode); "
        "optimized/initial do not.",
        "",
        f"Timings come from {suite.workers} concurrent worker process(es) (one embed per core). "
        "ModT = `timings_s['modules']` (module flipping, §5.2); CavT = `timings_s['carve']` "
        "(optimized: the carving-rate optimization §5.3; pit/engrave: building the baseline "
        "carving) or, for initial, `timings_s['initial_carve']` (the §4.1 carving); PostT = "
        "`timings_s['post']` (brightness compensation §5.4, without the re-evaluation it "
        "triggers). '—' = the stage does not exist for that method. D̄ = mean |displacement| "
        "over the carved samples; max depth = max(max inward, max outward) (mm). disparity = "
        "RMS(Qa − U) (intensity 0–1), contrast = symbol contrast of the decode check. decoded = "
        "the pipeline's own decode check of the lit image Qad (pit: of Qa); ambient decoded = "
        "the same check on Qa (for optimized/initial a 'yes' means the code is visible without "
        "the light). On the box, an explicit elevation equal to the one 'auto' chose is the "
        "same computation and is shown once as 'auto (= 12°)'; so is pit at every explicit "
        "elevation (its pits are grown, judged and measured under ambient light only).",
        "",
        *methods,
        "Not computed (`embed` raised a UserError, or a ShadowQRError from its output-mesh "
        "validity check; one line each):",
        "",
        *(failures or ["- none"]),
        "",
        f"### Independent verifier, version {VERIFY_VERSION}, auto elevation",
        "",
        "`shadowqr.cli.verify.verify_result(result, seed=0)`: Mitsuba path-traces the carved "
        f"mesh ({VERIFY_SPP} spp"
        + ("" if VERIFY_SPP == DEFAULT_SPP else f"; the CLI default is {DEFAULT_SPP}")
        + ") under the report's light at −2.5 / 0 / +2.5° from the design elevation and under "
        "ambient light alone; a phone-camera model takes the photos; zxing-cpp and OpenCV read "
        "them. The verdict passes when the design light decodes and ambient light "
        "alone does not (so a pit, meant to be read under ambient light, 'fails' by design when "
        "its ambient photo reads).",
        "",
        *verified,
        "",
        "## 2. The paper's method against the baselines",
        "",
        "D̄ opt / pit: the paper claims a much shallower carving than self-shadow pits; the "
        "target here is ≤ 0.5 where both decode (optimized under its light, pit under ambient "
        "light). opt / engr.: visual disparity of the paper's method over that of an "
        "engraving (< 1 = less visible under ambient light).",
        "",
        *compare,
        "",
        f"D̄ target met in {stats['pit_met']} of {stats['pit_pairs']} settings where both "
        f"decode. The paper's method has the lower visual disparity in "
        f"{stats['eng_lower']} of {stats['eng_pairs']} comparisons with an engraving; "
        f"the engraving reads under ambient light alone in {stats['eng_ambient']} of "
        f"{stats['eng_pairs']}, the paper's method in {stats['opt_ambient']} of "
        f"{stats['opt_runs']} settings.",
        "",
        "Settings missing the D̄ target:",
        "",
        *(f"- {f}" for f in compare_fails or ["none"]),
        "",
        "<!-- OBSERVATIONS -->",
        "",
        "## 3. Figures",
        "",
        "- [`suite_ambient_lit.png`](suite_ambient_lit.png) — Qa (ambient) and Qad (design "
        "light) of the bunny v3 and the box v4, one row per method (paper Figs. 1, 23).",
        "- [`suite_depth_bars.png`](suite_depth_bars.png) — D̄ per model and method, versions "
        "3 and 4 (paper Fig. 22).",
        "- From `bench_optimize` (not regenerated here; run `python -m benchmarks.bench_optimize`):"
        " [`alpha_beta.png`](alpha_beta.png) (α/β trade-off, Fig. 15), "
        "[`convergence.png`](convergence.png) (Fig. 16), [`stages.png`](stages.png) "
        "(depth after each stage, Fig. 2 b–d); tables in [`optimize.md`](optimize.md).",
        "",
        "## 4. Scaling of `embed`",
        "",
        "One subprocess per case (`python -m benchmarks.bench_suite --child ...`): it builds the "
        "mesh, then resets the kernel's peak-RSS counter (writing 5 to `/proc/self/clear_refs`, "
        "Linux) and runs `embed` once with the optimized method. **peak RSS** = VmHWM after "
        "`embed` (the whole process: Python, numpy, trimesh, embree, the input mesh); **Δ peak** "
        "= peak RSS − RSS just before `embed` (the memory `embed` itself needed at its peak). "
        "RSS counts native allocations (embree's BVH, scipy) that tracemalloc would miss. "
        "Times are `report.timings_s` (place = spot, normal and light-azimuth search; sample = "
        "the height field, visibility and wall checks; carve = the rate optimization; build = "
        "the output mesh). One run each, so single timings are noisy.",
        "",
        *scaling_tables(scaling),
    ]
    text = "\n".join(lines) + "\n"
    text = text.replace("<!-- OBSERVATIONS -->\n", _observations(suite, stats))
    print(text)
    (RESULTS / "suite.md").write_text(text, encoding="utf-8")
    write_csv(suite, scaling)
    print(f"wrote {RESULTS / 'suite.md'}, suite.csv, suite_ambient_lit.png, "
          f"suite_depth_bars.png ({wall:.0f} s)")
    return 0


def _observations(suite: Suite, stats: dict) -> str:
    """Observations computed from the runs (the numbers and lists are not fixed text)."""
    out = ["### Where it fails and why", ""]
    ok = [r for r in suite.records if r["ok"]]
    opt = [r for r in ok if r["method"] == "optimized"]

    def get(r, method):
        return _find(suite, r["model"], r["version"], r["elevation_requested"], method)

    def where(r):
        return f"{r['model']} v{r['version']} {_elev_label(r)}"

    pairs = []
    for r in opt:
        p = get(r, "pit")
        if p is not None and p["ok"] and r["decoded"] and p["decoded"] and p["mean_depth_mm"]:
            pairs.append((r["elevation_used"], r["mean_depth_mm"] / p["mean_depth_mm"], r, p))
    if pairs:
        met = [e for e, q, _, _ in pairs if q <= 0.5]
        miss = [(e, r) for e, q, r, _ in pairs if q > 0.5]
        text = "- **D̄ opt / pit ≤ 0.5** "
        text += (f"at light elevations {min(met):.1f}–{max(met):.1f}°" if met else "nowhere")
        if miss:
            text += (f"; missed at {min(e for e, _ in miss):.1f}–{max(e for e, _ in miss):.1f}° ("
                     + ", ".join(sorted({r["model"] for _, r in miss})) + ")")
        out.append(text + ".")
        if len(pairs) > 2:
            e = np.array([p[0] for p in pairs])
            q = np.array([p[1] for p in pairs])
            out.append(
                f"- The ratio follows the light elevation (correlation r = "
                f"{np.corrcoef(e, q)[0, 1]:.2f} over {len(pairs)} settings). Why: the shadow "
                "carving of §4.1 sinks a black run until the light's shadow covers it, so its "
                "depth grows with tan(elevation) × the run length (and §5 only roughly halves "
                "it), while a pit's depth is set by the module size alone (ambient occlusion of "
                "a square hole) and does not depend on any light. The automatic elevation is "
                "the lowest one that still lights every white module "
                f"(+{_OPT.elevation_margin_deg:g}°, at least {_OPT.elevation_floor_deg:g}°): "
                f"flat spots get {_OPT.elevation_floor_deg:g}°, curved ones much more, and on a "
                "curved spot the more the larger the code (higher version) — there the paper's "
                "carving is as deep as the pits or deeper. On the flat box the ratio hardly "
                "depends on the version; the light elevation decides.")
        deep = [(r["max_depth_mm"], p["max_depth_mm"], r) for _, _, r, p in pairs]
        worst = max(deep, key=lambda d: d[0] / max(d[1], 1e-9))
        out.append(f"- Maximum depths: the paper's method reaches {min(d[0] for d in deep):.2f}–"
                   f"{max(d[0] for d in deep):.2f} mm, the pits {min(d[1] for d in deep):.2f}–"
                   f"{max(d[1] for d in deep):.2f} mm (largest gap: {worst[0]:.2f} vs "
                   f"{worst[1]:.2f} mm at {where(worst[2])}): a low D̄ hides a few deep cuts "
                   "(outward ones included), which matter for the wall behind and for printing.")
    worse = []
    for r in opt:
        for label in ("engrave 1.0", "engrave 2.0"):
            e = get(r, label)
            if e is not None and e["ok"] and r["visual_disparity"] >= e["visual_disparity"]:
                worse.append(f"{where(r)} vs {label} ({r['visual_disparity']:.4f} ≥ "
                             f"{e['visual_disparity']:.4f}; the engraving "
                             f"{'decodes' if e['decoded'] else 'does not decode'} under the "
                             "light)")
    if worse:
        out.append("- **Visual disparity**: the paper's method is *not* below the engraving in: "
                   + "; ".join(worse) + ". These are the steep-light spots where its carving is "
                   "deep (see above).")
    eng = [r for r in ok if r["method"].startswith("engrave") and r["model"] == "box"]
    if eng:
        def shadow_modules(r):
            d = float(r["method"].split()[1])
            return d / np.tan(np.radians(r["elevation_used"])) / 1.5

        good = [shadow_modules(r) for r in eng if r["decoded"]]
        bad = [shadow_modules(r) for r in eng if not r["decoded"]]
        if good and bad:
            out.append(f"- Engraving under the directional light (flat box): it decodes when the "
                       f"shadow of a pit's wall, depth / tan(elevation), is "
                       f"{min(good):.1f}–{max(good):.1f} modules long, and fails at "
                       f"{min(bad):.1f}–{max(bad):.1f} modules: the floor of a longer black run "
                       "is lit again and reads white.")
    vis = [r for r in opt if r["ambient_decoded"]]
    out.append(f"- Unobtrusiveness: the paper's method reads under ambient light alone (own "
               f"check) in {len(vis)} of {len(opt)} runs"
               + (": " + ", ".join(where(r) for r in vis) if vis else "")
               + f"; pits in {sum(bool(r['ambient_decoded']) for r in ok if r['method'] == 'pit')}"
               f" of {sum(r['method'] == 'pit' for r in ok)} (they are meant to), engravings in "
               f"{sum(bool(r['ambient_decoded']) for r in ok if r['method'].startswith('engrave'))}"
               f" of {sum(r['method'].startswith('engrave') for r in ok)}.")
    capped = [r for r in ok if r["method"] == "pit" and r["pit_unsatisfied"]]
    if capped:
        out.append("- Pits at the 10 mm depth cap: " + ", ".join(
            f"{where(r)} ({r['pit_unsatisfied']})" for r in capped) + ".")
    walls = [r for r in ok if r["wall_note"]]
    if walls:
        kinds = sorted({f"{r['method']}: {r['wall_note']}" for r in walls})
        out.append("- Thin wall: forced baselines cut into the 0.8 mm wall reserve, the "
                   "pipeline skipping its wall check under `write_unreadable` without a warning in the "
                   "report (" + "; ".join(kinds) + f"; {len(walls)} runs, all on the "
                   + ", ".join(sorted({r["model"] for r in walls})) + "), and the output "
                   + ("is still reported watertight" if all(r["watertight_out"] for r in walls)
                      else "is not always watertight") + ". initial (§4.1) is refused there "
                   "(wall check), optimized stays within the reserve.")
    disagree = []
    for r in ok:
        if "verify_passed" not in r:
            continue
        if r["method"] == "pit":
            if r["verify_ambient_read"] != bool(r["decoded"]):
                disagree.append(f"{where(r)} pit: own ambient check {_yn(r['decoded'])}, "
                                f"verifier's ambient photo {_yn(r['verify_ambient_read'])}")
        else:
            own = bool(r["decoded"]) and not r["ambient_decoded"]
            if own != r["verify_passed"]:
                disagree.append(f"{where(r)} {r['method']}: own checks say "
                                f"{'pass' if own else 'fail'}, verifier "
                                f"{'passed' if r['verify_passed'] else 'failed'}")
    pit_v = [r for r in ok if r["method"] == "pit" and "verify_passed" in r]
    text = ("- Own checks vs the independent verifier: "
            + ("; ".join(disagree) if disagree else "they agree in every verified run") + ".")
    if pit_v:
        dark = sum(not r["verify_conditions"].get(0.0, False) for r in pit_v)
        amb = sum(r["verify_ambient_read"] for r in pit_v)
        text += (f" Pits: the verifier reads {amb} of {len(pit_v)} under ambient light (what the "
                 f"method is for) and fails {dark} of {len(pit_v)} under the directional design "
                 "light (the pit walls cast hard shadows across the code), so its verdict, made "
                 "for the paper's method, is 'failed' for them by construction.")
    out.append(text)
    comp = [r for r in opt if r.get("compensated_modules")]
    out.append(f"- Brightness compensation (§5.4) changed modules in {len(comp)} of {len(opt)} "
               "optimized runs" + (" — at the default 7° light margin every white module is "
                                   "bright enough; with less margin it does work (optimize.md "
                                   "§6)." if not comp else "."))
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
