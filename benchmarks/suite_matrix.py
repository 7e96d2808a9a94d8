"""The method matrix of ``bench_suite``: every model, QR version, light elevation and method,
one record per run; the independent verifier on the version-4 runs."""
from __future__ import annotations

import time

import numpy as np
import trimesh

from benchmarks.common import SUITE_MODELS, time_embed
from shadowqr.errors import ShadowQRError
from shadowqr.io.meshes import load_mesh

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
VERIFIED = ("optimized", "initial", "pit", "engrave 1.0")
VERIFY_VERSION = 4
#: Runs whose images go into suite_ambient_lit.png: (model, version).
FIGURE_CASES = (("bunny", 3), ("box", 4))
#: Messages of errors raised while placing the region, before any carving: the same for every
#: method, so the remaining methods of that setting are not run. Everything else (the wall
#: check, the decode check, an explicit elevation below the minimum, the watertight build
#: check) can depend on the method and is run for each.
METHOD_DEPENDENT = ("the carving would cut", "the carved code would not decode",
                    "at --light-elevation", "internal error")
#: The report metrics copied into each record.
METRICS = ("mean_depth_mm", "max_inward_mm", "max_outward_mm", "visual_disparity",
           "symbol_contrast", "decoded", "ambient_decoded", "ambient_symbol_contrast",
           "flipped_modules", "compensated_modules", "thinnest_wall_behind_mm",
           "min_wall_mm", "module_errors", "rs_decoded")


def elevation_label(rec) -> str:
    e = rec["elevation_requested"]
    return "auto" if e is None else f"{e:g}°"


class Suite:
    """Runs embed settings; keeps a compact record of every run, the images of the figure
    cases and, for the verifier, the carved meshes of the verified runs (``pending``)."""

    def __init__(self, workers: int = 1):
        self.workers = workers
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
            self.meshes[name] = load_mesh(SUITE_MODELS[name].make())
        return self.meshes[name]

    def find(self, name, version, elevation, method) -> dict | None:
        """The record of a setting (the auto run's where the setting repeats it)."""
        for r in self.records:
            if (r["model"], r["version"], r["elevation_requested"], r["method"]) == \
                    (name, version, elevation, method):
                if r.get("shared_with_auto"):
                    return self.find(name, version, None, method)
                return r
        return None

    def run_setting(self, name: str, version: int, elevation: float | None,
                    auto_used: dict) -> None:
        """Every method at one model, version and light elevation (None: auto)."""
        at = SUITE_MODELS[name].spot(version)
        placement_error = None
        for method, extra in METHODS:
            rec = {"model": name, "version": version, "at": at,
                   "elevation_requested": elevation, "method": method,
                   "write_unreadable": bool(extra.get("write_unreadable", False))}
            skip = _not_run(rec, auto_used, placement_error)
            if skip:
                rec.update(skip)
                self.records.append(rec)
                continue
            options = {**SUITE_MODELS[name].options, **extra, "version": version,
                       "light_elevation_deg": elevation}
            # ShadowQRError: a UserError, or a failed validity check of the output.
            timed = time_embed(self.mesh(name), at, options, catch=ShadowQRError)
            self.embed_s += timed.wall_s
            self.embed_cpu_s += timed.cpu_s
            if timed.result is None:
                rec.update(ok=False, error=timed.error, wall_s=timed.wall_s, cpu_s=timed.cpu_s)
                if not str(timed.exception).startswith(METHOD_DEPENDENT):
                    placement_error = rec["error"]
                self.records.append(rec)
                continue
            rec["wall_s"] = timed.wall_s
            rec["cpu_s"] = timed.cpu_s
            self._keep(rec, timed.result, auto_used)
            del timed  # free the carved mesh before the next run

    def _keep(self, rec: dict, result, auto_used: dict) -> None:
        """Record a run; keep its images for the figure and its mesh for the verifier."""
        name, version, method = rec["model"], rec["version"], rec["method"]
        elevation = rec["elevation_requested"]
        rec.update(ok=True, **summarize(result))
        if elevation is None:
            auto_used[(name, version, method)] = rec["elevation_used"]
        if (name, version) in FIGURE_CASES and elevation is None:
            self.figure_images[(name, version, method)] = {
                "Qa": np.asarray(result.images["Qa"]), "Qad": np.asarray(result.images["Qad"]),
                "region_mm": result.report["qr"]["region_size_mm"], "metrics": rec}
        if version == VERIFY_VERSION and elevation is None and method in VERIFIED:
            # Verified later, alone on the machine (Mitsuba renders on every core).
            self.pending.append((len(self.records), result.mesh, result.report))
        self.records.append(rec)
        print(f"  {name} v{version} {elevation_label(rec)} "
              f"{method}: D̄ {rec['mean_depth_mm']:.3f} mm, decoded "
              f"{rec['decoded']}, {rec['wall_s']:.1f} s", flush=True)


