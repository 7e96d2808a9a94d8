"""Benchmark the optimization of paper §5 against the initial carving of §4.1.

Run from the repository root::

    python -m benchmarks.bench_optimize

Writes ``benchmarks/results/optimize.md`` (also printed), ``optimize.csv`` (one row per embed
run) and the figures ``alpha_beta.png`` (paper Fig. 15), ``convergence.png`` (Fig. 16) and
``stages.png`` (Fig. 2 b-d): the two methods on a flat box, a sphere, a vase and the bunny
(every initial and optimized mesh of the method table checked by the physically based
verifier, with its path-traced ambient disparity), timing, the α/β trade-off of
eq. 5, convergence, the depth after each stage and brightness compensation. Runs are sequential
so the timings are not disturbed; identical runs are shared between sections. About 10 minutes
on 2 cores.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from benchmarks.common import (BUNNY_V4_AT, MODELS, RESULTS, TEXT, Runner, f3, load_average,
                               machine, render, short_error, spot_text, table, write_csv,
                               write_result)
from benchmarks.optimize_figures import figure_alpha_beta, figure_convergence, figure_stages

VERSIONS = (3, 4, 5, 6)
BOX_ELEVATIONS = (6.0, 12.0, 20.0)
#: Tried on the curved spots too (most need a steeper light: reported as not run).
CURVED_ELEVATIONS = (20.0,)
GROWTH_VERSIONS = tuple(range(2, 11))
TIMING_REPEATS = 3
ALPHA_BETA = ((1.0, 0.0), (0.5, 0.5), (0.0, 1.0))
#: The physically based check's light offsets from the design elevation (°).
PBR_OFFSETS = (-2.5, 0.0, 2.5)
METHOD_HEADER = ["model", "v", "elev. req → used (°)", "rot (°)", "mask", "method", "D̄ (mm)",
                 "D̄ mesh (mm)", "D̄ mesh @report-carved (mm)", "mean |d| over region (mm)",
                 "max in (mm)", "max out (mm)", "disparity", "sim. ambient disparity",
                 "PBR ambient disparity (noise floor)", "contrast", "decoded", "flipped",
                 "D̄ opt/init", "D̄ opt/own §4.1 stage", "disparity down",
                 "PBR −2.5° / 0 / +2.5°"]
#: (stage key, title) of the depth maps after each stage.
STAGES = [("initial", "(b) initial carving §4.1"), ("modules", "(c) after module flips"),
          ("carve", "(c') after rate optimization"), ("post", "(d) after post-processing")]


# -- 1. initial vs optimized -------------------------------------------------------------------


def _method_configs() -> list[tuple]:
    """(model, version, elevation or None for auto) of the method comparison, auto first."""
    configs = []
    for name in MODELS:
        for version in VERSIONS:
            configs.append((name, version, None))
            extra = BOX_ELEVATIONS if name == "box" else CURVED_ELEVATIONS
            configs += [(name, version, e) for e in extra]
    return configs


def section_methods(runner: Runner, flags: list[str]):
    """The comparison table and the settings not run (below the spot's minimal elevation, or
    refused by ``embed``)."""
    rows, skipped = [], []
    min_elev: dict[tuple, float] = {}
    for name, version, elev in _method_configs():
        label = "auto" if elev is None else f"{elev:g}°"
        if elev is not None and (name, version) in min_elev and elev < min_elev[(name, version)]:
            skipped.append(f"{name} v{version} @ {label}: below the spot's minimal elevation "
                           f"{min_elev[(name, version)]:.1f}° (not run)")
            continue
        runs = {method: runner.run("methods", name, version=version, method=method,
                                   light_elevation_deg=elev, verify=True)
                for method in ("initial", "optimized")}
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
            if runs[method]["ok"]:
                rows.append(_method_row(name, version, label, method, runs[method], init, flags))
    return table(METHOD_HEADER, rows), skipped


def _method_row(name: str, version: int, label: str, method: str, r: dict, init,
                flags: list[str]) -> list:
    """One row of the comparison (``method`` as requested); flags what misses the paper's
    claims."""
    m = r["report"]["metrics"]
    used = r["report"]["light"]["elevation_deg"]
    ratio = down = own = ""
    if method == "optimized":
        st0 = m["stages"]["initial"]["mean_depth_mm"]
        own = f"{m['mean_depth_mm'] / st0:.2f}" if st0 else ""
    if method == "optimized" and init is not None:
        ratio, down = _against_initial(f"{name} v{version} @ {label}", m, init, flags)
    if name == "box" and method == "optimized" and abs(used - 12.0) < 1e-6 \
            and m["mean_depth_mm"] > 0.25:
        flags.append(f"box v{version} @ {label} (used 12°), 1.5 mm modules: optimized "
                     f"D̄ = {m['mean_depth_mm']:.3f} mm > 0.25 mm")
    md = r["mesh_depth"]
    rot = r["report"].get("rotate_deg")
    pbr = ""
    if "verify" in r:
        ok = r["verify"]["decoded"]
        pbr = " ".join(("✓" if ok.get(o) else "✗") for o in PBR_OFFSETS)
        if not all(ok.get(o) for o in PBR_OFFSETS):
            flags.append(f"{name} v{version} @ {label} ({method}): the physically based check "
                         f"failed at some of design −2.5°/0/+2.5° ({pbr})")
    return [name, version, f"{label} → {used:.1f}",
            "" if rot is None else f"{rot:g}", r["report"]["qr"]["mask"], m["method"],
            f3(m["mean_depth_mm"]), f3(md["mean"]), f3(md["mean_reported"]),
            f3(m["mean_depth_mm"] * m["carved_fraction"]),
            f3(m["max_inward_mm"]),
            f3(m["max_outward_mm"]), f"{m['visual_disparity']:.4f}", _sim_ambient(m),
            _pbr_ambient(r), f"{m['symbol_contrast']:.3f}", "yes" if m["decoded"] else "NO",
            m["flipped_modules"], ratio, own, down, pbr]


def _sim_ambient(m: dict) -> str:
    """The simulator's ambient disparity (the visual disparity where the report has none)."""
    key = "ambient_disparity" if "ambient_disparity" in m else "visual_disparity"
    return f"{m[key]:.4f}" + ("" if key == "ambient_disparity" else " (visual)")


