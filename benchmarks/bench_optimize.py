"""Benchmark the optimization of paper §5 against the initial carving of §4.1.

Run from the repository root::

    python -m benchmarks.bench_optimize

Writes ``benchmarks/results/optimize.md`` (also printed), ``optimize.csv`` (one row per embed
run) and the figures ``alpha_beta.png`` (paper Fig. 15), ``convergence.png`` (Fig. 16) and
``stages.png`` (Fig. 2 b-d) in ``benchmarks/results/``:

1. method comparison (``initial`` vs ``optimized``) on a flat box, a sphere, a vase and the
   bunny, QR versions 3-6, with the light's elevation automatic (plus 12° and 20° on the box);
   the mean carving depth D̄ is also measured on the output mesh by ray casting;
2. timing of the optimization stages (bunny version 4, 3 repeats) and its growth with the QR
   version (flat box, versions 2-10);
3. the α/β trade-off of eq. 5;
4. convergence of the rate optimization;
5. the depth map after each stage.

Runs are sequential (single process) so the timings are not disturbed; identical embed runs
are computed once and shared between sections; every optimized mesh of section 1 is also
checked by the physically based verifier. About 10 minutes on 2 cores.
"""
from __future__ import annotations

import argparse
import csv
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import trimesh

from shadowqr.cli.verify import verify_result
from shadowqr.errors import UserError
from shadowqr.io.meshes import load_mesh
from shadowqr.pipeline import embed
from shadowqr.surface.sampling import sample_centres

RESULTS = Path(__file__).parent / "results"
TEXT = "https://example.com/p/42"
DATA = Path(__file__).resolve().parents[1]
BUNNY = DATA / "src" / "shadowqr" / "data" / "bunny.ply"
VASE = DATA / "data" / "vase_solid_gcf.off"

VERSIONS = (3, 4, 5, 6)
BOX_ELEVATIONS = (6.0, 12.0, 20.0)
#: Tried on the curved spots too (most need a steeper light: reported as not run).
CURVED_ELEVATIONS = (20.0,)
GROWTH_VERSIONS = tuple(range(2, 11))
TIMING_REPEATS = 3
ALPHA_BETA = ((1.0, 0.0), (0.5, 0.5), (0.0, 1.0))
#: |Δh| above this counts as carved when measuring D̄ on the output mesh (mm).
MESH_TOL_MM = 1e-6
#: A second, coarser threshold: re-triangulating a curved region moves its uncarved surface by
#: up to a few µm (chord error), which the 1e-6 mm threshold counts as carving.
MESH_TOL_COARSE_MM = 0.01
#: Depth maps are coloured up to this percentile of |displacement| (the few deepest samples
#: would otherwise wash out the rest); the colour bar is marked as extended.
COLOR_PERCENTILE = 99.0


# -- test models -------------------------------------------------------------------------------


def _vase() -> trimesh.Trimesh:
    mesh = trimesh.load(VASE, force="mesh")
    mesh.apply_scale(150)
    return mesh


#: name -> (mesh factory, spot, embed overrides, label)
MODELS = {
    "box": (lambda: trimesh.creation.box((120, 120, 20)), (0.0, 0.0, 10.0), {},
            "box 120×120×20 mm, 1.5 mm modules"),
    "sphere": (lambda: trimesh.creation.icosphere(subdivisions=6, radius=40), (0.0, 0.0, 40.0),
               {"module_size_mm": 1.0}, "icosphere r = 40 mm, 1.0 mm modules"),
    "vase": (_vase, (0.0, 0.0, 38.955), {}, "vase ×150, 1.5 mm modules"),
    "bunny": (lambda: str(BUNNY), (1.6, -25.3, 123.8), {"module_size_mm": 1.2},
              "bunny, 1.2 mm modules"),
    # Versions 4-6 do not fit at the first spots (the ear hides a larger bunny code; a larger
    # vase code folds over the rim): the same models at a second spot / with smaller modules.
    "bunny_b": (lambda: str(BUNNY), (7.8, -33.1, 123.9), {"module_size_mm": 1.2},
                "bunny, 1.2 mm modules, second spot"),
    "vase_12": (_vase, (0.0, 0.0, 38.955), {"module_size_mm": 1.2},
                "vase ×150, 1.2 mm modules"),
}
BUNNY_V4_AT = (7.8, -33.1, 123.9)


