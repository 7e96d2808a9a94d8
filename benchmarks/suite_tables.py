"""The tables of ``suite.md``: the methods per model, what was not computed, the independent
verifier and the comparison of the paper's method with the baselines."""
from __future__ import annotations

import numpy as np

from benchmarks.common import SUITE_MODELS, f3, seconds, short_error, spot_text, table, yes_no
from benchmarks.suite_matrix import (METHOD_NAMES, METHODS, VERIFIED, VERIFY_VERSION, Suite,
                                     elevation_label)

METHOD_HEADER = ["v", "elev. req → used (°)", "method", "ModT (s)", "CavT (s)", "PostT (s)",
                 "embed total (s)", "D̄ (mm)", "max depth (mm)", "disparity", "contrast",
                 "decoded", "ambient decoded", "notes"]
VERIFY_HEADER = ["model", "method", "design elev. (°)", "max out (mm)", "sim. ambient disparity",
                 "PBR ambient disparity (noise floor)", "verifier decodes at −2.5 / 0 / +2.5°",
                 "verifier: ambient alone reads", "own check: lit decoded",
                 "own check: ambient decoded", "grade (weakest)", "verdict", "verifier's reason"]
COMPARE_HEADER = ["model", "v", "elev. → used (°)", "D̄ opt (mm)", "opt decoded (lit)",
                  "D̄ pit (mm)", "pit decoded (ambient)", "D̄ opt / pit", "≤ 0.5?",
                  "disparity opt", "disparity engrave 1.0", "opt / engr. 1.0",
                  "disparity engrave 2.0", "opt / engr. 2.0", "opt visible (ambient decodes)"]
ENGRAVINGS = ("engrave 1.0", "engrave 2.0")


# -- methods per model -------------------------------------------------------------------------


def method_tables(suite: Suite) -> tuple[list[str], list[str]]:
    """One titled table per model, and one line per setting not computed."""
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
            rows.append(_method_row(suite, rec))
        model = SUITE_MODELS[name]
        spots = {f"v{v}: {spot_text(a)}" for v, a in model.spots.items()}
        where = f"at {spot_text(model.at)}" + (f", {', '.join(sorted(spots))}" if spots else "")
        lines += [f"### {name} — {model.label}, {where}", ""]
        lines += table(METHOD_HEADER, rows)
        lines.append("")
    return lines, _failure_lines(suite, failures)


def _notes(rec: dict) -> list[str]:
    notes = []
    if rec["method"] == "pit" and rec["pit_unsatisfied"]:
        notes.append(f"{rec['pit_unsatisfied']} pits at the depth cap")
    if rec["method_reported"] != rec["method"].split()[0]:
        notes.append(f"ran as {rec['method_reported']}")
    if rec["wall_note"]:
        notes.append(rec["wall_note"] + " (write_unreadable)")
    if not rec["watertight_out"]:
        notes.append("output not watertight")
    return notes


def _method_row(suite: Suite, rec: dict) -> list:
    shared = [r for r in suite.records if r["model"] == rec["model"]
              and r["version"] == rec["version"] and r["method"] == rec["method"]
              and r.get("shared_with_auto") and rec["elevation_requested"] is None]
    elev = elevation_label(rec) + (
        " (= " + ", ".join(elevation_label(r) for r in shared) + ")" if shared else "")
    return [rec["version"], f"{elev} → {rec['elevation_used']:.1f}", rec["method"],
            seconds(rec["mod_t"]), seconds(rec["cav_t"]), seconds(rec["post_t"]),
            seconds(rec["total_t"]), f3(rec["mean_depth_mm"]), f3(rec["max_depth_mm"]),
            f"{rec['visual_disparity']:.4f}", f"{rec['symbol_contrast']:.3f}",
            yes_no(rec["decoded"]) + (" (ambient)" if rec["method"] == "pit" else ""),
            yes_no(rec["ambient_decoded"]), "; ".join(_notes(rec))]


def _same_setting(r: dict, rec: dict) -> bool:
    return (r["model"] == rec["model"] and r["version"] == rec["version"]
            and r["elevation_requested"] == rec["elevation_requested"])


def _failure_lines(suite: Suite, failures: list[tuple]) -> list[str]:
    """One line per setting and message: which methods raised it."""
    fail_lines = []
    seen = set()
    for rec, msg in failures:
        key = (rec["model"], rec["version"], rec["elevation_requested"], msg)
        if rec.get("not_run"):
            continue
        same = [r["method"] for r in suite.records if _same_setting(r, rec)
                and not r["ok"] and r.get("error") == msg]
        if key in seen:
            continue
        seen.add(key)
        label = "all methods" if len(same) == len(METHODS) else ", ".join(same)
        if len(same) == len(METHODS) and any(r.get("not_run") for r in suite.records
                                              if _same_setting(r, rec)):
            label += " (placement error: raised by the first, the others not run)"
        fail_lines.append(f"- {rec['model']} v{rec['version']} @ {elevation_label(rec)} "
                          f"({label}): {short_error(msg)}")
    return fail_lines