def _pbr_ambient(r: dict) -> str:
    """The path-traced ambient disparity and its noise floor, for a verified run."""
    if "verify" not in r:
        return ""
    v = r["verify"]
    return f"{v['ambient_disparity_pbr']:.4f} ({v['ambient_noise_floor']:.4f})"


def _against_initial(where: str, m: dict, init: dict, flags: list[str]) -> tuple[str, str]:
    """'D̄ opt/init' and 'disparity down' cells; flags a ratio above 0.5 or a disparity that
    did not drop."""
    rt = m["mean_depth_mm"] / init["mean_depth_mm"] if init["mean_depth_mm"] else np.nan
    ratio = f"{rt:.2f}" + ("" if rt <= 0.5 else " ⚠")
    dd = m["visual_disparity"] < init["visual_disparity"]
    down = "yes" if dd else "NO ⚠"
    if rt > 0.5:
        flags.append(f"{where}: D̄_opt/D̄_init = {rt:.2f} > 0.5 "
                     f"({m['mean_depth_mm']:.3f} vs {init['mean_depth_mm']:.3f} mm)")
    if not dd:
        flags.append(f"{where}: visual disparity did not drop "
                     f"({init['visual_disparity']:.4f} → {m['visual_disparity']:.4f})")
    return ratio, down


# -- 2. timing ---------------------------------------------------------------------------------


def section_timing(runner: Runner) -> list[str]:
    """Stage times of the bunny v4 (median of repeats) and their growth with the QR version."""
    lines = _timing_bunny(runner)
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
        quiet = 2 * rep["qr"]["quiet_zone_modules"]
        total = rep["qr"]["modules"] + quiet
        opt = t.get("modules", 0) + t.get("carve", 0) + t.get("post", 0)
        rows.append([version, module, f"{rep['qr']['modules']} (+{quiet})",
                     f"{total * module:.1f}", f"{(total * 5) ** 2:,}",
                     f"{t.get('modules', 0):.2f}", f"{t.get('carve', 0):.2f}",
                     f"{t.get('post', 0):.2f}", f"{opt:.2f}", f"{t['total']:.2f}",
                     f"{rep['metrics']['mean_depth_mm']:.3f}"])
    lines += table(["v", "module (mm)", "modules (+quiet)", "region (mm)", "samples",
                    "modules (s)", "carve (s)", "post (s)", "modules+carve+post (s)",
                    "embed total (s)", "D̄ (mm)"], rows)
    return lines


def _timing_bunny(runner: Runner) -> list[str]:
    reps = [runner.run("timing_bunny_v4", "bunny", at=BUNNY_V4_AT, version=4,
                       module_size_mm=1.2, repeat=i) for i in range(TIMING_REPEATS)]
    ok = [r for r in reps if r["ok"]]
    if not ok:
        return [f"Bunny v4 at {BUNNY_V4_AT} failed: {reps[0]['error']}"]

    def med(key):
        return statistics.median(r["report"]["timings_s"].get(key, 0.0) for r in ok)

    opt = [sum(r["report"]["timings_s"].get(k, 0.0) for k in ("modules", "carve", "post"))
           for r in ok]
    rep = ok[0]["report"]
    m = rep["metrics"]
    lines = [f"Bunny, version {rep['qr']['version']}-{rep['qr']['ecc']}, 1.2 mm modules, "
             f"at {BUNNY_V4_AT}, light {rep['light']['elevation_deg']:.1f}° (auto), "
             f"{len(ok)} runs (median; individual module+carve+post: "
             f"{', '.join(f'{t:.2f}' for t in opt)} s). D̄ = {m['mean_depth_mm']:.3f} mm, "
             f"decoded: {m['decoded']}.", ""]
    return lines + table(["modules (s)", "carve (s)", "post (s)", "modules+carve+post (s)",
                          "shade (s)", "embed total (s)"],
                         [[f"{med('modules'):.2f}", f"{med('carve'):.2f}", f"{med('post'):.2f}",
                           f"{statistics.median(opt):.2f}", f"{med('shade'):.2f}",
                           f"{med('total'):.2f}"]])