class Runner:
    """Runs ``embed`` once per distinct setting and keeps the results (and failures)."""

    def __init__(self):
        self.meshes: dict[str, object] = {}
        self.originals: dict[str, trimesh.Trimesh] = {}
        self.cache: dict[tuple, dict] = {}
        self.rows: list[dict] = []

    def mesh(self, name: str):
        if name not in self.meshes:
            self.meshes[name] = MODELS[name][0]()
            self.originals[name] = load_mesh(self.meshes[name])
        return self.meshes[name]

    def run(self, section: str, name: str, *, at=None, repeat: int | None = None,
            verify: bool = False, **overrides) -> dict:
        """{'ok', 'report', 'images' (depth maps), 'error', 'wall_s', 'mesh_depth'} of one run
        (+ 'verify', the physically based check at the design light and ±2.5°, if asked);
        ``repeat`` distinguishes deliberate repetitions from shared runs."""
        at = tuple(at or MODELS[name][1])
        options = {**MODELS[name][2], **overrides}
        key = (name, at, tuple(sorted(options.items())), repeat)
        if key in self.cache:
            entry = self.cache[key]
            self._row(section, name, at, options, entry, shared=True)
            return entry
        mesh = self.mesh(name)
        t = time.perf_counter()
        try:
            result = embed(mesh, TEXT, at, **options)
        except UserError as exc:
            entry = {"ok": False, "error": f"{type(exc).__name__}: {exc}",
                     "wall_s": time.perf_counter() - t}
        else:
            wall = time.perf_counter() - t
            entry = {"ok": True, "report": result.report, "wall_s": wall,
                     "mesh_depth": mesh_mean_depth(self.originals[name], result),
                     "images": {k: v for k, v in result.images.items()
                                if k.startswith("depth")}}
            if verify:
                verdict = verify_result(result)
                entry["verify"] = {"passed": verdict["passed"], "decoded": {
                    c["elevation_offset_deg"]: c["ok"] for c in verdict["conditions"]}}
        self.cache[key] = entry
        self._row(section, name, at, options, entry, shared=False)
        return entry

    def _row(self, section, name, at, options, entry, shared):
        row = {"section": section, "model": name, "at": " ".join(f"{c:g}" for c in at),
               "version": options.get("version"), "module_mm": options.get("module_size_mm", 1.5),
               "elevation_requested": options.get("light_elevation_deg") or "auto",
               "method_requested": options.get("method", "optimized"),
               "alpha": options.get("alpha", 0.5), "beta": options.get("beta", 0.5),
               "shared_run": shared, "ok": entry["ok"], "error": entry.get("error", ""),
               "wall_s": round(entry["wall_s"], 3)}
        if entry["ok"]:
            rep = entry["report"]
            m = rep["metrics"]
            row.update({"method": m["method"], "elevation_deg": rep["light"]["elevation_deg"],
                        "min_elevation_deg": rep["light"]["min_elevation_deg"]})
            for k in ("mean_depth_mm", "max_inward_mm", "max_outward_mm", "visual_disparity",
                      "symbol_contrast", "decoded", "flipped_modules", "compensated_modules"):
                row[k] = m[k]
            md = entry["mesh_depth"]
            row.update({"rotate_deg": rep.get("rotate_deg"),
                        "stage_initial_mean_depth_mm": m["stages"]["initial"]["mean_depth_mm"],
                        "mesh_mean_depth_mm": round(md["mean"], 5),
                        "mesh_mean_depth_10um_mm": round(md["mean_coarse"], 5),
                        "mesh_mean_depth_on_report_carved_mm": round(md["mean_reported"], 5),
                        "mesh_max_abs_dh_on_report_uncarved_mm": round(md["max_off_reported"], 5),
                        "mesh_carved_samples": md["carved_samples"],
                        "mesh_carved_samples_10um": md["coarse_samples"],
                        "mesh_max_inward_mm": round(md["max_in"], 5),
                        "mesh_max_outward_mm": round(md["max_out"], 5),
                        "mesh_rays_missed": md["missed"]})
            for k, v in rep["timings_s"].items():
                row[f"t_{k}"] = v
        self.rows.append(row)


# -- D̄ measured on the output mesh -------------------------------------------------------------


def _heights(mesh: trimesh.Trimesh, origin, normal, points_above, up: float):
    """Height along N of the first surface below each point (NaN where the ray misses)."""
    directions = np.repeat(-normal[None], len(points_above), axis=0)
    loc, index_ray, _ = mesh.ray.intersects_location(points_above, directions,
                                                     multiple_hits=False)
    h = np.full(len(points_above), np.nan)
    h[index_ray] = (loc - origin) @ normal
    return h