def _not_run(rec: dict, auto_used: dict, placement_error: str | None) -> dict | None:
    """Why a setting is not computed (repeats the auto run, or placement failed), or None."""
    key = (rec["model"], rec["version"], rec["method"])
    elevation = rec["elevation_requested"]
    if elevation is not None and auto_used.get(key) == elevation:
        return dict(ok=False, shared_with_auto=True,
                    error=f"identical to the auto run (auto used {elevation:g}°)")
    if elevation is not None and rec["method"] == "pit" and key in auto_used:
        # The pits are grown, judged and measured under ambient light only: every number
        # of the row is independent of the directional light.
        return dict(ok=False, shared_with_auto=True,
                    error="identical to the auto run (pit ignores the light)")
    if placement_error is not None:
        return dict(ok=False, error=placement_error, not_run=True)
    return None


def summarize(result) -> dict:
    """The record of one successful run: report numbers, stage times and a wall note."""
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
    for k in METRICS:
        rec[k] = m.get(k)
    rec["max_depth_mm"] = max(m["max_inward_mm"], m["max_outward_mm"])
    baseline = rep.get("baseline") or {}
    rec["pit_unsatisfied"] = baseline.get("unsatisfied_modules")
    rec["pit_iterations"] = baseline.get("iterations")
    rec["wall_note"] = _wall_note(m)
    return rec


def _wall_note(m: dict) -> str:
    """How close the carving comes to the wall behind it (empty when it keeps the reserve)."""
    wall = m.get("thinnest_wall_behind_mm")
    if wall is not None:
        if m["max_inward_mm"] >= wall - 1e-6:
            return f"pierces the {wall:.2f} mm wall"
        if m["max_inward_mm"] > wall - m["min_wall_mm"] + 1e-6:
            return (f"leaves {wall - m['max_inward_mm']:.2f} mm of wall "
                    f"(< {m['min_wall_mm']:g} mm reserve)")
    return ""


def verify_record(result, spp: int, original=None) -> dict:
    """The independent verifier's verdict on one carved mesh, as record fields (with the
    path-traced ambient disparity where the uncarved ``original`` is given)."""
    from shadowqr.verify import verify_result

    t, c = time.perf_counter(), time.process_time()
    verdict = verify_result(result, seed=0, spp=spp, original_mesh=original)
    wall = time.perf_counter() - t
    cpu = time.process_time() - c
    payload = verdict["payload"]
    conds = {float(c["elevation_offset_deg"]): bool(c["ok"]) for c in verdict["conditions"]
             if float(c.get("azimuth_offset_deg", 0.0)) == 0.0}
    ambient = verdict.get("ambient") or {}
    readers = [n for n, x in (ambient.get("decoded") or {}).items() if x == payload]
    grade = verdict["grade"] or {"overall": None, "weakest": None}
    return {"verify_passed": bool(verdict["passed"]), "verify_conditions": conds,
            "verify_ambient_read": bool(readers), "verify_ambient_readers": readers,
            "verify_reason": verdict["reason"], "verify_grade": grade["overall"],
            "verify_grade_weakest": grade["weakest"], "verify_s": wall, "verify_cpu_s": cpu,
            "ambient_disparity_pbr": verdict.get("ambient_disparity_pbr"),
            "ambient_noise_floor": verdict.get("ambient_noise_floor")}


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
    suite = Suite(workers)
    for i in range(len(tasks)):
        records, images, pending, wall, cpu = results[i]
        offset = len(suite.records)
        suite.records += records
        suite.figure_images.update(images)
        suite.pending += [(offset + j, mesh, report) for j, mesh, report in pending]
        suite.embed_s += wall
        suite.embed_cpu_s += cpu
    return suite


def verify_pending(suite: Suite, spp: int) -> None:
    """Run the verifier on the kept meshes, one at a time, and add its verdict to the
    records."""
    from types import SimpleNamespace

    for index, mesh, report in suite.pending:
        rec = suite.records[index]
        rec.update(verify_record(SimpleNamespace(mesh=mesh, report=report), spp,
                                 original=suite.mesh(rec["model"])))
        suite.verify_s += rec["verify_s"]
        suite.verify_cpu_s += rec["verify_cpu_s"]
        print(f"  verify {rec['model']} v{rec['version']} {rec['method']}: "
              f"{'passed' if rec['verify_passed'] else 'failed'}, {rec['verify_s']:.1f} s",
              flush=True)
    suite.pending = []