# -- 3.-6. trade-off, convergence, stages, compensation ----------------------------------------


def section_alpha_beta(runner: Runner, flags: list[str]) -> list[str]:
    """D̄ and disparity for each (α, β) of eq. 5; the figure ``alpha_beta.png``."""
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
    figure_alpha_beta(cases, ALPHA_BETA, maps, RESULTS / "alpha_beta.png")
    return lines


def section_convergence(runner: Runner, flags: list[str]) -> list[str]:
    """The history of the rate optimization, one line a case; the figure ``convergence.png``."""
    cases = [("bunny", dict(version=3), "bunny v3 (auto elevation)"),
             ("box", dict(version=4, light_elevation_deg=12.0), "box v4 (12°)")]
    lines, reports = [], []
    for name, kw, label in cases:
        r = runner.run("convergence", name, **kw)
        if not r["ok"]:
            lines.append(f"- {label}: {r['error']}")
            reports.append((label, None))
            continue
        rep = r["report"]
        reports.append((label, rep))
        hist = rep["optimization"]["history"]
        st = rep["metrics"]["stages"]
        objective = [h["objective"] for h in hist]
        if len(objective) > 1 and objective[-1] > min(objective) + 1e-9:
            flags.append(f"convergence {label}: the final objective {objective[-1]:.4f} is above "
                         f"the best one seen {min(objective):.4f} (history {objective})")
        lines.append(f"- {label}: history " + ", ".join(
            f"it {h['iteration']}: D̄ {h['mean_depth_mm']:.3f} mm / disp "
            f"{h['visual_disparity']:.4f} / obj {h['objective']:.3f}" for h in hist)
            + f"; post: D̄ {st['post']['mean_depth_mm']:.3f} mm / disp "
              f"{st['post']['visual_disparity']:.4f}")
    figure_convergence(reports, RESULTS / "convergence.png")
    return lines


def _stage_rows(st: dict, prefix: str = "") -> list[list]:
    return [[prefix + title, f3(st[k]["mean_depth_mm"]), f3(st[k]["max_inward_mm"]),
             f3(st[k]["max_outward_mm"]), f"{st[k]['visual_disparity']:.4f}",
             f"{st[k]['symbol_contrast']:.3f}"] for k, title in STAGES]


def section_stages(runner: Runner) -> list[str]:
    """The metrics after each stage (bunny v3, box v4 at 12°); the figure ``stages.png``."""
    r = runner.run("stages", "bunny", version=3)
    if not r["ok"]:
        return [f"bunny v3 failed: {r['error']}"]
    rep = r["report"]
    figure_stages(rep, STAGES, [r["images"][f"depth_{k}"] for k, _ in STAGES],
                  RESULTS / "stages.png")
    rows = _stage_rows(rep["metrics"]["stages"])
    box = runner.run("stages", "box", version=4, light_elevation_deg=12.0)
    if box["ok"]:
        rows += _stage_rows(box["report"]["metrics"]["stages"], "box v4 12°: ")
    return table(["stage (bunny v3 unless named)", "D̄ (mm)", "max in (mm)", "max out (mm)",
                  "disparity", "contrast"], rows)


def section_compensation(runner: Runner) -> list[str]:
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


# -- main --------------------------------------------------------------------------------------


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.parse_args(argv)
    RESULTS.mkdir(parents=True, exist_ok=True)
    load = load_average()
    t0 = time.perf_counter()
    runner = Runner()
    flags: list[str] = []
    # Timing first, in a fresh process: after many embeds and physically based renders in the
    # same process the same runs are markedly slower.
    timing = section_timing(runner)
    methods, skipped = section_methods(runner, flags)
    sections = {"timing": timing, "methods": methods,
                "alpha_beta": section_alpha_beta(runner, flags),
                "convergence": section_convergence(runner, flags),
                "stages": section_stages(runner), "compensation": section_compensation(runner)}
    wall = time.perf_counter() - t0
    optimized = [r for r in runner.rows
                 if r["ok"] and str(r.get("method", "")).startswith("optimized")]
    if optimized and not any(r["compensated_modules"] for r in optimized):
        flags.append(f"brightness compensation (§5.4) changed no module in any of the "
                     f"{len(optimized)} optimized runs: the 'post' stage equals 'carve'")
    text = render("optimize.md", {
        **sections, "text": repr(TEXT), "machine": machine(load), "wall": f"{wall:.0f}",
        "models": "; ".join(f"{k}: {v.label} at {spot_text(v.at)}" for k, v in MODELS.items()),
        "computed": sum(1 for r in runner.rows if not r["shared_run"]),
        "skipped": [f"- {s}" for s in skipped], "flags": [f"- {f}" for f in flags or ["none"]]})
    print(text)
    path = write_result("optimize.md", text)
    write_csv("optimize.csv", runner.rows)
    print(f"wrote {path}, optimize.csv, alpha_beta.png, convergence.png, "
          f"stages.png ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