def mesh_mean_depth(original: trimesh.Trimesh, result) -> dict:
    """Ray-cast original and carved mesh along -N at the region's sample centres (module/5
    spacing, quiet zone included); mean |Δh| where |Δh| > MESH_TOL_MM."""
    rep = result.report
    frame = rep["frame"]
    origin, normal = np.array(frame["origin"]), np.array(frame["normal"])
    u, v = np.array(frame["u"]), np.array(frame["v"])
    m = rep["qr"]["module_size_mm"]
    total = rep["qr"]["modules"] + 2 * rep["qr"]["quiet_zone_modules"]
    xs = sample_centres(total, m, 5)
    gx, gy = np.meshgrid(xs, xs)
    up = total * m + 10.0      # well above the region; nothing else lies along +N (checked)
    points = origin + gx.ravel()[:, None] * u + gy.ravel()[:, None] * v + up * normal
    h0 = _heights(original, origin, normal, points, up)
    h1 = _heights(result.mesh, origin, normal, points, up)
    ok = np.isfinite(h0) & np.isfinite(h1)
    # The report's carved samples (same grid: rows along v, columns along u).
    reported = (np.abs(np.asarray(result.images["depth"])) > 1e-9).ravel()
    same = reported.shape == ok.shape
    full = h1 - h0
    dh = full[ok]
    carved = np.abs(dh) > MESH_TOL_MM
    coarse = np.abs(dh) > MESH_TOL_COARSE_MM
    on_reported = ok & reported if same else np.zeros_like(ok)
    off_reported = ok & ~reported if same else np.zeros_like(ok)
    return {"mean": float(np.abs(dh[carved]).mean()) if carved.any() else 0.0,
            "mean_coarse": float(np.abs(dh[coarse]).mean()) if coarse.any() else 0.0,
            "mean_reported": float(np.abs(full[on_reported]).mean()) if on_reported.any()
            else float("nan"),
            "max_off_reported": float(np.abs(full[off_reported]).max()) if off_reported.any()
            else 0.0,
            "carved_samples": int(carved.sum()), "coarse_samples": int(coarse.sum()),
            "max_in": float(max(0.0, -dh.min())) if dh.size else 0.0,
            "max_out": float(max(0.0, dh.max())) if dh.size else 0.0,
            "missed": int((~ok).sum()), "samples": int(ok.size)}


# -- formatting --------------------------------------------------------------------------------


def f3(x) -> str:
    return f"{x:.3f}"


def table(header: list[str], rows: list[list]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(str(c) for c in r) + " |" for r in rows)]


def short_error(msg: str) -> str:
    return msg.replace("|", "/")


# -- sections ----------------------------------------------------------------------------------