# -- the independent verifier ------------------------------------------------------------------


def grade_cell(r: dict) -> str:
    """'overall (weakest parameter)' of the verifier's grade, '—' without one."""
    if r.get("verify_grade") is None:
        return "—"
    return f"{r['verify_grade']} ({r['verify_grade_weakest'].replace('_', ' ')})"


def _pbr_cell(r: dict) -> str:
    """The path-traced ambient disparity and the render's noise floor, in %."""
    if r.get("ambient_disparity_pbr") is None:
        return "—"
    return f"{100 * r['ambient_disparity_pbr']:.1f} % ({100 * r['ambient_noise_floor']:.1f} %)"


def verify_table(suite: Suite) -> list[str]:
    """The verifier's verdict next to the pipeline's own checks, per model and method."""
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
                rows.append([name, method, "—", "—", "—", "—", "—", "—", "—", "—", "—", "—",
                             "not verified: " + short_error(r.get("error", "no result"))])
                continue
            c = r["verify_conditions"]
            cell = " / ".join(yes_no(c.get(o)) for o in (-2.5, 0.0, 2.5))
            rows.append([name, method, f"{r['elevation_used']:.1f}",
                         f"{r['max_outward_mm']:.2f}", f"{100 * r['visual_disparity']:.1f} %",
                         _pbr_cell(r), cell,
                         "yes" if r["verify_ambient_read"] else "no",
                         yes_no(r["decoded"]), yes_no(r["ambient_decoded"]),
                         grade_cell(r),
                         "PASSED" if r["verify_passed"] else "failed",
                         short_error(r["verify_reason"])])
    return table(VERIFY_HEADER, rows)


# -- the paper's method against the baselines --------------------------------------------------


def _settings(suite: Suite) -> list[tuple]:
    """(model, version, elevation) of every setting computed, in run order."""
    settings = []
    for r in suite.records:
        key = (r["model"], r["version"], r["elevation_requested"])
        if key not in settings and not r.get("shared_with_auto"):
            settings.append(key)
    return settings


def comparison(suite: Suite) -> tuple[list[str], list[str], dict]:
    """The comparison table, the settings missing the D̄ target and the counts of the
    summary."""
    rows, fails = [], []
    stats = {"pit_pairs": 0, "pit_met": 0, "eng_pairs": 0, "eng_lower": 0, "eng_ambient": 0,
             "opt_ambient": 0, "opt_runs": 0}
    for name, version, elevation in _settings(suite):
        get = {m: suite.find(name, version, elevation, m) for m in METHOD_NAMES}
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
        ratio, target = _against_pit(opt, pit, stats, fails)
        eng = []
        for label in ENGRAVINGS:
            eng += _against_engraving(opt, get[label], stats)
        rows.append([name, version, f"{elevation_label(opt)} → {opt['elevation_used']:.1f}",
                     f3(opt["mean_depth_mm"]), yes_no(opt["decoded"]),
                     f3(pit["mean_depth_mm"]) if pit and pit["ok"] else "—",
                     yes_no(pit["decoded"]) if pit and pit["ok"] else "—", ratio, target,
                     f"{opt['visual_disparity']:.4f}", *eng, yes_no(opt["ambient_decoded"])])
    return table(COMPARE_HEADER, rows), fails, stats


def _against_pit(opt: dict, pit: dict | None, stats: dict, fails: list[str]) -> tuple[str, str]:
    """The 'D̄ opt / pit' and '≤ 0.5?' cells; counts the pairs where both decode."""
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
                fails.append(f"{opt['model']} v{opt['version']} @ {elevation_label(opt)} (light "
                             f"{opt['elevation_used']:.1f}°): D̄ {opt['mean_depth_mm']:.3f} "
                             f"vs pit {pit['mean_depth_mm']:.3f} mm = {rt:.2f}")
        else:
            target = "n/a (" + ("optimized" if not opt["decoded"] else "pit") \
                + " does not decode)"
    return ratio, target


def _against_engraving(opt: dict, e: dict | None, stats: dict) -> list[str]:
    """The disparity cells against one engraving depth; counts the comparisons."""
    if e is None or not e["ok"]:
        return ["—", "—"]
    stats["eng_pairs"] += 1
    stats["eng_lower"] += opt["visual_disparity"] < e["visual_disparity"]
    stats["eng_ambient"] += bool(e["ambient_decoded"])
    return [f"{e['visual_disparity']:.4f}",
            f"{opt['visual_disparity'] / e['visual_disparity']:.2f}"
            if e["visual_disparity"] else "—"]
