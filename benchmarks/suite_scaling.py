"""Scaling of ``embed`` for ``bench_suite``: time and peak memory with the QR version (on a box)
and with the face count (of a sphere), one subprocess a case so the memory is its own."""
from __future__ import annotations

import gc
import json
import resource
import subprocess
import sys
import time

import trimesh

from benchmarks.common import ROOT, seconds, short_error, table, time_embed, yes_no
from shadowqr.errors import ShadowQRError

#: Scaling: (QR version, module size) on SCALING_BOX, and icosphere subdivisions (r = 100 mm).
SCALING_VERSIONS = ((2, 1.5), (4, 1.5), (6, 1.5), (10, 1.0), (15, 0.8))
SCALING_BOX = (200.0, 200.0, 20.0)
SCALING_SUBDIVISIONS = (4, 6, 8)
SCALING_RADIUS = 100.0
SCALING_VERSION_SPHERE = 3
#: Marks the child's result line on its standard output.
CHILD_TAG = "SUITE_CHILD_RESULT "


def status_mb(key: str) -> float | None:
    """A ``/proc/self/status`` memory figure (VmRSS, VmHWM...) in MB; None off Linux."""
    try:
        with open("/proc/self/status", encoding="ascii") as handle:
            for line in handle:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _reset_peak() -> str:
    """Reset the peak RSS where the kernel allows; returns how the peak will be measured."""
    # Linux: writing 5 to clear_refs resets the peak RSS (VmHWM, also ru_maxrss) to the current
    # RSS, so the peak measured after is that of embed alone (plus the mesh already in memory).
    try:
        with open("/proc/self/clear_refs", "w", encoding="ascii") as handle:
            handle.write("5")
        return "VmHWM after clear_refs"
    except OSError:
        return "ru_maxrss (not reset)"


def run_child(spec: dict) -> None:
    """One scaling case, in its own process: build the mesh, reset the peak-RSS counter, embed;
    prints the result as one JSON line after CHILD_TAG."""
    if spec["kind"] == "box":
        mesh = trimesh.creation.box(SCALING_BOX)
        at = (0.0, 0.0, SCALING_BOX[2] / 2)
    else:
        mesh = trimesh.creation.icosphere(subdivisions=spec["subdivisions"],
                                          radius=SCALING_RADIUS)
        at = (0.0, 0.0, SCALING_RADIUS)
    gc.collect()
    how = _reset_peak()
    before = status_mb("VmRSS")
    before_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    timed = time_embed(mesh, at, {"version": spec["version"],
                                  "module_size_mm": spec["module_size_mm"]}, catch=ShadowQRError)
    out = {}
    if timed.result is not None:
        rep = timed.result.report
        out = {"decoded": rep["metrics"]["decoded"],
               "mean_depth_mm": rep["metrics"]["mean_depth_mm"],
               "elevation_used": rep["light"]["elevation_deg"], "timings": rep["timings_s"],
               "modules": rep["qr"]["modules"], "quiet": rep["qr"]["quiet_zone_modules"],
               "region_mm": rep["qr"]["region_size_mm"],
               "out_faces": int(len(timed.result.mesh.faces))}
    peak = status_mb("VmHWM") if how.startswith("VmHWM") else None
    if peak is None:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(CHILD_TAG + json.dumps({**spec, **out, "error": timed.error or None,
                                  "wall_s": timed.wall_s, "faces": int(len(mesh.faces)),
                                  "rss_before_mb": before, "peak_before_reset_mb": before_peak,
                                  "peak_mb": peak, "memory_method": how}), flush=True)


def run_scaling() -> list[dict]:
    """Every scaling case, one ``bench_suite --child`` subprocess after the other."""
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


def scaling_tables(rows: list[dict]) -> list[str]:
    """A titled table for the box cases and one for the sphere cases."""
    out = []
    for kind, title in (("box", f"QR version on a {SCALING_BOX[0]:g}×{SCALING_BOX[1]:g}×"
                                f"{SCALING_BOX[2]:g} mm box (light auto)"),
                        ("sphere", f"face count of an icosphere r = {SCALING_RADIUS:g} mm, "
                                   f"v{SCALING_VERSION_SPHERE}, 1.5 mm modules (light auto)")):
        body = [_scaling_row(r) for r in rows if r["kind"] == kind]
        head = ["v", "module (mm)"] if kind == "box" else ["subdiv.", "faces"]
        out += [f"**{title}**", ""]
        out += table([*head, "modules (+quiet)", "region (mm)", "samples", "place (s)",
                      "sample (s)", "carve (s)", "build (s)", "embed total (s)",
                      "peak RSS (MB)", "Δ peak over start (MB)", "D̄ (mm)", "decoded"], body)
        out.append("")
    return out


def _scaling_row(r: dict) -> list:
    first = [r["version"], r["module_size_mm"]] if r["kind"] == "box" else \
        [r["subdivisions"], f"{r.get('faces', 0):,}"]
    if r.get("error"):
        return [*first, *[""] * 11, short_error(r["error"])]
    t = r["timings"]
    total = r["modules"] + 2 * r["quiet"]
    return [*first, f"{r['modules']} (+{2 * r['quiet']})", f"{r['region_mm']:.1f}",
            f"{(total * 5) ** 2:,}", seconds(t.get("place")), seconds(t.get("sample")),
            seconds(t.get("carve")), seconds(t.get("build")), seconds(t.get("total")),
            f"{r['peak_mb']:.0f}", f"{r['peak_mb'] - r['rss_before_mb']:.0f}",
            f"{r['mean_depth_mm']:.3f}", yes_no(r["decoded"])]