def section_methods(runner: Runner, flags: list[str]):
    rows, skipped = [], []
    configs = []
    for name in MODELS:
        for version in VERSIONS:
            configs.append((name, version, None))
            extra = BOX_ELEVATIONS if name == "box" else CURVED_ELEVATIONS
            configs += [(name, version, e) for e in extra]
    min_elev: dict[tuple, float] = {}
    for name, version, elev in configs:
        label = "auto" if elev is None else f"{elev:g}°"
        if elev is not None and (name, version) in min_elev and elev < min_elev[(name, version)]:
            skipped.append(f"{name} v{version} @ {label}: below the spot's minimal elevation "
                           f"{min_elev[(name, version)]:.1f}° (not run)")
            continue
        runs = {}
        for method in ("initial", "optimized"):
            runs[method] = runner.run("methods", name, version=version, method=method,
                                      light_elevation_deg=elev,
                                      verify=method == "optimized")
        errors = {k: r["error"] for k, r in runs.items() if not r["ok"]}
        if errors:
            msgs = sorted(set(errors.values()))
            which = "both methods" if len(errors) == 2 else f"method={next(iter(errors))}"
            skipped.append(f"{name} v{version} @ {label} ({which}): "
                           + " / ".join(short_error(m) for m in msgs))
        if elev is None and runs["initial"]["ok"]:
            min_elev[(name, version)] = runs["initial"]["report"]["light"]["min_elevation_deg"]
        init = runs["initial"]["report"]["metrics"] if runs["initial"]["ok"] else None
        for method in ("initial", "optimized"):
            r = runs[method]
            if not r["ok"]:
                continue
            m = r["report"]["metrics"]
            used = r["report"]["light"]["elevation_deg"]
            ratio = down = own = ""
            if method == "optimized":
                st0 = m["stages"]["initial"]["mean_depth_mm"]
                own = f"{m['mean_depth_mm'] / st0:.2f}" if st0 else ""
            if method == "optimized" and init is not None:
                rt = m["mean_depth_mm"] / init["mean_depth_mm"] if init["mean_depth_mm"] else np.nan
                ratio = f"{rt:.2f}" + ("" if rt <= 0.5 else " ⚠")
                dd = m["visual_disparity"] < init["visual_disparity"]
                down = "yes" if dd else "NO ⚠"
                if rt > 0.5:
                    flags.append(f"{name} v{version} @ {label}: D̄_opt/D̄_init = {rt:.2f} > 0.5 "
                                 f"({m['mean_depth_mm']:.3f} vs {init['mean_depth_mm']:.3f} mm)")
                if not dd:
                    flags.append(f"{name} v{version} @ {label}: visual disparity did not drop "
                                 f"({init['visual_disparity']:.4f} → {m['visual_disparity']:.4f})")
            if name == "box" and method == "optimized" and abs(used - 12.0) < 1e-6 \
                    and m["mean_depth_mm"] > 0.25:
                flags.append(f"box v{version} @ {label} (used 12°), 1.5 mm modules: optimized "
                             f"D̄ = {m['mean_depth_mm']:.3f} mm > 0.25 mm")
            md = r["mesh_depth"]
            rot = r["report"].get("rotate_deg")
            pbr = ""
            if "verify" in r:
                ok = r["verify"]["decoded"]
                pbr = " ".join(("✓" if ok.get(o) else "✗") for o in (-2.5, 0.0, 2.5))
                if not all(ok.get(o) for o in (-2.5, 0.0, 2.5)):
                    flags.append(f"{name} v{version} @ {label}: the physically based check "
                                 f"failed at some of design −2.5°/0/+2.5° ({pbr})")
            rows.append([name, version, f"{label} → {used:.1f}",
                         "" if rot is None else f"{rot:g}", r["report"]["qr"]["mask"], m["method"],
                         f3(m["mean_depth_mm"]), f3(md["mean"]), f3(md["mean_reported"]),
                         f3(m["mean_depth_mm"] * m["carved_fraction"]),
                         f3(m["max_inward_mm"]),
                         f3(m["max_outward_mm"]), f"{m['visual_disparity']:.4f}",
                         f"{m['symbol_contrast']:.3f}", "yes" if m["decoded"] else "NO",
                         m["flipped_modules"], ratio, own, down, pbr])
    header = ["model", "v", "elev. req → used (°)", "rot (°)", "mask", "method", "D̄ (mm)",
              "D̄ mesh (mm)", "D̄ mesh @report-carved (mm)", "mean |d| over region (mm)",
              "max in (mm)", "max out (mm)", "disparity",
              "contrast", "decoded", "flipped", "D̄ opt/init", "D̄ opt/own §4.1 stage",
              "disparity down", "PBR −2.5° / 0 / +2.5°"]
    return table(header, rows), skipped


def section_timing(runner: Runner):
    lines = []
    reps = []
    for i in range(TIMING_REPEATS):
        reps.append(runner.run("timing_bunny_v4", "bunny", at=BUNNY_V4_AT, version=4,
                               module_size_mm=1.2, repeat=i))
    ok = [r for r in reps if r["ok"]]
    if not ok:
        lines.append(f"Bunny v4 at {BUNNY_V4_AT} failed: {reps[0]['error']}")
    else:
        def med(key):
            return statistics.median(r["report"]["timings_s"].get(key, 0.0) for r in ok)

        opt = [sum(r["report"]["timings_s"].get(k, 0.0) for k in ("modules", "carve", "post"))
               for r in ok]
        rep = ok[0]["report"]
        m = rep["metrics"]
        lines += [f"Bunny, version {rep['qr']['version']}-{rep['qr']['ecc']}, 1.2 mm modules, "
                  f"at {BUNNY_V4_AT}, light {rep['light']['elevation_deg']:.1f}° (auto), "
                  f"{len(ok)} runs (median; individual module+carve+post: "
                  f"{', '.join(f'{t:.2f}' for t in opt)} s). D̄ = {m['mean_depth_mm']:.3f} mm, "
                  f"decoded: {m['decoded']}.", ""]
        lines += table(["modules (s)", "carve (s)", "post (s)", "modules+carve+post (s)",
                        "shade (s)", "embed total (s)"],
                       [[f"{med('modules'):.2f}", f"{med('carve'):.2f}", f"{med('post'):.2f}",
                         f"{statistics.median(opt):.2f}", f"{med('shade'):.2f}",
                         f"{med('total'):.2f}"]])
    lines += ["", "Growth with the QR version on the flat box (light auto = 12°; one run each; "
                  "runs shared with the method table where the settings coincide):", ""]
    rows = []
    for version in GROWTH_VERSIONS:
        module = 1.5 if version <= 6 else 1.0
        r = runner.run("timing_box_growth", "box", version=version, module_size_mm=module)
        if not r["ok"]:
            rows.append([version, module, *[""] * 8, short_error(r["error"])])
            continue
        rep = r["report"]
        t = rep["timings_s"]
        total = rep["qr"]["modules"] + 2 * rep["qr"]["quiet_zone_modules"]
        opt = t.get("modules", 0) + t.get("carve", 0) + t.get("post", 0)
        rows.append([version, module, f"{rep['qr']['modules']} (+{2 * rep['qr']['quiet_zone_modules']})",
                     f"{total * module:.1f}", f"{(total * 5) ** 2:,}",
                     f"{t.get('modules', 0):.2f}", f"{t.get('carve', 0):.2f}",
                     f"{t.get('post', 0):.2f}", f"{opt:.2f}", f"{t['total']:.2f}",
                     f"{rep['metrics']['mean_depth_mm']:.3f}"])
    lines += table(["v", "module (mm)", "modules (+quiet)", "region (mm)", "samples",
                    "modules (s)", "carve (s)", "post (s)", "modules+carve+post (s)",
                    "embed total (s)", "D̄ (mm)"], rows)
    return lines


def section_alpha_beta(runner: Runner, flags: list[str]):
    cases = [("box", dict(version=4, light_elevation_deg=12.0), "box v4, 12°"),
             ("bunny", dict(version=3), "bunny v3, auto")]
    rows, maps = [], {}
    for name, kw, label in cases:
        for a, b in ALPHA_BETA:
            r = runner.run("alpha_beta", name, alpha=a, beta=b, **kw)
            if not r["ok"]:
                rows.append([label, a, b, "", "", "", "", r["error"]])
                continue
            m = r["report"]["metrics"]
            rows.append([label, f"{a:g}", f"{b:g}", f3(m["mean_depth_mm"]),
                         f3(m["max_inward_mm"]), f3(m["max_outward_mm"]),
                         f"{m['visual_disparity']:.4f}", "yes" if m["decoded"] else "NO"])
            maps[(label, a, b)] = (r["images"]["depth"], m, r["report"])
    lines = table(["case", "α", "β", "D̄ (mm)", "max in (mm)", "max out (mm)", "disparity",
                   "decoded"], rows)
    for _, _, label in cases:
        got = {(a, b): maps[(label, a, b)][1] for a, b in ALPHA_BETA if (label, a, b) in maps}
        if len(got) < len(ALPHA_BETA):
            continue
        disp = min(got, key=lambda k: got[k]["visual_disparity"])
        depth = min(got, key=lambda k: got[k]["mean_depth_mm"])
        if disp != (1.0, 0.0):
            flags.append(f"α/β {label}: the lowest disparity is at (α,β) = {disp}, not at "
                         "(1, 0) where only disparity is weighted: "
                         + ", ".join(f"{k}: {v['visual_disparity']:.4f}" for k, v in got.items()))
        if depth != (0.0, 1.0):
            flags.append(f"α/β {label}: the lowest D̄ is at (α,β) = {depth}, not at (0, 1)")
    figure_alpha_beta(cases, maps)
    return lines


def figure_alpha_beta(cases, maps):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(cases), 3, figsize=(13.5, 4.6 * len(cases)),
                             constrained_layout=True)
    for row, (_, _, label) in enumerate(cases):
        found = [maps[k][0] for k in maps if k[0] == label]
        vmax = _vmax(found)
        im = None
        for col, (a, b) in enumerate(ALPHA_BETA):
            ax = axes[row, col]
            if (label, a, b) not in maps:
                ax.set_axis_off()
                ax.set_title(f"{label}: α={a:g}, β={b:g} failed")
                continue
            d, m, rep = maps[(label, a, b)]
            im = _depth_panel(ax, d, rep, vmax)
            # The plan's layout and method: a plan that failed its check may come from another
            # turn or a fallback (the panels then differ by more than the weights).
            ax.set_title(f"{label}: α = {a:g}, β = {b:g}\nD̄ = {m['mean_depth_mm']:.3f} mm, "
                         f"disparity = {m['visual_disparity']:.4f}\nmax in "
                         f"{m['max_inward_mm']:.2f} / out {m['max_outward_mm']:.2f} mm; "
                         f"mask {rep['qr']['mask']}, turn {rep['rotate_deg']:g}°"
                         + ("" if m["method"] == "optimized" else f"\n{m['method']}"),
                         fontsize=11)
        if im is not None:
            cb = fig.colorbar(im, ax=axes[row, :], shrink=0.9, extend="both")
            cb.set_label(f"displacement along N [mm] (− = carved in)\n"
                         f"colours clipped at ±{vmax:.2f} mm ({COLOR_PERCENTILE:g}th pct)")
    fig.suptitle("Trade-off of eq. 5: α weights visual disparity, β the mean carving depth "
                 "(cf. paper Fig. 15)", fontsize=13)
    fig.savefig(RESULTS / "alpha_beta.png", dpi=100, metadata={"Software": None})
    plt.close(fig)


def _vmax(maps) -> float:
    """Symmetric colour limit: COLOR_PERCENTILE of |d| over the carved samples of ``maps``."""
    values = np.concatenate([np.abs(d[np.abs(d) > 1e-9]).ravel() for d in maps]) if maps \
        else np.zeros(0)
    return float(np.percentile(values, COLOR_PERCENTILE)) if values.size else 1.0


def _depth_panel(ax, d, rep, vmax):
    half = 0.5 * rep["qr"]["region_size_mm"]
    im = ax.imshow(d, cmap="RdBu_r", vmin=-vmax, vmax=vmax, interpolation="nearest",
                   extent=(-half, half, half, -half))
    ax.set_xlabel("u [mm]")
    ax.set_ylabel("v [mm]")
    return im


def section_convergence(runner: Runner, flags: list[str]):
    cases = [("bunny", dict(version=3), "bunny v3 (auto elevation)"),
             ("box", dict(version=4, light_elevation_deg=12.0), "box v4 (12°)")]
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(cases), figsize=(12, 8), constrained_layout=True)
    lines = []
    for col, (name, kw, label) in enumerate(cases):
        r = runner.run("convergence", name, **kw)
        if not r["ok"]:
            lines.append(f"- {label}: {r['error']}")
            continue
        rep = r["report"]
        hist = rep["optimization"]["history"]
        st = rep["metrics"]["stages"]
        it = [h["iteration"] for h in hist]
        x_post = (max(it) if it else 0) + 1
        for row, (key, ylabel) in enumerate((("mean_depth_mm", "mean carving depth D̄ [mm]"),
                                            ("visual_disparity",
                                             "visual disparity [RMS of Qa − U, intensity 0-1]"))):
            ax = axes[row, col]
            ax.plot(it, [h[key] for h in hist], "o-", color="#1f77b4", lw=2, ms=7,
                    label="rate optimization (history)")
            ax.plot([x_post], [st["post"][key]], "D", color="#d62728", ms=9,
                    label="after post-processing (§5.4)")
            ax.axhline(st["initial"][key], color="grey", ls="--", lw=1.2,
                       label=f"initial carving (§4.1) = {st['initial'][key]:.3f}")
            ax.axhline(st["modules"][key], color="#2ca02c", ls=":", lw=1.5,
                       label=f"after module flips = {st['modules'][key]:.3f}")
            ax.set_xticks(list(it) + [x_post])
            ax.set_xticklabels([str(i) for i in it] + ["post"])
            ax.set_xlabel("optimization iteration")
            ax.set_ylabel(ylabel)
            ax.set_title(f"{label}: {'D̄' if row == 0 else 'disparity'}", fontsize=11)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8.5, loc="best", framealpha=0.9)
        objective = [h["objective"] for h in hist]
        if len(objective) > 1 and objective[-1] > min(objective) + 1e-9:
            flags.append(f"convergence {label}: the final objective {objective[-1]:.4f} is above "
                         f"the best one seen {min(objective):.4f} (history {objective})")
        lines.append(f"- {label}: history " + ", ".join(
            f"it {h['iteration']}: D̄ {h['mean_depth_mm']:.3f} mm / disp "
            f"{h['visual_disparity']:.4f} / obj {h['objective']:.3f}" for h in hist)
            + f"; post: D̄ {st['post']['mean_depth_mm']:.3f} mm / disp "
              f"{st['post']['visual_disparity']:.4f}")
    fig.suptitle("Convergence of the carving-rate optimization (cf. paper Fig. 16)", fontsize=13)
    fig.savefig(RESULTS / "convergence.png", dpi=100, metadata={"Software": None})
    plt.close(fig)
    return lines


def section_stages(runner: Runner):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = runner.run("stages", "bunny", version=3)
    if not r["ok"]:
        return [f"bunny v3 failed: {r['error']}"]
    rep = r["report"]
    st = rep["metrics"]["stages"]
    names = [("initial", "(b) initial carving §4.1"), ("modules", "(c) after module flips"),
             ("carve", "(c') after rate optimization"), ("post", "(d) after post-processing")]
    maps = [r["images"][f"depth_{k}"] for k, _ in names]
    vmax = _vmax(maps)
    fig, axes = plt.subplots(2, 2, figsize=(12.5, 11.5), constrained_layout=True)
    for ax, (key, title), d in zip(axes.ravel(), names, maps):
        im = _depth_panel(ax, d, rep, vmax)
        ax.set_title(f"{title}\nD̄ = {st[key]['mean_depth_mm']:.3f} mm, "
                     f"disparity = {st[key]['visual_disparity']:.4f}, max in "
                     f"{st[key]['max_inward_mm']:.2f} / out {st[key]['max_outward_mm']:.2f} mm",
                     fontsize=11)
    cb = fig.colorbar(im, ax=axes, shrink=0.7, extend="both")
    cb.set_label(f"displacement along N [mm] (− = carved in); shared scale, clipped at "
                 f"±{vmax:.2f} mm ({COLOR_PERCENTILE:g}th percentile)")
    fig.suptitle(f"Bunny, QR version 3, 1.2 mm modules, light {rep['light']['elevation_deg']:.1f}°:"
                 "\ndepth after each stage (cf. paper Fig. 2 b-d)", fontsize=13)
    fig.savefig(RESULTS / "stages.png", dpi=100, metadata={"Software": None})
    plt.close(fig)
    rows = [[title, f3(st[k]["mean_depth_mm"]), f3(st[k]["max_inward_mm"]),
             f3(st[k]["max_outward_mm"]), f"{st[k]['visual_disparity']:.4f}",
             f"{st[k]['symbol_contrast']:.3f}"] for k, title in names]
    box = runner.run("stages", "box", version=4, light_elevation_deg=12.0)
    if box["ok"]:
        sb = box["report"]["metrics"]["stages"]
        rows += [[f"box v4 12°: {title}", f3(sb[k]["mean_depth_mm"]), f3(sb[k]["max_inward_mm"]),
                  f3(sb[k]["max_outward_mm"]), f"{sb[k]['visual_disparity']:.4f}",
                  f"{sb[k]['symbol_contrast']:.3f}"] for k, title in names]
    return table(["stage (bunny v3 unless named)", "D̄ (mm)", "max in (mm)", "max out (mm)",
                  "disparity", "contrast"], rows)


def section_compensation(runner: Runner):
    """Brightness compensation (§5.4) where it has work: the bunny spot with little light
    margin (the default 7° leaves every white module bright enough)."""
    rows = []
    for margin in (1.0, 2.0, 3.0, 4.0, 7.0):
        r = runner.run("compensation", "bunny", version=3, elevation_margin_deg=margin)
        if not r["ok"]:
            rows.append([f"{margin:g}", "", short_error(r["error"]), "", "", "", ""])
            continue
        m = r["report"]["metrics"]
        st = m["stages"]
        rows.append([f"{margin:g}", f"{r['report']['light']['elevation_deg']:.1f}", m["method"],
                     st["carve"]["white_below_threshold"], m["compensated_modules"],
                     st["post"]["white_below_threshold"], "yes" if m["decoded"] else "NO"])
    return table(["light margin (°)", "elevation (°)", "method",
                  "white modules reading black after carving", "tilted by compensation",
                  "white modules reading black after post", "decoded"], rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.parse_args(argv)
    RESULTS.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    runner = Runner()
    flags: list[str] = []

    # Timing first, in a fresh process: timed after section 1 (many embeds and physically
    # based renders in the same process) the same runs once took up to 1.7x longer.
    timing = section_timing(runner)
    methods, skipped = section_methods(runner, flags)
    alpha_beta = section_alpha_beta(runner, flags)
    convergence = section_convergence(runner, flags)
    stages = section_stages(runner)
    compensation = section_compensation(runner)
    wall = time.perf_counter() - t0
    computed = sum(1 for r in runner.rows if not r["shared_run"])
    optimized = [r for r in runner.rows
                 if r["ok"] and str(r.get("method", "")).startswith("optimized")]
    if optimized and not any(r["compensated_modules"] for r in optimized):
        flags.append(f"brightness compensation (§5.4) changed no module in any of the "
                     f"{len(optimized)} optimized runs: the 'post' stage equals 'carve'")

    lines = [
        "# Optimization benchmark (`python -m benchmarks.bench_optimize`)",
        "",
        f"Payload {TEXT!r}, ECC M, seed 0. Models: " + "; ".join(
            f"{k}: {v[3]} at ({', '.join(f'{c:g}' for c in v[1])})" for k, v in MODELS.items())
        + ".",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs (1-minute load average {load:.1f}"
        f" at the start), Python {platform.python_version()}, {platform.system()} "
        f"{platform.release()}. {computed} embed runs, {wall:.0f} s wall in all.",
        "",
        "## 1. Initial (§4.1) vs optimized (§5) carving",
        "",
        "D̄ = mean |displacement| over carved samples (report); **D̄ mesh** = the same measured on "
        "the output mesh: both meshes ray-cast along −N at the region's sample centres "
        "(module/5 spacing, quiet zone included), mean |Δh| where |Δh| > 1e-6 mm; **@report-carved** = mean |Δh| over the "
        "samples the report counts as carved (the CSV also has the mean over |Δh| > 10 µm and "
        "the largest |Δh| where the report says uncarved). "
        "'elev.' = requested → used light elevation above the tangent plane. ⚠ marks "
        "D̄_opt/D̄_init > 0.5 or a disparity that did not drop. 'mask' is the QR mask carved "
        "(segno's for initial; the optimized method chooses its own). **PBR** = the independent "
        "physically based check (`shadowqr.cli.verify.verify_result`: Mitsuba 3 render, phone-"
        "camera emulation, zxing-cpp or OpenCV must return the payload) of every optimized mesh "
        "at the design elevation −2.5°, +0 and +2.5°.",
        "",
        *methods,
        "",
        "Not run / raised a UserError:",
        "",
        *(f"- {s}" for s in skipped),
        "",
        "## 2. Timing of the optimization",
        "",
        "modules = module flipping (§5.2); carve = every carving evaluation before post-processing"
        " (including the initial one) + the rate optimization (§5.3); post = brightness "
        "compensation (§5.4); all from `report.timings_s`. Note: `pipeline.embed` times the "
        "post-processing re-carve inside `timer.stage('post')` nested in another "
        "`timer.stage('post')`, so that re-carve counts twice in `post` (and its shading is "
        "counted in both `post` and `shade`); the stage times can add up to more than the total. "
        "Other work on the machine makes single timings noisy.",
        "",
        *timing,
        "",
        "## 3. α/β trade-off (eq. 5, paper Fig. 15) — `alpha_beta.png`",
        "",
        *alpha_beta,
        "",
        "## 4. Convergence (paper Fig. 16) — `convergence.png`",
        "",
        *convergence,
        "",
        "## 5. Depth after each stage (paper Fig. 2 b-d) — `stages.png`",
        "",
        *stages,
        "",
        "## 6. Brightness compensation (§5.4)",
        "",
        "Bunny v3, 1.2 mm modules at the spot above, with less light margin than the default "
        "7° (`--light-margin`): white modules the carving leaves darker than the decoder's "
        "threshold (simulated, design light), how many compensation tilts, and how many still "
        "read black afterwards (stage metric `white_below_threshold`).",
        "",
        *compensation,
        "",
        "## Flags",
        "",
        *(f"- {f}" for f in flags or ["none"]),
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    (RESULTS / "optimize.md").write_text(text, encoding="utf-8")
    fields: list[str] = []
    for row in runner.rows:
        fields += [k for k in row if k not in fields]
    with open(RESULTS / "optimize.csv", "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        writer.writerows(runner.rows)
    print(f"wrote {RESULTS / 'optimize.md'}, optimize.csv, alpha_beta.png, convergence.png, "
          f"stages.png ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
